"""Drawing the sector (the picture of the paper's Figure 2), imported lazily.

Frames are drawn with Pillow into RGB arrays, so ``rgb_array`` works headless.
``human`` shows them in a matplotlib window where a display exists.
"""

from __future__ import annotations

import numpy as np

from uam.core import ACTIVE, COLLIDED, LEFT, MergeSim
from uam.params import SectorParams

__all__ = ["Renderer", "write_animation"]

_BG = (250, 250, 247)
_ROUTE = (150, 150, 150)
_EXIT = (90, 90, 90)
_AC = (31, 119, 180)
_CMD = (255, 127, 14)
_HIT = (214, 39, 40)
_OUTER = (200, 220, 240)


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
        self.half_extent = 2000.0  # the 4 km x 4 km sector of the paper
        self.scale = (size / 2) / self.half_extent
        self.human = human
        self._fig = None
        self._img = None
        self._font = _font(13)
        self._small = _font(11)

    def _px(self, x: float, y: float) -> tuple[float, float]:
        c = self.size / 2
        return c + x * self.scale, c - y * self.scale

    def draw(self, sim: MergeSim, commanded=()) -> np.ndarray:
        from PIL import Image, ImageDraw

        s = self.sector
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
            active = np.flatnonzero(sim.status == ACTIVE)
            hit = np.flatnonzero(sim.status == COLLIDED)
            for i in active:
                cx, cy = self._px(sim.x[i], sim.y[i])
                g.ellipse([cx - r_out, cy - r_out, cx + r_out, cy + r_out], outline=_OUTER)
            for i in np.concatenate([active, hit]):
                cx, cy = self._px(sim.x[i], sim.y[i])
                col = _HIT if sim.status[i] == COLLIDED else (_CMD if i in cmd else _AC)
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
            g.text(
                (10, 28),
                f"in sector {active.size}  left {n_left}/{sim.n}  commands {int(sim.n_commands.sum())}",
                fill=(20, 20, 20),
                font=self._small,
            )
            g.text((10, 44), outcome, fill=col, font=self._font)
        frame = np.asarray(img)
        if self.human:
            self._show(frame)
        return frame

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
