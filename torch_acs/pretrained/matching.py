r"""Shape-to-shape maps from a model trained to map shapes to one reference.

A :class:`~torch_acs.pretrained.model.CorrespondenceModel` gives, for every
vertex of a mesh, scores over the vertices (classes) of its reference. Two
meshes :math:`S` and :math:`T` are matched through those classes and then
refined between themselves:

1. :math:`P_T = \operatorname{softmax}(\text{scores}_T)` ``[N_T, C]``; for every
   class :math:`c`, its peak on the target :math:`w(c) = \arg\max_w P_T[w, c]`
   (:func:`class_peaks`): the target vertex most confidently of class
   :math:`c`, defined for every class, also those that the target's own argmax
   map never hits;
2. vertex :math:`v` of the source goes to :math:`w(\arg\max_c \text{scores}_S[v, c])`;
3. optionally ZoomOut between the two meshes (unit-area Laplace–Beltrami bases
   of each, :func:`torch_acs.refine.zoomout`), or symmetric ZoomOut with the
   target's own left–right symmetry (:func:`torch_acs.refine.reflective_symmetry`).

Steps 1–2 need neither the reference mesh nor its geometry, so matching works
without the FAUST files; the refinement works on the two meshes only, which
suits two scans of one person (near-isometric) better than refining each map
to the reference, another body.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Optional, Union

import numpy as np
import torch
from torch import Tensor
from torch_geometric.data import Data

from torch_acs.refine.dispatch import SPECTRAL_REFINEMENTS
from torch_acs.utils.files import fingerprint

__all__ = ["class_peaks", "match_meshes", "MATCH_REFINEMENTS"]

#: The ``refine`` choices of :func:`match_meshes`.
MATCH_REFINEMENTS = (None,) + SPECTRAL_REFINEMENTS


def class_peaks(scores: Tensor, allowed: Optional[np.ndarray] = None) -> np.ndarray:
    """``[C]`` int64: for every class, the vertex (a row of ``scores [N, C]``,
    among the rows where ``allowed [N]`` is true, default all) with the highest
    softmax probability of that class; ties go to the lowest row."""
    if scores.dim() != 2 or scores.size(0) == 0:
        raise ValueError(f"scores must be [N, C] with N > 0 (got {list(scores.shape)})")
    rows = np.arange(scores.size(0)) if allowed is None else np.flatnonzero(allowed)
    if len(rows) == 0:
        raise ValueError("no vertex is allowed as a class peak")
    prob = scores[torch.from_numpy(rows)].float().softmax(dim=1)
    return rows[prob.argmax(dim=0).numpy()]


def _first_preimage(index: Tensor, num_canonical: int) -> np.ndarray:
    """``[num_canonical]``: for every canonical vertex, the lowest vertex as
    given that ``index`` (given -> canonical) sends to it."""
    index = index.numpy()
    first = np.full(num_canonical, -1, dtype=np.int64)
    given = np.arange(len(index))[::-1]
    first[index[::-1]] = given
    if (first < 0).any():
        raise RuntimeError("a canonical vertex has no vertex as given")  # pragma: no cover
    return first


@dataclass
class _Target:
    """What :func:`match_meshes` keeps of a target mesh (no class scores)."""
    as_given: np.ndarray       # [N_canonical] a vertex as given of every canonical vertex
    keep: np.ndarray           # [N_canonical] bool, vertices a refinement reaches
    pos: np.ndarray            # [N', 3] that part as a mesh
    face: np.ndarray           # [F', 3]
    peaks: np.ndarray          # [C] canonical vertex of every class (class_peaks)
    basis: Any = None          # its Laplace–Beltrami basis, once a refinement needed it
    symmetry: Any = None       # its left–right self-map, once symmetric ZoomOut needed it


def _mapped(model, mesh, orient, remeshes, reference):
    """``(canonical shape, index given -> canonical, scores)`` as in :meth:`predict`,
    with its posture warning."""
    shape, index = model._canonical_shape(mesh)
    shape, scores = model._oriented_scores(shape, orient, remeshes, reference)
    if orient != "upright":
        model._warn_if_posed_unlike_training(shape, scores.argmax(dim=1), reference)
    return shape, index, scores


def _target(model, target: Data, orient, remeshes, reference) -> _Target:
    """The :class:`_Target` of ``target``; the last one is kept on the model, so
    matching many meshes to one target runs the network on it once (its
    warnings, too, come with the call that computed it). The key holds the
    mesh, the options and the model's repair settings, not its weights: after
    changing those in place, set ``model._match_target = None``."""
    repairs = (model.max_hole_perimeter, model.min_piece_area, model.hole_filling,
               model.weld_tolerance, model.max_spike_score, model.smoothing)
    given_reference = ((reference.pos, reference.face) if isinstance(reference, Data) else
                       None if reference is None else os.fspath(reference))
    key = fingerprint((target.pos, target.face, orient, remeshes, repairs, given_reference))
    cached = getattr(model, "_match_target", None)
    if cached is not None and cached[0] == key:
        return cached[1]
    shape, index, scores = _mapped(model, target, orient, remeshes, reference)
    keep, pos, face = model._refinable(shape)
    out = _Target(_first_preimage(index, shape.num_nodes), keep, pos, face,
                  class_peaks(scores, keep))  # peaks where the refinement can reach
    model._match_target = (key, out)
    return out


def match_meshes(model, source, target, refine: Optional[str] = "zoomout",
                 orient: Union[bool, str] = False, remeshes: int = 1,
                 reference=None) -> Tensor:
    """:meth:`CorrespondenceModel.match <torch_acs.pretrained.model.CorrespondenceModel.match>`:
    LongTensor ``[N_source]`` of target vertices (as given) by the method of
    this module's docstring. Both meshes are made canonical first (seams
    welded, winding outward, as :meth:`predict` does); ``orient`` and
    ``remeshes`` are :meth:`predict`'s, for each mesh; the posture warning of
    :meth:`predict` is given for each mesh (``orient`` other than
    ``"upright"``, where the reference can be read). The target's network
    pass is kept for the next call with the same target and options."""
    from .model import ZOOMOUT_K, _read

    model._check_refine(refine)
    model._check_orient(orient)
    model._check_remeshes(remeshes)
    target = target if isinstance(target, Data) else _read(target)
    tgt = _target(model, target, orient, remeshes, reference)
    src, src_index, src_scores = _mapped(model, source, orient, remeshes, reference)
    start = tgt.peaks[src_scores.argmax(dim=1).numpy()]
    if refine is not None:
        from torch_acs.refine import laplacian_basis, reflective_symmetry, refine_point_map

        keep_s, pos_s, face_s = model._refinable(src)
        compact_t = np.cumsum(tgt.keep) - 1
        basis_s = laplacian_basis(pos_s, face_s, ZOOMOUT_K[1], unit_area=True)
        if tgt.basis is None:
            tgt.basis = laplacian_basis(tgt.pos, tgt.face, ZOOMOUT_K[1], unit_area=True)

        def target_symmetry():
            if tgt.symmetry is None:
                tgt.symmetry = reflective_symmetry(tgt.pos, tgt.face, k=ZOOMOUT_K[1])
            return tgt.symmetry

        out = refine_point_map(refine, compact_t[start[keep_s]], (pos_s, face_s, basis_s),
                               (tgt.pos, tgt.face, tgt.basis), target_symmetry, *ZOOMOUT_K)
        # source vertices in no face of the network's input keep the class map
        start[keep_s] = np.flatnonzero(tgt.keep)[out]
    return torch.from_numpy(tgt.as_given[start])[src_index]
