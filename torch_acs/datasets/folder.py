"""A correspondence dataset from a folder of your own mesh and label files."""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch_geometric.data import Data

from torch_acs.datasets.base import UNLABELLED, CorrespondenceDataset
from torch_acs.io import MESH_EXTENSIONS, read_mesh
from torch_acs.utils.files import fingerprint

PathLike = Union[str, os.PathLike]
Splits = Union[PathLike, Mapping[str, Sequence[str]], Callable[[str], Optional[str]]]

LABEL_SUFFIXES = ('.labels.npy', '.labels.txt')
MISSING_LABELS = ('error', 'identity')
#: The arguments of :func:`~torch_acs.io.read_mesh` a folder dataset passes on: how
#: polygons become triangles and what happens to degenerate faces (vertices, and so
#: labels, stay as in the file either way).
READ_OPTIONS = frozenset({'polygons', 'degenerate'})


def read_labels(path: PathLike) -> np.ndarray:
    """A label file as int64 ``[N]``: ``.npy`` holding a 1-D integer array,
    or text with whitespace-separated integers (one per line, ``#`` comments)."""
    path = Path(path)
    if path.name.endswith('.npy'):
        try:
            labels = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as error:
            raise ValueError(f'{path}: not a readable .npy array ({error})') from None
        if labels.ndim != 1 or not (np.issubdtype(labels.dtype, np.integer)):
            raise ValueError(f'{path}: labels must be a 1-D integer array, got {labels.dtype} '
                             f'{list(labels.shape)}')
        return labels.astype(np.int64)
    words = []
    for line in path.read_text(encoding='utf-8-sig', errors='replace').splitlines():
        words.extend(line.split('#', 1)[0].split())
    try:
        return np.array([int(w) for w in words], dtype=np.int64)
    except ValueError:
        bad = next(w for w in words if not w.lstrip('+-').isdigit())
        raise ValueError(f'{path}: labels must be integers, found {bad[:20]!r}') from None


