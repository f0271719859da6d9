"""Train a correspondence model in several processes (DistributedDataParallel).

    # 2 CPU processes (gloo), generated data
    torchrun --standalone --nproc_per_node=2 benchmarks/train_ddp.py \\
        --dataset synthetic --epochs 5 --out runs/ddp_syn
    # one process per GPU (NCCL), FAUST
    torchrun --standalone --nproc_per_node=8 benchmarks/train_ddp.py \\
        --dataset faust --epochs 100 --out runs/ddp_faust
    # without torchrun it is a plain single-process run
    python benchmarks/train_ddp.py --dataset synthetic --epochs 5 --out runs/single

Each process trains on its share of the shapes (``DistributedSampler``,
reshuffled every epoch); DDP averages the gradients, so ``P`` processes with
``--batch-size B`` take the steps of one process with batch ``P * B``.
Pre-processing (ALBO operators and the baselines' edges, one pre-transform
for every model) runs on rank 0 first and is cached; the others read the
cache. Rank 0 evaluates the test shapes at the end and writes ``result.json``,
``predictions.npz`` (``pred``, ``target``, ``names``: the format of
``benchmarks/faust.py``, readable by ``benchmarks/pictures.py``) and
``model.pt``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from torch_acs.distributed import (all_reduce_sum, build_dataset_once, cleanup,  # noqa: E402
                                   distributed_loader, init_distributed, unwrap, wrap_model)


def build_parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", choices=["synthetic", "faust"], default="synthetic")
    p.add_argument("--root", default=None, help="FAUST root (default: $TORCH_ACS_FAUST or "
                   "../shared/data/MPI-FAUST)")
    p.add_argument("--cache", default=None, help="processed-data folder for the synthetic set")
    p.add_argument("--synthetic-train", type=int, default=16)
    p.add_argument("--synthetic-test", type=int, default=4)
    p.add_argument("--synthetic-vertices", type=int, default=1000)
    p.add_argument("--model", default="acscnn",
                   help="acscnn, gcn, cheb, spline, feast or gmm (torch_acs.models.baselines)")
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--num-layers", type=int, default=6)
    p.add_argument("--head-hidden", type=int, default=256)
    p.add_argument("--dropout", type=float, default=0.5)
    p.add_argument("--K", type=int, default=16)
    p.add_argument("--num-angles", type=int, default=8)
    p.add_argument("--alpha", type=float, default=10.0)
    p.add_argument("--curvature-smoothing", type=int, default=10)
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--batch-size", type=int, default=1, help="shapes per process and step")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads per process (default: usable CPUs / processes)")
    p.add_argument("--sync-bn", action="store_true",
                   help="SyncBatchNorm across processes (NCCL/GPU)")
    p.add_argument("--out", default="runs/ddp")
    p.add_argument("--no-progress", action="store_true")
    return p


def load_splits(args, ctx):
    from torch_acs.models.baselines import shared_pre_transform

    pre = shared_pre_transform(alpha=args.alpha, num_angles=args.num_angles,
                               curvature_smoothing=args.curvature_smoothing)
    if args.dataset == "faust":
        from torch_acs.datasets.faust import FAUST, default_faust_root, load_faust_mesh

        root = Path(args.root) if args.root else default_faust_root()
        train = build_dataset_once(ctx, lambda: FAUST(root, "train", pre_transform=pre))
        test = build_dataset_once(ctx, lambda: FAUST(root, "test", pre_transform=pre))
        num_classes = int(load_faust_mesh(0, root).num_nodes)
    else:
        from torch_acs.datasets.synthetic import SyntheticCorrespondence

        kw = dict(num_train=args.synthetic_train, num_test=args.synthetic_test,
                  num_vertices=args.synthetic_vertices, pre_transform=pre,
                  root=args.cache)
        train = build_dataset_once(ctx, lambda: SyntheticCorrespondence(split="train", **kw))
        test = build_dataset_once(ctx, lambda: SyntheticCorrespondence(split="test", **kw))
        num_classes = args.synthetic_vertices
    return train, test, num_classes


def make_model(args, num_classes):
    from torch_acs.models.baselines import build_model

    extra = {"acscnn": dict(K=args.K, num_angles=args.num_angles), "cheb": dict(K=args.K)}
    return build_model(args.model, num_classes, in_channels=1, hidden=args.hidden,
                       num_layers=args.num_layers, head_hidden=args.head_hidden,
                       dropout=args.dropout, **extra.get(args.model, {}))


def train(args):
    dev = None if args.device == "auto" else args.device
    ctx = init_distributed(device=dev)
    threads = args.threads
    if threads is None:
        try:
            cpus = len(os.sched_getaffinity(0))
        except AttributeError:
            cpus = os.cpu_count() or 1
        threads = max(1, cpus // ctx.world_size)
    torch.set_num_threads(threads)
    torch.manual_seed(args.seed)  # same start everywhere (DDP also broadcasts rank 0's)
    out = Path(args.out)
    if ctx.is_main:
        out.mkdir(parents=True, exist_ok=True)
    train_set, test_set, num_classes = load_splits(args, ctx)
    loader, sampler = distributed_loader(train_set, ctx, batch_size=args.batch_size,
                                         shuffle=True, seed=args.seed)
    model = wrap_model(make_model(args, num_classes), ctx, sync_batchnorm=args.sync_bn)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    history = []
    progress = ctx.is_main and not args.no_progress
    from tqdm.auto import tqdm

    start = time.perf_counter()
    for epoch in range(1, args.epochs + 1):
        model.train()
        sampler.set_epoch(epoch)
        loss_sum, correct, count, steps = 0.0, 0, 0, 0
        for data in tqdm(loader, desc=f"epoch {epoch} (rank 0 of {ctx.world_size})",
                         disable=not progress, leave=False, unit="step"):
            data = data.to(ctx.device)
            opt.zero_grad(set_to_none=True)
            logits = model(data)
            loss = F.cross_entropy(logits, data.y)
            loss.backward()  # DDP: gradients averaged over the processes here
            opt.step()
            loss_sum += float(loss.detach())
            correct += int((logits.detach().argmax(1) == data.y).sum())
            count += int(data.y.numel())
            steps += 1
        tot = all_reduce_sum([loss_sum, steps, correct, count], ctx)
        rec = dict(epoch=epoch, loss=float(tot[0] / tot[1]), train_acc=float(tot[2] / tot[3]),
                   seconds=time.perf_counter() - start)
        history.append(rec)
        if ctx.is_main:
            tqdm.write(f"epoch {epoch}: loss {rec['loss']:.4f}  train acc "
                       f"{100 * rec['train_acc']:.2f}%  ({rec['seconds']:.1f} s, "
                       f"{ctx.world_size} process(es), {ctx.backend or 'single'})",
                       file=sys.stderr)

    result = None
    if ctx.is_main:
        net = unwrap(model).eval()
        preds, names = [], []
        with torch.no_grad():
            for i in range(len(test_set)):
                d = test_set[i].to(ctx.device)
                preds.append(net(d).argmax(1).cpu().numpy())
                names.append(str(getattr(d, "name", f"test_{i:03d}")))
        pred = np.stack(preds)
        target = np.stack([test_set[i].y.numpy() for i in range(len(test_set))])
        np.savez_compressed(out / "predictions.npz", pred=pred, target=target,
                            names=np.array(names))
        torch.save(unwrap(model).state_dict(), out / "model.pt")
        result = dict(config=vars(args), world_size=ctx.world_size, backend=ctx.backend,
                      device=str(ctx.device), threads_per_process=threads, history=history,
                      test_acc_0=float((pred == target).mean()), complete=True,
                      wall_seconds=time.perf_counter() - start)
        (out / "result.json").write_text(json.dumps(result, indent=1))
        print(f"test exact-hit rate {100 * result['test_acc_0']:.2f}%  -> {out}")
    del model, opt  # before the process group goes (see torch_acs.distributed.cleanup)
    cleanup(ctx)
    return result


def main(argv=None):
    return train(build_parser().parse_args(argv))


if __name__ == "__main__":
    main()
