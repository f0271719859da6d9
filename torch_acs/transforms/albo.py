from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch_geometric.data import Batch, Data
from torch_geometric.transforms import BaseTransform

from ..geometry.albo import albo_operators, check_albo_parameters
from ..geometry.mesh import face_areas
from ..geometry.validation import MeshWarning, degenerate_faces, normalize_scale, unit_roundoff
from ..utils.files import read_cached_arrays, write_cached_arrays
from .mesh_data import checked_mesh_tensors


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
    * :obj:`data.albo_weight` :math:`[E', H]`, in :obj:`pos`'s dtype (float32
      for float32 :obj:`pos`):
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

    The operators are computed in float64 with NumPy/SciPy on the CPU, then
    returned on :obj:`pos`'s device and in its dtype. They are constants for
    autograd: a :obj:`pos` that requires grad raises a :class:`ValueError`
    (pass :obj:`pos.detach()`) rather than being detached silently.

    Given a :class:`torch_geometric.data.Batch` (e.g. as a :obj:`transform` of a
    :class:`torch_geometric.loader.DataLoader` batch), the operators are
    computed per graph (:math:`\lambda^*` is a per-mesh quantity) and collated
    as :class:`~torch_geometric.data.Batch` would collate them, so
    :meth:`~torch_geometric.data.Batch.to_data_list` returns each graph with its
    own :obj:`albo_index` / :obj:`albo_weight`. A plain :class:`Data` whose
    :obj:`batch` vector holds several graphs raises a :class:`ValueError`.

    Malformed input (missing or non-tensor :obj:`pos` / :obj:`face`, float
    faces, :math:`[F, 3]` or quad faces, NaN coordinates, indices out of
    range, faces repeating a vertex) raises an error naming the problem.
    Defects with a defined fallback (zero-area, repeated or inconsistently
    oriented faces, isolated vertices, non-manifold edges, flat or umbilic
    regions) are repaired with a
    :class:`torch_acs.geometry.validation.MeshWarning`; isolated vertices get
    zero rows and columns. A :obj:`data` without faces (no :obj:`face`, or an
    empty one, ``[3, 0]`` or ``[0, 3]``) is a point cloud, not a triangle mesh,
    and raises a :class:`ValueError`, as does one whose faces all have zero
    area (the low-level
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
            u_{min}`), :obj:`"released"` (the middle eigenvector, as in the
            ACSCNN release) or :obj:`"tangent"` (the tensor restricted to the
            tangent plane first: invariant where the other two lean on
            round-off, see :func:`torch_acs.geometry.principal_directions`).
            (default: :obj:`"robust"`, the rule of the shipped weights)
        cache_dir (str, optional): If set, operators are cached there as
            :obj:`.npz` files keyed by a hash of the mesh and of the
            hyperparameters. A file that cannot be read back or is not a
            valid operator file for this mesh (dtype, shape, vertex indices,
            finite weights) is recomputed and overwritten, a
            folder that cannot be written leaves the operators uncached
            (both with a :class:`~torch_acs.geometry.validation.MeshWarning`).
            (default: :obj:`None`)
        lambda_bound (float, optional): :obj:`None` computes :math:`\lambda^*`
            to full precision (the paper's operator). A number :math:`\epsilon
            \in (0, 0.1]` replaces it by an upper bound at most
            :math:`1/(1-\epsilon)` times it from a fixed number of Lanczos
            steps, valid whatever the spectrum for all but a fraction
            :math:`10^{-6}` of start vectors (see
            :func:`torch_acs.geometry.albo.lanczos_upper_bound`): the
            spectrum stays in :math:`[-1, 1]`, its top in
            :math:`[1 - 2\epsilon, 1]`. Cheaper on large meshes whose top
            spectrum is clustered (the README's Performance section measures
            it). (default: :obj:`None`)
    """

    #: See Args; stored on the instance only when set, so that the repr and the
    #: fingerprint of a default transform (and the caches keyed by them) are
    #: those of the versions before the option.
    lambda_bound: Optional[float] = None

    def __init__(self, alpha: float = 10.0, num_angles: int = 8,
                 curvature_smoothing: int = 10, directions: str = "robust",
                 cache_dir: Optional[str] = None, lambda_bound: Optional[float] = None):
        check_albo_parameters(alpha, num_angles, curvature_smoothing, directions, lambda_bound)
        self.alpha = float(alpha)
        self.num_angles = int(num_angles)
        self.curvature_smoothing = int(curvature_smoothing)
        self.directions = directions
        self.cache_dir = cache_dir
        if lambda_bound is not None:  # absent at the default: caches made before it stay valid
            self.lambda_bound = float(lambda_bound)

    def forward(self, data: Data) -> Data:
        r"""Adds :obj:`albo_index` and :obj:`albo_weight` to :obj:`data` (in place;
        ``transform(data)``, like every PyG transform, works on a shallow copy).

        Args:
            data (torch_geometric.data.Data or torch_geometric.data.Batch): A
                triangle mesh with :obj:`pos` :math:`[N, 3]` and :obj:`face`
                :math:`[3, F]`, or a batch of them.

        Returns:
            The same object, with the operators added.
        """
        if isinstance(data, Batch):
            return self._forward_batch(data)
        batch = getattr(data, "batch", None)
        if isinstance(batch, torch.Tensor) and batch.numel() > 0 and \
                bool((batch != batch[0]).any()):
            raise ValueError("ALBOTransform got a Data whose `batch` vector holds several "
                             "graphs; λ* and the operators are per mesh: apply the transform "
                             "to each graph (e.g. as the dataset's pre_transform) or to a "
                             "Batch made by Batch.from_data_list / DataLoader")
        pos, face = checked_mesh_tensors(data, "ALBOTransform", "ALBO")
        if pos.requires_grad:
            raise ValueError("data.pos requires grad, but ALBOTransform's operators are "
                             "computed in NumPy and are not differentiable with respect to "
                             "pos; set data.pos = data.pos.detach() first (the operators are "
                             "then constants for autograd)")
        pos_np = pos.detach().cpu().double().numpy()  # (numpy has no bfloat16)
        # zero area is judged at the precision of data.pos (degenerate_faces)
        roundoff = unit_roundoff(pos.dtype)
        face_np = face.detach().cpu().numpy().T.astype(np.int64)
        if len(face_np) and len(pos_np) and face_np.min() >= 0 and \
                face_np.max() < len(pos_np):
            scaled = normalize_scale(pos_np)
            if degenerate_faces(scaled, face_np, face_areas(scaled, face_np), 0.0,
                                roundoff).all():
                raise ValueError(f"ALBOTransform needs a triangle mesh, but all "
                                 f"{len(face_np)} faces of data.face have zero area "
                                 f"(collinear or coincident corners, at the precision of "
                                 f"{pos.dtype}): there is no surface, and the operators "
                                 f"would be all zero")
        index, weight = self._operators(pos_np, face_np, roundoff)
        data.albo_index = torch.from_numpy(np.asarray(index)).to(device=pos.device,
                                                                 dtype=torch.long)
        data.albo_weight = torch.from_numpy(np.asarray(weight)).to(device=pos.device,
                                                                   dtype=pos.dtype)
        return data

    def _forward_batch(self, batch: Batch) -> Batch:
        """Per-graph operators of a :class:`Batch`, collated into it."""
        slices = getattr(batch, "_slice_dict", None)
        if not slices or "pos" not in slices or "face" not in slices:
            raise ValueError("ALBOTransform got a Batch without the collation record of "
                             "its pos and face (it was not made by Batch.from_data_list or "
                             "a DataLoader), so its graphs cannot be told apart; apply the "
                             "transform to each graph before batching")
        graphs = [self.forward(graph) for graph in batch.to_data_list()]
        parts = Batch.from_data_list([
            Data(albo_index=g.albo_index, albo_weight=g.albo_weight, num_nodes=g.num_nodes)
            for g in graphs])
        for key in ("albo_index", "albo_weight"):
            batch[key] = parts[key]
            batch._slice_dict[key] = parts._slice_dict[key]
            batch._inc_dict[key] = parts._inc_dict[key]
        return batch

    def _compute(self, pos, face, roundoff):
        op = albo_operators(pos, face, self.alpha, self.num_angles,
                            self.curvature_smoothing, self.directions, roundoff=roundoff,
                            lambda_bound=self.lambda_bound)
        return op.index, op.weight

    def _operators(self, pos, face, roundoff):
        if self.cache_dir is None:
            return self._compute(pos, face, roundoff)
        key = hashlib.sha1()
        key.update(repr(self).encode())
        key.update(f"roundoff={roundoff!r}".encode())
        for arr in (pos, face):
            key.update(str(arr.shape).encode())
            key.update(np.ascontiguousarray(arr).tobytes())
        path = Path(self.cache_dir) / f"{key.hexdigest()}.npz"

        def check(index, weight):
            if index.dtype != np.int64 or weight.dtype != np.float64:  # as written
                raise ValueError(f"dtypes {index.dtype} / {weight.dtype}, not int64 / float64")
            if index.ndim != 2 or index.shape[0] != 2 or \
                    weight.shape != (index.shape[1], self.num_angles):
                raise ValueError(f"shapes {list(index.shape)} / {list(weight.shape)} for "
                                 f"{self.num_angles} angles")
            if index.size and (index.min() < 0 or index.max() >= len(pos)):
                raise ValueError(f"vertex indices outside [0, {len(pos)})")
            if not np.isfinite(weight).all():
                raise ValueError("non-finite weights")

        cached = read_cached_arrays(path, ("index", "weight"), check, "ALBO operators",
                                    MeshWarning)
        if cached is not None:
            return cached
        index, weight = self._compute(pos, face, roundoff)
        write_cached_arrays(path, {"index": index, "weight": weight}, "ALBO operators",
                            MeshWarning)
        return index, weight

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(alpha={self.alpha}, num_angles={self.num_angles}, "
                f"curvature_smoothing={self.curvature_smoothing}, "
                f"directions={self.directions!r}"
                + (f", lambda_bound={self.lambda_bound})" if self.lambda_bound is not None
                   else ")"))
