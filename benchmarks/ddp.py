"""Train a correspondence model in several processes (DistributedDataParallel).

    # 2 CPU processes (gloo), generated data
    torchrun --standalone --nproc_per_node=2 -m benchmarks ddp \\
        --dataset synthetic --epochs 5 --out runs/ddp_syn
    # one process per GPU (NCCL), FAUST
    torchrun --standalone --nproc_per_node=8 -m benchmarks ddp \\
        --dataset faust --epochs 100 --out runs/ddp_faust
    # without torchrun it is a plain single-process run
    python -m benchmarks ddp --dataset synthetic --epochs 5 --out runs/single

Each process trains on its share of the shapes (``DistributedSampler``,
reshuffled every epoch); DDP averages the gradients, so ``P`` processes with
``--batch-size B`` take the steps of one process with batch ``P * B``.
Pre-processing (ALBO operators and the baselines' edges, one pre-transform
for every model) runs on rank 0 first and is cached; the others read the
cache. Rank 0 evaluates the test shapes at the end and writes ``result.json``,
``predictions.npz`` (``pred``, ``target``, ``names``: the format of
``python -m benchmarks train``, readable by ``python -m benchmarks pictures``) and
``model.pt``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from torch_acs.distributed import (all_reduce_sum, build_dataset_once, cleanup,
                                   distributed_loader, init_distributed, unwrap, wrap_model)
from torch_acs.experiment import build_run_model, load_data
from torch_acs.experiment.cli import add_config_arguments, config_from_args
from torch_acs.utils.machine import available_cores

DDP_DEFAULTS = {"dataset": "synthetic", "epochs": 10, "synthetic_train": 16, "synthetic_test": 4,
                "synthetic_vertices": 1000, "out": "runs/ddp"}


def build_parser():
    p = argparse.ArgumentParser(prog="python -m benchmarks ddp",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch-size", type=int, default=1, help="shapes per process and step")
    p.add_argument("--sync-bn", action="store_true",
                   help="SyncBatchNorm across processes (NCCL/GPU)")
    add_config_arguments(p, DDP_DEFAULTS)
    return p


def train(args):
    cfg = config_from_args(args, DDP_DEFAULTS)
    cfg.lr_decay_epoch = 0
    cfg = cfg.resolved()
    dev = None if cfg.device == "auto" else cfg.device
    ctx = init_distributed(device=dev)
    threads = args.threads or max(1, available_cores() // ctx.world_size)
    torch.set_num_threads(threads)
    torch.manual_seed(cfg.seed)  # same start everywhere (DDP also broadcasts rank 0's)
    out = Path(cfg.out)
    if ctx.is_main:
        out.mkdir(parents=True, exist_ok=True)
    data = build_dataset_once(ctx, lambda: load_data(cfg))
    train_set, test_set = data.train, data.test
    loader, sampler = distributed_loader(train_set, ctx, batch_size=args.batch_size,
                                         shuffle=True, seed=cfg.seed)
    model = wrap_model(build_run_model(cfg, data.num_classes), ctx, sync_batchnorm=args.sync_bn)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    history = []
    progress = ctx.is_main and cfg.progress
    from tqdm.auto import tqdm

    start = time.perf_counter()
    for epoch in range(1, cfg.epochs + 1):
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
        result = dict(config=cfg.to_dict(), batch_size=args.batch_size, world_size=ctx.world_size, backend=ctx.backend,
                      device=str(ctx.device), threads_per_process=threads, history=history,
                      test_acc_0=float((pred == target).mean()), complete=True,
                      wall_seconds=time.perf_counter() - start)
        (out / "result.json").write_text(json.dumps(result, indent=1))
        print(f"test exact-hit rate {100 * result['test_acc_0']:.2f}%  -> {out}")
    del model, opt  # before the process group goes (see torch_acs.distributed.cleanup)
    cleanup(ctx)
    return result


def main(argv=None) -> int:
    train(build_parser().parse_args(argv))
    return 0
