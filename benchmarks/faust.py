r"""Train and evaluate one correspondence model: ACSCNN or a PyG baseline.

    python -m benchmarks.faust --model acscnn --epochs 100 --out runs/acscnn
    python -m benchmarks.faust --model spline --epochs 100 --out runs/spline      # PyG example
    python -m benchmarks.faust --model gcn --dataset synthetic --epochs 5 --out runs/gcn_syn
    python -m benchmarks.faust --model acscnn --out runs/acscnn --resume         # after a kill

Data: FAUST (meshes 0-79 train, 80-99 test; ``--root`` or ``$TORCH_ACS_FAUST``,
default ``../shared/data/MPI-FAUST``) or the generated
:class:`~torch_acs.datasets.synthetic.SyntheticCorrespondence`.  Every model
reads the same pre-processed data
(:func:`torch_acs.models.baselines.shared_pre_transform`), cached on disk by
the dataset classes.

Training: cross-entropy over the reference vertices, batch of one shape,
shuffled every epoch, Adam (``--lr``; default 0.01 for SplineCNN, 1e-3 for the
others), learning rate times ``--lr-gamma`` from epoch ``--lr-decay-epoch``
on (default: after 60 % of the epochs, as PyG's FAUST example's 61 of 100).

Evaluation: every epoch (``--eval-every``) the exact-hit rate on the test
shapes (argmax == y, i.e. the Princeton curve at r = 0); at the end (and every ``--curve-every``
epochs) the full Princeton curve over r in [0, 0.1] (geodesic error on the
reference shape divided by sqrt(area), :mod:`torch_acs.metrics`).

Outputs in ``--out``:

* ``checkpoint.pt`` -- written atomically after every epoch: model, optimiser,
  scheduler, RNG states, epoch, history, elapsed time, config.  ``--resume``
  continues from it.  Each epoch's randomness (shuffle, dropout) is seeded from
  ``(seed, epoch)``, so a run stopped or killed at any point and resumed gives
  the same numbers as an uninterrupted one (bit for bit on CPU).  A resume may
  change how the run executes (threads, device, ``--time-budget``, ...) and
  lengthen it (``--epochs``, and ``--lr-decay-epoch`` while no epoch done or
  next has been decayed); anything else that changes what is computed is refused.
* ``result.json`` -- config, command, history, Princeton curve, accuracies,
  wall time, machine and versions; rewritten every epoch with
  ``"complete": false`` until the run finishes.
* ``predictions.npz`` -- per-vertex predictions of the test shapes
  (``pred``, ``target`` ``[num_test, N]``, ``names``), and ``train.log``.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import random
import shlex
import subprocess
import sys
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from benchmarks.report import write_json  # noqa: F401 (also used by benchmarks.evaluate)
from benchmarks.timing import cpu_model

REPO = Path(__file__).resolve().parents[1]
RESULT_FORMAT = "torch_acs-correspondence-result/1"
CHECKPOINT_FORMAT = "torch_acs-correspondence-checkpoint/1"

#: Options that may differ between a run and its ``--resume``: they change
#: where or how fast it runs, not what it computes (``epochs`` may grow).
RUNTIME_KEYS = frozenset({"out", "resume", "overwrite", "threads", "device", "progress",
                          "stop_after", "epochs", "root", "cache", "geodesic_cache", "reprocess",
                          "curve_every", "eval_every", "time_budget"})

#: Defaults of model-specific options left unset on the command line.
MODEL_DEFAULTS = {"spline": {"kernel_size": 5}, "gmm": {"kernel_size": 10}}


# --------------------------------------------------------------------------- arguments
def build_parser() -> argparse.ArgumentParser:
    from torch_acs.models.baselines import MODEL_NAMES

    p = argparse.ArgumentParser(
        prog="python -m benchmarks.faust", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--model", required=True, choices=MODEL_NAMES)
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--lr", type=float, default=None,
                   help="Adam learning rate (default: 0.01 for spline, 1e-3 otherwise)")
    p.add_argument("--lr-decay-epoch", type=int, default=None,
                   help="first epoch (1-based) with the decayed rate; 0 disables "
                        "(default: round(0.6 * epochs) + 1); may change on --resume while "
                        "neither the old nor the new value has decayed an epoch done or next")
    p.add_argument("--lr-gamma", type=float, default=0.1)
    p.add_argument("--weight-decay", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="run folder (default: runs/<model>_<dataset>_s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue from <out>/checkpoint.pt")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh even if <out> holds a checkpoint")
    p.add_argument("--dataset", choices=("faust", "synthetic"), default="faust")
    p.add_argument("--root", default=None,
                   help="FAUST location (default: $TORCH_ACS_FAUST or ../shared/data/MPI-FAUST)")
    p.add_argument("--cache", default=None,
                   help="folder for processed datasets (default: the datasets' own default)")
    p.add_argument("--reprocess", action="store_true",
                   help="rebuild the processed dataset cache (after changing the geometry code: "
                        "the cache key covers the pre-transform's parameters, not its source)")
    p.add_argument("--geodesic-cache", default=None,
                   help="folder for the reference geodesic matrix (default: ~/.cache/torch_acs)")
    p.add_argument("--train-limit", type=int, default=None, help="use only the first N train shapes")
    p.add_argument("--test-limit", type=int, default=None, help="use only the first N test shapes")
    p.add_argument("--synthetic-train", type=int, default=40)
    p.add_argument("--synthetic-test", type=int, default=10)
    p.add_argument("--synthetic-vertices", type=int, default=1500)
    p.add_argument("--synthetic-seed", type=int, default=0)
    p.add_argument("--device", default="auto", help="cpu, cuda, cuda:1, ... or auto")
    p.add_argument("--threads", type=int, default=None,
                   help="torch.set_num_threads (default: all cores)")
    p.add_argument("--flush-denormal", choices=("on", "off"), default=None,
                   help="torch.set_flush_denormal on the CPU: subnormal floats as zero "
                        "(default: on for new runs, as the checkpoint for --resume; "
                        "denormals made some baselines' steps 4-8x slower here)")
    p.add_argument("--input", choices=("const", "xyz"), default="const",
                   help="vertex input: constant 1, or centred coordinates")
    # architecture
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--layers", type=int, default=6)
    p.add_argument("--head-hidden", type=int, default=256)
    p.add_argument("--dropout", type=float, default=0.5)
    p.add_argument("--K", type=int, default=16, help="Chebyshev terms (acscnn, cheb)")
    p.add_argument("--num-angles", type=int, default=8, help="ALBO angles H")
    p.add_argument("--alpha", type=float, default=10.0, help="ALBO anisotropy")
    p.add_argument("--curvature-smoothing", type=int, default=10)
    p.add_argument("--directions", choices=("robust", "released"), default="robust")
    p.add_argument("--kernel-size", type=int, default=None,
                   help="spline: B-spline kernel size (5); gmm: number of Gaussians (10)")
    p.add_argument("--heads", type=int, default=9, help="feast: attention heads")
    p.add_argument("--spline-backend", choices=("auto", "torch", "pyg"), default="auto")
    # evaluation and control
    p.add_argument("--normalise", choices=("sqrt_area", "diameter"), default="sqrt_area",
                   help="geodesic error normalisation of the Princeton curve")
    p.add_argument("--eval-every", type=int, default=1,
                   help="test accuracy at r=0 every N epochs (and always after the last)")
    p.add_argument("--curve-every", type=int, default=0,
                   help="also compute the full curve every N epochs (0: only at the end)")
    p.add_argument("--stop-after", type=int, default=None,
                   help="stop after N epochs in this invocation (resume later)")
    p.add_argument("--time-budget", type=float, default=None,
                   help="stop (resumably) before an epoch that would end more than this "
                        "many seconds after this invocation started training, judged by "
                        "its slowest epoch so far")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bars")
    return p


def resolve_config(args: argparse.Namespace) -> Dict[str, Any]:
    """The run's full configuration, with every default filled in."""
    from torch_acs.models.baselines import default_lr

    cfg = dict(vars(args))
    if cfg["epochs"] < 0:
        raise SystemExit("--epochs must be >= 0")
    if cfg["lr"] is None:
        cfg["lr"] = default_lr(cfg["model"])
    if cfg["lr_decay_epoch"] is None:
        cfg["lr_decay_epoch"] = int(round(0.6 * cfg["epochs"])) + 1
    if cfg["kernel_size"] is None:
        cfg["kernel_size"] = MODEL_DEFAULTS.get(cfg["model"], {}).get("kernel_size")
    if cfg["out"] is None:
        cfg["out"] = str(Path("runs") / f"{cfg['model']}_{cfg['dataset']}_s{cfg['seed']}")
    if cfg["threads"] is None:
        cfg["threads"] = available_cores()
    return cfg


