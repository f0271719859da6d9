from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch_geometric.data import Data
from torch_geometric.transforms import BaseTransform

from ..geometry.albo import albo_operators, check_albo_parameters
from ..utils.files import atomic_write


class ALBOTransform(BaseTransform):
    r"""Precomputes the normalised anisotropic Laplace–Beltrami operators of a
    triangle mesh for :class:`torch_acs.nn.ACSChebConv`, from the
    `"Shape correspondence using anisotropic Chebyshev spectral CNNs"
    <https://openaccess.thecvf.com/content_CVPR_2020/html/Li_Shape_Correspondence_Using_Anisotropic_Chebyshev_Spectral_CNNs_CVPR_2020_paper.html>`_
    paper.

    Reads :obj:`data.pos` :math:`[N, 3]` and :obj:`data.face` :math:`[3, F]` and
    writes

    * :obj:`data.albo_index` :math:`[2, E']`: the directed mesh edges plus one
      self-loop per vertex, as (source, target), sorted by target;
    * :obj:`data.albo_weight` :math:`[E', H]` (float32):
      :math:`(\tilde{L}_h x)_i = \sum_{e:\,\mathrm{albo\_index}[1,e]=i}
      \mathrm{albo\_weight}[e,h]\, x_{\mathrm{albo\_index}[0,e]}`,

    for :math:`\theta_h = h\pi/H`, with

    .. math::
        \tilde{L}_{ij} = \frac{2}{\lambda^*} \frac{S_{ij}}{\sqrt{d_i d_j}}
        \sqrt{\frac{a_j}{a_i}} - \delta_{ij},

    :math:`S` the anisotropic FEM stiffness with per-face conductivity
    :math:`\frac{1}{1+\alpha} a a^\top + b b^\top` (:math:`(a, b)` the face's
    principal frame rotated by :math:`\theta_h`), :math:`d = \mathrm{diag}(S)`,
    :math:`a_i` the lumped vertex areas and :math:`\lambda^*` the largest
    eigenvalue of :math:`D^{-1/2} S D^{-1/2}` (see
    :mod:`torch_acs.geometry.albo`). :obj:`data.edge_index`, :obj:`data.pos`
    and :obj:`data.face` are left untouched.

    Malformed input (missing or non-tensor :obj:`pos` / :obj:`face`, float
    faces, :math:`[F, 3]` or quad faces, NaN coordinates, indices out of
    range, faces repeating a vertex) raises an error naming the problem.
    Defects with a defined fallback (zero-area, repeated or inconsistently
    oriented faces, isolated vertices, non-manifold edges, flat or umbilic
    regions) are repaired with a
    :class:`torch_acs.geometry.validation.MeshWarning`; isolated vertices get
    zero rows and columns. A :obj:`data` without faces (no :obj:`face`, or an
    empty one, ``[3, 0]`` or ``[0, 3]``) is a point cloud, not a triangle mesh,
    and raises a :class:`ValueError` (the low-level
    :func:`torch_acs.geometry.albo_operators` still returns all-zero
    self-loops for it). See ``docs/robustness.md``.

    Args:
        alpha (float, optional): Anisotropy :math:`\alpha > -1`; :obj:`0` gives
            the isotropic cotangent Laplacian, :math:`\alpha < 0` swaps the fast
            and slow axes. (default: :obj:`10.0`)
        num_angles (int, optional): Number of angles :math:`H`.
            (default: :obj:`8`)
        curvature_smoothing (int, optional): 1-ring averaging passes applied to
            the curvature tensor. (default: :obj:`10`)
        directions (str, optional): :obj:`"robust"` (:math:`u_{max} = n \times
            u_{min}`) or :obj:`"released"` (the middle eigenvector, as in the
            ACSCNN release). (default: :obj:`"robust"`)
        cache_dir (str, optional): If set, operators are cached there as
            :obj:`.npz` files keyed by a hash of the mesh and of the
            hyperparameters. (default: :obj:`None`)
    """

    def __init__(self, alpha: float = 10.0, num_angles: int = 8,
                 curvature_smoothing: int = 10, directions: str = "robust",
                 cache_dir: Optional[str] = None):
        check_albo_parameters(alpha, num_angles, curvature_smoothing, directions)
        self.alpha = float(alpha)
        self.num_angles = int(num_angles)
        self.curvature_smoothing = int(curvature_smoothing)
        self.directions = directions
        self.cache_dir = cache_dir

    def forward(self, data: Data) -> Data:
        pos, face = self._check_data(data)
        pos_np = pos.detach().cpu().numpy().astype(np.float64)
        face_np = face.detach().cpu().numpy().T.astype(np.int64)
        index, weight = self._operators(pos_np, face_np)
        data.albo_index = torch.from_numpy(index).to(torch.long)
        data.albo_weight = torch.from_numpy(weight).to(torch.float32)
        return data

    @staticmethod
    def _check_data(data: Data):
        """``(pos, face)`` after checks of presence, type, dtype and shape.

        Content checks (NaN/inf, index range, repeated vertices) and repairs
        are :func:`torch_acs.geometry.albo_operators`'s; see
        ``docs/robustness.md``.
        """
        pos, face = getattr(data, "pos", None), getattr(data, "face", None)
        missing = [name for name, value in (("pos", pos), ("face", face)) if value is None]
        if missing:
            raise ValueError(f"ALBOTransform needs a triangle mesh: data.pos [N, 3] and "
                             f"data.face [3, F] (missing: "
                             f"{', '.join('data.' + m for m in missing)}); a point cloud or a "
                             f"graph without triangles has no ALBO: mesh it first")
        for name, value in (("pos", pos), ("face", face)):
            if not isinstance(value, torch.Tensor):
                raise TypeError(f"data.{name} must be a torch.Tensor (got {type(value).__name__})")
        if not pos.is_floating_point() or pos.is_complex():
            raise TypeError(f"data.pos must be a floating point tensor (got {pos.dtype})")
        if pos.dim() != 2 or pos.size(1) != 3:
            raise ValueError(f"data.pos must have shape [N, 3] (got {list(pos.shape)})")
        if face.is_floating_point() or face.is_complex() or face.dtype == torch.bool:
            raise TypeError(f"data.face must be an integer tensor of vertex indices "
                            f"(got {face.dtype}); cast with data.face.long()")
        if face.numel() == 0:
            raise ValueError(f"ALBOTransform needs a triangle mesh, but data.face is empty "
                             f"(shape {list(face.shape)}); a point cloud has no ALBO: mesh it "
                             f"first (e.g. surface reconstruction) instead of computing "
                             f"all-zero operators")
        if face.dim() != 2 or face.size(0) != 3:
            hint = ""
            if face.dim() == 2 and face.size(0) == 4:
                hint = "; these look like quads: triangulate them first"
            elif face.dim() == 2 and face.size(1) == 3:
                hint = "; it looks like [F, 3]: use data.face.t() (PyG's data.face is [3, F])"
            raise ValueError(f"data.face must have shape [3, F] with triangles "
                             f"(got {list(face.shape)}){hint}")
        return pos, face

    def _compute(self, pos, face):
        op = albo_operators(pos, face, self.alpha, self.num_angles,
                            self.curvature_smoothing, self.directions)
        return op.index, op.weight

    def _operators(self, pos, face):
        if self.cache_dir is None:
            return self._compute(pos, face)
        key = hashlib.sha1()
        key.update(repr(self).encode())
        for arr in (pos, face):
            key.update(str(arr.shape).encode())
            key.update(np.ascontiguousarray(arr).tobytes())
        path = os.path.join(self.cache_dir, key.hexdigest() + ".npz")
        if os.path.exists(path):
            with np.load(path) as cached:
                return cached["index"], cached["weight"]
        index, weight = self._compute(pos, face)
        atomic_write(Path(path), lambda f: np.savez(f, index=index, weight=weight))
        return index, weight

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(alpha={self.alpha}, num_angles={self.num_angles}, "
                f"curvature_smoothing={self.curvature_smoothing}, "
                f"directions={self.directions!r})")
