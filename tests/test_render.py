"""Off-screen videos of runs: frame timing, poses, what frames show, files, checks, the CLI."""

import argparse
import math
import os
import re

import imageio.v3 as iio
import imageio_ffmpeg
import mujoco
import numpy as np
import pytest
from PIL import Image, ImageSequence

from controllers.kinematics import rotation_entries
from mjdmpc import palette, runner, scenario
from mjdmpc.palette import QUALITATIVE as PALETTE
from mjdmpc.render import camera as camera_module
from mjdmpc.render import frames, fxaa, gl, markers, overlay, replay, video
from mjdmpc.render.camera import project
from mjdmpc.render.replay import RunFileError
from mjdmpc.render.video import Antialias, Camera, VideoRequest, VideoRequestError
from mjdmpc.sim.mujoco_plant import quat_to_euler_zyx

W, H = 128, 96


def straight_run(n=2, T=2.0, T_c=0.2, m=10, H_p=5, lift=3.0):
    """UAVs flying straight lines at constant speed; UAVs 0 and 1 cross mid-way at t = T/2.

    Their recorded predictions are the next H_p positions on the line, raised by ``lift`` (m),
    so that a frame shows them apart from the flown path.
    """
    starts = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])[:n]
    goals = np.array([[10.0, 10.0, 8.0], [0.0, 10.0, 8.0], [10.0, 0.0, 8.0]])[:n]
    K = round(T / T_c)
    fine_t = np.linspace(0.0, T, 1 + K * m)
    s = (fine_t / T)[:, None, None]
    fine_positions = starts + s * (goals - starts)
    t = fine_t[::m]
    euler = np.zeros((K + 1, n, 3))
    euler[:, :, 2] = np.linspace(0.0, 1.0, K + 1)[:, None]
    states = np.concatenate([fine_positions[::m], euler], axis=2)
    ahead = np.clip((t[:-1, None] + T_c * np.arange(1, H_p + 1)) / T, 0.0, 1.0)
    predictions = starts[:, None] + ahead[:, None, :, None] * (goals - starts)[:, None]
    arrays = {
        "t": t,
        "states": states,
        "predictions": predictions + [0.0, 0.0, lift],
        "fine_t": fine_t,
        "fine_positions": fine_positions,
        "goals": goals,
    }
    summary = {"scenario": "straight", "controller": "none", "preset": "-", "plant": "kinematic"}
    return arrays, summary | {"n": n, "D_m": 2.0}


def near(frame, rgba, tol=6):
    """Number of pixels within tol (per channel, 0..255) of an RGBA colour."""
    target = np.round(np.array(rgba[:3]) * 255)
    return int((np.abs(frame.astype(int) - target).max(axis=2) <= tol).sum())


def all_frames(arrays, summary, **kw):
    request = VideoRequest(
        kw.pop("path", "unused.gif"), kw.pop("width", W), kw.pop("height", H), **kw
    )
    return list(frames.frames(arrays, summary, request))


@pytest.fixture(scope="module")
def kinematic_run():
    run = runner.execute(
        runner.RunRequest(scenario.load("paper-2"), plant="kinematic", t_max=2.0), progress=False
    )
    return run


@pytest.fixture(scope="module")
def mujoco_run():
    run = runner.execute(
        runner.RunRequest(scenario.load("paper-2"), plant="mujoco", t_max=1.0), progress=False
    )
    return run.recorder.arrays(), run.summary()


@pytest.fixture
def fresh_gl(monkeypatch):
    """check_gl's cache cleared, and MUJOCO_GL (which it sets) as it was after the test."""
    gl.check_gl.cache_clear()
    monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", ""))  # recorded for the undo
    if not os.environ["MUJOCO_GL"]:
        monkeypatch.delenv("MUJOCO_GL")
    yield
    gl.check_gl.cache_clear()


# --- timing and poses -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "duration,fps,speed,count",
    [(2.0, 10, 1, 21), (2.0, 10, 2, 11), (2.05, 10, 1, 21), (1.0, 30, 1, 31), (0.0, 30, 1, 1)],
)
def test_frame_count_is_floor_duration_fps_over_speed_plus_one(duration, fps, speed, count):
    t = video.frame_times(duration, fps, speed)
    assert len(t) == count
    np.testing.assert_allclose(t, np.arange(count) * speed / fps)
    assert t[-1] <= duration + 1e-12


def test_euler_to_quaternion_matches_the_kinematic_rotation_and_inverts():
    rng = np.random.default_rng(0)
    euler = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(50, 3))
    q = replay.euler_zyx_to_quat(euler)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    for angles, quat in zip(euler, q, strict=True):
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, quat)
        np.testing.assert_allclose(R, rotation_entries(*angles, np.sin, np.cos), atol=1e-12)
    np.testing.assert_allclose(quat_to_euler_zyx(q), euler, atol=1e-9)


def test_quaternion_interpolation_takes_the_short_way_and_stays_unit():
    times = np.array([0.0, 1.0])
    yaw90 = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    quats = np.array([[[1.0, 0.0, 0.0, 0.0]], [-yaw90]])  # -q is the same rotation as q
    mid = replay.interpolate_quats(times, quats, np.array([0.5]))[0, 0]
    expected = np.array([math.cos(math.pi / 8), 0.0, 0.0, math.sin(math.pi / 8)])
    np.testing.assert_allclose(mid, expected, atol=1e-12)
    p = replay.interpolate_positions(
        times, np.array([[[0.0, 0, 0]], [[2.0, 4, 6]]]), np.array([0.25, 2.0])
    )
    np.testing.assert_allclose(p[:, 0], [[0.5, 1.0, 1.5], [2.0, 4.0, 6.0]])


