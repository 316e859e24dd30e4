"""Text and symbols drawn over a rendered frame: status lines, UAV numbers, a legend.

At the top, on a band darkened to half: the run, then the simulated time with the minimum
separation, then (follow camera) which UAV the camera follows, after a square of its colour.
Beside each UAV (up to :data:`LABELLED_MAX` UAVs) its number 1..n in its colour, as the plots
number them. At the bottom left, a legend of the markers: flown path, start ring, goal cube, D/2
sphere, predicted path, a pair closer than D, and how much larger than life the vehicles are
drawn (left out of frames too small for it to fit in :data:`LEGEND_MAX_HEIGHT` of their height).

The number labels and the legend are drawn once into small RGBA images and blended into each
frame, so a frame costs a few array operations beyond the status text.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from mjdmpc.render.replay import Playback
from mjdmpc.render.video import Camera, VideoRequest

TEXT_HEIGHT = 1.0 / 30.0
"""Text size, in frame heights; smaller where a status line would not fit."""
TEXT_MIN_PX = 6
"""Smallest text size (pixels)."""
TEXT_RGB = (255, 255, 255)
"""Colour of the status and legend text."""
ICON_RGB = (215, 215, 215)
"""Colour of the legend's symbols (each marker takes its UAV's colour in the scene)."""
CLOSE_RGB = (255, 0, 0)
"""Colour of the legend's close-pair line (the scene's close-pair colour)."""
LABELLED_MAX = 20
"""Up to this many UAVs each is labelled with its number."""
LEGEND_MAX_HEIGHT = 0.15
"""A legend taller than this share of the frame (tiny frames) is left out."""


def _font(size: int) -> ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=size)


def _rgb(rgba: np.ndarray) -> tuple[int, int, int]:
    return tuple(int(round(255 * c)) for c in rgba[:3])


class Sprite:
    """A small RGBA image to blend into frames, optionally on a band that darkens the frame to
    half behind it. Only its non-transparent pixels are blended."""

    def __init__(self, image: Image.Image, band: bool = False) -> None:
        array = np.asarray(image.convert("RGBA"), dtype=np.float32)
        self.shape = array.shape[:2]
        """(h, w) pixels."""
        self.band = band
        self.rgb, self.alpha = array[..., :3], array[..., 3:] / 255.0
        self._rows, self._columns = np.nonzero(self.alpha[..., 0])
        a = self.alpha[self._rows, self._columns]
        self._weighted = self.rgb[self._rows, self._columns] * a + 0.5
        self._keep = 1.0 - a

    def blend(self, frame: np.ndarray, column: int, row: int) -> None:
        """Blends into ``frame`` (H, W, 3) uint8 with the top-left corner at (column, row),
        clipped to the frame."""
        h, w = self.shape
        r0, c0 = max(row, 0), max(column, 0)
        r1, c1 = min(row + h, frame.shape[0]), min(column + w, frame.shape[1])
        if r0 >= r1 or c0 >= c1:
            return
        if self.band:
            np.right_shift(frame[r0:r1, c0:c1], 1, out=frame[r0:r1, c0:c1])
        if (r0, c0, r1, c1) == (row, column, row + h, column + w):
            region = frame[r0:r1, c0:c1]
            dst = region[self._rows, self._columns]
            region[self._rows, self._columns] = (self._weighted + dst * self._keep).astype(np.uint8)
            return
        a = self.alpha[r0 - row : r1 - row, c0 - column : c1 - column]
        src = self.rgb[r0 - row : r1 - row, c0 - column : c1 - column]
        dst = frame[r0:r1, c0:c1]
        dst[...] = (src * a + dst * (1.0 - a) + 0.5).astype(np.uint8)


def _label(text: str, rgb: tuple[int, int, int], size: int) -> Sprite:
    """``text`` in ``rgb`` with a black outline, on a transparent background."""
    font = _font(size)
    stroke = max(1, size // 8)
    left, top, right, bottom = font.getbbox(text, stroke_width=stroke)
    image = Image.new("RGBA", (right - left + 2, bottom - top + 2), (0, 0, 0, 0))
    pen = ImageDraw.Draw(image)
    pen.text((1 - left, 1 - top), text, rgb, font, stroke_width=stroke, stroke_fill=(0, 0, 0))
    return Sprite(image)


def legend_entries(request: VideoRequest, vehicle_scale: float) -> list[tuple[str, str]]:
    """The legend's (symbol, text) pairs for a request, in order."""
    entries = [("line", "path"), ("ring", "start"), ("cube", "goal")]
    if request.spheres:
        entries.append(("circle", "D/2 sphere"))
    if request.predictions:
        entries.append(("dots", "predicted"))
    entries.append(("close", "closer than D"))
    if vehicle_scale > 1.05:
        entries.append(("", f"UAVs drawn {vehicle_scale:.0f}x size"))
    return entries


