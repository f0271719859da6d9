"""Datasets of the experiments, by name, and the pre-processing of a run.

Every entry of :data:`DATASETS` loads one split of a dataset, pre-processed
by a given transform, together with its reference mesh (whose vertices are
the classes).  A new dataset plugs in with one :func:`register_dataset` call::

    def load_mine(cfg, split, pre_transform, root):
        ds = MyDataset(root or "data/mine", split, pre_transform=pre_transform)
        return [ds[i] for i in range(len(ds))], ds.reference, {"root": str(ds.root)}

    register_dataset(DatasetSpec("mine", load_mine, "my meshes"))

Each shape is a :class:`~torch_geometric.data.Data` with ``y`` (the reference
vertex of every vertex, ``-1`` where unknown) and what the run's
pre-transform adds (:func:`pre_transform_for`): for the extra training
variants of ``cfg.scan_views``, a simulated partial scan; optionally an isotropic remesh
(``cfg.remesh``; the original labels kept in ``orig_y`` and the map back in
``orig_index`` / ``orig_bary``), then
:func:`torch_acs.transforms.shared_pre_transform`, then the spectral input
features if ``cfg.input`` asks for them.  :func:`load_data` sets ``x`` and
applies the train/test limits; the test split may come from another dataset
with the same reference (``cfg.test_dataset``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

import torch
from torch_geometric.data import Data
from torch_geometric.transforms import BaseTransform, Compose

from .config import INPUTS, RunConfig, input_tokens

__all__ = ["ExperimentData", "DatasetSpec", "DATASETS", "register_dataset", "get_dataset",
           "load_data", "with_input", "pre_transform_for", "remesh_cache_dir", "spectral_features",
           "input_channels",
           "KeepOriginalLabels"]

Loader = Callable[[RunConfig, str, Callable, Optional[str]], Tuple[List[Data], Data, Dict[str, Any]]]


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
    """A registered dataset: ``loader(cfg, split, pre_transform, root) -> (shapes,
    reference, info)`` for ``split`` in ``("train", "test")``; ``root`` is the
    location given on the command line or :obj:`None` (the dataset's default)."""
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
    """The :class:`DatasetSpec` called ``name``, or a :class:`ValueError` listing the choices."""
    try:
        return DATASETS[name]
    except KeyError:
        raise ValueError(f"unknown dataset {name!r}; choose one of {', '.join(DATASETS)}") from None


class KeepOriginalLabels(BaseTransform):
    """Copies ``data.y`` to ``data.orig_y`` (before a remesh replaces ``y``)."""

    def forward(self, data: Data) -> Data:
        if getattr(data, "y", None) is not None:
            data.orig_y = data.y.clone()
        return data


#: Added to a training variant's remesh seed to seed its simulated scans.
SCAN_SEED_OFFSET = 10 ** 6


def pre_transform_for(cfg: RunConfig, split: str = "test", variant: int = 0,
                      scan_views: int = 0, remesh_cache: Optional[Path] = None) -> Callable:
    """The run's pre-transform of one split: ``[scan] -> [remesh] ->
    shared_pre_transform -> [spectral features]``.  Training variant ``v >= 1``
    remeshes with a jittered target edge length (seeded by ``(cfg.seed, v)``);
    variant 0 and the test split use the deterministic remesh.  ``scan_views >
    0`` first replaces each shape by a simulated partial scan from that many
    views (:class:`~torch_acs.transforms.scan.SimulatedScan`, seeded by
    :data:`SCAN_SEED_OFFSET` plus the remesh's seed).  ``remesh_cache``: the
    remesher's cache folder (:class:`~torch_acs.transforms.remesh.RemeshTransform`'s
    ``cache_dir``; :func:`load_data` passes :func:`remesh_cache_dir`)."""
    from torch_acs.transforms import shared_pre_transform

    steps: List[Callable] = []
    if scan_views:
        from torch_acs.transforms.scan import SimulatedScan

        # a stream of its own: with the remesh's seed, turn and edge length would correlate
        steps.append(SimulatedScan(scan_views, max_hole_perimeter=cfg.hole_limit(),
                                   seed=SCAN_SEED_OFFSET + 1000 * cfg.seed + variant))
    if cfg.remesh:
        from torch_acs.transforms.remesh import RemeshTransform

        jitter = cfg.remesh_jitter if variant else 0.0
        steps += [KeepOriginalLabels(),
                  RemeshTransform(num_vertices=cfg.remesh, length_jitter=jitter,
                                  seed=(1000 * cfg.seed + variant) if variant else None,
                                  keep_map=split == "test", on_failure="keep",
                                  cache_dir=remesh_cache)]
    steps.append(shared_pre_transform(alpha=cfg.alpha, num_angles=cfg.num_angles,
                                      curvature_smoothing=cfg.curvature_smoothing,
                                      directions=cfg.directions))
    spectral = spectral_features(cfg.input)
    if spectral is not None:
        steps.append(spectral)
    return steps[0] if len(steps) == 1 else Compose(steps)


class _Features(BaseTransform):
    """``data.x`` = the concatenation, in the order of the ``input`` value's
    tokens, of SHOT (:class:`~torch_acs.transforms.SHOTTransform`) and the
    spectral features (:class:`~torch_acs.transforms.SpectralFeatures`)."""

    def __init__(self, tokens):
        from torch_acs.transforms import SHOTTransform, SpectralFeatures

        self.tokens = tuple(tokens)
        self.shot = SHOTTransform()
        spectral = tuple("xyz" if t == "nxyz" else t for t in self.tokens if t != "shot")
        # one SpectralFeatures for all spectral tokens: one eigen-decomposition per mesh
        self.spectral = SpectralFeatures(features=spectral) if spectral else None
        self.widths = [352 if t == "shot" else SpectralFeatures(features=(
            "xyz" if t == "nxyz" else t,)).num_features for t in self.tokens]
        self.num_features = sum(self.widths)

    def forward(self, data: Data) -> Data:
        mesh = Data(pos=data.pos, face=data.face)
        shot = self.shot(mesh.clone()).x
        spectral = iter(self.spectral(mesh).x.split(
            [w for t, w in zip(self.tokens, self.widths) if t != "shot"], dim=1)
            if self.spectral is not None else ())
        data.x = torch.cat([shot if t == "shot" else next(spectral) for t in self.tokens], dim=1)
        return data

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(tokens={self.tokens}, {self.shot!r}, {self.spectral!r})"


def spectral_features(kind: str):
    """The feature transform of an ``input`` value (SHOT and/or spectral), or None."""
    tokens = input_tokens(kind)
    if tokens[0] in INPUTS:
        return None
    if "shot" not in tokens:
        from torch_acs.transforms.features import SpectralFeatures

        return SpectralFeatures(features=tuple("xyz" if t == "nxyz" else t for t in tokens))
    return _Features(tokens)


def with_input(data: Data, kind: str) -> Data:
    """A copy of ``data`` whose ``x`` is the run's vertex input: ``"const"``
    (the pre-transform's ones, or ones), ``"xyz"`` (centred coordinates), or
    spectral features (already in ``x`` from the pre-transform)."""
    data = data.clone()
    tokens = input_tokens(kind)
    if tokens == ("xyz",):
        data.x = data.pos - data.pos.mean(dim=0, keepdim=True)
    elif tokens == ("const",):
        if getattr(data, "x", None) is None or data.x.size(-1) != 1:
            data.x = torch.ones(data.num_nodes, 1)
    elif getattr(data, "x", None) is None or data.x.size(-1) != input_channels(kind):
        raise ValueError(f"input {kind!r}: the shapes carry no such features (was the "
                         f"dataset pre-processed with another pre-transform?)")
    return data


def input_channels(kind: str) -> int:
    """Number of input features of an ``input`` value."""
    tokens = input_tokens(kind)
    if tokens[0] in INPUTS:
        return {"const": 1, "xyz": 3}[tokens[0]]
    return spectral_features(kind).num_features


def load_data(cfg: RunConfig) -> ExperimentData:
    """Load (pre-processing and caching on first use) the run's shapes."""
    train_spec = get_dataset(cfg.dataset)
    test_spec = get_dataset(cfg.test_dataset or cfg.dataset)
    train: List[Data] = []
    variants = [(v, 0) for v in range(cfg.remesh_variants if cfg.remesh else 1)]
    variants += [(len(variants) + i, views) for i, views in enumerate(cfg.scan_view_counts())]
    remesh_cache = remesh_cache_dir(cfg) if cfg.remesh else None
    for variant, views in variants:
        shapes, reference, info = train_spec.loader(
            cfg, "train", pre_transform_for(cfg, "train", variant, views, remesh_cache),
            cfg.root)
        train += shapes[:cfg.train_limit] if cfg.train_limit else shapes
    test_root = cfg.test_root if cfg.test_dataset else (cfg.test_root or cfg.root)
    test, test_reference, test_info = test_spec.loader(
        cfg, "test", pre_transform_for(cfg, remesh_cache=remesh_cache), test_root)
    if test_reference.num_nodes != reference.num_nodes or not torch.allclose(
            test_reference.pos.float(), reference.pos.float(), atol=1e-5):
        raise ValueError(f"the test dataset {test_spec.name!r} has another reference mesh than "
                         f"{train_spec.name!r}: their labels do not name the same vertices")
    train = [with_input(d, cfg.input) for d in train]
    test = [with_input(d, cfg.input) for d in test]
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
    if cfg.test_dataset:
        info["test"] = {"name": test_spec.name, **test_info}
    return ExperimentData(train, test, reference, info)


def _cache(cfg: RunConfig, sub: str) -> Optional[Path]:
    return Path(cfg.cache).expanduser() / sub if cfg.cache else None


def remesh_cache_dir(cfg: RunConfig) -> Optional[Path]:
    """Where a run caches its remeshes: ``<cfg.cache>/remesh``, else
    ``<cache root>/remesh`` (:func:`~torch_acs.utils.files.default_cache_root`);
    None (no cache) where that folder cannot be written. Runs that differ only
    in model or input features share the remeshes of their meshes."""
    from torch_acs.utils.files import default_cache_root, is_writable_location

    path = _cache(cfg, "remesh") or default_cache_root() / "remesh"
    return path if is_writable_location(path) else None


def _load_faust(cfg: RunConfig, split: str, pre, root):
    from torch_acs.datasets.faust import FAUST, default_faust_root, load_faust_mesh

    root = Path(root).expanduser() if root else default_faust_root()
    kwargs = dict(pre_transform=pre, log=cfg.progress, force_reload=cfg.reprocess)
    if cfg.cache:
        kwargs["processed_dir"] = _cache(cfg, "faust")
    ds = FAUST(root, split, **kwargs)
    info = {"root": str(ds.source.location), "processed": str(ds.processed_path),
            "reference": "tr_reg_000"}
    return [ds[i] for i in range(len(ds))], load_faust_mesh(0, root), info


def _load_synthetic(cfg: RunConfig, split: str, pre, root):
    from torch_acs.datasets.synthetic import SyntheticCorrespondence

    ds = SyntheticCorrespondence(split=split, num_train=cfg.synthetic_train,
                                 num_test=cfg.synthetic_test,
                                 num_vertices=cfg.synthetic_vertices, seed=cfg.synthetic_seed,
                                 pre_transform=pre, root=_cache(cfg, "synthetic"),
                                 force_reload=cfg.reprocess)
    info = {"num_vertices": cfg.synthetic_vertices, "synthetic_seed": cfg.synthetic_seed,
            "reference": "template"}
    return [ds[i] for i in range(len(ds))], ds.template, info


register_dataset(DatasetSpec("faust", _load_faust,
                             "MPI-FAUST registrations, 80 train / 20 test, tr_reg_000 reference"))
register_dataset(DatasetSpec("synthetic", _load_synthetic,
                             "generated articulated shapes (no download)"))


def _processed(cfg: RunConfig, name: str) -> Dict[str, Any]:
    return {"processed_dir": _cache(cfg, name)} if cfg.cache else {}


def _load_faust_r(cfg: RunConfig, split: str, pre, root):
    from torch_acs.datasets import FAUSTRemeshed

    ds = FAUSTRemeshed(root, split, faust_root=cfg.reference, pre_transform=pre,
                       log=cfg.progress, force_reload=cfg.reprocess, **_processed(cfg, "faust_r"))
    return ([ds[i] for i in range(len(ds))], ds.reference,
            {"root": str(ds.location), "reference": "tr_reg_000 (FAUST template)"})


def _load_scape(cfg: RunConfig, split: str, pre, root):
    from torch_acs.datasets import SCAPE

    ds = SCAPE(root, split, pre_transform=pre, log=cfg.progress, force_reload=cfg.reprocess,
               **_processed(cfg, "scape"))
    return ([ds[i] for i in range(len(ds))], ds.reference,
            {"root": str(ds.location), "reference": "mesh000", "split_seed": 0,
             "train_fraction": 0.7})


def _load_folder(cfg: RunConfig, split: str, pre, root):
    from torch_acs.datasets import MeshCorrespondenceFolder

    if not root or not cfg.reference:
        raise ValueError("dataset 'folder' needs --root (the mesh folder) and --reference "
                         "(the reference mesh file)")
    ds = MeshCorrespondenceFolder(root, cfg.reference, split=split, pre_transform=pre,
                                  log=cfg.progress, force_reload=cfg.reprocess,
                                  **_processed(cfg, "folder"))
    return ([ds[i] for i in range(len(ds))], ds.reference,
            {"root": str(root), "reference": str(cfg.reference)})


register_dataset(DatasetSpec("faust_r", _load_faust_r,
                             "FAUST remeshed independently (~5k vertices each), 80 / 20, "
                             "labels to the FAUST template"))
register_dataset(DatasetSpec("scape", _load_scape,
                             "SCAPE, 70 poses, random 70/30 split (seed 0), mesh000 reference"))
register_dataset(DatasetSpec("folder", _load_folder,
                             "your meshes: a folder with label files and a reference mesh"))
