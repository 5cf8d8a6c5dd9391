"""Progress bars (tqdm, from the ``train`` extra; without it, none). A leaf module."""

from __future__ import annotations

__all__ = ["progress_bar"]


def progress_bar(total: int, desc: str | None, enabled: bool, unit: str = "ep"):
    """A tqdm bar of ``total`` (not left on screen), or ``None`` when disabled or without tqdm."""
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # tqdm comes with the train extra
        return None
    return tqdm(total=total, desc=desc, unit=unit, leave=False)
