"""The configuration of one correspondence run.

A :class:`RunConfig` says everything a run computes (data, model, schedule,
evaluation) and how it is executed (threads, device, budgets).  Each field's
metadata ``resume`` states what a ``--resume`` may do with it:

* ``"free"`` -- execution only (where, how fast, how often it reports); may
  change on every resume;
* ``"grow"`` -- ``epochs``: a resume may lengthen (or shorten) the run;
* ``"decay"`` -- ``lr_decay_epoch``: may move while neither the stored nor the
  new value has decayed an epoch done or the next one
  (:func:`torch_acs.experiment.checkpoint.merge_resume`);
* ``"fixed"`` -- everything else: a resume that changes it is refused.

``None`` in ``lr``, ``lr_decay_epoch``, ``kernel_size``, ``out`` and
``threads`` means "the default": :meth:`RunConfig.resolved` fills them in (the
model's learning rate from :data:`torch_acs.models.MODELS`, decay after 60 %
of the epochs, ...); on a resume, unset values are taken from the checkpoint.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterable, Mapping, Optional

from torch_acs.geometry.curvature import DIRECTIONS
from torch_acs.utils.machine import available_cores

__all__ = ["RunConfig", "resume_policy", "available_cores", "INPUTS", "SPECTRAL_INPUTS",
           "input_tokens"]

#: Vertex inputs.  ``const``: the paper's constant 1; ``xyz``: coordinates
#: centred at their mean (metres); or a ``+``-joined list of ``nxyz``
#: (coordinates centred at the area centroid, over sqrt(area)), ``hks`` and
#: ``wks`` (heat / wave kernel signatures,
#: :class:`torch_acs.transforms.SpectralFeatures`) and ``shot`` (352 SHOT values,
#: :class:`torch_acs.transforms.SHOTTransform`), e.g. ``hks+nxyz`` or ``shot``.
INPUTS = ("const", "xyz")
SPECTRAL_INPUTS = ("nxyz", "hks", "wks", "shot")


def input_tokens(value: str):
    """The parts of an ``input`` value; :class:`ValueError` for an unknown one."""
    if value in INPUTS:
        return (value,)
    tokens = tuple(value.split("+"))
    bad = [t for t in tokens if t not in SPECTRAL_INPUTS]
    if bad or len(set(tokens)) != len(tokens):
        raise ValueError(f"input must be one of {INPUTS} or a '+'-joined list of distinct "
                         f"{SPECTRAL_INPUTS} (got {value!r})")
    return tokens


def _f(default, help: str, resume: str = "fixed", **kw):
    return field(default=default, metadata={"help": help, "resume": resume, **kw})


@dataclass
class RunConfig:
    """One training run; field docs are the ``help`` of each ``metadata``."""
    # what is trained
    model: str = _f("acscnn", "registered model name (torch_acs.models.MODELS)")
    dataset: str = _f("faust", "registered dataset name (torch_acs.experiment.DATASETS)")
    input: str = _f("const", "vertex input: const, xyz, or a '+'-joined list of nxyz, hks, wks, "
                              "shot (e.g. hks+nxyz)")
    # schedule
    epochs: int = _f(100, "number of epochs", resume="grow")
    lr: Optional[float] = _f(None, "Adam learning rate (default: the model's, e.g. 0.01 for "
                                   "spline, 1e-3 otherwise)")
    lr_decay_epoch: Optional[int] = _f(None, "first epoch (1-based) at the decayed rate; 0: never "
                                             "(default: round(0.6 * epochs) + 1)", resume="decay")
    lr_gamma: float = _f(0.1, "learning-rate factor of the decay")
    weight_decay: float = _f(0.0, "Adam weight decay")
    seed: int = _f(0, "seed of initialisation, shuffling and dropout")
    init_weights: Optional[str] = _f(None, "start from the network weights of a file written by "
                                           "'python -m benchmarks export' (fine-tuning: same "
                                           "model, architecture, input and number of classes)")
    # data
    root: Optional[str] = _f(None, "dataset location (default: the dataset's own, e.g. "
                                   "$TORCH_ACS_FAUST)", resume="free")
    cache: Optional[str] = _f(None, "folder for processed datasets", resume="free")
    reprocess: bool = _f(False, "rebuild the processed dataset cache", resume="free")
    geodesic_cache: Optional[str] = _f(None, "folder for the reference geodesic matrix",
                                       resume="free")
    test_dataset: Optional[str] = _f(None, "registered dataset of the test shapes (default: "
                                           "--dataset); its reference must be the same")
    test_root: Optional[str] = _f(None, "location of the test dataset (default: its own)",
                                  resume="free")
    reference: Optional[str] = _f(None, "reference mesh file of datasets that need one "
                                        "(folder); FAUST_r: the MPI-FAUST root of its template",
                                  resume="free")
    remesh: int = _f(0, "remesh every shape isotropically to about this many vertices "
                        "before anything else (0: off; predictions are scored on the "
                        "original vertices)")
    remesh_variants: int = _f(1, "random remeshes of every training shape (augmentation; "
                                 "the first is the deterministic one)")
    remesh_jitter: float = _f(0.15, "relative jitter of the target edge length of the extra "
                                    "remesh variants")
    scan_views: str = _f("", "partial-scan augmentation: comma-separated view counts (e.g. "
                             "'1,2'); each adds one variant of every training shape, the part "
                             "that many views about the vertical axis record, holes closed as "
                             "the shipped model closes them, then remeshed if --remesh "
                             "(torch_acs.transforms.SimulatedScan)")
    scan_hole_limit: Optional[float] = _f(None, "partial-scan augmentation: holes whose rim is "
                                                "at most this many sqrt(area) long are closed, "
                                                "longer ones stay open (default: every hole; "
                                                "a model exported from the run repairs scans "
                                                "the same way)")
    train_limit: Optional[int] = _f(None, "use only the first N train shapes")
    test_limit: Optional[int] = _f(None, "use only the first N test shapes")
    synthetic_train: int = _f(40, "synthetic: train shapes")
    synthetic_test: int = _f(10, "synthetic: test shapes")
    synthetic_vertices: int = _f(1500, "synthetic: vertices per shape")
    synthetic_seed: int = _f(0, "synthetic: seed of the generated shapes")
    # operators (ALBOTransform of the shared pre-transform)
    num_angles: int = _f(8, "ALBO angles H")
    alpha: float = _f(10.0, "ALBO anisotropy")
    curvature_smoothing: int = _f(10, "1-ring smoothing passes of the curvature tensor")
    directions: str = _f("robust", "principal-direction rule", choices=DIRECTIONS)
    # architecture
    hidden: int = _f(64, "convolution width")
    layers: int = _f(6, "number of convolutions")
    head_hidden: int = _f(256, "hidden width of the head")
    dropout: float = _f(0.5, "dropout in the head")
    K: int = _f(16, "Chebyshev terms (acscnn, cheb)")
    kernel_size: Optional[int] = _f(None, "spline: B-spline kernel size; gmm: Gaussians "
                                          "(default: the model's, 5 / 10)")
    heads: int = _f(9, "feast: attention heads")
    spline_backend: str = _f("auto", "spline: layer implementation",
                             choices=("auto", "torch", "pyg"))
    # evaluation
    normalise: str = _f("sqrt_area", "geodesic error normalisation",
                        choices=("sqrt_area", "diameter"))
    eval_every: int = _f(1, "test accuracy at r=0 every N epochs (and after the last)",
                         resume="free")
    curve_every: int = _f(0, "full Princeton curve every N epochs (0: only at the end)",
                          resume="free")
    precision: str = _f("fp32", "arithmetic of training and evaluation: fp32, or bf16 "
                                "(torch.autocast to bfloat16: dense products and the head in "
                                "bfloat16, parameters, optimiser and loss in float32)",
                        choices=("fp32", "bf16"))
    # execution
    out: Optional[str] = _f(None, "run folder (default: runs/<model>_<dataset>_s<seed>)",
                            resume="free")
    device: str = _f("auto", "cpu, cuda, cuda:1, ... or auto", resume="free")
    threads: Optional[int] = _f(None, "torch threads (default: all usable cores)", resume="free")
    flush_denormal: Optional[str] = _f(None, "flush subnormal floats on the CPU (default: on for "
                                             "new runs, the checkpoint's on resume)",
                                       choices=("on", "off"))
    stop_after: Optional[int] = _f(None, "stop after N epochs in this invocation", resume="free")
    time_budget: Optional[float] = _f(None, "stop (resumably) before an epoch would end more "
                                            "than this many seconds after training started in "
                                            "this invocation", resume="free")
    progress: bool = _f(True, "progress bars", resume="free")

    # ------------------------------------------------------------------ defaults
    def resolved(self) -> "RunConfig":
        """A copy with every ``None`` default filled in (see the module docstring)."""
        from torch_acs.models import get_model

        spec = get_model(self.model)
        if self.epochs < 0:
            raise ValueError(f"epochs must be >= 0 (got {self.epochs})")
        input_tokens(self.input)
        if self.remesh < 0 or self.remesh_variants < 1:
            raise ValueError(f"remesh must be >= 0 and remesh_variants >= 1 (got "
                             f"{self.remesh}, {self.remesh_variants})")
        self.scan_view_counts()
        self.hole_limit()
        cfg = dataclasses.replace(self)
        if cfg.lr is None:
            cfg.lr = spec.lr
        if cfg.lr_decay_epoch is None:
            cfg.lr_decay_epoch = int(round(0.6 * cfg.epochs)) + 1
        if cfg.kernel_size is None:
            cfg.kernel_size = spec.defaults.get("kernel_size")
        if cfg.out is None:
            cfg.out = str(Path("runs") / f"{cfg.model}_{cfg.dataset}_s{cfg.seed}")
        if cfg.threads is None:
            cfg.threads = available_cores()
        return cfg

    def scan_view_counts(self) -> tuple:
        """The view counts of ``scan_views`` (``()`` if empty)."""
        parts = [p.strip() for p in self.scan_views.split(",") if p.strip()]
        try:
            counts = tuple(int(p) for p in parts)
        except ValueError:
            counts = ()
        if len(counts) != len(parts) or any(c < 1 for c in counts):
            raise ValueError(f"scan_views must be comma-separated positive integers, e.g. "
                             f"'1,2' (got {self.scan_views!r})")
        return counts

    def hole_limit(self) -> float:
        """``scan_hole_limit`` as a ``max_hole_perimeter`` (``inf``: every hole)."""
        if self.scan_hole_limit is None:
            return float("inf")
        if not self.scan_hole_limit > 0:
            raise ValueError(f"scan_hole_limit must be > 0 (got {self.scan_hole_limit!r})")
        return float(self.scan_hole_limit)

    def model_options(self) -> Dict[str, Any]:
        """Keyword arguments of :func:`torch_acs.models.build_model` for this run."""
        from torch_acs.models import get_model

        pool = {"K": self.K, "num_angles": self.num_angles, "heads": self.heads,
                "kernel_size": self.kernel_size, "spline_backend": self.spline_backend}
        opts = {k: pool[k] for k in get_model(self.model).options
                if k in pool and pool[k] is not None}
        return dict(hidden=self.hidden, num_layers=self.layers, head_hidden=self.head_hidden,
                    dropout=self.dropout, **opts)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> Dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "RunConfig":
        """Inverse of :meth:`to_dict`.  Keys of older files that are no longer
        fields (``resume``, ``overwrite``: flags of one invocation) are
        ignored; an unknown key raises."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - names - _INVOCATION_KEYS
        if unknown:
            raise ValueError(f"unknown run configuration key(s): {sorted(unknown)}")
        return cls(**{k: v for k, v in values.items() if k in names})

    def identity(self) -> Dict[str, Any]:
        """The fields that define what is computed (``resume`` policy ``fixed``)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.metadata.get("resume") == "fixed"}


#: Keys that runs before this class stored in their configuration.
_INVOCATION_KEYS = frozenset({"resume", "overwrite"})


def resume_policy(name: str) -> str:
    """The ``resume`` metadata of field ``name``."""
    for f in dataclasses.fields(RunConfig):
        if f.name == name:
            return f.metadata["resume"]
    raise KeyError(name)


def fields_with_policy(policy: str) -> Iterable[str]:
    return [f.name for f in dataclasses.fields(RunConfig) if f.metadata["resume"] == policy]
