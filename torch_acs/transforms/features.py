r"""Intrinsic input features as PyG transforms writing :obj:`data.x`
(see :mod:`torch_acs.geometry.descriptors`)."""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from torch_geometric.data import Data
from torch_geometric.transforms import BaseTransform

from ..geometry.descriptors import (component_eigenpairs, default_hks_times,
                                    default_wks_energies, heat_kernel_signature,
                                    laplacian_eigenpairs, normalized_xyz, vertex_components,
                                    wave_kernel_signature)
from ..geometry.validation import check_mesh
from .mesh_data import checked_mesh_tensors, mesh_arrays, write_features

__all__ = ["SpectralFeatures"]

FEATURES = ("hks", "wks", "xyz")


class SpectralFeatures(BaseTransform):
    r"""Writes :obj:`data.x` :math:`[N, C]` (float32) from :obj:`data.pos`
    :math:`[N, 3]` and :obj:`data.face` :math:`[3, F]`: the concatenation, in
    the order given, of

    * ``'hks'``: the heat kernel signature at :obj:`hks_times` (``T`` columns),
      from the :obj:`k` smallest eigenpairs of the cotangent Laplacian with
      lumped mass of the mesh scaled to unit area, each column divided by the
      heat trace, then :math:`\log` (:obj:`log=True`);
    * ``'wks'``: the wave kernel signature at :obj:`wks_energies` (same
      eigenpairs; ``E`` columns, :math:`\log` likewise);
    * ``'xyz'``: coordinates centred at the area-weighted centroid and divided
      by :math:`\sqrt{\text{area}}` (3 columns; not rotation invariant).

    All of them are independent of the shape's scale, and the spectral ones of
    vertex order, rigid motion and (up to discretisation error) of the
    triangulation. On a mesh in several connected pieces the spectral ones are
    computed for every piece on its own (:func:`~torch_acs.geometry.descriptors
    .component_eigenpairs`, the mesh scaled to unit total area): a speck of
    floating debris then leaves the descriptors of the rest unchanged, apart
    from that scale. Every vertex must be in a face. With :obj:`cat=True` the
    features are appended to an existing :obj:`data.x`.

    Args:
        features (sequence of str, optional): Any of ``'hks'``, ``'wks'``,
            ``'xyz'``. (default: :obj:`('hks', 'xyz')`)
        k (int, optional): Eigenpairs. (default: :obj:`64`)
        hks_times (sequence of float, optional): Times for a unit-area shape.
            (default: :func:`~torch_acs.geometry.descriptors.default_hks_times`,
            16 from 1e-3 to 1e-1)
        wks_energies (sequence of float, optional): Log-eigenvalue centres.
            (default: 16, see
            :func:`~torch_acs.geometry.descriptors.default_wks_energies`)
        log (bool, optional): Log of the (positive) spectral signatures.
            (default: :obj:`True`)
        cat (bool, optional): Append to :obj:`data.x`. (default: :obj:`False`)
    """

    def __init__(self, features: Sequence[str] = ("hks", "xyz"), k: int = 64,
                 hks_times: Optional[Sequence[float]] = None,
                 wks_energies: Optional[Sequence[float]] = None,
                 log: bool = True, cat: bool = False):
        features = tuple(features)
        bad = [f for f in features if f not in FEATURES]
        if bad or not features:
            raise ValueError(f"features must be a non-empty subset of {FEATURES} (got {features})")
        if int(k) != k or k < 2:
            raise ValueError(f"k must be an integer >= 2 (got {k})")
        self.features = features
        self.k = int(k)
        self.hks_times = np.asarray(default_hks_times() if hks_times is None else hks_times,
                                    dtype=np.float64)
        self.wks_energies = np.asarray(default_wks_energies() if wks_energies is None
                                       else wks_energies, dtype=np.float64)
        self.log = bool(log)
        self.cat = bool(cat)

    @property
    def num_features(self) -> int:
        sizes = {"hks": len(self.hks_times), "wks": len(self.wks_energies), "xyz": 3}
        return sum(sizes[f] for f in self.features)

    def compute(self, pos: np.ndarray, face: np.ndarray) -> np.ndarray:
        """The features of ``(pos [N, 3], face [F, 3])`` (numpy), ``[N, C]`` float64."""
        pos, face = check_mesh(pos, face)
        spectral = [f for f in self.features if f != "xyz"]
        values = {}
        if spectral:
            if vertex_components(face, len(pos))[0] == 1:
                values = self._signatures(*laplacian_eigenpairs(pos, face,
                                                                k=min(self.k, len(pos) - 2)))
            else:
                for verts, evals, evecs in component_eigenpairs(pos, face, self.k):
                    for name, value in self._signatures(evals, evecs).items():
                        values.setdefault(name, np.empty((len(pos), value.shape[1])))
                        values[name][verts] = value
        parts = [normalized_xyz(pos, face) if name == "xyz" else values[name]
                 for name in self.features]
        return np.concatenate(parts, axis=1)

    def _signatures(self, evals: np.ndarray, evecs: np.ndarray) -> dict:
        """The spectral features (by name) from M-orthonormal eigenpairs."""
        out = {}
        for name in self.features:
            if name == "xyz":
                continue
            if name == "hks":
                value = heat_kernel_signature(evals, evecs, times=self.hks_times, normalize=True)
            else:
                value = wave_kernel_signature(evals, evecs, energies=self.wks_energies)
            out[name] = np.log(np.maximum(value, 1e-12)) if self.log else value
        return out

    def forward(self, data: Data) -> Data:
        pos, face = checked_mesh_tensors(data, "SpectralFeatures", "Laplacian spectrum")
        return write_features(data, self.compute(*mesh_arrays(pos, face)), self.cat, pos.device)

    def __repr__(self) -> str:
        times = ", ".join(f"{t:.3g}" for t in self.hks_times)
        energies = ", ".join(f"{e:.3g}" for e in self.wks_energies)
        return (f"{self.__class__.__name__}(features={self.features}, k={self.k}, "
                f"hks_times=[{times}], wks_energies=[{energies}], log={self.log}, "
                f"cat={self.cat})")
