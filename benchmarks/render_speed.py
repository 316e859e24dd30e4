"""Off-screen rendering speed of a 5-UAV video (prints figures).

Flies the paper's 5-UAV case (distributed MPC, default preset, kinematic plant) for
``--seconds`` of simulated time, renders it with :func:`mjdmpc.render.frames.render_run` and reports
frames per second of rendering plus encoding, and the share of the wall time spent outside
MuJoCo's renderer calls (``mjr_render`` and ``mjr_readPixels``): posing, scene update, markers,
overlay, encoding, and setting up the scene and the GL context. It also reports the CPU time
per frame of this process (all its threads) and of ffmpeg's encoder (a child process), which
other work on a shared machine disturbs less than the wall time: compare two versions by them,
alternating runs.

Usage: ``.venv/bin/python benchmarks/render_speed.py [--size 640x480] [--fps 30] [--seconds 5]
[--camera overview] [--format mp4]``
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import mujoco

from mjdmpc import runner, scenario
from mjdmpc.render import frames, gl
from mjdmpc.render.replay import playback
from mjdmpc.render.video import Camera, VideoRequest


def _timed(function, spent: list[float]):
    def wrapper(*args):
        start = time.perf_counter()
        try:
            return function(*args)
        finally:
            spent[0] += time.perf_counter() - start

    return wrapper


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="640x480", help="frame size WxH (default: 640x480)")
    parser.add_argument("--fps", type=float, default=30.0, help="video fps (default: 30)")
    parser.add_argument(
        "--seconds", type=float, default=5.0, help="simulated seconds to film (default: 5)"
    )
    parser.add_argument("--camera", choices=[c.value for c in Camera], default="overview")
    parser.add_argument("--format", choices=["mp4", "gif"], default="mp4")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.lower().split("x"))

    run = runner.execute(
        runner.RunRequest(scenario.load("paper-5"), t_max=args.seconds), progress=False
    )
    arrays, summary = run.recorder.arrays(), run.summary()
    backend = gl.check_gl()

    spent = [0.0]
    mujoco.mjr_render = _timed(mujoco.mjr_render, spent)
    mujoco.mjr_readPixels = _timed(mujoco.mjr_readPixels, spent)
    with tempfile.TemporaryDirectory() as folder:
        request = VideoRequest(
            Path(folder) / f"bench.{args.format}", width, height, args.fps, camera=args.camera
        )
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        start, cpu = time.perf_counter(), time.process_time()
        path = frames.render_run(arrays, summary, request, progress=False)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        encoder = after.ru_utime + after.ru_stime - children.ru_utime - children.ru_stime
        size_kb = path.stat().st_size / 1024
    n_frames = len(playback(arrays, summary, request).t)
    print(
        f"paper-5, {width}x{height}, {args.camera}, .{args.format}, MUJOCO_GL={backend}: "
        f"{n_frames} frames in {wall:.2f} s = {n_frames / wall:.1f} frames/s "
        f"(render + encode, {size_kb:.0f} KiB)"
    )
    print(
        f"MuJoCo renderer calls {spent[0]:.2f} s ({spent[0] / n_frames * 1e3:.1f} ms/frame); "
        f"outside them {wall - spent[0]:.2f} s = {100 * (1 - spent[0] / wall):.1f} % "
        "of the wall time"
    )
    print(
        f"CPU time: this process {cpu:.2f} s ({cpu / n_frames * 1e3:.1f} ms/frame), "
        f"the encoder {encoder:.2f} s ({encoder / n_frames * 1e3:.1f} ms/frame)"
    )


if __name__ == "__main__":
    main()