def model_options(cfg: Dict[str, Any]) -> Dict[str, Any]:
    """Keyword arguments of :func:`~torch_acs.models.baselines.build_model` for ``cfg``."""
    from torch_acs.models.baselines import MODEL_OPTIONS

    pool = {"K": cfg["K"], "num_angles": cfg["num_angles"], "heads": cfg["heads"],
            "kernel_size": cfg["kernel_size"], "spline_backend": cfg["spline_backend"]}
    opts = {k: pool[k] for k in MODEL_OPTIONS[cfg["model"]] if k in pool}
    return dict(hidden=cfg["hidden"], num_layers=cfg["layers"], head_hidden=cfg["head_hidden"],
                dropout=cfg["dropout"], **opts)


# --------------------------------------------------------------------------- machine
def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def machine_info(device: torch.device) -> Dict[str, Any]:
    import torch_geometric

    import torch_acs

    info = {
        "platform": platform.platform(),
        "hostname": platform.node(),
        "python": platform.python_version(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cores_available": available_cores(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "torch_geometric": torch_geometric.__version__,
        "torch_acs": torch_acs.__version__,
        "device": str(device),
    }
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                info["memory_gib"] = round(int(line.split()[1]) / 2 ** 20, 1)
    except OSError:
        pass
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    try:
        info["git_commit"] = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
            timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        info["git_commit"] = None
    return info


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"--device {name}: CUDA is not available here")
    return device