def test_kinematic_attitudes_come_from_the_euler_states():
    arrays, summary = straight_run()
    play = replay.playback(arrays, summary, VideoRequest("v.gif", W, H, fps=5.0))
    # frame times 0, 0.2, ... coincide with the control samples
    np.testing.assert_allclose(play.t, arrays["t"], atol=1e-12)
    expected = replay.euler_zyx_to_quat(arrays["states"][:, :, 3:])
    np.testing.assert_allclose(play.quats, expected, atol=1e-9)


def test_mujoco_attitudes_are_the_recorded_quaternions(mujoco_run):
    arrays, summary = mujoco_run
    play = replay.playback(arrays, summary, VideoRequest("v.gif", W, H, fps=10.0))
    fine = arrays["info_fine_quat"].reshape(-1, 2, 4)
    k = np.searchsorted(arrays["fine_t"], play.t[1:] - 1e-9)  # fine sample at each frame time
    np.testing.assert_allclose(play.quats[1:], fine[k - 1], atol=1e-6)
    assert np.abs(play.quats[-1] - play.quats[0]).max() > 1e-4  # the vehicles did tilt


def test_trails_are_decimated_to_the_budget():
    t = np.linspace(0.0, 1.0, 1001)
    path = np.stack([10.0 * t, 0 * t, 0 * t], axis=1)
    trail = replay.decimate_path(t, path, 1.0)
    np.testing.assert_allclose(trail.positions[:, 0], np.arange(11.0), atol=0.011)
    assert len(replay.decimate_path(t, np.zeros((1001, 3)), 1.0).t) == 1
    arrays, summary = straight_run(n=3, m=200)
    play = replay.playback(arrays, summary, VideoRequest("v.gif", 480, 360), trail_knots=60)
    assert sum(len(tr.t) for tr in play.trails) <= 60


def polyline_distance(points, polyline):
    """Distance of each point from a polyline, (m,): the least over its segments, brute force."""
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    s = np.einsum("psk,sk->ps", points[:, None] - a, ab) / np.maximum((ab * ab).sum(axis=1), 1e-300)
    closest = a + np.clip(s, 0.0, 1.0)[..., None] * ab
    return np.linalg.norm(points[:, None] - closest, axis=2).min(axis=1)


def test_a_straight_path_is_one_segment_per_window_and_a_corner_costs_one_knot():
    t = np.linspace(0.0, 1.0, 301)
    line = np.stack([40.0 * t, 0 * t, 0 * t], axis=1)
    windows = math.ceil(300 / replay.TRAIL_WINDOW)
    assert len(replay.simplify_path(t, line, 0.01).t) == 1 + windows
    corner = np.stack([np.minimum(t, 0.5), np.maximum(t - 0.5, 0.0), 0 * t], axis=1)
    trail = replay.simplify_path(t, corner, 0.01)
    assert len(trail.t) == 2 + windows
    assert polyline_distance(corner, trail.positions).max() <= 0.01


def test_a_simplified_trail_stays_within_tolerance_at_every_sample():
    """At each sample m, the drawn trail (knots up to m, then sample m) passes within the
    tolerance of every sample so far (a seeded random walk; brute-force distances)."""
    rng = np.random.default_rng(7)
    t = np.arange(400) * 0.05
    path = np.cumsum(rng.normal(size=(400, 3)) * [0.05, 0.05, 0.02] + [0.2, 0.0, 0.0], axis=0)
    tol = 0.15
    trail = replay.simplify_path(t, path, tol)
    assert 4 < len(trail.t) < 100
    for m in range(1, len(t)):
        knots = trail.positions[trail.t <= t[m]]
        drawn = np.concatenate([knots, path[m][None]])
        assert polyline_distance(path[: m + 1], drawn).max() <= tol + 1e-9, m


def test_a_straight_flight_is_drawn_as_one_segment():
    arrays, summary = straight_run(n=3, m=200)
    play = replay.playback(arrays, summary, VideoRequest("v.gif", 480, 360))
    spaced = replay.playback(arrays, summary, VideoRequest("v.gif", 480, 360), trail_knots=60)
    assert [len(trail.t) for trail in play.trails] == [2, 2, 2]  # straight lines: one segment
    assert [len(trail.t) for trail in spaced.trails] == [2, 2, 2]


@pytest.mark.parametrize("radius_px", [0.1, 1.0, 4.0, 17.5, 60.0, 1000.0])
def test_round_shapes_have_the_fewest_slices_within_the_outline_tolerance(radius_px):
    n = markers.round_slices(radius_px, 28)
    error = lambda k: radius_px * (1.0 - math.cos(math.pi / k))  # noqa: E731
    assert markers.MIN_SLICES <= n <= 28
    assert n == 28 or n == markers.MIN_SLICES or error(n) <= markers.OUTLINE_TOLERANCE_PX
    if markers.MIN_SLICES < n < 28:
        assert error(n - 1) > markers.OUTLINE_TOLERANCE_PX


