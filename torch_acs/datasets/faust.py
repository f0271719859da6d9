"""The MPI-FAUST registrations as a correspondence dataset."""
from __future__ import annotations

import os
import tempfile
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, List, Optional, Tuple, Union

import numpy as np
import torch
from torch_geometric.data import Data

from torch_acs.datasets.base import CorrespondenceDataset, default_data_root
from torch_acs.utils.files import default_cache_root, is_writable_location, key_digest
from torch_acs.io.ply import read_ply

PathLike = Union[str, os.PathLike]

FAUST_URL = 'https://faust.is.tue.mpg.de/'
NUM_MESHES = 100
SPLITS = {'train': range(0, 80), 'test': range(80, 100)}
_MEMBER = 'training/registrations/tr_reg_{:03d}.ply'


class FAUSTNotFoundError(FileNotFoundError):
    """The MPI-FAUST data is not where it was looked for."""


def default_faust_root() -> Path:
    """Where FAUST is looked for by default.

    The environment variable ``TORCH_ACS_FAUST`` if set; else, when
    :mod:`torch_acs` is imported from a source checkout (the folder holding
    the package has ``setup.py`` or ``pyproject.toml``),
    ``<checkout>/../shared/data/MPI-FAUST``; else (an installed package)
    :class:`FAUSTNotFoundError`, asking to set ``TORCH_ACS_FAUST``.  See
    :func:`~torch_acs.datasets.base.default_data_root`.
    """
    return default_data_root('TORCH_ACS_FAUST', 'MPI-FAUST', FAUSTNotFoundError,
                             hint=f' MPI-FAUST.zip needs a free registration at {FAUST_URL}.')


def mesh_name(index: int) -> str:
    """``'tr_reg_007'`` for ``index=7``."""
    return f'tr_reg_{index:03d}'


class FAUSTSource:
    """Reads the registrations ``tr_reg_000..099.ply`` from any accepted layout.

    ``root`` may be the extracted ``MPI-FAUST`` folder (holding
    ``training/registrations``), a folder containing it, an ``MPI-FAUST.zip``
    archive, or a folder containing that archive.
    """

    def __init__(self, root: PathLike):
        self.requested = Path(root).expanduser()
        self.folder: Optional[Path] = None
        self.archive: Optional[Path] = None
        root = self.requested
        if root.is_file() and zipfile.is_zipfile(root):
            self.archive = root
        elif (root / 'training' / 'registrations').is_dir():
            self.folder = root
        elif (root / 'MPI-FAUST' / 'training' / 'registrations').is_dir():
            self.folder = root / 'MPI-FAUST'
        elif (root / 'MPI-FAUST.zip').is_file():
            self.archive = root / 'MPI-FAUST.zip'
        else:
            raise FAUSTNotFoundError(
                f"MPI-FAUST not found at '{root}' (looked for training/registrations/, "
                f"MPI-FAUST/training/registrations/ and MPI-FAUST.zip). FAUST needs a free "
                f"registration: download MPI-FAUST.zip from {FAUST_URL} (research use only), "
                f"then pass its path or the extracted folder as `root`, or set the "
                f"TORCH_ACS_FAUST environment variable.")
        self.location = (self.archive or self.folder).resolve()
        self._members = self._index_archive() if self.archive is not None else None

    def _index_archive(self) -> dict:
        with zipfile.ZipFile(self.archive) as archive:
            names = archive.namelist()
        members = {}
        for index in range(NUM_MESHES):
            suffix = _MEMBER.format(index)
            for name in names:
                if name == suffix or name.endswith('/' + suffix):
                    members[index] = name
                    break
        return members

    def default_processed_dir(self) -> Path:
        """``<folder>/processed`` or ``<archive dir>/<archive stem>_processed``
        when that is writable, else a folder under :func:`default_cache_root`
        named after a digest of the source's location."""
        if self.archive is not None:
            beside = self.archive.parent / f'{self.archive.stem}_processed'
        else:
            beside = self.folder / 'processed'
        if is_writable_location(beside):
            return beside
        return default_cache_root() / 'faust' / key_digest(str(self.location))

    def _missing(self, index: int) -> FAUSTNotFoundError:
        where = self.archive if self.archive is not None else self.folder
        return FAUSTNotFoundError(
            f"'{_MEMBER.format(index)}' is missing from '{where}'; the MPI-FAUST data looks "
            f"incomplete. Get the full MPI-FAUST.zip from {FAUST_URL}.")

    @contextmanager
    def open(self) -> Iterator[Callable[[int], Tuple[np.ndarray, np.ndarray]]]:
        """Context giving ``read(index) -> (pos [N, 3] float64, face [F, 3] int64)``
        (an archive is opened once for all reads)."""
        if self.archive is None:
            def read(index: int):
                path = self.folder / _MEMBER.format(index)
                if not path.is_file():
                    raise self._missing(index)
                return read_ply(path)
            yield read
            return
        with zipfile.ZipFile(self.archive) as archive, tempfile.TemporaryDirectory() as tmp:
            def read(index: int):
                if index not in self._members:
                    raise self._missing(index)
                # `read_ply` reads from a path, so unpack one member at a time.
                path = Path(tmp) / f'{mesh_name(index)}.ply'
                path.write_bytes(archive.read(self._members[index]))
                try:
                    return read_ply(path)
                finally:
                    path.unlink()
            yield read


def _to_data(index: int, pos: np.ndarray, face: np.ndarray) -> Data:
    return Data(pos=torch.from_numpy(pos).to(torch.float32),
                face=torch.from_numpy(np.ascontiguousarray(face.T)).to(torch.long),
                y=torch.arange(pos.shape[0], dtype=torch.long),
                name=mesh_name(index))


