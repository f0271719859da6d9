"""A correspondence dataset from a folder of your own mesh and label files."""
from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch_geometric.data import Data

from torch_acs.datasets.base import UNLABELLED, CorrespondenceDataset
from torch_acs.io import MESH_EXTENSIONS, read_mesh
from torch_acs.io.common import split_lines, strip_bom
from torch_acs.utils.files import fingerprint

PathLike = Union[str, os.PathLike]
Splits = Union[PathLike, Mapping[str, Sequence[str]], Callable[[str], Optional[str]]]

LABEL_SUFFIXES = ('.labels.npy', '.labels.txt')
MISSING_LABELS = ('error', 'identity')
#: The arguments of :func:`~torch_acs.io.read_mesh` a folder dataset passes on: how
#: polygons become triangles and what happens to degenerate faces (vertices, and so
#: labels, stay as in the file either way).
READ_OPTIONS = frozenset({'polygons', 'degenerate', 'dtype'})
#: A label in a text label file: ASCII digits with an optional sign, nothing else
#: (no ``_`` separators, no other scripts' digits, which Python's ``int`` accepts).
LABEL_TOKEN = re.compile(r'[+-]?[0-9]+')
INT64 = np.iinfo(np.int64)


def read_labels(path: PathLike) -> np.ndarray:
    """A label file as int64 ``[N]``: ``.npy`` holding a 1-D integer array,
    or UTF-8 text with whitespace-separated integers (one per line, ``#``
    comments).  A text label is ASCII digits ``0-9`` with an optional ``+`` or
    ``-`` sign; any other token (``1.0``, ``1_0``, ``²``, digits of other
    scripts) is a :class:`ValueError` naming the file, the line and the token."""
    path = Path(path)
    if path.name.endswith('.npy'):
        return _read_npy_labels(path)
    labels = []
    # split as bytes at line feeds and carriage returns only (str.splitlines
    # would also break a comment at U+2028 and the like, making labels of its rest)
    for number, raw in enumerate(split_lines(strip_bom(path.read_bytes())), start=1):
        line = raw.split(b'#', 1)[0].decode('utf-8', errors='replace')
        labels.extend(_parse_label(path, number, token) for token in line.split())
    return np.array(labels, dtype=np.int64)


def _read_npy_labels(path: Path) -> np.ndarray:
    """A ``.npy`` file holding a 1-D integer array, as int64."""
    try:
        labels = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as error:
        raise ValueError(f'{path}: not a readable .npy array ({error})') from None
    if labels.ndim != 1 or not (np.issubdtype(labels.dtype, np.integer)):
        raise ValueError(f'{path}: labels must be a 1-D integer array, got {labels.dtype} '
                         f'{list(labels.shape)}')
    return labels.astype(np.int64)


def _parse_label(path: Path, line: int, token: str) -> int:
    """One text label: ``[+-]?[0-9]+`` in ASCII, within int64."""
    if not LABEL_TOKEN.fullmatch(token):
        raise ValueError(f'{path}, line {line}: labels must be integers (ASCII digits 0-9, '
                         f'optional sign), found {token[:20]!r}')
    value = int(token)
    if not INT64.min <= value <= INT64.max:
        raise ValueError(f'{path}, line {line}: label {token[:20]} is out of range')
    return value