# --------------------------------------------------------------------------- files
def _atomic_write(path: Path, write) -> None:
    from torch_acs.datasets.cache import atomic_write

    atomic_write(path, write)


class Logger:
    """Lines to stderr (through tqdm, so bars stay intact) and to ``train.log``."""

    def __init__(self, path: Optional[Path]):
        self.path = path

    def __call__(self, message: str) -> None:
        stamp = _dt.datetime.now().strftime("%H:%M:%S")
        tqdm.write(f"[{stamp}] {message}", file=sys.stderr)
        if self.path is not None:
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(f"[{_dt.datetime.now().isoformat(timespec='seconds')}] {message}\n")


# --------------------------------------------------------------------------- randomness
def _epoch_seed(seed: int, epoch: int) -> int:
    return (int(seed) * 1_000_003 + int(epoch) * 7_919) % (2 ** 63)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)


def rng_state() -> Dict[str, Any]:
    np_state = np.random.get_state()
    state = {"torch": torch.get_rng_state(),
             "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)),
                       "pos": int(np_state[2]), "has_gauss": int(np_state[3]),
                       "gauss": float(np_state[4])},
             "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"],
                         n["has_gauss"], n["gauss"]))
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# --------------------------------------------------------------------------- data
class Loaded:
    """Loaded data: ``train``/``test`` lists of Data, the ``reference`` mesh and a description."""

    def __init__(self, train, test, reference, info):
        self.train, self.test, self.reference, self.info = train, test, reference, info

    @property
    def num_classes(self) -> int:
        return int(self.reference.num_nodes)


def _with_input(data, kind: str):
    data = data.clone()
    if kind == "xyz":
        data.x = data.pos - data.pos.mean(dim=0, keepdim=True)
    elif getattr(data, "x", None) is None:
        data.x = torch.ones(data.num_nodes, 1)
    return data


