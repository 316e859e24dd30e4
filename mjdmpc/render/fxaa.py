"""Fast approximate antialiasing (FXAA) of a rendered frame, in C: edges smoothed after drawing.

MuJoCo antialiases by multisampling (``visual/quality/offsamples``). Software GL (llvmpipe)
draws a multisampled frame in about twice the time of a plain one, whatever the number of
samples; a swap-50 frame at 640x480 takes about 80 ms with four samples against 50 ms without.
FXAA (T. Lottes, NVIDIA 2009; the form with four diagonal neighbours and two pairs of taps
along the edge, as WebGL and three.js ship it) works on the finished image instead: where the
luma of a pixel's neighbourhood spans enough contrast to be an edge, it blends along the edge's
direction, estimated from the diagonal neighbours' luma, with bilinear taps up to
:data:`SPAN_MAX` pixels away. It costs a few milliseconds a frame in C, smooths the stair steps
of geometry edges and long lines, and cannot restore what no pixel sampled (a line thinner than
a pixel stays broken where multisampling would draw it faint).

Built with the machine's compiler and cached (:mod:`controllers.solvers.native`).
:func:`available` says whether it built; without a compiler a video asks for multisampling
instead (:mod:`mjdmpc.render.frames`).
"""

from __future__ import annotations

import ctypes
import functools

import numpy as np

from controllers.solvers import native

REDUCE_MIN = 1.0 / 128.0
"""Floor of the direction's normaliser (luma, 0..1): keeps flat regions' directions short."""
REDUCE_MUL = 1.0 / 8.0
"""The normaliser's share of the neighbourhood's mean luma."""
SPAN_MAX = 8.0
"""Longest reach of a tap along an edge (pixels)."""
EDGE_THRESHOLD = 1.0 / 8.0
"""A pixel is left as drawn where its neighbourhood's luma range is below this share of its
largest luma ..."""
EDGE_THRESHOLD_MIN = 1.0 / 16.0
"""... or below this absolute range (luma, 0..1): flat regions and the ground's faint checks
(about 0.06 of contrast) stay as drawn. 1/8 and 1/16 are FXAA's "high quality" settings."""

_SOURCE = r"""
#include <stdint.h>
#include <string.h>

/* not fminf/fmaxf: without -ffinite-math-only they are calls, most of the filter's time */
#define MIN(a, b) ((a) < (b) ? (a) : (b))
#define MAX(a, b) ((a) > (b) ? (a) : (b))

/* a pixel's red, green, blue (and a pad) as one vector: a tap is four loads and three
   lerps (GCC's and clang's vector extension) */
typedef float v4 __attribute__((vector_size(16)));

/* bilinear tap of the image at (x, y) in pixel-centre coordinates, clamped to the image */
static inline v4 tap(const v4 *img, int w, int h, float x, float y) {
    x = MIN(MAX(x, 0.0f), (float)(w - 1));
    y = MIN(MAX(y, 0.0f), (float)(h - 1));
    int x0 = (int)x, y0 = (int)y;
    int sx = x0 + 1 < w ? 1 : 0, sy = y0 + 1 < h ? w : 0;
    float ax = x - (float)x0, ay = y - (float)y0;
    const v4 *a = img + (long)y0 * w + x0;
    v4 top = a[0] + ax * (a[sx] - a[0]);
    v4 bottom = a[sy] + ax * (a[sy + sx] - a[sy]);
    return top + ay * (bottom - top);
}

/* FXAA of rgb (h rows of w pixels, 3 bytes each) into out; flip: out's row y is rgb's
   row h-1-y (an OpenGL read, bottom row first, to an image, top row first). img: w*h
   vectors and luma: w*h floats of scratch. */
void fxaa(const uint8_t *rgb, uint8_t *out, v4 *img, float *luma, int w, int h, int flip,
          float reduce_min, float reduce_mul, float span_max, float threshold,
          float threshold_min) {
    long n = (long)w * h;
    #pragma omp parallel
    {
        #pragma omp for schedule(static)
        for (long i = 0; i < n; i++) {
            const uint8_t *p = rgb + 3 * i;
            v4 c = {(float)p[0], (float)p[1], (float)p[2], 0.0f};
            img[i] = c;
            luma[i] = (0.299f * c[0] + 0.587f * c[1] + 0.114f * c[2]) * (1.0f / 255.0f);
        }
        #pragma omp for schedule(dynamic, 8)
        for (int y = 0; y < h; y++) {
            const float *lu = luma + (long)(y > 0 ? y - 1 : 0) * w;
            const float *lm = luma + (long)y * w;
            const float *ld = luma + (long)(y + 1 < h ? y + 1 : h - 1) * w;
            uint8_t *row = out + 3L * w * (flip ? h - 1 - y : y);
            memcpy(row, rgb + 3L * w * y, 3 * (size_t)w);
            for (int x = 0; x < w; x++) {
                int left = x > 0 ? x - 1 : 0, right = x + 1 < w ? x + 1 : w - 1;
                float m = lm[x];
                float nw = lu[left], ne = lu[right], sw = ld[left], se = ld[right];
                float lo = MIN(m, MIN(MIN(nw, ne), MIN(sw, se)));
                float hi = MAX(m, MAX(MAX(nw, ne), MAX(sw, se)));
                if (hi - lo < MAX(threshold_min, hi * threshold)) continue;
                /* the edge runs across the gradient of the diagonal neighbours' luma */
                float dx = -((nw + ne) - (sw + se));
                float dy = (nw + sw) - (ne + se);
                float reduce = MAX((nw + ne + sw + se) * 0.25f * reduce_mul, reduce_min);
                float scale = 1.0f / (MIN(dx < 0 ? -dx : dx, dy < 0 ? -dy : dy) + reduce);
                dx = MIN(span_max, MAX(-span_max, dx * scale));
                dy = MIN(span_max, MAX(-span_max, dy * scale));
                float fx = (float)x, fy = (float)y;
                v4 ra = 0.5f * (tap(img, w, h, fx - dx / 6.0f, fy - dy / 6.0f)
                                + tap(img, w, h, fx + dx / 6.0f, fy + dy / 6.0f));
                v4 rb = 0.5f * ra + 0.25f * (tap(img, w, h, fx - dx / 2.0f, fy - dy / 2.0f)
                                             + tap(img, w, h, fx + dx / 2.0f, fy + dy / 2.0f));
                float lb = (0.299f * rb[0] + 0.587f * rb[1] + 0.114f * rb[2]) * (1.0f / 255.0f);
                v4 pick = (lb < lo || lb > hi) ? ra : rb;
                uint8_t *dst = row + 3 * x;
                for (int k = 0; k < 3; k++) dst[k] = (uint8_t)(pick[k] + 0.5f);
            }
        }
    }
}
"""


