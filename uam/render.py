"""Drawing the sector (the picture of the paper's Figure 2), imported lazily.

Frames are drawn with Pillow into RGB arrays, so ``rgb_array`` works headless.
``human`` shows them in a matplotlib window where a display exists. Every frame
carries a legend (top right: what the circles, colours and lines mean) and a
scale bar (bottom right).

A :class:`Renderer` pickles and deep-copies: its font and matplotlib handles are
dropped and made again when next needed.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from uam.core import ACTIVE, COLLIDED, LEFT, MergeSim
from uam.params import SectorParams

__all__ = ["HALF_EXTENT", "Renderer", "Scene", "scene", "write_animation"]

_BG = (250, 250, 247)
_ROUTE = (150, 150, 150)
_EXIT = (90, 90, 90)
_AC = (31, 119, 180)
_CMD = (255, 127, 14)
_HIT = (214, 39, 40)
_OUTER = (200, 220, 240)
_TEXT = (20, 20, 20)
_LEGEND_BG = (255, 255, 255)
_LEGEND_EDGE = (190, 190, 190)
_SCALE_M = 500.0
"""Length of the scale bar [m]."""
HALF_EXTENT = 2000.0
"""Half the side of the square drawn [m]: the 4 km x 4 km sector of the paper."""


class Scene(NamedTuple):
    """What a picture of one moment of a :class:`~uam.core.MergeSim` shows (a GIF frame, a step
    of an HTML replay): the aircraft in the sector and those in a loss of separation, by column
    (aircraft in arrival order; a stream's slots)."""

    index: np.ndarray
    """Columns shown: in the sector, or in a loss of separation now."""
    x: np.ndarray
    """Positions [m] (merge point at the origin, exit route along +x)."""
    y: np.ndarray
    speed: np.ndarray
    """Speeds [m/s]."""
    cleared: np.ndarray
    """Speeds last cleared by a command [m/s] (the speed itself in the paper's instant sector)."""
    flying: np.ndarray
    """In the sector (a stream's aircraft fly on through a loss of separation; the paper's stop)."""
    hit: np.ndarray
    """In a loss of separation now (within the inner boundary of another aircraft)."""


def scene(sim: MergeSim) -> Scene:
    """The aircraft a picture of ``sim`` shows, in column order (one source for every drawing)."""
    hit = (sim.status == COLLIDED) | sim.collided
    idx = np.flatnonzero((sim.status == ACTIVE) | hit)
    return Scene(
        idx, sim.x[idx].copy(), sim.y[idx].copy(), sim.speed[idx].copy(), sim.cleared[idx].copy(),
        sim.status[idx] == ACTIVE, hit[idx],
    )  # fmt: skip


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


class Renderer:
    """Draws a :class:`~uam.core.MergeSim` state as an RGB array."""

    def __init__(self, sector: SectorParams, size: int = 640, human: bool = False):
        self.sector = sector
        self.size = size
        self.half_extent = HALF_EXTENT
        self.scale = (size / 2) / self.half_extent
        self.human = human
        self._fig = None
        self._img = None
        self._font = None
        self._small = None
        self.legend_box: tuple[int, int, int, int] | None = None
        """(left, top, right, bottom) of the legend in the last frame [px]."""
        self.scale_box: tuple[int, int, int, int] | None = None
        """(left, top, right, bottom) of the scale bar and its label in the last frame [px]."""

    # Pillow fonts and matplotlib figures do not pickle (or deep-copy): drop them, make them anew
    _UNPICKLED = ("_font", "_small", "_fig", "_img")

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for k in self._UNPICKLED:
            state[k] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)

    def _fonts(self) -> None:
        if self._font is None:
            self._font = _font(13)
            self._small = _font(11)

    def _px(self, x: float, y: float) -> tuple[float, float]:
        c = self.size / 2
        return c + x * self.scale, c - y * self.scale

    def draw(self, sim: MergeSim, commanded=()) -> np.ndarray:
        from PIL import Image, ImageDraw

        s = self.sector
        self._fonts()
        img = Image.new("RGB", (self.size, self.size), _BG)
        g = ImageDraw.Draw(img)
        L = s.route_length
        sc = sim.scenario
        # routes with the paper's numbers (1 = exit)
        g.line([self._px(0, 0), self._px(L, 0)], fill=_EXIT, width=3)
        g.text(self._px(L + 60, 0), "1", fill=_EXIT, font=self._font, anchor="lm")
        if sc is not None:
            for a in sc.entry_angles:
                t = np.deg2rad(a)
                g.line([self._px(0, 0), self._px(L * np.cos(t), L * np.sin(t))], fill=_ROUTE, width=2)
                lx, ly = self._px((L + 90) * np.cos(t), (L + 90) * np.sin(t))
                g.text((lx, ly), str(s.route_number(a)), fill=_EXIT, font=self._font, anchor="mm")
        r_in = s.inner_boundary * self.scale
        r_out = s.outer_boundary * self.scale
        cmd = set(int(i) for i in commanded)
        if sc is not None:
            shown = scene(sim)
            active = shown.index[shown.flying]
            for x, y in zip(shown.x[shown.flying], shown.y[shown.flying]):
                cx, cy = self._px(x, y)
                g.ellipse([cx - r_out, cy - r_out, cx + r_out, cy + r_out], outline=_OUTER)
            for i, x, y, hit in zip(shown.index, shown.x, shown.y, shown.hit):
                cx, cy = self._px(x, y)
                col = _HIT if hit else (_CMD if i in cmd else _AC)
                g.ellipse([cx - r_in, cy - r_in, cx + r_in, cy + r_in], outline=col, width=2)
                g.ellipse([cx - 3, cy - 3, cx + 3, cy + 3], fill=col)
                g.text((cx + r_in + 2, cy - r_in - 2), f"{i + 1}", fill=col, font=self._small)
            n_left = int((sim.status == LEFT).sum())
            if sim.success:
                outcome, col = "SUCCESS", (44, 160, 44)
            elif sim.collision:
                outcome, col = "COLLISION", _HIT
            else:
                outcome, col = "flying", (60, 60, 60)
            g.text((10, 10), f"t = {sim.time:5.0f} s", fill=(20, 20, 20), font=self._font)
            b = sim.batch
            if hasattr(b, "n_waiting"):  # a stream (uam.stream.StreamSim): labels are slots
                line = (
                    f"in sector {active.size}/{sim.n} slots  out {int(b.n_out[0])}  waiting {int(b.n_waiting[0])}  "
                    f"losses {int(b.n_los[0])}"
                )
            else:
                line = f"in sector {active.size}  left {n_left}/{sim.n}  commands {int(sim.n_commands.sum())}"
            g.text((10, 28), line, fill=(20, 20, 20), font=self._small)
            g.text((10, 44), outcome, fill=col, font=self._font)
        self._legend(g)
        self._scale_bar(g)
        frame = np.asarray(img)
        if self.human:
            self._show(frame)
        return frame

    def _legend(self, g) -> None:
        """What the drawing means, in a boxed legend in the top-right corner (no routes go there)."""
        s = self.sector
        fi, fo = f"{s.inner_boundary:g}", f"{s.outer_boundary:g}"
        rows = [
            ("aircraft", f"aircraft (ID), ring: {fi} m inner boundary"),
            ("commanded", "commanded this step"),
            ("hit", f"loss of separation (<= {fi} m)"),
            ("outer", f"conflict circle: {fo} m outer boundary"),
            ("entry", "entry route (paper's route number)"),
            ("exit", "exit route (route 1)"),
        ]
        f = self._small
        pad, row_h, glyph_w = 8, 18, 26
        text_w = max(g.textlength(t, font=f) for _, t in rows)
        w = int(pad + glyph_w + 6 + text_w + pad)
        h = pad + row_h * len(rows) + pad // 2
        right, top = self.size - 8, 8
        left = right - w
        g.rectangle([left, top, right, top + h], fill=_LEGEND_BG, outline=_LEGEND_EDGE)
        for k, (kind, text) in enumerate(rows):
            cy = top + pad + row_h * k + row_h // 2
            cx = left + pad + glyph_w // 2
            if kind in ("aircraft", "commanded", "hit"):
                col = {"aircraft": _AC, "commanded": _CMD, "hit": _HIT}[kind]
                g.ellipse([cx - 7, cy - 7, cx + 7, cy + 7], outline=col, width=2)
                g.ellipse([cx - 3, cy - 3, cx + 3, cy + 3], fill=col)
            elif kind == "outer":
                g.arc([cx - 12, cy - 6, cx + 12, cy + 18], 200, 340, fill=_OUTER, width=2)
            else:
                col, width = (_ROUTE, 2) if kind == "entry" else (_EXIT, 3)
                g.line([(cx - 12, cy), (cx + 12, cy)], fill=col, width=width)
            g.text((left + pad + glyph_w + 6, cy), text, fill=_TEXT, font=f, anchor="lm")
        self.legend_box = (left, top, right, top + h)

    def _scale_bar(self, g) -> None:
        """A bar of ``_SCALE_M`` metres in the bottom-right corner."""
        px = _SCALE_M * self.scale
        right, y = self.size - 16, self.size - 18
        left = right - px
        g.line([(left, y), (right, y)], fill=_TEXT, width=3)
        for x in (left, right):
            g.line([(x, y - 5), (x, y + 5)], fill=_TEXT, width=2)
        g.text(((left + right) / 2, y - 8), f"{_SCALE_M:g} m", fill=_TEXT, font=self._small, anchor="mb")
        self.scale_box = (int(left) - 2, y - 24, right + 2, y + 6)

    def _show(self, frame: np.ndarray) -> None:
        import matplotlib.pyplot as plt

        if self._fig is None:
            plt.ion()
            self._fig, ax = plt.subplots(figsize=(6, 6))
            ax.axis("off")
            self._img = ax.imshow(frame)
        else:
            self._img.set_data(frame)
        self._fig.canvas.draw_idle()
        plt.pause(0.001)

    def close(self) -> None:
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None


def write_animation(frames: list[np.ndarray], path: str, fps: int = 10) -> str:
    """Write frames as an animated GIF with Pillow; returns the path."""
    from PIL import Image

    if not frames:
        raise ValueError("frames must be a non-empty list of RGB arrays; got an empty list")
    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    return path