def load_data(cfg: Dict[str, Any]) -> Loaded:
    """Load (pre-processing and caching on first use) the train and test shapes."""
    from torch_acs.models.baselines import shared_pre_transform

    pre = shared_pre_transform(alpha=cfg["alpha"], num_angles=cfg["num_angles"],
                               curvature_smoothing=cfg["curvature_smoothing"],
                               directions=cfg["directions"])
    cache = Path(cfg["cache"]).expanduser() if cfg.get("cache") else None
    if cfg["dataset"] == "faust":
        from torch_acs.datasets.faust import FAUST, default_faust_root, load_faust_mesh
        root = Path(cfg["root"]).expanduser() if cfg.get("root") else default_faust_root()
        kwargs = dict(pre_transform=pre, log=cfg["progress"], force_reload=cfg["reprocess"])
        if cache is not None:
            kwargs["processed_dir"] = cache / "faust"
        train = FAUST(root, "train", **kwargs)
        test = FAUST(root, "test", **kwargs)
        reference = load_faust_mesh(0, root)
        info = {"name": "faust", "root": str(train.source.location),
                "processed": str(train.processed_path), "reference": "tr_reg_000"}
    else:
        from torch_acs.datasets.synthetic import SyntheticCorrespondence
        kwargs = dict(num_train=cfg["synthetic_train"], num_test=cfg["synthetic_test"],
                      num_vertices=cfg["synthetic_vertices"], seed=cfg["synthetic_seed"],
                      pre_transform=pre, root=None if cache is None else cache / "synthetic",
                      force_reload=cfg["reprocess"])
        train = SyntheticCorrespondence(split="train", **kwargs)
        test = SyntheticCorrespondence(split="test", **kwargs)
        reference = train.template
        info = {"name": "synthetic", "num_vertices": cfg["synthetic_vertices"],
                "synthetic_seed": cfg["synthetic_seed"], "reference": "template"}
    train_list = [_with_input(train[i], cfg["input"]) for i in range(len(train))]
    test_list = [_with_input(test[i], cfg["input"]) for i in range(len(test))]
    if cfg.get("train_limit"):
        train_list = train_list[:cfg["train_limit"]]
    if cfg.get("test_limit"):
        test_list = test_list[:cfg["test_limit"]]
    for split, items in (("train", train_list), ("test", test_list)):
        if not items:
            raise SystemExit(f"the {split} split is empty")
        for i, d in enumerate(items):
            if not hasattr(d, "name") or d.name is None:
                d.name = f"{split}_{i:03d}"
    info.update(num_train=len(train_list), num_test=len(test_list),
                num_nodes=int(reference.num_nodes))
    return Loaded(train_list, test_list, reference, info)


# --------------------------------------------------------------------------- model
def make_model(cfg: Dict[str, Any], num_classes: int) -> torch.nn.Module:
    from torch_acs.models.baselines import build_model

    in_channels = 3 if cfg["input"] == "xyz" else 1
    return build_model(cfg["model"], num_classes, in_channels, **model_options(cfg))


def _milestones(cfg) -> List[int]:
    # MultiStepLR milestones count completed epochs: epoch e (1-based) runs
    # after e - 1 scheduler steps, so decaying from epoch D needs milestone D - 1.
    decay = cfg["lr_decay_epoch"]
    return [decay - 1] if decay and decay > 1 else []


def _decay_ahead(decay_epoch, epochs_done: int) -> bool:
    """Whether a decay from ``decay_epoch`` (0: never) leaves every epoch done so
    far and the next one at the undecayed rate."""
    return not decay_epoch or decay_epoch > epochs_done + 1


def make_optimiser(cfg, model):
    opt = torch.optim.Adam(model.parameters(), lr=cfg["lr"], weight_decay=cfg["weight_decay"])
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=_milestones(cfg),
                                                 gamma=cfg["lr_gamma"])
    if cfg["lr_decay_epoch"] == 1:  # decayed from the start
        for group in opt.param_groups:
            group["lr"] *= cfg["lr_gamma"]
    return opt, sched


def train_epoch(model, opt, train, epoch: int, cfg, device, progress: bool):
    model.train()
    seed_everything(_epoch_seed(cfg["seed"], epoch))
    order = torch.randperm(len(train)).tolist()
    total_loss, correct, count = 0.0, 0, 0
    bar = tqdm(order, desc=f"epoch {epoch}", leave=False, disable=None if progress else True,
               unit="shape", dynamic_ncols=True)
    for index in bar:
        data = train[index].to(device)
        opt.zero_grad(set_to_none=True)
        out = model(data)
        loss = F.cross_entropy(out, data.y)
        loss.backward()
        opt.step()
        total_loss += float(loss.detach())
        correct += int((out.detach().argmax(dim=1) == data.y).sum())
        count += data.y.numel()
        bar.set_postfix(loss=f"{total_loss / (bar.n + 1):.4f}")
    bar.close()
    return total_loss / len(train), correct / count


