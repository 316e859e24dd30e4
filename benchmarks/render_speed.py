"""Off-screen rendering speed of run videos, optionally against another revision (prints figures).

Cases (``--cases``, comma-separated):

- ``paper-5``: the paper's 5-UAV case (distributed MPC, default preset, kinematic plant) flown for
  ``--seconds`` of simulated time, rendered at ``--size`` (default 640x480) and ``--fps``.
- ``swap-50-320x240``, ``swap-50-640x480``: the 50-UAV swap flown to its end (about 15 s), filmed
  at ``--fleet-fps`` frames per second (default 5: frames spread over the whole run, from empty
  trails to full ones, at a sixth of the rendering time of a 30 fps video).

Each case is flown once; every rendering runs in a child process (``mjdmpc.render.frames.
render_run`` on the saved run), so that the working tree and, with ``--against REV``, a copy of
another git revision (``git archive``) are timed alike. The two alternate, ``--rounds`` times,
and the table gives the medians: on a shared machine only such interleaved ratios mean much.

Per rendering: frames per second of the whole rendering (scene setup, frames, encoding, closing
the file), the seconds before the first frame is drawn (setup), the share of the wall time spent
outside MuJoCo's renderer calls (``mjr_render`` and ``mjr_readPixels``: posing, markers,
overlay, waiting on the encoder, setup), the CPU time per frame of the rendering process (all its
threads) and of ffmpeg's encoder (a child process), and the file size.

``--antialias msaa,fxaa,none`` times the working tree in each antialiasing mode (in turn within
a round, like the revisions).

Usage: ``.venv/bin/python benchmarks/render_speed.py [--cases paper-5,swap-50-320x240]
[--against REV] [--antialias msaa,fxaa,none] [--rounds 3]
[--format mp4] [--camera overview]``
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

REPO = Path(__file__).resolve().parents[1]

FLEET_SIZES = {"swap-50-320x240": (320, 240), "swap-50-640x480": (640, 480)}
"""The fleet cases: swap-50 at each frame size."""


def _timed(function, spent: list[float], first: list[float]):
    def wrapper(*args):
        start = time.perf_counter()
        if not first:
            first.append(start)
        try:
            return function(*args)
        finally:
            spent[0] += time.perf_counter() - start

    return wrapper


def child(args: argparse.Namespace) -> None:
    """Renders one saved run and prints one JSON line of figures."""
    from mjdmpc.render import frames, gl
    from mjdmpc.render.replay import load_run_file, playback
    from mjdmpc.render.video import VideoRequest

    width, height = (int(v) for v in args.size.lower().split("x"))
    arrays, summary = load_run_file(args.child)
    gl.check_gl()
    spent, first = [0.0], []
    shown: list[np.ndarray] = []  # the first and the latest frame (each frame a new array)
    write = frames.VideoWriter.write

    def keep(self, frame: np.ndarray) -> None:
        shown[:] = [shown[0] if shown else frame, frame]
        write(self, frame)

    if args.dump:
        frames.VideoWriter.write = keep
    mujoco.mjr_render = _timed(mujoco.mjr_render, spent, first)
    mujoco.mjr_readPixels = _timed(mujoco.mjr_readPixels, spent, [0.0])
    with tempfile.TemporaryDirectory() as folder:
        # False, not "none": a revision from before the antialiasing modes takes only a bool
        extra = {"msaa": {}, "none": {"antialias": False}}.get(
            args.child_antialias, {"antialias": args.child_antialias}
        )
        request = VideoRequest(
            Path(folder) / f"bench.{args.format}",
            width,
            height,
            args.fps,
            camera=args.camera,
            **extra,
        )
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        start, cpu = time.perf_counter(), time.process_time()
        path = frames.render_run(arrays, summary, request, progress=False)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        encoder = after.ru_utime + after.ru_stime - children.ru_utime - children.ru_stime
        size_kib = path.stat().st_size / 1024
    count = len(playback(arrays, summary, request).t)
    if args.dump:
        np.save(f"{args.dump}-first.npy", shown[0])
        np.save(f"{args.dump}-last.npy", shown[-1])
    figures = {
        "frames": count,
        "wall_s": wall,
        "setup_s": first[0] - start,
        "renderer_s": spent[0],
        "cpu_ms": 1e3 * cpu / count,
        "encoder_ms": 1e3 * encoder / count,
        "kib": size_kib,
    }
    print(json.dumps(figures))


def _fly(case: str, seconds: float, folder: Path) -> Path:
    from mjdmpc import recorder, runner, scenario

    name = "paper-5" if case == "paper-5" else "swap-50"
    t_max = seconds if case == "paper-5" else None
    request = runner.RunRequest(scenario.load(name), **({"t_max": t_max} if t_max else {}))
    run = runner.execute(request, progress=False)
    npz, _ = recorder.save(folder / name, run.recorder.arrays(), run.summary())
    return npz


def _tree_of(revision: str, folder: Path) -> Path:
    """A copy of the repository at ``revision`` (its tracked files), for the child's imports."""
    tree = folder / f"tree-{revision.replace('/', '_')}"
    tree.mkdir()
    archive = folder / "tree.tar"
    subprocess.run(
        ["git", "-C", str(REPO), "archive", "--format=tar", "-o", str(archive), revision],
        check=True,
    )
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    archive.unlink()
    return tree