def _file_digest(path: Path) -> str:
    digest = hashlib.sha1()
    with open(path, 'rb') as stream:
        for block in iter(lambda: stream.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()


class MeshCorrespondenceFolder(CorrespondenceDataset):
    r"""A folder of meshes, each with per-vertex labels into a reference mesh.

    Layout of ``root`` (only its top level is read)::

        root/
            shape_a.off          # any format read_mesh reads: .off .obj .ply
            shape_a.labels.npy   # or shape_a.labels.txt
            shape_b.ply
            shape_b.labels.txt
            splits.json          # optional: {"train": ["shape_a"], "test": ["shape_b"]}

    Every mesh file in ``root`` is an example, named by its stem
    (``shape_a``), in name order; the reference file itself is one too when
    it lies in ``root``.  Two mesh files with one stem are an error.

    Labels: ``<stem>.labels.npy`` (a 1-D integer array) or
    ``<stem>.labels.txt`` (whitespace-separated integers, one per line
    recommended, ``#`` comments): entry :math:`i` is the 0-based index of the
    reference vertex that vertex :math:`i` of the mesh (in file order)
    corresponds to, or ``-1`` for none.  The count must equal the mesh's
    vertex count and every value lie in ``[-1, num_classes)``, otherwise a
    :class:`ValueError` names the file.  A mesh without a label file is an
    error, unless ``missing_labels='identity'``: then it gets
    ``y = arange(N)``, allowed only when ``N`` equals the reference's vertex
    count (meshes sharing the reference's vertex order, as in FAUST or SCAPE).

    Splits: ``split=None`` takes every mesh.  Otherwise ``splits`` says
    which meshes belong to ``split``: a mapping ``{split: [names]}``, the
    path of a JSON file holding one, or a callable ``name -> split name``
    (or :obj:`None` to leave the mesh out); by default ``root/splits.json``.
    Names are stems (a file name with its mesh extension is accepted too);
    a listed name without a mesh file is an error.

    Args:
        root (str or Path): The folder.
        reference (str, Path or Data): The reference mesh: a file for
            :func:`~torch_acs.io.read_mesh`, or a
            :class:`~torch_geometric.data.Data` with ``pos`` (and ``face``).
        split (str, optional): Which split to load, see above.
        splits (mapping, path or callable, optional): See above.
        missing_labels (str): ``'error'`` or ``'identity'``. (default: ``'error'``)
        read_options (dict, optional): Keyword arguments of
            :func:`~torch_acs.io.read_mesh` for every mesh file and a reference
            file, e.g. ``{'polygons': 'fan'}`` for polygons of more than four
            sides or ``{'degenerate': 'drop'}``; part of the cache key.
        transform, pre_transform, pre_filter, force_reload, processed_dir,
        log: As for :class:`~torch_acs.datasets.FAUST`.  The cache key also
            covers the reference geometry and a digest of the contents of
            every mesh and label file read (so edited files are
            re-processed; each load reads them once to check).
    """

    kind = 'mesh_folder'

    def __init__(self, root: PathLike, reference: Union[PathLike, Data],
                 split: Optional[str] = None, splits: Optional[Splits] = None,
                 missing_labels: str = 'error', read_options: Optional[Mapping] = None,
                 transform: Optional[Callable] = None,
                 pre_transform: Optional[Callable] = None, pre_filter: Optional[Callable] = None,
                 force_reload: bool = False, processed_dir: Optional[PathLike] = None,
                 log: bool = True):
        if missing_labels not in MISSING_LABELS:
            raise ValueError(f'missing_labels must be one of {MISSING_LABELS}, '
                             f'got {missing_labels!r}')
        self.folder = Path(root).expanduser()
        if not self.folder.is_dir():
            raise FileNotFoundError(f"'{self.folder}' is not a folder")
        self.location = self.folder
        self.split = 'all' if split is None else str(split)
        self.missing_labels = missing_labels
        self.read_options = dict(read_options or {})
        unknown = sorted(set(self.read_options) - READ_OPTIONS)
        if unknown:
            raise ValueError(f'read_options: unknown read_mesh arguments {unknown} (known: '
                             f'{sorted(READ_OPTIONS)})')
        reference_data = self._reference_from(reference, self.read_options)
        self.meshes = self._select(self._mesh_files(), split, splits)
        if not self.meshes:
            raise RuntimeError(f"no meshes in '{self.folder}'"
                               + (f" for split {split!r}" if split is not None else '')
                               + f" (mesh files end in {', '.join(MESH_EXTENSIONS)})")
        self._pending_reference = reference_data
        super().__init__(transform, pre_transform, pre_filter, force_reload, processed_dir, log)

    # -- files ------------------------------------------------------------------------
    @staticmethod
    def _reference_from(reference: Union[PathLike, Data], read_options: Mapping) -> Data:
        if isinstance(reference, Data):
            pos = getattr(reference, 'pos', None)
            if not isinstance(pos, torch.Tensor) or pos.dim() != 2 or pos.size(1) != 3:
                raise ValueError('reference must be a mesh file or a Data with pos [N, 3]')
            out = Data(pos=pos.detach().to(torch.float32),
                       name=getattr(reference, 'name', None) or 'reference')
            if getattr(reference, 'face', None) is not None:
                out.face = reference.face.detach().long()
            return out
        path = Path(reference).expanduser()
        mesh = read_mesh(path, **read_options)
        return Data(pos=mesh.pos, face=mesh.face, name=path.stem)

    def _mesh_files(self) -> Dict[str, Path]:
        files: Dict[str, Path] = {}
        for path in sorted(self.folder.iterdir()):
            if not path.is_file() or path.suffix.lower() not in MESH_EXTENSIONS:
                continue
            if path.stem in files:
                raise ValueError(f"'{self.folder}': two mesh files named {path.stem!r} "
                                 f"({files[path.stem].name}, {path.name}); keep one")
            files[path.stem] = path
        return files

    def _select(self, files: Dict[str, Path], split: Optional[str],
                splits: Optional[Splits]) -> List[Tuple[str, Path]]:
        if split is None:
            return list(files.items())
        if callable(splits):
            return [(name, path) for name, path in files.items() if splits(name) == split]
        source = splits if splits is not None else self.folder / 'splits.json'
        if isinstance(source, Mapping):
            table, where = source, 'splits'
        else:
            source = Path(source)
            if not source.is_file():
                raise FileNotFoundError(f"split={split!r} needs split lists: '{source}' does "
                                        f"not exist (pass splits= a mapping, a JSON file or a "
                                        f"callable)")
            try:
                table = json.loads(source.read_text())
            except json.JSONDecodeError as error:
                raise ValueError(f'{source}: not valid JSON ({error})') from None
            where = str(source)
        if not isinstance(table, Mapping) or split not in table:
            known = sorted(table) if isinstance(table, Mapping) else []
            raise ValueError(f'{where}: no split {split!r} (has {known})')
        chosen = []
        for entry in table[split]:
            name = str(entry)
            stem = Path(name).stem if Path(name).suffix.lower() in MESH_EXTENSIONS else name
            if stem not in files:
                raise ValueError(f"{where}: split {split!r} lists {name!r}, which has no mesh "
                                 f"file in '{self.folder}'")
            chosen.append(stem)
        return [(name, files[name]) for name in sorted(set(chosen))]

    def label_file(self, name: str) -> Optional[Path]:
        """The label file of mesh ``name``, or :obj:`None`."""
        found = [self.folder / (name + s) for s in LABEL_SUFFIXES
                 if (self.folder / (name + s)).is_file()]
        if len(found) > 1:
            raise ValueError(f"'{self.folder}': both {found[0].name} and {found[1].name} "
                             f"exist; keep one")
        return found[0] if found else None

    # -- CorrespondenceDataset --------------------------------------------------------
    def _load_reference(self) -> Data:
        return self._pending_reference

    def _settings(self) -> List[str]:
        reference = self.reference
        stamps = []
        for name, path in self.meshes:
            for file in (path, self.label_file(name)):
                if file is not None:
                    stamps.append(f'{file.name} {_file_digest(file)}')
        return [f'reference {fingerprint(reference.pos)} '
                f'{fingerprint(getattr(reference, "face", None))}',
                f'missing_labels={self.missing_labels}',
                *([f'read_options={sorted(self.read_options.items())}']
                  if self.read_options else []), *stamps]

    def _items(self) -> List[Tuple[str, Path]]:
        return self.meshes

    def _example(self, item: Tuple[str, Path]) -> Data:
        name, path = item
        mesh = read_mesh(path, **self.read_options)
        num_vertices, num_classes = mesh.pos.size(0), self.num_classes
        label_path = self.label_file(name)
        if label_path is None:
            if self.missing_labels == 'error':
                raise FileNotFoundError(
                    f"{path}: no label file ({name}.labels.npy or {name}.labels.txt); pass "
                    f"missing_labels='identity' if its vertices are in the reference's order")
            if num_vertices != num_classes:
                raise ValueError(f'{path}: no label file, and identity labels need the '
                                 f"reference's vertex count ({num_classes}), not {num_vertices}")
            y = np.arange(num_vertices, dtype=np.int64)
        else:
            y = read_labels(label_path)
            if y.size != num_vertices:
                raise ValueError(f'{label_path}: {y.size} labels for the {num_vertices} '
                                 f'vertices of {path.name}')
            bad = (y < UNLABELLED) | (y >= num_classes)
            if bad.any():
                first = int(np.flatnonzero(bad)[0])
                hint = ''
                if int(y[first]) == num_classes and not (y == 0).any():
                    hint = ' (no label is 0: do they count from 1? then subtract 1)'
                raise ValueError(f'{label_path}: label {int(y[first])} (vertex {first}) outside '
                                 f'[-1, {num_classes}), the reference having {num_classes} '
                                 f'vertices{hint}')
        return Data(pos=mesh.pos, face=mesh.face, y=torch.from_numpy(y), name=name)
