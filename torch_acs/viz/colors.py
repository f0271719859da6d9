"""Per-vertex colourings: position colours, colour transfer, scalar maps."""
from __future__ import annotations

from typing import Optional

import numpy as np


def position_colors(pos, lo: Optional[np.ndarray] = None,
                    hi: Optional[np.ndarray] = None) -> np.ndarray:
    """``[N, 3]`` RGB: each coordinate rescaled to ``[0, 1]`` over the bounding box.

    A smooth, injective-looking colouring of a shape: nearby vertices get
    nearby colours and (for a body) left/right, up/down and front/back differ
    in the red, green and blue channel. ``lo`` / ``hi`` fix the box (e.g. to
    colour several shapes consistently).
    """
    pos = np.asarray(pos, dtype=np.float64)
    lo = pos.min(0) if lo is None else np.asarray(lo, dtype=np.float64)
    hi = pos.max(0) if hi is None else np.asarray(hi, dtype=np.float64)
    span = np.where(hi - lo > 0, hi - lo, 1.0)
    rgb = np.clip((pos - lo) / span, 0.0, 1.0)
    # keep away from black and white so that shading stays readable
    return 0.1 + 0.85 * rgb


def transfer_colors(reference_colors, pred) -> np.ndarray:
    """Colours of a test shape: vertex ``i`` takes the reference colour of ``pred[i]``.

    ``pred`` ``[N_test]`` holds, for each test vertex, the index of the
    reference vertex it is matched to. A correct map reproduces the
    reference's colouring on the test shape; errors show as colour jumps.
    """
    reference_colors = np.asarray(reference_colors)
    pred = np.asarray(pred, dtype=np.int64)
    if pred.min(initial=0) < 0 or pred.max(initial=0) >= len(reference_colors):
        raise ValueError(f"pred must index the {len(reference_colors)} reference vertices "
                         f"(got range [{pred.min()}, {pred.max()}])")
    return reference_colors[pred]


def scalar_colors(values, cmap: str = "YlOrRd", vmin: Optional[float] = None,
                  vmax: Optional[float] = None) -> np.ndarray:
    """``[N, 3]`` RGB of ``values`` through a matplotlib colour map, clipped to ``[vmin, vmax]``."""
    from ..utils.imports import optional_import

    matplotlib = optional_import("matplotlib", "benchmark", "colour maps")
    values = np.asarray(values, dtype=np.float64)
    vmin = float(np.nanmin(values)) if vmin is None else float(vmin)
    vmax = float(np.nanmax(values)) if vmax is None else float(vmax)
    t = (values - vmin) / (vmax - vmin if vmax > vmin else 1.0)
    return matplotlib.colormaps[cmap](np.clip(t, 0.0, 1.0))[:, :3]
