r"""SCAPE (Anguelov et al., SIGGRAPH 2005): one person in 71 poses, as
distributed with the Blended Intrinsic Maps benchmark."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Dict, List, Optional, Union

import numpy as np
import torch
from torch_geometric.data import Data

from torch_acs.datasets.base import CorrespondenceDataset, default_data_root
from torch_acs.io import read_mesh

PathLike = Union[str, os.PathLike]

NUM_POSES = 71
#: mesh051 of the public copy is another mesh without correspondence.
EXCLUDED = (51,)
USABLE = tuple(i for i in range(NUM_POSES) if i not in EXCLUDED)
REFERENCE = 0


class SCAPENotFoundError(FileNotFoundError):
    """The SCAPE meshes are not where they were looked for."""


def default_scape_root() -> Path:
    """``$TORCH_ACS_SCAPE`` if set; else, from a source checkout,
    ``<checkout>/../shared/data/SCAPE``; else (an installed package)
    :class:`SCAPENotFoundError` asking to set ``TORCH_ACS_SCAPE`` (the rule
    of :func:`~torch_acs.datasets.base.default_data_root`)."""
    return default_data_root('TORCH_ACS_SCAPE', 'SCAPE', SCAPENotFoundError)


def scape_name(index: int) -> str:
    """``'mesh007'`` for ``index=7``."""
    return f'mesh{index:03d}'


def scape_split(split_seed: int = 0, train_fraction: float = 0.7) -> Dict[str, List[int]]:
    """The random train/test split of the 70 usable meshes.

    The reference ``mesh000`` is always in train (as a test shape it would
    be matched onto itself); the other 69 are shuffled by
    ``numpy.random.default_rng(split_seed).permutation`` and the first
    ``round(train_fraction * 70) - 1`` of them join it in train, the rest
    form test.  Both lists are sorted.  For the defaults: 49 train, 21 test.
    """
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f'train_fraction must lie in (0, 1), got {train_fraction}')
    num_train = int(round(train_fraction * len(USABLE)))
    if not 1 <= num_train < len(USABLE):
        raise ValueError(f'train_fraction={train_fraction} leaves {num_train} of '
                         f'{len(USABLE)} meshes for training; both splits need some')
    others = np.array([i for i in USABLE if i != REFERENCE])
    order = np.random.default_rng(split_seed).permutation(len(others))
    train = sorted([REFERENCE] + others[order[:num_train - 1]].tolist())
    test = sorted(others[order[num_train - 1:]].tolist())
    return {'train': train, 'test': test}


class SCAPE(CorrespondenceDataset):
    r"""SCAPE (Anguelov, Srinivasan, Koller, Thrun, Rodgers, Davis, SIGGRAPH
    2005): one person in 71 poses, 12,500 vertices each, as in the Blended
    Intrinsic Maps distribution (``meshes/mesh000.off`` … ``mesh070.off``).

    ``mesh051`` is skipped (in that distribution it is a different mesh
    without correspondence; it may be absent, as in the shared copy), so 70
    meshes are usable.  Vertex :math:`i` of every mesh is the same body
    point, so the labels are the identity: ``y = arange(12500)``, indices of
    the :attr:`reference` ``mesh000``.  The triangulations differ between
    poses (local re-triangulations): each example keeps its own faces.

    Split (the paper's protocol, a random 70 % / 30 % split with a fixed
    seed), see :func:`scape_split`: ``mesh000`` always in train, the other
    69 shuffled by ``numpy.random.default_rng(split_seed)``.  For
    ``split_seed=0, train_fraction=0.7``: 49 train, and the 21 test meshes
    006, 008, 013, 014, 015, 030, 032, 034, 040, 041, 042, 046, 049, 050,
    053, 056, 058, 059, 061, 062, 069.

    Args:
        root (str or Path, optional): The ``SCAPE`` folder (holding
            ``meshes/``) or the ``meshes`` folder itself.
            (default: :func:`default_scape_root`)
        split (str): ``'train'``, ``'test'`` or ``'all'`` (the 70 meshes).
            (default: ``'train'``)
        split_seed (int): Seed of the split. (default: ``0``)
        train_fraction (float): Share of the 70 meshes in train.
            (default: ``0.7``)
        transform, pre_transform, pre_filter, force_reload, processed_dir,
        log: As for :class:`~torch_acs.datasets.FAUST`.
    """

    kind = 'scape'

    def __init__(self, root: Optional[PathLike] = None, split: str = 'train',
                 split_seed: int = 0, train_fraction: float = 0.7,
                 transform: Optional[Callable] = None, pre_transform: Optional[Callable] = None,
                 pre_filter: Optional[Callable] = None, force_reload: bool = False,
                 processed_dir: Optional[PathLike] = None, log: bool = True):
        if split not in ('train', 'test', 'all'):
            raise ValueError(f"split must be 'train', 'test' or 'all', got {split!r}")
        self.split = split
        self.split_seed = int(split_seed)
        self.train_fraction = float(train_fraction)
        splits = scape_split(self.split_seed, self.train_fraction)
        self.mesh_indices = list(USABLE) if split == 'all' else splits[split]
        self.folder = self.find(default_scape_root() if root is None else root)
        self.location = self.folder
        super().__init__(transform, pre_transform, pre_filter, force_reload, processed_dir, log)

    @staticmethod
    def find(root: PathLike) -> Path:
        """The folder holding ``mesh000.off``: ``root/meshes`` or ``root``."""
        root = Path(root).expanduser()
        for folder in (root / 'meshes', root):
            if (folder / f'{scape_name(REFERENCE)}.off').is_file():
                return folder
        raise SCAPENotFoundError(
            f"SCAPE not found at '{root}' (looked for meshes/mesh000.off and mesh000.off). "
            f"Use the SCAPE meshes of the Blended Intrinsic Maps benchmark (research use); pass "
            f"their folder as `root` or set the TORCH_ACS_SCAPE environment variable.")

    def _settings(self) -> List[str]:
        return [f'split_seed={self.split_seed}', f'train_fraction={self.train_fraction!r}',
                'labels: identity']

    def _items(self) -> List[int]:
        return self.mesh_indices

    def _read(self, index: int) -> Data:
        path = self.folder / f'{scape_name(index)}.off'
        if not path.is_file():
            raise SCAPENotFoundError(f"'{path}' is missing; the SCAPE data looks incomplete "
                                     f"(only mesh051 may be absent)")
        return read_mesh(path)

    def _example(self, index: int) -> Data:
        mesh = self._read(index)
        expected = self.num_classes
        if mesh.pos.size(0) != expected:
            raise ValueError(f"{self.folder / (scape_name(index) + '.off')}: "
                             f"{mesh.pos.size(0)} vertices, but mesh000 has {expected}; "
                             f"identity labels need equal vertex counts")
        return Data(pos=mesh.pos, face=mesh.face, y=torch.arange(expected), name=scape_name(index))

    def _load_reference(self) -> Data:
        mesh = self._read(REFERENCE)
        return Data(pos=mesh.pos, face=mesh.face, name=scape_name(REFERENCE))
