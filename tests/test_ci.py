"""The README's test command is exactly what .ci/run runs, in a fresh virtual environment."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV = "python3 -m venv .venv && . .venv/bin/activate && "


def readme_commands():
    text = (ROOT / "README.md").read_text()
    return [line.strip() for line in re.findall(r"^(python3 -m venv .*)$", text, re.M)]


def test_readme_has_the_two_commands():
    cmds = readme_commands()
    assert len(cmds) == 2
    assert any("mjdmpc run paper-5" in c for c in cmds)
    assert any("pytest" in c for c in cmds)


def test_ci_runs_the_readme_test_command_in_a_fresh_venv():
    test_cmd = next(c for c in readme_commands() if "pytest" in c)
    assert test_cmd.startswith(VENV)
    script = (ROOT / ".ci/run").read_text()
    lines = [ln.strip() for ln in script.splitlines() if ln.strip() and not ln.startswith("#")]
    assert "set -euo pipefail" in lines
    assert any(ln.startswith("python3 -m venv") for ln in lines)
    assert lines[-1] == test_cmd[len(VENV) :]


def test_ci_script_is_valid_bash():
    subprocess.run(["bash", "-n", str(ROOT / ".ci/run")], check=True)
