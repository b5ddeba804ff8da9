"""Colours for 3-D views on a white background: parsing, and making pale ones readable.

A surface is darkened (its hue kept) until, composited over white at its opacity, its luminance
is at most :data:`MAX_LUMA`, and no opacity is below :data:`MIN_OPACITY`: ``"lightgrey"`` at
0.35 — nearly invisible on white — becomes a grey veil. Text (labels, legends) is darkened
further, to a luminance of at most :data:`TEXT_LUMA`. A legend entry shows a surface as it
looks (:func:`appearance`, composited over white), so a grey veil and opaque black links get
different swatches although both are dark before compositing. Luminance: Rec. 709 weights on
the sRGB components, the same rough measure for both backends.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["PALETTE", "MAX_LUMA", "MIN_OPACITY", "TEXT_LUMA", "to_rgb", "readable", "appearance",
           "text_rgb", "to_hex"]

PALETTE = ("lightgrey", "tomato", "steelblue", "goldenrod", "seagreen", "orchid")
MAX_LUMA = 0.72
MIN_OPACITY = 0.25
TEXT_LUMA = 0.45


def _luma(rgb: Sequence[float]) -> float:
    return 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]


def to_rgb(color) -> tuple[float, float, float]:
    """Any matplotlib colour (name, hex) or an RGB(A) sequence in 0–1 or 0–255 → RGB in 0–1."""
    from matplotlib.colors import to_rgb as _mpl_rgb

    if isinstance(color, (tuple, list, np.ndarray)) and max(color[:3]) > 1:
        color = [c / 255.0 for c in color[:3]]
    return tuple(float(c) for c in _mpl_rgb(color if isinstance(color, str) else tuple(color[:3])))


def readable(rgb: Sequence[float], alpha: float) -> tuple[tuple[float, float, float], float]:
    """``(rgb, alpha)`` darkened / made opaque enough to stand out on white (module doc)."""
    alpha = min(1.0, max(MIN_OPACITY, float(alpha)))
    luma = _luma(rgb)
    if luma > 0 and alpha * luma + 1 - alpha > MAX_LUMA:
        k = max(0.0, MAX_LUMA - (1 - alpha)) / alpha / luma
        rgb = [c * k for c in rgb]
    return tuple(round(float(c), 4) for c in rgb), alpha


def appearance(rgb: Sequence[float], alpha: float) -> tuple[float, float, float]:
    """RGB in 0–1 of ``rgb`` at opacity ``alpha`` composited over white: what a surface looks like,
    the colour of its legend swatch."""
    a = min(1.0, max(0.0, float(alpha)))
    return tuple(round(a * float(c) + 1.0 - a, 4) for c in rgb[:3])


def text_rgb(rgb: Sequence[float]) -> tuple[float, float, float]:
    """``rgb`` darkened (hue kept) to a luminance of at most :data:`TEXT_LUMA`: legible on white."""
    luma = _luma(rgb)
    k = min(1.0, TEXT_LUMA / luma) if luma > 0 else 1.0
    return tuple(round(float(c) * k, 4) for c in rgb)


def to_hex(rgb: Sequence[float]) -> int:
    """RGB in 0–1 → the ``0xRRGGBB`` integer k3d takes."""
    r, g, b = (int(round(255 * float(c))) for c in rgb[:3])
    return (r << 16) | (g << 8) | b