def test_a_sphere_mesh_is_closed_round_and_wound_outwards():
    vertices, faces = markers.sphere_mesh(2.5, 10)
    np.testing.assert_allclose(np.linalg.norm(vertices, axis=1), 2.5)
    edges = {tuple(sorted(e)) for f in faces for e in ((f[0], f[1]), (f[1], f[2]), (f[0], f[2]))}
    assert len(vertices) - len(edges) + len(faces) == 2  # Euler: a closed surface of genus 0
    p = vertices[faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert np.all(np.einsum("fk,fk->f", normal, p.mean(axis=1)) > 0)


GEOM_FIELDS = ("type", "dataid", "size", "pos", "mat", "rgba", "emission", "category")


def scene_geoms(scene):
    return [[np.array(getattr(scene.geoms[g], f)) for f in GEOM_FIELDS] for g in range(scene.ngeom)]


def test_markers_kept_between_frames_equal_markers_written_afresh():
    """The scene that keeps its fixed markers and trail segments between frames (in order, then
    back and forth) holds the same geoms as a fresh scene given frame j alone; with close-pair
    lines and predictions that overwrite later segments."""
    arrays, summary = straight_run(n=3, m=40)
    request = VideoRequest("v.gif", 320, 240, fps=5.0, predictions=True)
    play = replay.playback(arrays, summary, request)
    sizes = markers.MarkerSizes.for_view(0.05, 0.3, 240)
    colors = palette.colors(3)
    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    data, option, camera = mujoco.MjData(model), mujoco.MjvOption(), mujoco.MjvCamera()

    def fill(scene, kept, j):
        mujoco.mjv_updateScene(model, data, option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, scene)
        kept.add(scene, j)
        return scene_geoms(scene)

    kept = markers.SceneMarkers(play, request, colors, sizes, feet_m=0.1)
    scene = mujoco.MjvScene(model, maxgeom=kept.budget)
    order = [*range(len(play.t)), 3, 8, 5, 10, 0]
    assert kept.close_pairs[5] and kept.closest[5] < play.D  # frame 5 (t = 1 s): a close pair
    for j in order:
        got = fill(scene, kept, j)
        fresh = markers.SceneMarkers(play, request, colors, sizes, feet_m=0.1)
        expected = fill(mujoco.MjvScene(model, maxgeom=fresh.budget), fresh, j)
        assert len(got) == len(expected), j
        for a, b in zip(got, expected, strict=True):
            for field, x, y in zip(GEOM_FIELDS, a, b, strict=True):
                np.testing.assert_array_equal(x, y, err_msg=f"frame {j}, {field}")


def test_leaving_out_the_hidden_sky_changes_no_pixel(monkeypatch):
    arrays, summary = straight_run(n=2)
    request = VideoRequest("v.gif", W, H, fps=1.0)
    play = replay.playback(arrays, summary, request)
    path = frames.camera_path(play, request, 45.0, 1.0)
    assert not camera_module.sees_sky(path, 45.0, -1.0, 1e3)  # the overview looks down
    follow = frames.camera_path(play, VideoRequest("v.gif", W, H, camera="follow"), 45.0, 1.0)
    assert camera_module.sees_sky(follow, 45.0, -1.0, 1e3)  # its frame's top is above the horizon
    assert camera_module.sees_sky(path, 45.0, None, 1e3)  # no ground
    assert camera_module.sees_sky(path, 45.0, -1.0, 10.0)  # the ground ends before it meets it
    plain = all_frames(arrays, summary, fps=1.0)
    monkeypatch.setattr(frames, "sees_sky", lambda *args: True)
    with_sky = all_frames(arrays, summary, fps=1.0)
    assert len(plain) == len(with_sky) == 3
    assert all(np.array_equal(a, b) for a, b in zip(plain, with_sky, strict=True))


def test_frames_without_antialiasing_differ_only_at_edges():
    arrays, summary = straight_run(n=2)
    smooth = all_frames(arrays, summary, fps=1.0)[-1].astype(int)
    stepped = all_frames(arrays, summary, fps=1.0, antialias=False)[-1].astype(int)
    changed = np.abs(smooth - stepped).max(axis=2) > 16
    assert 0 < changed.mean() < 0.1
    for i in range(2):
        assert near(stepped, PALETTE[i]) >= 10


@pytest.mark.skipif(not fxaa.available(), reason="no C compiler for the filter")
def test_fxaa_frames_are_the_stepped_frames_filtered_before_the_overlay(monkeypatch):
    arrays, summary = straight_run(n=2)
    monkeypatch.setattr(overlay.Overlay, "draw", lambda *args: None)
    smooth = all_frames(arrays, summary, fps=1.0, antialias="fxaa")[-1]
    stepped = all_frames(arrays, summary, fps=1.0, antialias="none")[-1]
    # the renderer filters GL's read, bottom row first, into the frame, top row first
    assert np.array_equal(smooth, fxaa.Fxaa(W, H)(stepped[::-1], flip=True))
    changed = np.abs(smooth.astype(int) - stepped).max(axis=2) > 16
    assert 0 < changed.mean() < 0.1


def test_fxaa_without_a_compiler_multisamples(monkeypatch, caplog):
    arrays, summary = straight_run(n=2)
    multisampled = all_frames(arrays, summary, fps=1.0)[-1]
    monkeypatch.setattr(frames, "fxaa_available", lambda: False)
    frames._fxaa_builds.cache_clear()
    try:
        with caplog.at_level("WARNING", logger=frames.log.name):
            fallback = all_frames(arrays, summary, fps=1.0, antialias="fxaa")[-1]
    finally:
        frames._fxaa_builds.cache_clear()
    assert np.array_equal(fallback, multisampled)
    assert "--antialias fxaa needs a C compiler" in caplog.text


# --- what frames show -------------------------------------------------------------------------


def test_frames_show_each_agent_with_a_growing_trail():
    arrays, summary = straight_run()
    frames = all_frames(arrays, summary, fps=5.0)
    assert len(frames) == 11 and frames[0].shape == (H, W, 3) and frames[0].dtype == np.uint8
    assert all(np.any(a != b) for a, b in zip(frames[:-1], frames[1:], strict=True))
    for i in range(2):
        counts = [near(f, PALETTE[i]) for f in frames]
        assert counts[-1] >= 10, counts
        assert counts[-1] > counts[5] > counts[0], counts


def reddish(frame):
    """Pixels of the close-pair red (the orange and blue of agents 0 and 1 do not count)."""
    rgb = frame.astype(int)
    return int(((rgb[..., 0] > 180) & (rgb[..., 1:].max(axis=-1) < 70)).sum())


def test_a_pair_closer_than_D_is_marked_red():
    arrays, summary = straight_run()
    frames = all_frames(arrays, summary, fps=10.0)  # UAVs 0 and 1 are 1 m apart at t = 0.9 s
    assert reddish(frames[0]) == 0
    assert reddish(frames[9]) >= 8


def test_the_three_cameras_see_different_pictures():
    arrays, summary = straight_run()
    shots = {c: all_frames(arrays, summary, fps=2.0, camera=c)[2] for c in Camera}
    for a, b in (
        (Camera.OVERVIEW, Camera.FOLLOW),
        (Camera.OVERVIEW, Camera.ORBIT),
        (Camera.FOLLOW, Camera.ORBIT),
    ):
        assert np.abs(shots[a].astype(int) - shots[b]).mean() > 3.0, (a, b)


def test_a_saved_run_gives_the_same_frames_as_the_run_in_memory(kinematic_run, tmp_path):
    npz, _ = runner.save_run(kinematic_run, tmp_path, "run")
    request = VideoRequest(tmp_path / "v.gif", W, H, fps=4.0)
    live = frames.frames(kinematic_run.recorder.arrays(), kinematic_run.summary(), request)
    saved = frames.frames(*replay.load_run_file(npz), request)
    pairs = list(zip(live, saved, strict=True))
    assert len(pairs) == 9
    assert all(np.array_equal(a, b) for a, b in pairs)


def test_a_mujoco_run_is_posed_from_its_quaternions(mujoco_run):
    arrays, summary = mujoco_run
    kw = {"fps": 2.0, "camera": "follow"}
    recorded = all_frames(arrays, summary, **kw)
    rolled = dict(arrays, info_fine_quat=np.roll(arrays["info_fine_quat"], 1, axis=-1))
    assert len(recorded) == 3
    changed = np.any(recorded[-1] != all_frames(rolled, summary, **kw)[-1], axis=-1)
    assert changed.sum() > 20  # the same arrays give the same frame; only the attitudes differ


# --- files ------------------------------------------------------------------------------------


def test_gif_has_one_frame_per_frame_time(tmp_path):
    arrays, summary = straight_run()
    request = VideoRequest(tmp_path / "run.gif", W, H, fps=10.0)
    path = frames.render_run(arrays, summary, request, progress=False)
    decoded = iio.imread(path, index=None)[..., :3]
    assert decoded.shape == (21, H, W, 3)  # 2 s at 10 fps: floor(2 * 10) + 1
    assert all(np.any(a != b) for a, b in zip(decoded[:-1], decoded[1:], strict=True))
    for i in range(2):
        assert near(decoded[-1], PALETTE[i], tol=12) > near(decoded[0], PALETTE[i], tol=12)


def test_mp4_is_h264_yuv420p_with_one_frame_per_frame_time(kinematic_run, tmp_path):
    request = VideoRequest(tmp_path / "run.mp4", W, H, fps=10.0, speed=2.0)
    frames.render_run(
        kinematic_run.recorder.arrays(), kinematic_run.summary(), request, progress=False
    )
    reader = imageio_ffmpeg.read_frames(str(request.path))
    meta = next(reader)
    assert meta["size"] == (W, H) and meta["codec"].startswith("h264")
    assert meta["pix_fmt"].startswith("yuv420p")
    assert sum(1 for _ in reader) == 11  # 2 s at speed 2, 10 fps: floor(2 * 10 / 2) + 1


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_a_failed_rendering_leaves_no_partial_file(tmp_path, suffix):
    request = VideoRequest(tmp_path / f"v{suffix}", 16, 16)
    with pytest.raises(RuntimeError, match="GL lost"), video.VideoWriter(request) as writer:
        writer.write(np.zeros((16, 16, 3), np.uint8))
        raise RuntimeError("GL lost")
    assert not request.path.exists()


def test_gif_delays_add_up_to_the_frame_rate(tmp_path):
    request = VideoRequest(tmp_path / "v.gif", 16, 16, fps=30.0)
    rng = np.random.default_rng(1)
    with video.VideoWriter(request) as writer:
        for _ in range(31):
            writer.write(rng.integers(0, 256, (16, 16, 3), dtype=np.uint8))
    delays = [frame.info["duration"] for frame in ImageSequence.Iterator(Image.open(request.path))]
    assert len(delays) == 31 and sum(delays[:30]) == 1000  # 30 frames: 1 s, in whole cs


# --- bad requests -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs,field,value",
    [
        ({"path": "v.avi"}, "path", "'.avi'"),
        ({"width": 0}, "width", "0"),
        ({"height": -4}, "height", "-4"),
        ({"width": 101}, "width", "101"),
        ({"height": 75}, "height", "75"),
        ({"width": 9000}, "width", "9000"),
        ({"fps": 0.0}, "fps", "0.0"),
        ({"fps": float("nan")}, "fps", "nan"),
        ({"speed": -1.0}, "speed", "-1.0"),
        ({"camera": "top"}, "camera", "'top'"),
        ({"follow": 0}, "follow", "0"),
        ({"spheres": 1}, "spheres", "1"),
        ({"path": "v.gif", "fps": 60.0}, "fps", "60.0"),
    ],
)
def test_bad_requests_name_the_field_and_value(kwargs, field, value):
    kw = {"path": "v.mp4", "width": 64, "height": 48} | kwargs
    with pytest.raises(VideoRequestError, match=rf"^{field}:.*{value}"):
        VideoRequest(**kw)