@torch.no_grad()
def predict(model, shapes, device, progress: bool = False) -> torch.Tensor:
    """Argmax predictions ``[num_shapes, N]`` (int64, CPU)."""
    model.eval()
    preds = []
    for data in tqdm(shapes, desc="eval", leave=False, disable=None if progress else True,
                     unit="shape"):
        preds.append(model(data.to(device)).argmax(dim=1).cpu())
    return torch.stack(preds)


def princeton(pred: torch.Tensor, target: torch.Tensor, geodesic, normalise: str) -> Dict[str, Any]:
    from torch_acs.metrics import princeton_curve

    res = princeton_curve(pred, target, geodesic, normalise=normalise)
    return {"thresholds": [round(float(t), 6) for t in res["thresholds"]],
            "curve": [float(c) for c in res["curve"]],
            "acc_0": res["acc_0"], "acc_0.01": res["acc_0.01"],
            "mean_error": res["mean_error"], "normalise": normalise, "scale": res["scale"]}


# --------------------------------------------------------------------------- run
def _command(argv: Sequence[str]) -> str:
    return "python -m benchmarks.faust " + " ".join(shlex.quote(a) for a in argv)


def _identity(cfg: Dict[str, Any]) -> Dict[str, Any]:
    return {k: v for k, v in cfg.items() if k not in RUNTIME_KEYS}


def _save_checkpoint(path: Path, state: Dict[str, Any]) -> None:
    _atomic_write(path, lambda f: torch.save(state, f))


def flush_denormal_enabled() -> bool:
    """Whether the CPU currently flushes subnormal floats (probed: torch has no getter)."""
    return float(torch.tensor([1e-39], dtype=torch.float32).mul(2.0)) == 0.0


