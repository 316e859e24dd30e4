"""The FXAA filter of rendered frames: against a numpy transcription of the algorithm, and its
properties (flat and axis-aligned images kept, a staircase smoothed, rows flipped exactly)."""

import numpy as np
import pytest

from mjdmpc.render import fxaa

pytestmark = pytest.mark.skipif(not fxaa.available(), reason="no C compiler for the filter")


def reference(rgb: np.ndarray) -> np.ndarray:
    """FXAA as the module describes it, written out in float64 numpy, pixel by pixel."""
    h, w, _ = rgb.shape
    img = rgb.astype(np.float64)
    luma = (0.299 * img[..., 0] + 0.587 * img[..., 1] + 0.114 * img[..., 2]) / 255.0

    def tap(x, y):
        x, y = min(max(x, 0.0), w - 1.0), min(max(y, 0.0), h - 1.0)
        x0, y0 = int(x), int(y)
        x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
        ax, ay = x - x0, y - y0
        top = img[y0, x0] + ax * (img[y0, x1] - img[y0, x0])
        bottom = img[y1, x0] + ax * (img[y1, x1] - img[y1, x0])
        return top + ay * (bottom - top)

    out = rgb.copy()
    for y in range(h):
        for x in range(w):
            up, down = max(y - 1, 0), min(y + 1, h - 1)
            left, right = max(x - 1, 0), min(x + 1, w - 1)
            nw, ne, sw, se = luma[up, left], luma[up, right], luma[down, left], luma[down, right]
            group = (luma[y, x], nw, ne, sw, se)
            lo, hi = min(group), max(group)
            if hi - lo < max(fxaa.EDGE_THRESHOLD_MIN, hi * fxaa.EDGE_THRESHOLD):
                continue
            dx, dy = -((nw + ne) - (sw + se)), (nw + sw) - (ne + se)
            reduce = max((nw + ne + sw + se) * 0.25 * fxaa.REDUCE_MUL, fxaa.REDUCE_MIN)
            scale = 1.0 / (min(abs(dx), abs(dy)) + reduce)
            dx = min(fxaa.SPAN_MAX, max(-fxaa.SPAN_MAX, dx * scale))
            dy = min(fxaa.SPAN_MAX, max(-fxaa.SPAN_MAX, dy * scale))
            a = 0.5 * (tap(x - dx / 6, y - dy / 6) + tap(x + dx / 6, y + dy / 6))
            b = 0.5 * a + 0.25 * (tap(x - dx / 2, y - dy / 2) + tap(x + dx / 2, y + dy / 2))
            lb = (0.299 * b[0] + 0.587 * b[1] + 0.114 * b[2]) / 255.0
            out[y, x] = np.floor((a if lb < lo or lb > hi else b) + 0.5)
    return out


def staircase(w=48, h=36, slope=0.37):
    """A bright half-plane over a dark one, its edge a line of the given slope: drawn without
    antialiasing, a staircase of whole pixels."""
    y, x = np.mgrid[0:h, 0:w]
    bright = y < slope * x + 0.3 * h
    image = np.empty((h, w, 3), np.uint8)
    image[bright] = (230, 200, 60)
    image[~bright] = (20, 40, 90)
    return image


def test_the_filter_is_the_algorithm_written_out():
    rng = np.random.default_rng(7)
    scenes = [staircase(), staircase(slope=2.4)]
    noise = rng.integers(0, 256, (20, 26, 3), dtype=np.uint8)
    scenes.append(noise)
    blocks = np.kron(rng.integers(0, 256, (6, 8, 3)), np.ones((4, 4, 1))).astype(np.uint8)
    scenes.append(blocks)
    for image in scenes:
        filtered = fxaa.Fxaa(image.shape[1], image.shape[0])(image)
        expected = reference(image)
        assert not np.array_equal(filtered, image)
        # float32 in C against float64 here: a pixel may round to the neighbouring level
        off = np.abs(filtered.astype(int) - expected.astype(int)).max(axis=2)
        assert off.max() <= 1 and (off == 0).mean() > 0.97


def test_flat_images_and_axis_aligned_edges_are_left_as_drawn():
    flat = np.full((20, 30, 3), 117, np.uint8)
    assert np.array_equal(fxaa.Fxaa(30, 20)(flat), flat)
    # along a straight edge of whole pixels the taps see the pixel's own side of it
    column = np.zeros((20, 30, 3), np.uint8)
    column[:, 10:17] = (250, 250, 250)
    row = np.zeros((20, 30, 3), np.uint8)
    row[5:9] = (200, 30, 30)
    for bars in (column, row):
        assert np.array_equal(fxaa.Fxaa(30, 20)(bars), bars)


def test_a_staircase_edge_gets_intermediate_shades_and_keeps_its_mean():
    image = staircase()
    filtered = fxaa.Fxaa(image.shape[1], image.shape[0])(image)
    luma = lambda im: im.astype(float) @ np.array([0.299, 0.587, 0.114])  # noqa: E731
    before, after = luma(image), luma(filtered)
    shades = (after > before.min() + 20) & (after < before.max() - 20)
    assert not ((before > before.min() + 20) & (before < before.max() - 20)).any()
    assert shades.sum() >= image.shape[1] // 2  # along the edge, about one a column
    assert abs(after.mean() - before.mean()) < 0.02 * (before.max() - before.min())


def test_flipped_output_is_the_filtered_image_upside_down():
    image = staircase(slope=0.8)
    f = fxaa.Fxaa(image.shape[1], image.shape[0])
    assert np.array_equal(f(image, flip=True), f(image)[::-1])


def test_a_frame_of_another_size_is_refused():
    with pytest.raises(
        ValueError, match=r"expected a \(20, 30, 3\) uint8 image, got \(30, 20, 3\)"
    ):
        fxaa.Fxaa(30, 20)(np.zeros((30, 20, 3), np.uint8))
