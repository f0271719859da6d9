r"""The Princeton correspondence benchmark protocol (Kim, Lipman, Funkhouser,
"Blended Intrinsic Maps", SIGGRAPH 2011).

A predicted correspondence maps a vertex of a query shape to vertex
:math:`y` of the reference shape :math:`M`, whose true image is :math:`y^*`.
Its error is the geodesic distance on the reference, normalised:

.. math::
    \epsilon = \frac{d_M(y, y^*)}{\sqrt{\operatorname{area}(M)}},

and the benchmark plots the fraction of correspondences with
:math:`\epsilon \le r` against :math:`r` (here :math:`r \in [0, 0.1]`).
Nothing forgives symmetric flips: a left hand matched to the right hand is as
wrong as its geodesic distance says.

On normalisation and published numbers: the Princeton protocol (and e.g. the
SHREC'16 partial-matching evaluation that follows it) divides by
:math:`\sqrt{\text{area}}`, which is the default here.  ACSCNN (Li et al.,
CVPR 2020) evaluates FAUST with this protocol, as (to our knowledge) ACNN and
MoNet did before it, reporting the percentage of correspondences within a
geodesic radius :math:`r` and the exact-hit rate at :math:`r = 0` (which
needs no normalisation).  We could not confirm from the paper alone whether
its curves were computed with :math:`\sqrt{\text{area}}` or with the geodesic
diameter (the authors' evaluation code, which we have not checked, would
settle it), so ``normalise='diameter'`` is offered for comparison.  For FAUST's
``tr_reg_000`` (in metres) :math:`\sqrt{\text{area}} = 1.33` and the
geodesic diameter is 2.23 (1.68 times larger), so the two curves differ
noticeably at a given :math:`r`; at :math:`r = 0` they agree.
"""
from __future__ import annotations

from typing import Dict, Optional, Union

import numpy as np
import torch

from torch_acs.metrics.geodesic import GeodesicDistances

ArrayLike = Union[np.ndarray, torch.Tensor]


#: The radii at which result tables report accuracy.
REPORT_RADII = (0.0, 0.01, 0.02, 0.05, 0.1)


def default_thresholds() -> np.ndarray:
    """101 thresholds ``0, 0.001, ..., 0.1``."""
    return np.linspace(0.0, 0.1, 101)


def _indices(x: ArrayLike) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.integer):
        raise TypeError(f'vertex indices must be integers, got {x.dtype}')
    return x.astype(np.int64).ravel()


def normalisation_scale(geodesic: Union[GeodesicDistances, ArrayLike],
                        normalise: Union[str, float, None]) -> float:
    """The length that geodesic errors are divided by.

    Args:
        geodesic: A :class:`GeodesicDistances`, or a raw ``[N, N]`` matrix
            (which only supports ``'diameter'``, a number or :obj:`None`).
        normalise: ``'sqrt_area'``, ``'diameter'``, a positive number, or
            :obj:`None` / ``'none'`` for raw distances.
    """
    if normalise is None or normalise == 'none':
        return 1.0
    if isinstance(normalise, (int, float)) and not isinstance(normalise, bool):
        if normalise <= 0:
            raise ValueError(f'normalisation scale must be positive, got {normalise}')
        return float(normalise)
    if normalise == 'sqrt_area':
        if not isinstance(geodesic, GeodesicDistances):
            raise TypeError("normalise='sqrt_area' needs a GeodesicDistances (a bare matrix "
                            "does not know the surface area); pass one, or a number")
        return geodesic.sqrt_area
    if normalise == 'diameter':
        if isinstance(geodesic, GeodesicDistances):
            return geodesic.diameter
        return float(geodesic.max())
    raise ValueError(f"normalise must be 'sqrt_area', 'diameter', a number or None, "
                     f"got {normalise!r}")