def run(argv: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    """Parse ``argv`` (default ``sys.argv[1:]``), train, evaluate, write the
    outputs and return the result dict (also in ``<out>/result.json``).

    The process's flush-denormal state is restored on return."""
    before = flush_denormal_enabled()
    try:
        return _run(argv)
    finally:
        torch.set_flush_denormal(before)


def _run(argv: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    cfg = resolve_config(args)
    out = Path(cfg["out"])
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path, result_path = out / "checkpoint.pt", out / "result.json"
    log = Logger(out / "train.log")

    commands = [_command(argv)]
    checkpoint = None
    if ckpt_path.exists() and not cfg["overwrite"]:
        if not cfg["resume"]:
            raise SystemExit(f"{ckpt_path} exists: pass --resume to continue it or "
                             f"--overwrite to start again")
        checkpoint = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        if checkpoint.get("format") != CHECKPOINT_FORMAT:
            raise SystemExit(f"{ckpt_path} is not a {CHECKPOINT_FORMAT} file")
        stored = checkpoint["config"]
        # Settings fixed at the start (e.g. the decay epoch) stay as they were.
        for key in ("lr", "lr_decay_epoch", "kernel_size"):
            if args.__dict__.get(key) is None:
                cfg[key] = stored[key]
        # runs from before the option existed computed with denormals kept
        stored = dict(stored, flush_denormal=stored.get("flush_denormal", "off"))
        if cfg["flush_denormal"] is None:
            cfg["flush_denormal"] = stored["flush_denormal"]
        # The decay epoch may move while no epoch done or next has been decayed
        # under either schedule: the run is then the one started with the new value.
        moved_decay = None
        if (cfg["lr_decay_epoch"] != stored["lr_decay_epoch"]
                and _decay_ahead(stored["lr_decay_epoch"], checkpoint["epoch"])
                and _decay_ahead(cfg["lr_decay_epoch"], checkpoint["epoch"])):
            moved_decay = (stored["lr_decay_epoch"], cfg["lr_decay_epoch"])
            stored = dict(stored, lr_decay_epoch=cfg["lr_decay_epoch"])
        diff = {k: (stored.get(k), v) for k, v in _identity(cfg).items() if stored.get(k) != v}
        if diff:
            raise SystemExit(f"--resume with a different configuration than {ckpt_path}: "
                             + ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in diff.items()))
    elif cfg["resume"]:
        log(f"no checkpoint in {out}; starting afresh")

    if cfg["flush_denormal"] is None:
        cfg["flush_denormal"] = "on"
    torch.set_num_threads(cfg["threads"])
    device = resolve_device(cfg["device"])
    torch.set_flush_denormal(cfg["flush_denormal"] == "on")  # a no-op off x86 CPUs
    warnings.filterwarnings("ignore", message=".*non-optimized CPU version of `SplineConv`.*")
    log(f"{_command(argv)}")
    log(f"model {cfg['model']}, dataset {cfg['dataset']}, device {device}, "
        f"{cfg['threads']} threads")

    started = time.perf_counter()
    data = load_data(cfg)
    preprocess_s = time.perf_counter() - started
    log(f"data: {data.info['num_train']} train / {data.info['num_test']} test shapes, "
        f"{data.num_classes} classes ({preprocess_s:.1f} s)")

    seed_everything(cfg["seed"])
    model = make_model(cfg, data.num_classes).to(device)
    opt, sched = make_optimiser(cfg, model)
    num_params = sum(p.numel() for p in model.parameters())
    history: List[Dict[str, Any]] = []
    epoch_done, elapsed = 0, 0.0
    if checkpoint is not None:
        model.load_state_dict(checkpoint["model"])
        opt.load_state_dict(checkpoint["optimizer"])
        sched.load_state_dict(checkpoint["scheduler"])
        sched.milestones = Counter(_milestones(cfg))  # the state holds the stored ones
        set_rng_state(checkpoint["rng"])
        history, epoch_done = checkpoint["history"], checkpoint["epoch"]
        elapsed = checkpoint["elapsed_s"]
        started_at = checkpoint["started_at"]
        commands = checkpoint["commands"] + commands
        log(f"resumed from epoch {epoch_done} ({elapsed:.1f} s trained so far)")
        if moved_decay is not None:
            log(f"lr decay moved from epoch {moved_decay[0] or 'never'} to "
                f"{moved_decay[1] or 'never'} (no epoch had been decayed)")
    else:
        started_at = _dt.datetime.now().isoformat(timespec="seconds")
    log(f"{num_params:,} parameters; lr {cfg['lr']:g}, decay x{cfg['lr_gamma']:g} from epoch "
        f"{cfg['lr_decay_epoch'] or 'never'}")

    geodesic = None

    def get_geodesic():
        nonlocal geodesic
        if geodesic is None:
            from torch_acs.metrics import GeodesicDistances
            t0 = time.perf_counter()
            geodesic = GeodesicDistances(data.reference.pos, data.reference.face,
                                         cache_dir=cfg.get("geodesic_cache"),
                                         progress=cfg["progress"])
            log(f"reference geodesics ready ({time.perf_counter() - t0:.1f} s)")
        return geodesic

    target = torch.stack([d.y for d in data.test]).cpu()
    # Move every shape once (FAUST's 100 pre-processed shapes take ~0.2 GB).
    data.train = [d.to(device) for d in data.train]
    data.test = [d.to(device) for d in data.test]
    machine = machine_info(device)

    def result(complete: bool, curve: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
        epochs_run = len(history)
        train_time = sum(h["time_s"] for h in history)
        res = {
            "format": RESULT_FORMAT, "complete": complete,
            "model": cfg["model"], "dataset": data.info["name"],
            # the invocation that started the run, then every --resume
            "command": commands[0], "commands": commands, "config": cfg, "epochs": epochs_run,
            "num_parameters": num_params,
            "acc_0": next((h["test_acc_0"] for h in reversed(history)
                           if h["test_acc_0"] is not None), None),
            "acc_0.01": curve["acc_0.01"] if curve else None,
            "princeton": curve,
            "wall_time_s": elapsed, "train_time_s": train_time,
            "time_per_epoch_s": train_time / epochs_run if epochs_run else None,
            "preprocess_s_last_invocation": preprocess_s,
            "history": history, "data": data.info, "machine": machine,
            "started_at": started_at,
            "updated_at": _dt.datetime.now().isoformat(timespec="seconds"),
        }
        if curve is not None:
            res["acc_0"] = curve["acc_0"]
        return res

    invocation_epochs = 0
    invocation_start, slowest_epoch = time.perf_counter(), 0.0
    last_pred = None
    progress = cfg["progress"]
    while epoch_done < cfg["epochs"]:
        stop = None
        if cfg["stop_after"] is not None and invocation_epochs >= cfg["stop_after"]:
            stop = f"after {invocation_epochs} epoch(s) as asked (--stop-after)"
        budget = cfg["time_budget"]
        spent = time.perf_counter() - invocation_start
        if budget is not None and invocation_epochs and spent + slowest_epoch > budget:
            stop = (f"after {invocation_epochs} epoch(s): {spent:.0f} s spent, another epoch "
                    f"(up to {slowest_epoch:.0f} s) would pass --time-budget {budget:g} s")
        if stop is not None:
            log(f"stopping {stop}; continue with --resume")
            write_json(result_path, result(False))
            return result(False)
        epoch = epoch_done + 1
        t0 = time.perf_counter()
        lr = opt.param_groups[0]["lr"]
        loss, train_acc = train_epoch(model, opt, data.train, epoch, cfg, device, progress)
        t1 = time.perf_counter()
        evaluate = epoch == cfg["epochs"] or epoch % max(cfg["eval_every"], 1) == 0
        last_pred = predict(model, data.test, device) if evaluate else None
        acc0 = float((last_pred == target).double().mean()) if evaluate else None
        entry = {"epoch": epoch, "loss": loss, "train_acc": train_acc, "test_acc_0": acc0,
                 "lr": lr, "time_s": t1 - t0, "eval_s": time.perf_counter() - t1}
        if not math.isfinite(loss):
            log(f"epoch {epoch}: loss is {loss}; stopping")
            raise SystemExit(2)
        if (evaluate and cfg["curve_every"] and epoch % cfg["curve_every"] == 0
                and epoch < cfg["epochs"]):
            entry["test_acc_0.01"] = princeton(last_pred, target, get_geodesic(),
                                               cfg["normalise"])["acc_0.01"]
        sched.step()
        history.append(entry)
        epoch_done = epoch
        invocation_epochs += 1
        epoch_s = time.perf_counter() - t0
        elapsed += epoch_s
        slowest_epoch = max(slowest_epoch, epoch_s)
        _save_checkpoint(ckpt_path, {
            "format": CHECKPOINT_FORMAT, "config": cfg, "epoch": epoch_done,
            "model": model.state_dict(), "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(), "rng": rng_state(), "history": history,
            "elapsed_s": elapsed, "started_at": started_at, "commands": commands})
        extra = f" test@0.01 {100 * entry['test_acc_0.01']:.2f}%" if "test_acc_0.01" in entry else ""
        test = f" test@0 {100 * acc0:.2f}%" if evaluate else ""
        log(f"epoch {epoch}/{cfg['epochs']}: loss {loss:.4f} train {100 * train_acc:.2f}%"
            f"{test}{extra} lr {lr:.2g} ({entry['time_s']:.1f} s + eval {entry['eval_s']:.1f} s)")
        write_json(result_path, result(False))

    t0 = time.perf_counter()
    if last_pred is None:  # resumed after the last epoch: evaluate the stored model
        last_pred = predict(model, data.test, device)
    curve = princeton(last_pred, target, get_geodesic(), cfg["normalise"])
    elapsed_eval = time.perf_counter() - t0
    names = [str(d.name) for d in data.test]
    dtype = np.int32 if data.num_classes < 2 ** 31 else np.int64
    _atomic_write(out / "predictions.npz", lambda f: np.savez_compressed(
        f, pred=last_pred.numpy().astype(dtype), target=target.numpy().astype(dtype),
        names=np.array(names),
        per_shape_acc_0=(last_pred == target).double().mean(dim=1).numpy()))
    res = result(True, curve)
    res["final_eval_s"] = elapsed_eval
    res["wall_time_s"] = elapsed + elapsed_eval
    write_json(result_path, res)
    log(f"done: {cfg['model']} after {len(history)} epochs: acc@0 {100 * curve['acc_0']:.2f}%, "
        f"acc@0.01 {100 * curve['acc_0.01']:.2f}% (train {res['train_time_s']:.0f} s) -> "
        f"{result_path}")
    return res


def main(argv: Optional[Sequence[str]] = None) -> int:
    res = run(argv)
    if res["complete"]:
        print(json.dumps({"model": res["model"], "epochs": res["epochs"], "acc_0": res["acc_0"],
                          "acc_0.01": res["acc_0.01"], "wall_time_s": round(res["wall_time_s"], 1),
                          "result": str(Path(res["config"]["out"]) / "result.json")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
