"""What the file-backed correspondence datasets (FAUST, FAUST_r, SCAPE, a
folder) share: a reference mesh, per-vertex labels into it, the processed
cache, and the rule for default data locations."""
from __future__ import annotations

import os
from contextlib import nullcontext
from pathlib import Path
from typing import Callable, ContextManager, List, Optional, Sequence, Type, Union

from torch_geometric.data import Data, InMemoryDataset

from torch_acs.datasets.cache import load_collated, prepare_examples, save_collated
from torch_acs.utils.files import (default_cache_root, fingerprint, is_writable_location,
                                   key_digest)

PathLike = Union[str, os.PathLike]

#: The label of a vertex that corresponds to no vertex of the reference.
UNLABELLED = -1


def source_checkout() -> Optional[Path]:
    """The repository folder when :mod:`torch_acs` is imported from a source
    checkout (the folder holding the package contains ``setup.py`` or
    ``pyproject.toml``), else :obj:`None` (an installed package, e.g. in
    ``site-packages``)."""
    import torch_acs
    repository = Path(torch_acs.__file__).resolve().parents[1]
    if any((repository / marker).is_file() for marker in ('setup.py', 'pyproject.toml')):
        return repository
    return None


def default_data_root(variable: str, folder: str,
                      error: Type[FileNotFoundError] = FileNotFoundError,
                      hint: str = '') -> Path:
    """Where a dataset is looked for by default:

    1. ``$<variable>`` if set (``~`` expanded);
    2. else, when :mod:`torch_acs` is imported from a source checkout (see
       :func:`source_checkout`), ``<checkout>/../shared/data/<folder>``;
    3. else (an installed package) there is no default: ``error`` is raised,
       naming the environment variable to set (and ending with ``hint``).
    """
    if os.environ.get(variable):
        return Path(os.environ[variable]).expanduser()
    repository = source_checkout()
    if repository is not None:
        return repository.parent / 'shared' / 'data' / folder
    raise error(f"No default location for {folder}: torch_acs is not imported from a source "
                f"checkout, so there is no shared/data folder beside it. Set the {variable} "
                f"environment variable to the data's path, or pass `root`.{hint}")