def _symbol(pen: ImageDraw.ImageDraw, kind: str, x: int, y: int, size: int) -> None:
    """Draws a legend symbol in the box (x, y) .. (x + size, y + size)."""
    w = max(1, size // 6)
    mid = y + size // 2
    if kind == "line":
        pen.line((x, mid, x + size, mid), ICON_RGB, w)
    elif kind == "close":
        pen.line((x, mid, x + size, mid), CLOSE_RGB, w)
    elif kind == "ring":
        pen.ellipse((x, mid - size // 4, x + size, mid + size // 4), outline=ICON_RGB, width=w)
    elif kind == "cube":
        inset = size // 6
        pen.rectangle((x + inset, y + inset, x + size - inset, y + size - inset), ICON_RGB)
    elif kind == "circle":
        pen.ellipse((x, y, x + size, y + size), outline=ICON_RGB, width=w)
    elif kind == "dots":
        r = max(1, size // 8)
        for k in range(3):
            cx = x + r + k * (size - 2 * r) // 2
            pen.ellipse((cx - r, mid - r, cx + r, mid + r), ICON_RGB)


def legend(entries: list[tuple[str, str]], width: int, size: int) -> Sprite:
    """The legend on a half-dark band: entries left to right, wrapped to ``width`` pixels."""
    font = _font(size)
    margin, gap = max(2, size // 3), size
    rows: list[list[tuple[str, str, int]]] = [[]]
    x, used = margin, 0
    for kind, text in entries:
        item = (size + margin if kind else 0) + round(font.getlength(text))
        if rows[-1] and x + item > width - margin:
            rows.append([])
            x = margin
        rows[-1].append((kind, text, x))
        used = max(used, x + item)
        x += item + gap
    line = round(1.25 * size)
    image = Image.new("RGBA", (min(width, used + margin), len(rows) * line + 2 * margin))
    pen = ImageDraw.Draw(image)
    for r, row in enumerate(rows):
        y = margin + r * line
        for kind, text, x0 in row:
            if kind:
                _symbol(pen, kind, x0, y + (line - size) // 2, size)
            tx = x0 + (size + margin if kind else 0)
            pen.text((tx, y), text, TEXT_RGB + (255,), font)
    return Sprite(image, band=True)


class Overlay:
    """Draws the status lines, the UAV numbers and the legend into each frame."""

    def __init__(
        self,
        play: Playback,
        closest: np.ndarray,
        request: VideoRequest,
        colors: np.ndarray,
        vehicle_scale: float,
    ) -> None:
        """Lays the overlay out for the request's frame size.

        Args:
            play: The run at the frame times.
            closest: The smallest pairwise distance at each frame, (J,) (m; inf for one UAV).
            request: Frame size, rate, camera, what is drawn.
            colors: RGBA of each UAV, (n, 4), 0..1.
            vehicle_scale: How many times their size the vehicles are drawn.
        """
        self.play = play
        self.closest = closest
        # enough decimals that successive frame times print differently (step >= 2 units)
        self.decimals = max(1, math.ceil(math.log10(2.0 * request.fps / request.speed)))
        self.lines = [play.title, ""]
        self.follow_rgb = None
        if request.camera is Camera.FOLLOW:
            # a square of the UAV's colour leads the line (thin text shows its colour poorly)
            self.lines.append(f"camera follows UAV {request.follow}")
            self.follow_rgb = _rgb(colors[request.follow - 1])
        widest = [*self.lines[:1], f"{self.text(len(play.t) - 1)}  < D", *self.lines[2:]]

        def width(font: ImageFont.FreeTypeFont, size: int) -> float:
            swatch = 1.25 * size + size if self.follow_rgb else 0  # the square, a gap
            return max(font.getlength(t) + (k == 2) * swatch for k, t in enumerate(widest))

        size = max(TEXT_MIN_PX, round(request.height * TEXT_HEIGHT))
        self.font = _font(size)
        while size > TEXT_MIN_PX and width(self.font, size) > request.width - 4:
            size -= 1
            self.font = _font(size)
        self.line = round(1.25 * size)
        self.margin = max(2, size // 3)
        self.band_width = round(width(self.font, size)) + 2 * self.margin
        self.labels = (
            [_label(str(i + 1), _rgb(colors[i]), size) for i in range(play.n)]
            if play.n <= LABELLED_MAX
            else []
        )
        key = legend(legend_entries(request, vehicle_scale), request.width, size)
        self.legend = key if key.shape[0] <= LEGEND_MAX_HEIGHT * request.height else None
        self.status = self._static_lines(
            min(request.height, len(self.lines) * self.line + 2 * self.margin)
        )

    def _static_lines(self, rows: int) -> Sprite:
        """The status band with the lines that do not change: the run, the followed UAV."""
        image = Image.new("RGBA", (self.band_width, rows))
        pen = ImageDraw.Draw(image)
        for k, text in enumerate(self.lines):
            x, y = self.margin, self.margin + k * self.line
            if k == 2:
                side = self.line - 2
                pen.rectangle((x, y, x + side, y + side), self.follow_rgb)
                x += side + 2 * self.margin
            if k != 1:
                pen.text((x, y), text, TEXT_RGB, self.font)
        return Sprite(image, band=True)

    def text(self, j: int) -> str:
        """Frame j's time and minimum-separation line."""
        play = self.play
        d = float(self.closest[j])
        closest = f"{d:.2f} m" if math.isfinite(d) else "-"
        flag = "  < D" if d < play.D else ""
        return f"t = {play.t[j]:.{self.decimals}f} s   d_min = {closest} (D = {play.D:g} m){flag}"

    def draw(self, frame: np.ndarray, j: int, anchors: np.ndarray, visible: np.ndarray) -> None:
        """Writes frame j's overlay into ``frame`` (H, W, 3) uint8 in place.

        Args:
            frame: The rendered frame.
            j: Frame index.
            anchors: Where each UAV's number goes, (n, 2) [column, row] of its bottom-left
                corner (pixels).
            visible: Which UAVs are in front of the camera, (n,) bool.
        """
        for sprite, (column, row), shown in zip(self.labels, anchors, visible, strict=False):
            if shown:
                sprite.blend(frame, round(column), round(row) - sprite.shape[0])
        if self.legend is not None:
            self.legend.blend(frame, 0, frame.shape[0] - self.legend.shape[0])
        self.status.blend(frame, 0, 0)
        top = self.margin + self.line  # the time line, the only one drawn each frame
        rows = slice(top, min(self.status.shape[0], top + self.line))
        strip = Image.fromarray(frame[rows, : self.band_width])
        ImageDraw.Draw(strip).text((self.margin, 0), self.text(j), TEXT_RGB, self.font)
        frame[rows, : self.band_width] = np.asarray(strip)
