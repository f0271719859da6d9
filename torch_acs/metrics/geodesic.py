"""All-pairs geodesic distances on a reference mesh (heat method), cached on disk."""
from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Optional, Union

import numpy as np
import torch
from tqdm.auto import tqdm

from torch_acs.geometry.mesh import face_rows
from torch_acs.utils.arrays import as_numpy

PathLike = Union[str, os.PathLike]
ArrayLike = Union[np.ndarray, torch.Tensor]

_METHOD = 'potpourri3d-heat/2'


def default_geodesic_cache_dir() -> Path:
    """``$TORCH_ACS_CACHE/geodesics`` if that variable is set, else
    ``~/.cache/torch_acs/geodesics`` (honouring ``$XDG_CACHE_HOME``)."""
    if os.environ.get('TORCH_ACS_CACHE'):
        return Path(os.environ['TORCH_ACS_CACHE']).expanduser() / 'geodesics'
    xdg = os.environ.get('XDG_CACHE_HOME')
    base = Path(xdg).expanduser() if xdg else Path.home() / '.cache'
    return base / 'torch_acs' / 'geodesics'


def heat_geodesic_matrix(pos: np.ndarray, face: np.ndarray, progress: bool = True,
                         symmetrize: bool = True, clamp_to_chord: bool = True) -> np.ndarray:
    """All-pairs geodesic distances by the heat method (Crane et al. 2013),
    one solve per source vertex with :class:`potpourri3d.MeshHeatMethodDistanceSolver`
    (about 1.5 ms per source for FAUST's 6890 vertices on one core).

    The heat method smooths over a time :math:`t \\sim h^2` and so
    underestimates short distances: by about 13% on average, and up to 25%,
    for one-ring neighbours on a sphere.  Since a geodesic is never shorter
    than the straight chord between its ends, ``clamp_to_chord`` replaces each
    distance :math:`d` by :math:`\\max(d, \\|x_i - x_j\\|)`, which can only move
    it closer to the truth and makes neighbour distances exact edge lengths.

    Args:
        pos (numpy.ndarray): ``[N, 3]`` vertex positions.
        face (numpy.ndarray): ``[F, 3]`` triangles.
        progress (bool): Show a progress bar.
        symmetrize (bool): Average the matrix with its transpose (the heat
            method's error is not symmetric) and zero the diagonal.
        clamp_to_chord (bool): Bound distances below by Euclidean distances.

    Returns:
        ``[N, N]`` float32 matrix, row ``i`` holding the distances from vertex ``i``.
    """
    from ..utils.imports import optional_import

    pp3d = optional_import("potpourri3d", "benchmark", "geodesic distances")

    pos = np.ascontiguousarray(pos, dtype=np.float64)
    face = np.ascontiguousarray(face, dtype=np.int64)
    solver = pp3d.MeshHeatMethodDistanceSolver(pos, face)
    num_nodes = pos.shape[0]
    matrix = np.empty((num_nodes, num_nodes), dtype=np.float32)
    for source in tqdm(range(num_nodes), desc='Geodesic distances', disable=not progress,
                       leave=False, mininterval=0.5):
        row = solver.compute_distance(source)
        if clamp_to_chord:
            row = np.maximum(row, np.linalg.norm(pos - pos[source], axis=1))
        matrix[source] = row
    if symmetrize:
        matrix += matrix.T  # numpy buffers overlapping in-place operands
        matrix *= 0.5
        np.fill_diagonal(matrix, 0.0)
    return matrix


