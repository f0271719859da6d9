"""Arrays from what users pass: tensors on any device, lists, numpy arrays."""
from __future__ import annotations

import numpy as np


def as_numpy(x, dtype) -> np.ndarray:
    """``x`` (a tensor on any device, an array or a nested list) as a C-contiguous
    numpy array of ``dtype``; a copy only where one is needed. Scalars stay 0-d."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.require(x, dtype=dtype, requirements="C")