def test_odd_frame_sizes_are_allowed_for_gif():
    assert VideoRequest("v.gif", 101, 75).width == 101


@pytest.fixture
def no_rendering(monkeypatch):
    def fail(*args, **kwargs):
        pytest.fail("rendering started before the request was checked")

    monkeypatch.setattr(frames, "OffscreenRenderer", fail)
    monkeypatch.setattr(frames, "VideoWriter", fail)


def test_a_follow_index_out_of_range_fails_before_rendering(no_rendering, tmp_path):
    arrays, summary = straight_run(n=2)
    request = VideoRequest(tmp_path / "v.gif", W, H, camera="follow", follow=3)
    with pytest.raises(VideoRequestError, match=r"^follow: there is no UAV 3 in a run of 2 UAVs"):
        frames.render_run(arrays, summary, request, progress=False)


def test_an_unwritable_folder_fails_before_rendering(no_rendering, tmp_path):
    """A file where the folder should be (chmod does not stop root, so no permission test)."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    arrays, summary = straight_run()
    request = VideoRequest(blocker / "v.gif", W, H)
    with pytest.raises(VideoRequestError, match=r"^path: cannot write into the folder .*file"):
        frames.render_run(arrays, summary, request, progress=False)
    assert blocker.is_file()


def test_run_files_that_are_missing_or_malformed_are_named(tmp_path):
    request = VideoRequest(tmp_path / "v.gif", W, H)
    missing = tmp_path / "nope.npz"
    with pytest.raises(RunFileError, match="nope.npz: no such run file"):
        frames.render_run_file(missing, request, progress=False)
    garbage = tmp_path / "garbage.npz"
    garbage.write_text("not a zip")
    with pytest.raises(RunFileError, match="garbage.npz is not a saved mjdmpc run"):
        frames.render_run_file(garbage, request, progress=False)
    partial = tmp_path / "partial.npz"
    np.savez(partial, summary_json=np.array('{"D_m": 2.0}'), t=np.zeros(1))
    with pytest.raises(
        RunFileError, match="partial.npz is not a saved mjdmpc run: no array 'states'"
    ):
        frames.render_run_file(partial, request, progress=False)
    assert not request.path.exists()


# --- GL backend -------------------------------------------------------------------------------


def test_gl_falls_back_to_osmesa_and_sets_mujoco_gl(fresh_gl, monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    tried = []

    def probe(backend):
        tried.append(backend)
        return "libEGL.so.1: cannot open shared object file" if backend == "egl" else None

    monkeypatch.setattr(gl, "_probe", probe)
    assert gl.check_gl() == "osmesa"
    assert tried == ["egl", "osmesa"]
    assert gl.os.environ["MUJOCO_GL"] == "osmesa"


def test_no_gl_names_the_packages_to_install(fresh_gl, monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(gl, "_probe", lambda backend: "cannot open shared object file")
    with pytest.raises(gl.RenderSetupError) as e:
        gl.check_gl()
    for package in ("libegl1", "libgl1-mesa-dri", "libosmesa6"):
        assert package in str(e.value)


def test_a_user_chosen_backend_is_the_only_one_tried(fresh_gl, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "glx")
    with pytest.raises(gl.RenderSetupError, match="MUJOCO_GL='glx'"):
        gl.check_gl()
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    tried = []
    monkeypatch.setattr(gl, "_probe", lambda backend: tried.append(("child", backend)))
    monkeypatch.setattr(gl, "_probe_here", lambda backend: tried.append(backend) or "missing")
    with pytest.raises(gl.RenderSetupError, match="libosmesa6"):
        gl.check_gl()
    assert tried == ["osmesa"]  # in this process: no other backend is tried after it


def test_the_chosen_backends_probe_here_says_why_it_fails(fresh_gl):
    assert gl._probe_here(gl.check_gl()) is None
    why = gl._probe_here("nonexistent")
    assert why.startswith("ModuleNotFoundError: ") and "mujoco.nonexistent" in why


def test_gl_works_here(fresh_gl):
    assert gl.check_gl() in gl.DEBIAN_PACKAGES


# --- command line -----------------------------------------------------------------------------


def render_parser():
    parser = argparse.ArgumentParser(prog="mjdmpc")
    frames.register(parser.add_subparsers(dest="command", required=True))
    return parser


def test_render_subcommand_writes_the_video(kinematic_run, tmp_path, capsys):
    npz, _ = runner.save_run(kinematic_run, tmp_path, "run")
    out = tmp_path / "videos" / "run.gif"
    argv = ["render", str(npz), "--video", str(out), "--size", "64x48", "--fps", "5", "--quiet"]
    args = render_parser().parse_args(argv)
    assert args.func is frames.cmd_render
    assert args.func(args) == 0
    assert iio.imread(out, index=None).shape[:3] == (11, 48, 64)
    assert str(out) in capsys.readouterr().out


def test_render_help_and_bad_size(capsys):
    with pytest.raises(SystemExit) as e:
        render_parser().parse_args(["render", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for option in ("RUN_FILE", "--video", "--size", "--fps", "--speed", "--camera", "--follow"):
        assert option in text
    with pytest.raises(SystemExit) as e:
        render_parser().parse_args(["render", "r.npz", "--video", "v.mp4", "--size", "64by48"])
    assert e.value.code == 2
    assert "expected WIDTHxHEIGHT" in capsys.readouterr().err


def test_video_options_are_checked_before_a_run(tmp_path):
    parser = argparse.ArgumentParser()
    frames.add_video_arguments(parser)
    assert frames.video_request_from_args(parser.parse_args([])) is None
    args = parser.parse_args(["--video", str(tmp_path / "v.mp4"), "--size", "64x48"])
    request = frames.video_request_from_args(args, n_uavs=2)
    assert (request.width, request.height, request.fps, request.speed) == (64, 48, 30.0, 1.0)
    assert request.camera is Camera.OVERVIEW and request.follow == 1
    assert request.spheres and not request.predictions
    with pytest.raises(VideoRequestError, match="^--fps: .*-5"):
        frames.video_request_from_args(parser.parse_args(["--video", "v.mp4", "--fps", "-5"]))
    for k, message in (("0", "a UAV number from 1, got 0"), ("3", "no UAV 3 .*expected 1 to 2")):
        argv = ["--video", "v.mp4", "--follow", k]
        with pytest.raises(VideoRequestError, match=f"^--follow: .*{message}"):
            frames.video_request_from_args(parser.parse_args(argv), 2)
    args = parser.parse_args(["--video", "v.mp4", "--follow", "2", "--no-spheres", "--predictions"])
    request = frames.video_request_from_args(args, 2)
    assert (request.follow, request.spheres, request.predictions) == (2, False, True)
    assert request.antialias is Antialias.MULTISAMPLE
    for argv, mode in (
        (["--no-antialias"], Antialias.NONE),
        (["--antialias"], Antialias.MULTISAMPLE),
        (["--antialias", "fxaa"], Antialias.FXAA),
        (["--antialias", "none"], Antialias.NONE),
    ):
        args = parser.parse_args(["--video", "v.mp4", *argv])
        assert frames.video_request_from_args(args, 2).antialias is mode
    with pytest.raises(SystemExit):
        parser.parse_args(["--video", "v.mp4", "--antialias", "blurry"])
    with pytest.raises(SystemExit):
        parser.parse_args(["--video", "v.mp4", "--antialias", "fxaa", "--no-antialias"])


def test_a_request_takes_an_antialiasing_mode_by_name_or_as_a_bool():
    assert VideoRequest("v.mp4", antialias=True).antialias is Antialias.MULTISAMPLE
    assert VideoRequest("v.mp4", antialias=False).antialias is Antialias.NONE
    assert VideoRequest("v.mp4", antialias="fxaa").antialias is Antialias.FXAA
    with pytest.raises(VideoRequestError, match="^antialias: unknown antialiasing 'blurry'"):
        VideoRequest("v.mp4", antialias="blurry")


# --- what frames show: vehicles, numbers, legend, predictions ---------------------------------


def reference_pixels(path, j, points, width, height, fovy=45.0):
    """Where points appear in frame j of a camera path: MuJoCo's free camera (its forward and up
    from azimuth and elevation, at ``distance`` before ``lookat``) and a pinhole of ``fovy``."""
    az, el = math.radians(path.azimuth[j]), math.radians(path.elevation[j])
    forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    up = np.array([-math.sin(el) * math.cos(az), -math.sin(el) * math.sin(az), math.cos(el)])
    rel = points - (path.lookat[j] - path.distance[j] * forward)
    f = height / (2.0 * math.tan(math.radians(fovy) / 2.0))
    depth = rel @ forward
    column = width / 2.0 + f * (rel @ np.cross(forward, up)) / depth
    return np.stack([column, height / 2.0 - f * (rel @ up) / depth], axis=-1)


@pytest.fixture
def camera_paths(monkeypatch):
    """The camera paths the frames are drawn with."""
    paths = []
    real = frames.camera_path

    def spy(*args):
        paths.append(real(*args))
        return paths[-1]

    monkeypatch.setattr(frames, "camera_path", spy)
    return paths


def colour_near(frame, rgba, centre, radius, tol):
    """Pixels within ``radius`` px of ``centre`` [column, row] and tol of the colour."""
    rows, columns = np.mgrid[: frame.shape[0], : frame.shape[1]]
    close = np.hypot(columns - centre[0], rows - centre[1]) <= radius
    target = np.round(np.array(rgba[:3]) * 255)
    return int((close & (np.abs(frame.astype(int) - target).max(axis=2) <= tol)).sum())


@pytest.mark.parametrize("camera", ["overview", "orbit", "follow"])
def test_each_vehicle_shows_in_its_colour_where_it_is(camera_paths, camera, monkeypatch):
    """At 320x240, each UAV's colour fills pixels at its projected position, inside its D/2
    sphere. Lines (trails, start rings) are drawn with no length: the vehicle alone must show."""
    line = markers.SceneMarkers._line
    monkeypatch.setattr(
        markers.SceneMarkers,
        "_line",
        lambda self, scene, a, b, *rest: line(self, scene, a, a, *rest),
    )
    arrays, summary = straight_run(n=3)
    request = VideoRequest("v.gif", 320, 240, fps=1.0, camera=camera, follow=2)
    frame = next(iter(frames.frames(arrays, summary, request)))
    centres = reference_pixels(camera_paths[0], 0, arrays["fine_positions"][0], 320, 240)
    shown = [1] if camera == "follow" else range(3)  # the others are far from the follow camera
    for i in shown:
        assert colour_near(frame, palette.color(i), centres[i], 6, tol=50) >= 12, i
    if camera == "follow":
        np.testing.assert_allclose(centres[1], [160, 120], atol=0.5)


def test_projection_matches_the_reference_camera(camera_paths):
    """The overlay's projection (MuJoCo's GL camera) against an independent pinhole model."""
    arrays, summary = straight_run(n=3)
    request = VideoRequest("v.gif", 320, 240, fps=1.0, camera="orbit")
    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    scene, data = mujoco.MjvScene(model, maxgeom=10), mujoco.MjData(model)
    points = arrays["fine_positions"][::7].reshape(-1, 3)
    for j in (0, 1):
        frames.camera_path(replay.playback(arrays, summary, request), request, 45.0, 1.0)
        camera = mujoco.MjvCamera()
        camera_paths[-1].apply(j, camera)
        mujoco.mjv_updateScene(
            model, data, mujoco.MjvOption(), None, camera, mujoco.mjtCatBit.mjCAT_ALL, scene
        )
        got, depth = project(scene, points, 320, 240)
        assert np.all(depth > 0)
        expected = reference_pixels(camera_paths[-1], j, points, 320, 240)
        np.testing.assert_allclose(got, expected, atol=1e-3)  # GL camera in float32


def test_the_follow_camera_names_its_uav_in_its_colour():
    arrays, summary = straight_run(n=3)
    for k in (1, 3):
        request = VideoRequest("v.gif", 320, 240, fps=1.0, camera="follow", follow=k)
        band = next(iter(frames.frames(arrays, summary, request)))[:40, :160]
        assert near(band, palette.color(k - 1), tol=10) >= 15, k
        other = 3 if k == 1 else 1
        assert near(band, palette.color(other - 1), tol=10) == 0, k


def test_the_legend_explains_the_markers():
    arrays, summary = straight_run(n=2)
    shown = {}
    for predictions in (False, True):
        request = VideoRequest("v.gif", 320, 240, fps=1.0, predictions=predictions)
        entries = [text for _, text in overlay.legend_entries(request, 2.0)]
        assert entries[:3] == ["path", "start", "goal"] and "closer than D" in entries
        assert ("predicted" in entries) is predictions
        frame = next(iter(frames.frames(arrays, summary, request)))
        band = frame[220:, :300]  # the legend, bottom left: white text, grey symbols
        shown[predictions] = int((band.min(axis=2) >= 180).sum())  # the scene is darkened
        assert near(band, np.array(overlay.ICON_RGB) / 255, tol=2) >= 20
    assert shown[True] > shown[False] >= 100


def test_the_spheres_are_faint_and_optional(camera_paths):
    arrays, summary = straight_run(n=2)
    shots = {}
    for spheres in (True, False):
        request = VideoRequest("v.gif", 320, 240, fps=1.0, spheres=spheres)
        shots[spheres] = next(iter(frames.frames(arrays, summary, request))).astype(int)
    centre = reference_pixels(camera_paths[0], 0, arrays["fine_positions"][0], 320, 240)[0]
    rows, columns = np.mgrid[:240, :320]
    ring = (
        np.abs(np.hypot(columns - centre[0], rows - centre[1]) - 8) <= 2
    )  # inside D/2, off the UAV
    change = np.abs(shots[True] - shots[False]).max(axis=2)[ring]
    assert change.mean() > 2 and change.max() < 0.2 * 255


def test_predictions_are_dotted_ahead_in_the_agents_colour(camera_paths):
    """The recorded predictions lie 3 m above the flown line: dots of the UAV's colour appear
    there only with ``predictions``, and not beyond the last predicted position."""
    arrays, summary = straight_run(n=2)
    shots = {}
    for predictions in (False, True):
        request = VideoRequest("v.gif", 320, 240, fps=2.0, predictions=predictions)
        shots[predictions] = list(frames.frames(arrays, summary, request))[1]  # t = 0.5 s
    predicted = arrays["predictions"][2]  # step 2 (t = 0.4 s): positions at 0.6 .. 1.4 s
    for i in range(2):
        ahead = reference_pixels(camera_paths[0], 1, predicted[i, 2:4].mean(axis=0)[None], 320, 240)
        counts = {p: colour_near(shots[p], palette.color(i), ahead[0], 5, tol=60) for p in shots}
        assert counts[False] == 0 and counts[True] >= 3, (i, counts)
        beyond = predicted[i, -1] + 2.0 * (predicted[i, -1] - predicted[i, -2])
        past = reference_pixels(camera_paths[0], 1, beyond[None], 320, 240)[0]
        assert colour_near(shots[True], palette.color(i), past, 2, tol=60) == 0, i


def test_predictions_need_the_recorded_array():
    arrays, summary = straight_run()
    del arrays["predictions"]
    with pytest.raises(RunFileError, match="no array 'predictions'"):
        replay.playback(arrays, summary, VideoRequest("v.gif", W, H, predictions=True))
    assert len(replay.playback(arrays, summary, VideoRequest("v.gif", W, H)).t) == 61


def test_twenty_uavs_have_twenty_colours_in_a_mujoco_scene_video():
    """More UAVs than tab10 has colours: each trail in its own colour (no scene refusal)."""
    n = 20
    angle = 2 * np.pi * np.arange(n) / n
    starts = np.stack([10 * np.cos(angle), 10 * np.sin(angle), np.zeros(n)], axis=1)
    goals = -starts + [0.0, 0.0, 6.0]
    fine_t = np.linspace(0.0, 1.0, 11)
    fine_positions = starts + fine_t[:, None, None] * 0.4 * (goals - starts)
    arrays = {
        "t": fine_t[[0, -1]],
        "states": np.concatenate([fine_positions[[0, -1]], np.zeros((2, n, 3))], axis=2),
        "fine_t": fine_t,
        "fine_positions": fine_positions,
        "goals": goals,
    }
    summary = {"scenario": "ring", "controller": "none", "preset": "-", "plant": "mujoco"}
    request = VideoRequest("v.gif", 320, 240, fps=1.0)
    last = list(frames.frames(arrays, summary | {"D_m": 1.0}, request))[-1]
    for i in range(n):
        assert near(last, palette.color(i), tol=4) >= 5, f"UAV {i + 1}"


def truncated(path, tmp_path):
    data = path.read_bytes()
    out = tmp_path / "truncated.npz"
    out.write_bytes(data[: len(data) // 2])
    return out


@pytest.mark.parametrize(
    "make,why",
    [
        (
            lambda d, run: d.joinpath("notes.txt").write_text("x, y\n1, 2\n") and d / "notes.txt",
            "not a .npz archive",
        ),
        (
            lambda d, run: np.savez(d / "other.npz", x=np.arange(3)) or d / "other.npz",
            "it has no run summary",
        ),
        (lambda d, run: truncated(run, d), "not a .npz archive \\(or a truncated one\\)"),
        (
            lambda d, run: (
                np.savez(
                    d / "objects.npz", summary_json=np.array("{}"), x=np.array([{}], dtype=object)
                )
                or d / "objects.npz"
            ),
            "it holds Python objects",
        ),
        (
            lambda d, run: np.savez(d / "json.npz", summary_json=np.array("{no")) or d / "json.npz",
            "its summary is not JSON",
        ),
    ],
)
def test_a_file_that_is_not_a_run_is_named_in_one_line(kinematic_run, tmp_path, make, why):
    npz, _ = runner.save_run(kinematic_run, tmp_path, "run")
    path = make(tmp_path, npz)
    with pytest.raises(RunFileError) as e:
        replay.load_run_file(path)
    message = str(e.value)
    assert re.match(rf"^{re.escape(str(path))} is not a saved mjdmpc run: {why}", message)
    assert "pickle" not in message and "\n" not in message


def test_the_cli_names_a_file_that_is_not_a_run(tmp_path, capsys):
    from mjdmpc.cli import main

    notes = tmp_path / "notes.txt"
    notes.write_text("hello\n")
    assert main(["render", str(notes), "--video", str(tmp_path / "v.gif"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    why = "not a .npz archive (or a truncated one)"
    assert err == f"mjdmpc render: error: {notes} is not a saved mjdmpc run: {why}"


def test_render_checks_the_followed_uav_against_the_run(
    kinematic_run, tmp_path, capsys, no_rendering
):
    from mjdmpc.cli import main

    npz, _ = runner.save_run(kinematic_run, tmp_path, "run")
    argv = ["render", str(npz), "--video", str(tmp_path / "v.gif"), "--camera", "follow"]
    assert main([*argv, "--follow", "3", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--follow: there is no UAV 3 in a run of 2 UAVs (expected 1 to 2)" in err