class GeodesicDistances:
    r"""All-pairs geodesic distances of a reference mesh, computed once with
    the heat method (:func:`heat_geodesic_matrix`) and cached on disk.

    The cache file is ``<cache_dir>/<sha256 of method, options, pos and face bytes>.npy``
    (float32, :math:`N^2` entries: 190 MB for FAUST's 6890 vertices), written
    atomically (temporary file, then :func:`os.replace`).  An unreadable or
    mis-shaped cache file is reported with a warning and recomputed; a folder
    that cannot be written gives a warning and the distances uncached.

    Args:
        pos (Tensor or numpy.ndarray): ``[N, 3]`` vertex positions.
        face (Tensor or numpy.ndarray): ``[F, 3]`` or PyG's ``[3, F]`` triangles.
        cache_dir (str or Path, optional): Cache folder. (default:
            :func:`default_geodesic_cache_dir`)
        use_cache (bool): Read and write the cache. (default: :obj:`True`)
        progress (bool): Progress bar while computing. (default: :obj:`True`)
        mmap (bool): Memory-map the cached file read-only instead of loading
            it. (default: :obj:`False`)
        clamp_to_chord (bool): See :func:`heat_geodesic_matrix`.
            (default: :obj:`True`)

    Attributes:
        matrix (numpy.ndarray): ``[N, N]`` float32, symmetric, zero diagonal.
        area (float): Total surface area.
        sqrt_area (float): :math:`\sqrt{\text{area}}`.
        diameter (float): Largest geodesic distance.
        cache_path (Path or None): The cache file used.
    """

    def __init__(self, pos: ArrayLike, face: ArrayLike, cache_dir: Optional[PathLike] = None,
                 use_cache: bool = True, progress: bool = True, mmap: bool = False,
                 clamp_to_chord: bool = True):
        self.pos = as_numpy(pos, np.float64)
        self.face = face_rows(face)
        if self.pos.ndim != 2 or self.pos.shape[1] != 3:
            raise ValueError(f'pos must be [N, 3], got shape {list(self.pos.shape)}')
        num_nodes = self.pos.shape[0]
        self.cache_path = None
        if use_cache:
            folder = (Path(cache_dir).expanduser() if cache_dir is not None
                      else default_geodesic_cache_dir())
            name = self.mesh_hash(self.pos, self.face, f'clamp_to_chord={clamp_to_chord}')
            self.cache_path = folder / f'{name}.npy'
        matrix = self._read_cache(num_nodes, mmap) if self.cache_path is not None else None
        if matrix is None:
            matrix = heat_geodesic_matrix(self.pos, self.face, progress=progress,
                                          clamp_to_chord=clamp_to_chord)
            if self.cache_path is not None:
                self._write_cache(matrix)
        self.matrix = matrix
        p = self.pos[self.face]
        doubled = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        self.area = float(0.5 * doubled.sum())
        self.sqrt_area = float(np.sqrt(self.area))
        self.diameter = float(matrix.max())

    @staticmethod
    def mesh_hash(pos: np.ndarray, face: np.ndarray, options: str = '') -> str:
        """Hex digest of the method, ``options`` and the mesh (float64
        positions, int64 faces)."""
        digest = hashlib.sha256(f'{_METHOD};{options}'.encode())
        digest.update(np.ascontiguousarray(pos, dtype=np.float64).tobytes())
        digest.update(np.ascontiguousarray(face, dtype=np.int64).tobytes())
        return digest.hexdigest()[:32]

    @property
    def num_nodes(self) -> int:
        return self.matrix.shape[0]

    def __call__(self, source: ArrayLike, target: ArrayLike) -> np.ndarray:
        """Distances between paired vertex indices, elementwise."""
        return self.matrix[as_numpy(source, np.int64), as_numpy(target, np.int64)]

    def _read_cache(self, num_nodes: int, mmap: bool) -> Optional[np.ndarray]:
        from ..utils.files import read_cache_file

        def load(path: Path) -> np.ndarray:
            matrix = np.load(path, mmap_mode='r' if mmap else None, allow_pickle=False)
            if matrix.shape != (num_nodes, num_nodes) or matrix.dtype != np.float32:
                raise ValueError(f'expected float32 {[num_nodes] * 2}, found {matrix.dtype} '
                                 f'{list(matrix.shape)}')
            return matrix

        return read_cache_file(self.cache_path, load, 'geodesic distances')

    def _write_cache(self, matrix: np.ndarray) -> None:
        from ..utils.files import write_cache_file

        write_cache_file(self.cache_path,
                         lambda stream: np.save(stream, matrix, allow_pickle=False),
                         'geodesic distances')

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(num_nodes={self.num_nodes}, '
                f'diameter={self.diameter:.4g})')
