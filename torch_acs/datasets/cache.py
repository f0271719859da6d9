"""The datasets' processed-file format: collated Data stored with the key that
made it, checked reads, and the filter/transform loop of ``process``."""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Dict, Iterable, List, Optional, Tuple

import torch
from torch_geometric.data import Data
from tqdm.auto import tqdm

from torch_acs.utils.files import atomic_save, read_cache_file

CACHE_FORMAT = 'torch_acs-dataset-cache/1'


class CorruptCacheWarning(UserWarning):
    """A cache file could not be read back and is being rebuilt."""


def save_collated(path: Path, key: str, data_list: List[Data],
                  extra: Optional[Dict] = None) -> None:
    """Collate ``data_list`` and store it atomically together with ``key``."""
    from torch_geometric.data import InMemoryDataset
    data, slices = InMemoryDataset.collate(data_list)
    atomic_save({'format': CACHE_FORMAT, 'key': key, 'data': data.to_dict(),
                 'slices': slices, 'extra': extra or {}}, path)


def load_collated(path: Path, key: str) -> Optional[Tuple[Data, Optional[Dict], Dict]]:
    """Read back a file written by :func:`save_collated`.

    Returns ``(data, slices, extra)``, or :obj:`None` when the file is missing
    or was written for another key.  A file that exists but cannot be read (a
    truncated or otherwise corrupt cache) gives a :class:`CorruptCacheWarning`
    and returns :obj:`None`, so that the caller rebuilds it.
    """
    def load(file: Path) -> Optional[Tuple[Data, Optional[Dict], Dict]]:
        stored = torch.load(file, map_location='cpu', weights_only=True)
        if not isinstance(stored, dict) or stored.get('format') != CACHE_FORMAT:
            raise ValueError(f'not a {CACHE_FORMAT} file')
        if stored['key'] != key:
            return None
        return Data.from_dict(stored['data']), stored['slices'], stored.get('extra', {})

    return read_cache_file(Path(path), load, 'processed dataset', CorruptCacheWarning)


def prepare_examples(examples: Iterable[Data], pre_filter: Optional[Callable],
                     pre_transform: Optional[Callable], description: str,
                     total: Optional[int] = None, progress: Optional[bool] = True) -> List[Data]:
    """Run ``pre_filter`` then ``pre_transform`` over ``examples`` with a
    progress bar (``progress=None``: only on a terminal), keeping the order.

    Raises:
        RuntimeError: when nothing is left (no examples, or all filtered out).
    """
    data_list = []
    bar = tqdm(examples, desc=description, total=total, unit='shape', leave=False,
               disable=None if progress is None else not progress)
    for data in bar:
        if pre_filter is not None and not pre_filter(data):
            continue
        if pre_transform is not None:
            data = pre_transform(data)
        data_list.append(data)
    if not data_list:
        raise RuntimeError(f'{description}: no examples left (none given, or pre_filter '
                           f'rejected every one)')
    return data_list