def _reference_data(reference: Data) -> Data:
    """``reference``'s ``pos`` (float32 ``[N, 3]``) and ``face`` (long ``[3, F]``,
    indices in ``[0, N)``) and name, checked."""
    usage = 'reference must be a mesh file or a Data with pos [N, 3] and face [3, F]'
    pos, face = getattr(reference, 'pos', None), getattr(reference, 'face', None)
    if not isinstance(pos, torch.Tensor) or pos.dim() != 2 or pos.size(1) != 3:
        shape = list(pos.shape) if isinstance(pos, torch.Tensor) else type(pos).__name__
        raise ValueError(f'{usage}: its pos is {shape}')
    if face is None:
        raise ValueError(f'{usage}: the Data has no face (the geodesic metrics need the '
                         f'triangles)')
    if (not isinstance(face, torch.Tensor) or face.dim() != 2 or face.size(0) != 3
            or face.size(1) == 0 or face.is_floating_point() or face.is_complex()):
        shape = (f'{face.dtype} {list(face.shape)}' if isinstance(face, torch.Tensor)
                 else type(face).__name__)
        raise ValueError(f'{usage}: its face is {shape}, not integer indices [3, F], F > 0'
                         + (' (transpose it)' if isinstance(face, torch.Tensor)
                            and face.dim() == 2 and face.size(1) == 3 else ''))
    if int(face.min()) < 0 or int(face.max()) >= pos.size(0):
        raise ValueError(f'{usage}: its face indices lie in [{int(face.min())}, '
                         f'{int(face.max())}], not [0, {pos.size(0)})')
    return Data(pos=pos.detach().to(torch.float32), face=face.detach().long(),
                name=getattr(reference, 'name', None) or 'reference')


def _split_entries(entries, split: str, where: str) -> Iterable:
    """The names split ``split`` lists: a list, tuple or other collection of them,
    not a string (whose letters would be taken for names) nor a mapping."""
    if isinstance(entries, (str, bytes, Mapping)) or not isinstance(entries, Iterable):
        raise TypeError(f'{where}: split {split!r} must be a list of mesh names, got a '
                        f'{type(entries).__name__} ({str(entries)[:40]!r})'
                        + (f'; write [{entries!r}] for one mesh'
                           if isinstance(entries, str) else ''))
    return entries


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
    ``<stem>.labels.txt`` (whitespace-separated integers written with ASCII
    digits and an optional sign, one per line recommended, ``#`` comments):
    entry :math:`i` is the 0-based index of the reference vertex that vertex
    :math:`i` of the mesh (in file order) corresponds to, or ``-1`` for none.
    The count must equal the mesh's vertex count, every value lie in
    ``[-1, num_classes)`` and at least one vertex be labelled (a shape whose
    labels are all ``-1`` can be neither trained on nor scored), otherwise a
    :class:`ValueError` names the file.  A mesh without a label file is an
    error, unless ``missing_labels='identity'``: then it gets
    ``y = arange(N)``, allowed only when ``N`` equals the reference's vertex
    count (meshes sharing the reference's vertex order, as in FAUST or SCAPE).

    Splits: ``split=None`` takes every mesh.  Otherwise ``splits`` says
    which meshes belong to ``split``: a mapping ``{split: [names]}``, the
    path of a JSON file holding one, or a callable ``name -> split name``
    (or :obj:`None` to leave the mesh out); by default ``root/splits.json``.
    Each split is a list (or tuple, set) of names, never one string.
    Names are stems (a file name with its mesh extension is accepted too);
    a listed name without a mesh file is an error.

    Args:
        root (str or Path): The folder.
        reference (str, Path or Data): The reference mesh: a file for
            :func:`~torch_acs.io.read_mesh`, or a
            :class:`~torch_geometric.data.Data` with ``pos`` ``[N, 3]`` and
            integer ``face`` ``[3, F]`` (indices into ``pos``; the geodesic
            metrics need the triangles).
        split (str, optional): Which split to load, see above.
        splits (mapping, path or callable, optional): See above.
        missing_labels (str): ``'error'`` or ``'identity'``. (default: ``'error'``)
        read_options (dict, optional): Keyword arguments of
            :func:`~torch_acs.io.read_mesh` for every mesh file and a reference
            file, e.g. ``{'polygons': 'fan'}`` for polygons of more than four
            sides, ``{'degenerate': 'drop'}`` or ``{'dtype': torch.float64}``
            for scans far from the origin; part of the cache key.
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
            return _reference_data(reference)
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
        for entry in _split_entries(table[split], split, where):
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
        if not (y != UNLABELLED).any():
            raise ValueError(f'{path}: no labelled vertex (all {y.size} labels are -1'
                             + (f' in {label_path.name}' if label_path is not None else '')
                             + f'): the shape can be neither trained on nor scored; label '
                             f'its vertices or leave {name!r} out of the split')
        return Data(pos=mesh.pos, face=mesh.face, y=torch.from_numpy(y), name=name)