class CorrespondenceDataset(InMemoryDataset):
    r"""Base of :class:`FAUST`, :class:`FAUSTRemeshed`, :class:`SCAPE` and
    :class:`MeshCorrespondenceFolder`: meshes with their own connectivity,
    each vertex labelled with the index of its corresponding vertex on a
    :attr:`reference` mesh (``-1``: no correspondence).

    Every example has ``pos [N, 3]`` float32, ``face [3, F]`` int64,
    ``y [N]`` int64 in ``[-1, num_classes)`` and ``name`` (str).

    Processed cache: one file ``{split}_{digest}.pt`` per split and
    pre-processing, the digest covering ``'<cache_name>/1'`` (the class name
    unless :attr:`cache_name` is set), the data location, the split, the
    subclass's own settings and
    :func:`~torch_acs.utils.files.fingerprint` of ``pre_transform`` and
    ``pre_filter``; atomic writes; a corrupt file is rebuilt with a
    :class:`~torch_acs.datasets.CorruptCacheWarning`.  The default folder is
    ``<data>/processed`` when writable, else
    ``<cache root>/<kind>/<digest of the data location>``
    (:func:`~torch_acs.utils.files.default_cache_root`).

    Subclasses set :attr:`location`, :attr:`split` and :attr:`kind` before
    calling ``__init__`` here, and define :meth:`_items`, :meth:`_example`,
    :meth:`_settings` and :meth:`_load_reference`; they may override
    :meth:`_default_processed_dir` and :meth:`_reading`.
    """

    kind = 'meshes'  # names the cache sub-folder and the progress bar
    #: First line of the cache key (``None``: the class name); fixed by a
    #: class whose existing caches must survive subclassing or renaming.
    cache_name: Optional[str] = None
    #: Name in the progress bar (``None``: :attr:`kind`).
    title: Optional[str] = None

    def __init__(self, transform: Optional[Callable] = None,
                 pre_transform: Optional[Callable] = None, pre_filter: Optional[Callable] = None,
                 force_reload: bool = False, processed_dir: Optional[PathLike] = None,
                 log: bool = True):
        self.location = Path(self.location).resolve()
        self._processed_dir = (Path(processed_dir).expanduser() if processed_dir is not None
                               else self._default_processed_dir())
        self._reference: Optional[Data] = None
        # `process`/`download` are not overridden, so PyG's own caching stays unused.
        super().__init__(str(self.location), transform, pre_transform, pre_filter, log=log,
                         force_reload=force_reload)
        self._load_or_process()

    # -- to be defined by subclasses -------------------------------------------------
    def _items(self) -> Sequence:
        """What :meth:`_example` is called with, one per example, in order."""
        raise NotImplementedError

    def _example(self, item) -> Data:
        raise NotImplementedError

    def _settings(self) -> List[str]:
        """Everything besides location, split and pre-processing that changes
        the processed examples (goes into the cache key)."""
        raise NotImplementedError

    def _load_reference(self) -> Data:
        raise NotImplementedError

    def _default_processed_dir(self) -> Path:
        """``<location>/processed`` when writable, else
        ``<cache root>/<kind>/<digest of the location>``."""
        beside = self.location / 'processed'
        if is_writable_location(beside):
            return beside
        return default_cache_root() / self.kind / key_digest(str(self.location))

    def _reading(self) -> ContextManager:
        """Context around all :meth:`_example` calls of one processing run
        (e.g. to open an archive once); nothing by default."""
        return nullcontext()

    # -- shared ---------------------------------------------------------------------
    @property
    def reference(self) -> Data:
        """The mesh the labels index: ``Data(pos, face, name)``, read on first
        use (``pre_transform`` is not applied to it)."""
        if self._reference is None:
            self._reference = self._load_reference()
        return self._reference

    @property
    def num_classes(self) -> int:
        """The number of reference vertices (labels lie in ``[-1, num_classes)``)."""
        return int(self.reference.pos.size(0))

    @property
    def raw_dir(self) -> str:
        return str(self.location)

    @property
    def processed_dir(self) -> str:
        return str(self._processed_dir)

    @property
    def raw_file_names(self) -> List[str]:
        return []

    @property
    def cache_key(self) -> str:
        """The key of the processed file, computed once (when loading)."""
        if getattr(self, '_cache_key', None) is None:
            name = self.cache_name or type(self).__name__
            self._cache_key = '\n'.join([f'{name}/1', str(self.location),
                                          self.split, *self._settings(),
                                          fingerprint(self.pre_transform),
                                          fingerprint(self.pre_filter)])
        return self._cache_key

    @property
    def processed_file_names(self) -> List[str]:
        return [f'{self.split}_{key_digest(self.cache_key)}.pt']

    @property
    def processed_path(self) -> Path:
        return self._processed_dir / self.processed_file_names[0]

    @property
    def names(self) -> List[str]:
        """Mesh names of the examples, in order (respecting subsets)."""
        return [self._names[i] for i in self.indices()]

    def _load_or_process(self) -> None:
        key = self.cache_key
        loaded = None if self.force_reload else load_collated(self.processed_path, key)
        if loaded is None:
            items = self._items()
            with self._reading():
                data_list = prepare_examples((self._example(item) for item in items),
                                             self.pre_filter, self.pre_transform,
                                             f'Processing {self.title or self.kind} {self.split}',
                                             total=len(items), progress=self.log)
            save_collated(self.processed_path, key, data_list,
                          extra={'names': [d.name for d in data_list]})
            loaded = load_collated(self.processed_path, key)
            if loaded is None:
                raise RuntimeError(f'Could not read back the cache just written to '
                                   f'{self.processed_path}')
        self.data, self.slices, extra = loaded
        self._names = extra.get('names', [])
        self._data_list = None

    def __repr__(self) -> str:
        return f'{self.__class__.__name__}({len(self)}, split={self.split!r})'

