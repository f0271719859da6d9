r"""FAUST remeshed ("FAUST_r", Ren et al., SIGGRAPH Asia 2018): the 100 FAUST
registrations, each remeshed on its own to about 5,000 vertices, labelled
with vertices of the FAUST template."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, List, Optional, Tuple, Union

import numpy as np
import torch
from torch_geometric.data import Data

from torch_acs.datasets.base import UNLABELLED, CorrespondenceDataset, default_data_root
from torch_acs.datasets.faust import (FAUSTNotFoundError, default_faust_root, load_faust_mesh,
                                      mesh_name)
from torch_acs.io import read_mesh

PathLike = Union[str, os.PathLike]

SPLITS = {'train': range(0, 80), 'test': range(80, 100), 'all': range(0, 100)}
#: Vertices of the FAUST template (``tr_reg_000``), the labels' range.
TEMPLATE_VERTICES = 6890


class FAUSTRemeshedNotFoundError(FileNotFoundError):
    """The FAUST_r data is not where it was looked for."""


def default_faust_remeshed_root() -> Path:
    """``$TORCH_ACS_FAUST_R`` if set; else, from a source checkout,
    ``<checkout>/../shared/data/FAUST_r``; else (an installed package)
    :class:`FAUSTRemeshedNotFoundError` asking to set ``TORCH_ACS_FAUST_R``
    (the rule of :func:`~torch_acs.datasets.base.default_data_root`)."""
    return default_data_root('TORCH_ACS_FAUST_R', 'FAUST_r', FAUSTRemeshedNotFoundError)


def read_index_file(path: PathLike, count: Optional[int] = None) -> np.ndarray:
    """The integers of a text file with one per line (``.vts``), as int64."""
    try:
        values = np.loadtxt(path, dtype=np.int64, ndmin=1, comments='#')
    except ValueError as error:
        raise ValueError(f'{path}: expected one integer per line ({error})') from None
    if values.ndim != 1:
        raise ValueError(f'{path}: expected one integer per line, got rows of {values.shape[1]}')
    if count is not None and values.size != count:
        raise ValueError(f'{path}: {values.size} lines, expected {count}')
    return values


def labels_from_samples(num_vertices: int, sample_vertex: np.ndarray,
                        sample_label: np.ndarray) -> np.ndarray:
    """Per-vertex labels ``[num_vertices]`` from samples: sample ``i`` sits on
    vertex ``sample_vertex[i]`` and has label ``sample_label[i]`` (both
    0-based).  A vertex carrying several samples takes the label of the
    first of them (lowest ``i``); a vertex carrying none gets ``-1``."""
    sample_vertex = np.asarray(sample_vertex, dtype=np.int64)
    if sample_vertex.size and (sample_vertex.min() < 0 or sample_vertex.max() >= num_vertices):
        raise IndexError(f'sample vertices must lie in [0, {num_vertices})')
    vertices, first = np.unique(sample_vertex, return_index=True)
    y = np.full(num_vertices, UNLABELLED, dtype=np.int64)
    y[vertices] = np.asarray(sample_label, dtype=np.int64)[first]
    return y


class FAUSTRemeshed(CorrespondenceDataset):
    r"""FAUST remeshed ("FAUST_r" / "F_r", from Ren, Poulenard, Wonka,
    Ovsjanikov, "Continuous and Orientation-preserving Correspondences via
    Functional Maps", SIGGRAPH Asia 2018): the 100 MPI-FAUST registrations,
    each remeshed independently (4,996–5,004 vertices, its own faces), so a
    network cannot rely on shared connectivity.

    Each example has ``pos [N, 3]`` (float32, the files' units), ``face
    [3, F]``, ``name`` (``'tr_reg_042'``), and

    * ``y [N]`` (int64): the FAUST template vertex (vertex of ``tr_reg_000``,
      the :attr:`reference`; :attr:`num_classes` = 6890) that the vertex
      corresponds to, ``-1`` if none;
    * ``y_sym [N]``: the same for the left-right symmetric map (``.sym.vts``),
      for symmetry-aware errors.

    Labels come from ``vtx_5k/corres``: sample ``i`` (5,000 of them) is
    template vertex ``sampleID[i]`` and remeshed vertex ``tr_reg_XXX.vts[i]``
    (both 1-based in the files).  Where several samples land on one remeshed
    vertex, the vertex takes the template vertex of the *first* of them
    (lowest line number in the ``.vts`` file); remeshed vertices with no
    sample are unlabelled (``-1``).  On the real files that leaves 1,427–1,808
    of the ~5,000 vertices of each shape unlabelled (1,540 on average, about
    31 %), and 1,080–1,231 vertices carry several samples.  The symmetric
    map covers fewer vertices (its samples gather more): ``y_sym`` leaves
    2,406–2,660 (about 50 %) unlabelled.  Metrics such as
    :func:`~torch_acs.metrics.princeton_curve` skip ``-1``; a loss must too
    (e.g. ``cross_entropy(..., ignore_index=-1)``).

    Coordinates: FAUST_r is *not* in the registrations' frame.  Every shape
    is scaled uniformly (by 0.45–0.63, so that its height, the y extent, is
    0.995–0.999) and translated, with the same axes (the best similarity fit
    of the labelled vertices leaves a rotation within 1.4e-3 of the
    identity).  After fitting scale and translation per shape, a labelled
    remeshed vertex lies a median 6.2–7.7 mm (registration units, metres;
    99th percentile at most 2.2 cm, worst 2.9 cm, the FAUST edge being
    1.7 cm) from its template vertex on the same shape's registration.

    Splits: ``'train'`` = shapes 000–079, ``'test'`` = 080–099, ``'all'``.

    Args:
        root (str or Path, optional): The ``FAUST_r`` folder (holding
            ``vtx_5k/``) or its ``vtx_5k`` folder.
            (default: :func:`default_faust_remeshed_root`)
        split (str): ``'train'``, ``'test'`` or ``'all'``. (default: ``'train'``)
        faust_root (str or Path, optional): MPI-FAUST, read for
            :attr:`reference` only (on first use).
            (default: :func:`~torch_acs.datasets.default_faust_root`)
        transform, pre_transform, pre_filter, force_reload, processed_dir,
        log: As for :class:`~torch_acs.datasets.FAUST` (see
            :class:`~torch_acs.datasets.base.CorrespondenceDataset` for the
            cache).
    """

    kind = 'faust_r'

    def __init__(self, root: Optional[PathLike] = None, split: str = 'train',
                 faust_root: Optional[PathLike] = None, transform: Optional[Callable] = None,
                 pre_transform: Optional[Callable] = None, pre_filter: Optional[Callable] = None,
                 force_reload: bool = False, processed_dir: Optional[PathLike] = None,
                 log: bool = True):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
        self.split = split
        self.folder = self.find(default_faust_remeshed_root() if root is None else root)
        self.location = self.folder
        if faust_root is not None:
            self.faust_root: Optional[Path] = Path(faust_root)
        else:
            try:
                self.faust_root = default_faust_root()
            except FAUSTNotFoundError:  # no default: reported when `reference` is read
                self.faust_root = None
        super().__init__(transform, pre_transform, pre_filter, force_reload, processed_dir, log)

    @staticmethod
    def find(root: PathLike) -> Path:
        """The ``vtx_5k`` folder under (or at) ``root``."""
        root = Path(root).expanduser()
        for folder in (root / 'vtx_5k', root):
            if (folder / 'corres' / 'sampleID.vts').is_file():
                return folder
        raise FAUSTRemeshedNotFoundError(
            f"FAUST_r not found at '{root}' (looked for vtx_5k/corres/sampleID.vts and "
            f"corres/sampleID.vts). It is the remeshed FAUST of Ren et al. (SIGGRAPH Asia "
            f"2018), under the FAUST licence; pass its folder as `root` or set the "
            f"TORCH_ACS_FAUST_R environment variable.")

    def _settings(self) -> List[str]:
        return ['labels: first sample per vertex']

    def _items(self) -> List[int]:
        return list(SPLITS[self.split])

    @property
    def sample_ids(self) -> np.ndarray:
        """``[5000]`` 0-based template vertex of each sample (``sampleID.vts`` - 1)."""
        if getattr(self, '_sample_ids', None) is None:
            path = self.folder / 'corres' / 'sampleID.vts'
            ids = read_index_file(path) - 1
            if ids.size == 0 or ids.min() < 0 or ids.max() >= TEMPLATE_VERTICES:
                raise ValueError(f'{path}: indices must lie in 1..{TEMPLATE_VERTICES}')
            self._sample_ids = ids
        return self._sample_ids

    def samples(self, index: int) -> Tuple[np.ndarray, np.ndarray]:
        """``(vts, sym_vts)``: 0-based remeshed vertex of each sample of shape
        ``index`` for the direct and the symmetric map."""
        name = mesh_name(index)
        count = len(self.sample_ids)
        return tuple(read_index_file(self.folder / 'corres' / f'{name}{suffix}', count) - 1
                     for suffix in ('.vts', '.sym.vts'))

    def _example(self, index: int) -> Data:
        name = mesh_name(index)
        path = self.folder / f'{name}.off'
        if not path.is_file():
            raise FAUSTRemeshedNotFoundError(f"'{path}' is missing; the FAUST_r data looks "
                                             f"incomplete")
        mesh = read_mesh(path)
        num_vertices = mesh.pos.size(0)
        labels = []
        for vts, suffix in zip(self.samples(index), ('.vts', '.sym.vts')):
            if vts.min() < 0 or vts.max() >= num_vertices:
                raise ValueError(f"{self.folder / 'corres' / (name + suffix)}: vertex indices "
                                 f"outside 1..{num_vertices} (the vertices of {path.name})")
            labels.append(torch.from_numpy(labels_from_samples(num_vertices, vts,
                                                               self.sample_ids)))
        return Data(pos=mesh.pos, face=mesh.face, y=labels[0], y_sym=labels[1], name=name)

    def _load_reference(self) -> Data:
        template = load_faust_mesh(0, self.faust_root)
        return Data(pos=template.pos, face=template.face, name=template.name)

    @property
    def num_classes(self) -> int:
        """6890, the vertices of the FAUST template (known without reading it)."""
        return TEMPLATE_VERTICES