def _render(
    tree: Path,
    antialias: str,
    npz: Path,
    size: str,
    fps: float,
    args: argparse.Namespace,
    dump: Path | None = None,
) -> dict:
    command = [sys.executable, str(Path(__file__).resolve()), "--child", str(npz)]
    command += ["--dump", str(dump)] if dump else []
    command += ["--size", size, "--fps", str(fps), "--format", args.format]
    command += ["--camera", args.camera, "--child-antialias", antialias]
    env = dict(os.environ, PYTHONPATH=str(tree))
    done = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"rendering with {tree} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _differences(reference: Path, other: Path) -> str:
    """How the first and last frames differ from the reference version's."""
    parts = []
    for which in ("first", "last"):
        a = np.load(f"{reference}-{which}.npy").astype(int)
        b = np.load(f"{other}-{which}.npy").astype(int)
        worst = np.abs(a - b).max(axis=2)
        parts.append(
            f"{which} frame: mean abs. difference {np.abs(a - b).mean():.2f} of 255, "
            f"{100 * (worst > 16).mean():.2f} % of pixels off by more than 16"
        )
    return "; ".join(parts)


def _row(label: str, runs: list[dict]) -> str:
    def med(key: str) -> float:
        return statistics.median(r[key] for r in runs)

    frames = runs[0]["frames"]
    wall = med("wall_s")
    outside = statistics.median(1.0 - r["renderer_s"] / r["wall_s"] for r in runs)
    return (
        f"| {label} | {frames} | {wall:.2f} | {frames / wall:.1f} | {med('setup_s'):.2f} | "
        f"{100 * outside:.1f} % | {med('cpu_ms'):.1f} | {med('encoder_ms'):.1f} | "
        f"{med('kib'):.0f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--cases",
        default="paper-5,swap-50-320x240,swap-50-640x480",
        help="comma-separated: paper-5, swap-50-320x240, swap-50-640x480 (default: all three)",
    )
    parser.add_argument("--size", default="640x480", help="paper-5's frame size (default: 640x480)")
    parser.add_argument("--fps", type=float, default=30.0, help="paper-5's fps (default: 30)")
    parser.add_argument(
        "--fleet-fps", type=float, default=5.0, help="the swap-50 cases' fps (default: 5)"
    )
    parser.add_argument(
        "--seconds", type=float, default=5.0, help="paper-5's simulated seconds (default: 5)"
    )
    parser.add_argument("--camera", default="overview", help="overview, follow or orbit")
    parser.add_argument("--format", choices=["mp4", "gif"], default="mp4")
    parser.add_argument(
        "--against", metavar="REV", help="also time this git revision, alternating with the tree"
    )
    parser.add_argument("--rounds", type=int, default=3, help="renderings of each (default: 3)")
    parser.add_argument(
        "--antialias",
        default="msaa",
        metavar="MODES",
        help="comma-separated --antialias modes to time the working tree in: msaa, fxaa, none "
        "(default: msaa; a revision of --against is timed with msaa)",
    )
    parser.add_argument(
        "--no-antialias",
        action="store_true",
        help="also time the working tree with --antialias none",
    )
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--child-antialias", default="msaa", help=argparse.SUPPRESS)
    parser.add_argument("--dump", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        child(args)
        return

    from mjdmpc.render import gl

    backend = gl.check_gl()
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    for case in cases:
        if case != "paper-5" and case not in FLEET_SIZES:
            parser.error(f"--cases: unknown case {case!r}")
    modes = [m.strip() for m in args.antialias.split(",") if m.strip()]
    modes += ["none"] if args.no_antialias and "none" not in modes else []
    for mode in modes:
        if mode not in ("msaa", "fxaa", "none"):
            parser.error(f"--antialias: unknown mode {mode!r} (expected msaa, fxaa or none)")
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        trees = {
            "working tree" if m == "msaa" else f"working tree, --antialias {m}": (REPO, m)
            for m in modes
        }
        if args.against:
            trees = {args.against: (_tree_of(args.against, folder), "msaa"), **trees}
        runs = {}
        for case in cases:
            key = "paper-5" if case == "paper-5" else "swap-50"
            if key not in runs:
                runs[key] = _fly(case, args.seconds, folder)
        print(
            f"MUJOCO_GL={backend}, .{args.format}, {args.camera} camera, "
            f"{args.rounds} alternating rounds, medians"
        )
        print(
            "| case | version | frames | wall s | frames/s | setup s | outside renderer | "
            "CPU ms/frame | encoder ms/frame | KiB |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for case in cases:
            if case == "paper-5":
                npz, size, fps = runs["paper-5"], args.size, args.fps
                label = f"paper-5 {size} @ {fps:g} fps"
            else:
                w, h = FLEET_SIZES[case]
                npz, size, fps = runs["swap-50"], f"{w}x{h}", args.fleet_fps
                label = f"swap-50 {size} @ {fps:g} fps"
            timed: dict[str, list[dict]] = {name: [] for name in trees}
            dumps = {name: folder / f"frames-{k}" for k, name in enumerate(trees)}
            for r in range(args.rounds):
                for name, (tree, antialias) in trees.items():
                    dump = dumps[name] if r == 0 else None
                    timed[name].append(_render(tree, antialias, npz, size, fps, args, dump))
            for name in trees:
                print(_row(f"{label} | {name}", timed[name]), flush=True)
            if args.against:
                old, *new = (statistics.median(r["wall_s"] for r in timed[n]) for n in trees)
                ups = ", ".join(f"{old / t:.2f}x" for t in new)
                print(f"| {label} | wall time speed-up | {ups} | | | | | | | |", flush=True)
                reference, *others = dumps.values()
                for name, dump in zip(list(trees)[1:], others, strict=True):
                    print(f"| {label} | {name}: {_differences(reference, dump)} |", flush=True)


if __name__ == "__main__":
    main()