def geodesic_errors(pred: ArrayLike, target: ArrayLike,
                    geodesic: Union[GeodesicDistances, ArrayLike],
                    normalise: Union[str, float, None] = 'sqrt_area') -> np.ndarray:
    """Normalised geodesic error of every labelled correspondence, ``[M]`` float64.

    Correspondences whose target is ``-1`` (an unlabelled vertex, e.g. of a
    remeshed shape, see :class:`~torch_acs.datasets.FAUSTRemeshed`) are left
    out, whatever their prediction: ``M`` is the number of targets that are
    not ``-1``, and the errors keep the order of those targets (flattened).

    Args:
        pred (LongTensor or array): Predicted vertex indices on the reference,
            any shape (e.g. ``[N]`` for one shape or ``[B, N]``).
        target (LongTensor or array): True vertex indices, same shape;
            ``-1`` marks a vertex without ground truth.
        geodesic: :class:`GeodesicDistances` of the reference (or its matrix).
        normalise: See :func:`normalisation_scale`.

    Raises:
        ValueError: for no correspondences, or none labelled.
        IndexError: for a labelled target or its prediction outside the
            reference's vertices (any other negative target included).
    """
    pred, target = _indices(pred), _indices(target)
    if pred.shape != target.shape:
        raise ValueError(f'pred and target differ in size: {pred.size} vs {target.size}')
    if pred.size == 0:
        raise ValueError('no correspondences given')
    labelled = target != -1
    if not labelled.any():
        raise ValueError('no labelled correspondences: every target is -1')
    pred, target = pred[labelled], target[labelled]
    matrix = geodesic.matrix if isinstance(geodesic, GeodesicDistances) else geodesic
    if isinstance(matrix, torch.Tensor):
        matrix = matrix.detach().cpu().numpy()
    num_nodes = matrix.shape[0]
    lowest, highest = min(pred.min(), target.min()), max(pred.max(), target.max())
    if lowest < 0 or highest >= num_nodes:
        raise IndexError(f'vertex indices must lie in [0, {num_nodes}) (-1 only as a target, '
                         f'for unlabelled vertices)')
    distances = np.asarray(matrix[pred, target], dtype=np.float64)
    distances[pred == target] = 0.0  # exact hits are exact, whatever the solver's diagonal
    return distances / normalisation_scale(geodesic, normalise)


def princeton_curve(pred: ArrayLike, target: ArrayLike,
                    geodesic: Union[GeodesicDistances, ArrayLike],
                    normalise: Union[str, float, None] = 'sqrt_area',
                    thresholds: Optional[ArrayLike] = None) -> Dict[str, object]:
    r"""Cumulative correspondence-error curve of the Princeton protocol.

    Args:
        pred (LongTensor or array): Predicted vertex indices on the reference
            shape, any shape; several query shapes may be stacked or
            concatenated, every correspondence counts once.
        target (LongTensor or array): True vertex indices, same shape;
            ``-1`` marks an unlabelled vertex, left out of every rate and
            mean (see :func:`geodesic_errors`).
        geodesic (GeodesicDistances): Geodesic distances of the reference
            shape (a bare ``[N, N]`` matrix works with ``normalise`` set to
            ``'diameter'``, a number or :obj:`None`).
        normalise (str or float, optional): ``'sqrt_area'`` (the protocol's
            choice, default), ``'diameter'``, a fixed length, or :obj:`None`.
        thresholds (array, optional): Error thresholds :math:`r`, ascending.
            (default: :func:`default_thresholds`, 101 values in ``[0, 0.1]``)

    Returns:
        dict with ``'thresholds'`` ``[T]``, ``'curve'`` ``[T]`` (fraction of
        labelled correspondences with error :math:`\le r`), ``'errors'``
        ``[M]`` (labelled ones only), ``'num_labelled'`` (``M``),
        ``'acc_0'`` (exact hits), ``'acc_0.01'`` (error :math:`\le 0.01`),
        ``'mean_error'`` and ``'scale'`` (the normalising length).
    """
    errors = geodesic_errors(pred, target, geodesic, normalise)
    thresholds = (default_thresholds() if thresholds is None
                  else np.asarray(thresholds, dtype=np.float64))
    if np.any(np.diff(thresholds) < 0):
        raise ValueError('thresholds must be ascending')
    sorted_errors = np.sort(errors)
    curve = np.searchsorted(sorted_errors, thresholds, side='right') / errors.size
    return {
        'thresholds': thresholds,
        'curve': curve,
        'errors': errors,
        'num_labelled': int(errors.size),
        'acc_0': float(np.mean(errors <= 0.0)),
        'acc_0.01': float(np.mean(errors <= 0.01)),
        'mean_error': float(errors.mean()),
        'scale': normalisation_scale(geodesic, normalise),
    }


def princeton_scores(pred: ArrayLike, target: ArrayLike,
                     geodesic: Union[GeodesicDistances, ArrayLike],
                     normalise: Union[str, float, None] = 'sqrt_area',
                     radii=REPORT_RADII) -> Dict[str, float]:
    r"""The numbers of a results table: ``'mean_error'`` and ``'acc_<r>'`` (the
    fraction of labelled correspondences with error :math:`\le r`) for every
    ``r`` in ``radii`` (default :data:`REPORT_RADII`; keys ``acc_0``,
    ``acc_0.01``, ..., ``acc_0.1``).  Arguments as for :func:`princeton_curve`."""
    return error_scores(geodesic_errors(pred, target, geodesic, normalise), radii)


def error_scores(errors: np.ndarray, radii=REPORT_RADII) -> Dict[str, float]:
    """:func:`princeton_scores` of already computed ``errors`` (e.g. of
    :func:`geodesic_errors` on several reference meshes, pooled)."""
    errors = np.asarray(errors, dtype=np.float64)
    return {'mean_error': float(errors.mean()),
            **{f'acc_{r:g}': float(np.mean(errors <= r)) for r in radii}}
