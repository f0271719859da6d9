"""Datasets of the experiments, by name.

Every entry of :data:`DATASETS` turns a :class:`~torch_acs.experiment.RunConfig`
into :class:`ExperimentData`: lists of pre-processed train and test shapes,
the reference mesh whose vertices are the classes, and a description.  A new
dataset plugs in with one :func:`register_dataset` call::

    def load_mine(cfg, pre_transform):
        train = MyDataset(cfg.root, "train", pre_transform=pre_transform)
        test = MyDataset(cfg.root, "test", pre_transform=pre_transform)
        return list(train), list(test), train.reference, {"root": cfg.root}

    register_dataset(DatasetSpec("mine", load_mine, "my meshes"))

Each shape is a :class:`~torch_geometric.data.Data` with ``y`` (the reference
vertex of every vertex) and whatever the shared pre-transform
(:func:`torch_acs.transforms.shared_pre_transform`) adds; :func:`load_data`
then sets ``x`` from ``cfg.input`` and applies the train/test limits.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

import torch
from torch_geometric.data import Data

from .config import RunConfig

__all__ = ["ExperimentData", "DatasetSpec", "DATASETS", "register_dataset", "get_dataset",
           "load_data", "with_input", "pre_transform_for"]

Loader = Callable[[RunConfig, Callable], Tuple[List[Data], List[Data], Data, Dict[str, Any]]]


@dataclass
class ExperimentData:
    """Pre-processed shapes of one run.

    Attributes:
        train, test (list of Data): The shapes, with ``x`` set.
        reference (Data): The mesh whose vertices are the classes (``pos``, ``face``).
        info (dict): Description stored in the result record.
    """
    train: List[Data]
    test: List[Data]
    reference: Data
    info: Dict[str, Any]

    @property
    def num_classes(self) -> int:
        return int(self.reference.num_nodes)


@dataclass(frozen=True)
class DatasetSpec:
    """A registered dataset: ``loader(cfg, pre_transform) -> (train, test, reference, info)``."""
    name: str
    loader: Loader
    description: str = ""


DATASETS: Dict[str, DatasetSpec] = {}


def register_dataset(spec: DatasetSpec, replace: bool = False) -> DatasetSpec:
    """Add ``spec`` to :data:`DATASETS` (an existing name needs ``replace=True``)."""
    if spec.name in DATASETS and not replace:
        raise ValueError(f"a dataset named {spec.name!r} is registered already")
    DATASETS[spec.name] = spec
    return spec


def get_dataset(name: str) -> DatasetSpec:
    try:
        return DATASETS[name]
    except KeyError:
        raise ValueError(f"unknown dataset {name!r}; choose one of {', '.join(DATASETS)}") from None


def pre_transform_for(cfg: RunConfig) -> Callable:
    """The shared pre-transform with the run's operator settings."""
    from torch_acs.transforms import shared_pre_transform

    return shared_pre_transform(alpha=cfg.alpha, num_angles=cfg.num_angles,
                                curvature_smoothing=cfg.curvature_smoothing,
                                directions=cfg.directions)


def with_input(data: Data, kind: str) -> Data:
    """A copy of ``data`` whose ``x`` is the run's vertex input: ``"const"``
    (the pre-transform's ones, or ones), ``"xyz"`` (centred coordinates)."""
    data = data.clone()
    if kind == "xyz":
        data.x = data.pos - data.pos.mean(dim=0, keepdim=True)
    elif kind == "const":
        if getattr(data, "x", None) is None:
            data.x = torch.ones(data.num_nodes, 1)
    else:
        raise ValueError(f"unknown input {kind!r}")
    return data


def input_channels(kind: str) -> int:
    return {"const": 1, "xyz": 3}[kind]


def load_data(cfg: RunConfig) -> ExperimentData:
    """Load (pre-processing and caching on first use) the run's shapes."""
    train, test, reference, info = get_dataset(cfg.dataset).loader(cfg, pre_transform_for(cfg))
    train = [with_input(d, cfg.input) for d in train]
    test = [with_input(d, cfg.input) for d in test]
    if cfg.train_limit:
        train = train[:cfg.train_limit]
    if cfg.test_limit:
        test = test[:cfg.test_limit]
    for split, items in (("train", train), ("test", test)):
        if not items:
            raise ValueError(f"the {split} split of {cfg.dataset!r} is empty")
        for i, d in enumerate(items):
            if getattr(d, "name", None) is None:
                d.name = f"{split}_{i:03d}"
    info = {"name": cfg.dataset, **info, "num_train": len(train), "num_test": len(test),
            "num_nodes": int(reference.num_nodes)}
    return ExperimentData(train, test, reference, info)


def _cache(cfg: RunConfig, sub: str) -> Optional[Path]:
    return Path(cfg.cache).expanduser() / sub if cfg.cache else None


def _load_faust(cfg: RunConfig, pre):
    from torch_acs.datasets.faust import FAUST, default_faust_root, load_faust_mesh

    root = Path(cfg.root).expanduser() if cfg.root else default_faust_root()
    kwargs = dict(pre_transform=pre, log=cfg.progress, force_reload=cfg.reprocess)
    if cfg.cache:
        kwargs["processed_dir"] = _cache(cfg, "faust")
    train = FAUST(root, "train", **kwargs)
    test = FAUST(root, "test", **kwargs)
    info = {"root": str(train.source.location), "processed": str(train.processed_path),
            "reference": "tr_reg_000"}
    return ([train[i] for i in range(len(train))], [test[i] for i in range(len(test))],
            load_faust_mesh(0, root), info)


def _load_synthetic(cfg: RunConfig, pre):
    from torch_acs.datasets.synthetic import SyntheticCorrespondence

    kwargs = dict(num_train=cfg.synthetic_train, num_test=cfg.synthetic_test,
                  num_vertices=cfg.synthetic_vertices, seed=cfg.synthetic_seed,
                  pre_transform=pre, root=_cache(cfg, "synthetic"), force_reload=cfg.reprocess)
    train = SyntheticCorrespondence(split="train", **kwargs)
    test = SyntheticCorrespondence(split="test", **kwargs)
    info = {"num_vertices": cfg.synthetic_vertices, "synthetic_seed": cfg.synthetic_seed,
            "reference": "template"}
    return ([train[i] for i in range(len(train))], [test[i] for i in range(len(test))],
            train.template, info)


register_dataset(DatasetSpec("faust", _load_faust,
                             "MPI-FAUST registrations, 80 train / 20 test, tr_reg_000 reference"))
register_dataset(DatasetSpec("synthetic", _load_synthetic,
                             "generated articulated shapes (no download)"))
