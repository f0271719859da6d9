"""The spectral refinements that :meth:`CorrespondenceModel.predict` and
:meth:`~CorrespondenceModel.match` offer, chosen by name in one place."""
from typing import Callable, Optional, Tuple, Union

import numpy as np

from torch_acs.refine.symmetry import symmetric_zoomout
from torch_acs.refine.zoomout import SpectralBasis, zoomout

__all__ = ["SPECTRAL_REFINEMENTS", "check_refinement", "refine_point_map"]

SPECTRAL_REFINEMENTS = ("zoomout", "symmetric-zoomout")

Surface = Tuple[np.ndarray, np.ndarray, SpectralBasis]  # pos [N, 3], face [F, 3], basis


def check_refinement(refine: Optional[str]) -> None:
    """``ValueError`` unless ``refine`` is ``None`` or one of :data:`SPECTRAL_REFINEMENTS`."""
    if refine is not None and refine not in SPECTRAL_REFINEMENTS:
        *first, last = ["None"] + [repr(m) for m in SPECTRAL_REFINEMENTS]
        raise ValueError(f"refine must be {', '.join(first)} or {last}, got {refine!r}")


def refine_point_map(method: str, start: np.ndarray, shape: Surface, target: Surface,
                     target_symmetry: Union[np.ndarray, Callable[[], np.ndarray]],
                     k_start: int, k_end: int, step: int) -> np.ndarray:
    """``[N]`` target vertex per ``shape`` vertex: ``start`` refined by
    ``method`` (:func:`~torch_acs.refine.zoomout` or
    :func:`~torch_acs.refine.symmetric_zoomout`) between the two surfaces.
    ``target_symmetry`` is the target's left–right self-map ``[N_T]`` or a
    function returning it, called only for ``"symmetric-zoomout"``."""
    check_refinement(method)
    if method is None:
        raise ValueError("refine_point_map needs a method, got None")
    pos, face, basis = shape
    target_pos, target_face, target_basis = target
    if method == "zoomout":
        return zoomout(start, basis, target_basis, k_start, k_end, step)
    symmetry = target_symmetry() if callable(target_symmetry) else target_symmetry
    return symmetric_zoomout(start, pos, face, target_pos, target_face, symmetry, basis,
                             target_basis, k_start, k_end, step)
