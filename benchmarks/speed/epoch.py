"""Training time per FAUST epoch of the ACSCNN network: fast layer vs the released algorithm.

    python -m benchmarks speed epoch                 # FAUST tr_reg_000, 80 shapes/epoch
    python -m benchmarks speed epoch --steps 3 --bf16 --out results/train_epoch.json

The network is :class:`torch_acs.models.ACSCNN` (6 x [ACSChebConv(K=16, 8
angles) -> BatchNorm -> ReLU], width 64, first layer from 1 input channel,
Linear 64->256, ReLU, Dropout 0.5, Linear 256->6890), trained with
cross-entropy against the vertex index and Adam (lr 1e-3), one shape per
batch. The ``released`` variant is the same network with every ACSChebConv
replaced by :class:`benchmarks.speed.released_acscnn.ReleasedACSConv` (weights mapped,
so both start from the same function). Both variants run in this one process,
their steps interleaved; each step is ``zero_grad``, forward, loss, backward and
``Adam.step`` on the same shape (``tr_reg_000``; every FAUST registration has
the same size). The epoch time is **extrapolated**: the median step time times
``--shapes-per-epoch`` (80, the FAUST training split), not a measured epoch,
and it leaves out data loading (the operators are precomputed once per mesh).
"""
from __future__ import annotations

import argparse
import copy
import os
import platform
import statistics

import torch
import torch.nn.functional as F


from benchmarks import REPO  # noqa: E402
from benchmarks.speed.layer import FAUST_DEFAULT, load_operator  # noqa: E402
from benchmarks.report import script_command, write_json  # noqa: E402
from benchmarks.timing import cpu_model, rotated, timed  # noqa: E402
from benchmarks.speed.released_acscnn import ReleasedACSConv, ReleasedConvAdapter, load_from_acs  # noqa: E402
from torch_acs.models import ACSCNN  # noqa: E402


def released_copy(model: ACSCNN) -> ACSCNN:
    """``model`` with each ACSChebConv swapped for the released algorithm (same weights)."""
    other = copy.deepcopy(model)
    for i, conv in enumerate(model.convs):
        released = ReleasedACSConv(conv.in_channels, conv.out_channels, conv.K, conv.num_angles)
        released = released.to(conv.weight.device, conv.weight.dtype)
        load_from_acs(conv, released)
        other.convs[i] = ReleasedConvAdapter(released)
    return other


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--mesh", default=str(FAUST_DEFAULT))
    p.add_argument("--synthetic", action="store_true")
    p.add_argument("--n", type=int, default=6890, help="vertices of the synthetic mesh")
    p.add_argument("--K", type=int, default=16)
    p.add_argument("--H", type=int, default=8)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--layers", type=int, default=6)
    p.add_argument("--steps", type=int, default=5, help="timed steps per variant")
    p.add_argument("--warmup", type=int, default=1, help="untimed steps per variant first")
    p.add_argument("--shapes-per-epoch", type=int, default=80)
    p.add_argument("--variants", default="fast,released")
    p.add_argument("--bf16", action="store_true",
                   help="also time the fast model under torch.autocast(dtype=bfloat16)")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(REPO / "results" / "train_epoch.json"))
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)

    albo_index, albo_weight, N, mesh_name = load_operator(args)
    albo_index, albo_weight = albo_index.to(device), albo_weight.to(device)
    x = torch.ones(N, 1, device=device)
    target = torch.arange(N, device=device)
    torch.manual_seed(args.seed)
    fast = ACSCNN(1, N, hidden=args.hidden, num_layers=args.layers, K=args.K,
                  num_angles=args.H).to(device)
    variants = [v for v in args.variants.split(",") if v]
    models = {}
    if "fast" in variants:
        models["fast"] = fast
    if "released" in variants:
        models["released"] = released_copy(fast)
    if args.bf16:
        models["fast_bf16"] = copy.deepcopy(fast)
    print(f"mesh: {mesh_name}, N={N}; {fast}; {sum(q.numel() for q in fast.parameters())} "
          f"parameters; threads={torch.get_num_threads()}, load={os.getloadavg()}")

    # same function at the start (eval mode: no dropout, running BN statistics)
    with torch.no_grad():
        logits = {name: m.eval()(x, albo_index, albo_weight) for name, m in models.items()}
    base = logits.get("fast")
    agreement = {name: float((v.float() - base).abs().max() / base.abs().max())
                 for name, v in logits.items() if base is not None}
    print("initial logits vs fast (max abs diff / max abs): "
          + ", ".join(f"{k} {v:.1e}" for k, v in agreement.items()))

    opts = {name: torch.optim.Adam(m.parameters(), lr=1e-3) for name, m in models.items()}
    for m in models.values():
        m.train()

    def step(name):
        model, opt = models[name], opts[name]
        opt.zero_grad(set_to_none=True)
        if name.endswith("_bf16"):
            with torch.autocast(device.type, dtype=torch.bfloat16):
                out = model(x, albo_index, albo_weight)
                loss = F.cross_entropy(out, target)
        else:
            out = model(x, albo_index, albo_weight)
            loss = F.cross_entropy(out, target)
        loss.backward()
        opt.step()
        return loss

    times = {name: [] for name in models}
    losses = {name: [] for name in models}
    load_before = os.getloadavg()
    names = list(models)
    for i in range(args.warmup + args.steps):
        for name in rotated(names, i):
            torch.manual_seed(args.seed + i)  # same dropout mask for every variant at step i
            t, loss = timed(lambda: step(name), device)
            losses[name].append(loss.item())
            if i >= args.warmup:
                times[name].append(t)
    load_after = os.getloadavg()

    med = {name: statistics.median(v) for name, v in times.items()}
    print()
    print(f"{'variant':<11}{'step s':>9}{'epoch s (extrapolated)':>25}{'vs released':>13}"
          f"{'losses':>10}")
    for name in models:
        ratio = med[name] / med["released"] if "released" in med else float("nan")
        print(f"{name:<11}{med[name]:>9.3f}{med[name] * args.shapes_per_epoch:>25.1f}"
              f"{ratio:>13.3f}   " + " ".join(f"{v:.4f}" for v in losses[name]))
    print(f"(median of {args.steps} steps after {args.warmup} warm-up, interleaved; epoch = "
          f"{args.shapes_per_epoch} x step, extrapolated; load average {load_before[0]:.1f} -> "
          f"{load_after[0]:.1f} on {os.cpu_count()} CPUs)")

    result = {
        "config": {"mesh": mesh_name, "N": N, "K": args.K, "H": args.H, "hidden": args.hidden,
                   "layers": args.layers, "steps": args.steps, "warmup": args.warmup,
                   "shapes_per_epoch": args.shapes_per_epoch, "device": args.device,
                   "threads": torch.get_num_threads(), "torch": torch.__version__,
                   "python": platform.python_version(), "cpu": cpu_model(),
                   "load_average_before": load_before,
                   "load_average_after": load_after,
                   "command": script_command(argv, "speed epoch")},
        "median_step_s": med,
        "epoch_s_extrapolated": {k: v * args.shapes_per_epoch for k, v in med.items()},
        "step_samples_s": times,
        "losses": losses,
        "initial_logits_rel_diff": agreement,
        "ratio_vs_released": ({k: v / med["released"] for k, v in med.items()}
                              if "released" in med else None),
    }
    write_json(args.out, result)
    print(f"wrote {args.out}")
    return result