def load_faust_mesh(index: int, root: Optional[PathLike] = None) -> Data:
    """Read one registration ``tr_reg_{index:03d}`` without any caching.

    Args:
        index (int): Mesh number in ``0..99``; ``0`` is the reference shape of
            the correspondence benchmark.
        root (str or Path, optional): Any layout accepted by :class:`FAUST`.
            (default: :func:`default_faust_root`)

    Returns:
        :class:`~torch_geometric.data.Data` with ``pos [6890, 3]`` float32,
        ``face [3, 13776]`` int64, ``y = arange(6890)`` and ``name``.
    """
    if not 0 <= index < NUM_MESHES:
        raise IndexError(f'FAUST mesh index must be in 0..{NUM_MESHES - 1}, got {index}')
    source = FAUSTSource(default_faust_root() if root is None else root)
    with source.open() as read:
        return _to_data(index, *read(index))


class FAUST(CorrespondenceDataset):
    r"""The MPI-FAUST registrations (Bogo et al., CVPR 2014) for dense shape
    correspondence: 100 meshes of 10 people in 10 poses, all with the same
    6890-vertex connectivity, so vertex :math:`i` of every mesh corresponds to
    vertex :math:`i` of the reference ``tr_reg_000``.

    Each example holds ``pos [6890, 3]`` (float32, metres), ``face [3, 13776]``
    (int64), ``y = arange(6890)`` (the index of the corresponding vertex on
    ``tr_reg_000``; *not* PyG's per-person class label) and ``name``
    (``'tr_reg_042'``).  Split: meshes 000–079 train, 080–099 test.

    The data needs a (free) registration at https://faust.is.tue.mpg.de/ and is
    never downloaded.  ``root`` may be the extracted ``MPI-FAUST`` folder, its
    parent, ``MPI-FAUST.zip`` (read with :mod:`zipfile`, not extracted), or the
    folder holding the zip.

    :attr:`reference` is ``tr_reg_000`` (``Data(pos, face, name)``, read on
    first use) and :attr:`num_classes` its vertex count, 6890.

    Processed cache (shared with the other datasets, see
    :class:`~torch_acs.datasets.base.CorrespondenceDataset`): one file per
    split and pre-processing, named
    ``{split}_{digest}.pt`` in :obj:`processed_dir`, where the digest covers
    the source location, the split, and :func:`~torch_acs.utils.files.fingerprint`
    of :obj:`pre_transform` and :obj:`pre_filter` (their class *and
    attributes*).  A different pre-processing therefore always re-processes
    (PyG's default only warns) and never reuses another's cache; earlier
    caches are kept so switching back is free.  Files are written atomically
    (temporary file, then :func:`os.replace`), so an interrupted run leaves
    no partial cache; a cache file that cannot be read back is reported with a
    :class:`~torch_acs.datasets.cache.CorruptCacheWarning` and re-processed.
    An archive is opened once per processing run, not once per mesh.

    Args:
        root (str or Path, optional): Location of the data, see above.
            (default: :func:`default_faust_root`)
        split (str): ``'train'`` or ``'test'``. (default: ``'train'``)
        transform (callable, optional): Applied on every access.
        pre_transform (callable, optional): Applied once before caching.
        pre_filter (callable, optional): Keeps a mesh when it returns
            :obj:`True`; applied before caching.
        force_reload (bool): Re-process even if a matching cache exists.
        processed_dir (str or Path, optional): Where the cache goes. The
            default is ``<MPI-FAUST>/processed`` (or
            ``<zip dir>/MPI-FAUST_processed`` for an archive) when that can be
            written, else ``~/.cache/torch_acs/faust/<digest of the data
            location>`` (the base honours ``$TORCH_ACS_CACHE`` and
            ``$XDG_CACHE_HOME``).  A read-only data folder is never written to.
        log (bool): Show a progress bar while processing. (default: :obj:`True`)
    """

    kind = 'faust'
    cache_name = 'FAUST'  # the key of existing caches, also for subclasses
    title = 'FAUST'

    def __init__(self, root: Optional[PathLike] = None, split: str = 'train',
                 transform: Optional[Callable] = None, pre_transform: Optional[Callable] = None,
                 pre_filter: Optional[Callable] = None, force_reload: bool = False,
                 processed_dir: Optional[PathLike] = None, log: bool = True):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
        self.split = split
        self.source = FAUSTSource(default_faust_root() if root is None else root)
        self.location = self.source.location
        self._read: Optional[Callable[[int], Tuple[np.ndarray, np.ndarray]]] = None
        super().__init__(transform, pre_transform, pre_filter, force_reload, processed_dir, log)

    @property
    def raw_file_names(self) -> List[str]:
        return [_MEMBER.format(i) for i in SPLITS[self.split]]

    def _settings(self) -> List[str]:
        return []

    def _items(self) -> List[int]:
        return list(SPLITS[self.split])

    def _default_processed_dir(self) -> Path:
        return self.source.default_processed_dir()

    @contextmanager
    def _reading(self) -> Iterator[None]:
        with self.source.open() as read:
            self._read = read
            try:
                yield
            finally:
                self._read = None

    def _example(self, index: int) -> Data:
        if self._read is not None:
            return _to_data(index, *self._read(index))
        with self.source.open() as read:
            return _to_data(index, *read(index))

    def _load_reference(self) -> Data:
        template = self._example(0)
        return Data(pos=template.pos, face=template.face, name=template.name)
