"""The README a user reads in five minutes: short, self-contained, and its examples run as written.

The scenario example is flown in this process; every ``mjdmpc ...`` line of the command tour
must parse, and those that are cheap run exactly as written, in a fresh folder, as a user would
type them. The others are parse-only, each for the reason ``parse_only_reason`` gives.
"""

import json
import os
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mjdmpc import cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
MAX_LINES = 200

WORK_LOG = re.compile(
    r"\b(today|yesterday|last session|this session|the issue|issue's|an earlier revision"
    r"|measured again|re-measured|now)\b",
    re.IGNORECASE,
)
"""Words of a work log, not of documentation: a figure says which command made it, not when."""
OUTSIDE = re.compile(r"\.\./shared|NOTES\.md|paper\.txt")
"""References to files a clone does not have."""

RUN_TIMEOUT_S = 120


def readme_text() -> str:
    return README.read_text()


def code_blocks(text: str, lang: str = "") -> list[str]:
    """The bodies of the fenced code blocks of ``text`` whose info string is ``lang``."""
    return re.findall(rf"^```{lang}\n(.*?)^```$", text, re.M | re.S)


def tour_lines() -> list[str]:
    """Every line of the README's code blocks that is an ``mjdmpc`` command."""
    return [
        line.strip()
        for block in code_blocks(readme_text())
        for line in block.splitlines()
        if line.startswith("mjdmpc ")
    ]


def tour_argv(line: str) -> list[str]:
    """The words of a tour line without its trailing comment and ``&``."""
    words = shlex.split(line, comments=True)
    return words[:-1] if words[-1] == "&" else words


def parse_only_reason(argv: list[str]) -> str | None:
    """Why a tour line is only parsed, not run; None for the lines that run as written."""
    command, flags = argv[1], argv[2:]
    if command == "paper":
        return "flies the sixteen paper runs of both presets: minutes"
    if command == "bench":
        return "flies swap-N up to 1000 UAVs: tens of minutes (tests/test_cli.py runs a small one)"
    if command == "campaign":
        return "flies dozens of runs: minutes (tests/test_campaign.py flies small campaigns)"
    if "--agents" in flags:
        return "spawns a process per UAV (tests/test_agents.py flies them)"
    if "--vehicle" in flags:
        return "flies on MuJoCo like the crossing line (tests/test_vehicles.py flies each vehicle)"
    if command == "sitl":
        return "serves MAVLink until stopped (tests/test_sitl.py flies it)"
    if command == "render" or "--video" in flags:
        return "renders off-screen: needs GL and takes 10-20 s (tests/test_render.py renders)"
    if any(f.startswith("mavlink:udpin:127.0.0.1:145") for f in flags) or any(
        f.startswith("udpin:127.0.0.1:145") for f in flags
    ):
        return "needs PX4 SITL instances (tests/test_px4_sitl.py flies them)"
    if any(f.startswith("mavlink:") for f in flags):
        return "needs an `mjdmpc sitl` listening (tests/test_plant_mavlink.py flies it)"
    if "--realtime" in flags:
        return "paced to wall-clock time: about 15 s"
    return None


TOUR = tour_lines()
RUN_EXACTLY = [line for line in TOUR if parse_only_reason(tour_argv(line)) is None]


def line_id(line: str) -> str:
    return shlex.join(tour_argv(line))


def scenario_example() -> tuple[str, dict]:
    """The README's TOML scenario example: its text and its parsed content."""
    blocks = code_blocks(readme_text(), "toml")
    assert len(blocks) == 1, f"expected one TOML example in README.md, found {len(blocks)}"
    return blocks[0], tomllib.loads(blocks[0])


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    """A fresh folder holding the README's scenario example under its own name."""
    text, data = scenario_example()
    (tmp_path / f"{data['name']}.toml").write_text(text)
    return tmp_path


def test_readme_is_short():
    n = len(readme_text().splitlines())
    assert n <= MAX_LINES, f"README.md has {n} lines, expected at most {MAX_LINES}"


@pytest.mark.parametrize("path", [README, *DOCS], ids=lambda p: p.name)
def test_docs_read_as_documentation(path: Path):
    for number, line in enumerate(path.read_text().splitlines(), 1):
        assert not OUTSIDE.search(line), f"{path.name}:{number} refers outside the repository"
        word = WORK_LOG.search(line)
        assert word is None, f"{path.name}:{number}: work-log word {word.group(0)!r}: {line}"


CODE_LOG = re.compile(
    r"\b(today|yesterday|last session|this session|the issue|issue's)\b", re.IGNORECASE
)
"""The same words in the code's docstrings and comments ("now" is a word code needs)."""
CODE = sorted(
    p
    for folder in ("mjdmpc", "controllers", "bridge", "benchmarks", "tests")
    for p in (ROOT / folder).rglob("*")
    if p.suffix in (".py", ".c") and p.name != "test_readme.py"
)


def test_code_reads_as_documentation():
    found = [
        f"{p.relative_to(ROOT)}:{number}: {line.strip()}"
        for p in CODE
        for number, line in enumerate(p.read_text().splitlines(), 1)
        if CODE_LOG.search(line)
    ]
    assert not found, "work-log words:\n" + "\n".join(found)


def test_readme_links_resolve():
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", readme_text())
    assert any(t.startswith("docs/") and t.endswith(".md") for t in targets)
    missing = [t for t in targets if not (ROOT / t).exists()]
    assert not missing, f"README.md links to missing files: {missing}"


def test_scenario_example_flies(workdir: Path):
    _, data = scenario_example()
    assert "rate_reading" not in data.get("limits", {}), "the example must fly with per-step"
    path = workdir / f"{data['name']}.toml"
    assert cli.main(["run", str(path), "--quiet", "--out", str(workdir)]) == 0
    (summary,) = workdir.glob(f"{data['name']}-*.json")
    result = json.loads(summary.read_text())
    assert result["reached"] is True
    assert result["outcome"] == "settled"
    assert result["min_separation_m"] >= result["D_m"]


def test_tour_is_a_tour():
    assert len(TOUR) >= 10, f"expected the README's command tour, found {TOUR}"
    assert ["mjdmpc", "run", "paper-5"] in [tour_argv(line) for line in RUN_EXACTLY]
    assert len(RUN_EXACTLY) >= 5


@pytest.mark.parametrize("line", TOUR, ids=line_id)
def test_tour_line_parses(line: str):
    argv = tour_argv(line)
    try:
        cli.build_parser().parse_args(argv[1:])
    except SystemExit as e:
        pytest.fail(f"{line!r} does not parse (exit status {e.code})")


@pytest.mark.parametrize("line", RUN_EXACTLY, ids=line_id)
def test_tour_line_runs_as_written(line: str, workdir: Path):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    argv = [sys.executable, "-m", "mjdmpc", *tour_argv(line)[1:]]
    done = subprocess.run(
        argv, cwd=workdir, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S
    )
    assert done.returncode == 0, f"{line!r}: exit status {done.returncode}\n{done.stderr[-2000:]}"
    if argv[3] == "run":  # the README: the saved line lists every file written
        (saved,) = [ln for ln in done.stdout.splitlines() if ln.startswith("saved ")]
        files = [workdir / name for name in saved.removeprefix("saved ").split(", ")]
        assert all(f.is_file() for f in files), saved
        assert {".npz", ".json", ".png"} <= {f.suffix for f in files}, saved