@functools.cache
def _library() -> ctypes.CDLL:
    lib = native.load("fxaa", _SOURCE)
    p, i, f = ctypes.c_void_p, ctypes.c_int, ctypes.c_float
    lib.fxaa.argtypes = [p, p, p, p, i, i, i, f, f, f, f, f]
    lib.fxaa.restype = None
    return lib


@functools.cache
def available() -> bool:
    """Whether the filter builds (a C compiler is there) and loads; the answer is kept for the
    process. Raises nothing."""
    try:
        _library()
    except native.CompilerError:
        return False
    return True


class Fxaa:
    """FXAA for frames of one size, with its buffers allocated once.

    Raises:
        native.CompilerError: the filter does not build (see :func:`available`).
    """

    def __init__(self, width: int, height: int) -> None:
        self._lib = _library()
        self.width, self.height = width, height
        self._luma = np.empty((height, width), dtype=np.float32)
        # 16-byte pixels, aligned for the vector loads
        spare = np.empty(height * width * 4 + 4, dtype=np.float32)
        skip = (-spare.ctypes.data % 16) // 4
        self._image = spare[skip : skip + height * width * 4].reshape(height, width, 4)

    def __call__(self, rgb: np.ndarray, flip: bool = False) -> np.ndarray:
        """A new (height, width, 3) uint8 image: ``rgb`` (the same shape, C-contiguous)
        antialiased, its rows reversed where ``flip``."""
        if rgb.shape != (self.height, self.width, 3) or rgb.dtype != np.uint8:
            raise ValueError(
                f"expected a ({self.height}, {self.width}, 3) uint8 image, got {rgb.shape} "
                f"{rgb.dtype}"
            )
        rgb = np.ascontiguousarray(rgb)
        out = np.empty_like(rgb)
        self._lib.fxaa(
            rgb.ctypes.data,
            out.ctypes.data,
            self._image.ctypes.data,
            self._luma.ctypes.data,
            self.width,
            self.height,
            int(flip),
            REDUCE_MIN,
            REDUCE_MUL,
            SPAN_MAX,
            EDGE_THRESHOLD,
            EDGE_THRESHOLD_MIN,
        )
        return out
