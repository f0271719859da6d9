"""Multi-process (DistributedDataParallel) training helpers.

Under ``torchrun`` every process reads ``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT`` from the environment;
:func:`init_distributed` joins the process group (NCCL with one GPU per
process when CUDA is available, else gloo on CPU) and returns where this
process stands. Without those variables it returns a single-process
context, so the same script runs with ``python`` or ``torchrun``.

A typical loop (see ``python -m benchmarks ddp``)::

    ctx = init_distributed()
    dataset = build_dataset_once(ctx, lambda: FAUST(root, "train", pre_transform=pre))
    loader, sampler = distributed_loader(dataset, ctx, batch_size=1, shuffle=True)
    model = wrap_model(build_model(...), ctx)
    for epoch in range(epochs):
        sampler.set_epoch(epoch)          # a different shuffle every epoch
        for data in loader:
            ...                           # loss.backward() averages gradients
    cleanup(ctx)

DDP averages gradients over the processes, so ``P`` processes with batch
``B`` each take the step of one process with batch ``P * B`` -- exactly so
for models without batch statistics; with BatchNorm each process normalises
with its own batch unless the model is converted with
:func:`torch.nn.SyncBatchNorm.convert_sync_batchnorm` (NCCL).
"""
from __future__ import annotations

import gc
import os
from dataclasses import dataclass
from typing import Callable, Optional, Tuple

import torch
import torch.distributed as dist


@dataclass
class DistContext:
    """Where this process stands."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: Optional[str] = None  # None: not distributed
    device: torch.device = torch.device("cpu")

    @property
    def distributed(self) -> bool:
        return self.backend is not None

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(backend: Optional[str] = None, device: Optional[str] = None,
                     init_method: Optional[str] = None, rank: Optional[int] = None,
                     world_size: Optional[int] = None) -> DistContext:
    """Join the process group described by the environment (``torchrun``) or the arguments.

    Args:
        backend: ``"nccl"``, ``"gloo"`` or :obj:`None` (NCCL if CUDA is
            available and ``device`` is not ``"cpu"``, else gloo).
        device: ``"cpu"`` or ``"cuda"``; default CUDA when available. With
            CUDA each process takes GPU ``LOCAL_RANK``.
        init_method, rank, world_size: for launching without ``torchrun``
            (e.g. :func:`torch.multiprocessing.spawn` with
            ``init_method="tcp://127.0.0.1:PORT"``).

    Returns a single-process :class:`DistContext` when neither ``WORLD_SIZE``
    nor ``world_size`` is set.
    """
    env_world = os.environ.get("WORLD_SIZE")
    world_size = int(env_world) if world_size is None and env_world else world_size
    use_cuda = torch.cuda.is_available() if device is None else device.startswith("cuda")
    if world_size is None:
        dev = torch.device("cuda", 0) if use_cuda else torch.device("cpu")
        return DistContext(device=dev)
    rank = int(os.environ.get("RANK", 0)) if rank is None else rank
    local_rank = int(os.environ.get("LOCAL_RANK", rank))
    if backend is None:
        backend = "nccl" if use_cuda else "gloo"
    if use_cuda:
        dev = torch.device("cuda", local_rank % max(torch.cuda.device_count(), 1))
        torch.cuda.set_device(dev)
    else:
        dev = torch.device("cpu")
    if not dist.is_initialized():
        kwargs = {} if init_method is None else dict(init_method=init_method)
        dist.init_process_group(backend, rank=rank, world_size=world_size, **kwargs)
    return DistContext(rank=rank, world_size=world_size, local_rank=local_rank,
                       backend=backend, device=dev)


def cleanup(ctx: DistContext) -> None:
    """Wait for every process, then destroy the process group.

    Drop the :class:`~torch.nn.parallel.DistributedDataParallel` model (and
    its optimiser) *before* calling this (``del model, opt``): a DDP reducer
    that outlives the group becomes its last owner, and when it is freed later,
    with the GIL held, Gloo's destructor joins worker threads that wait for the
    GIL (a deadlock seen here under ``torchrun``).
    """
    if ctx.distributed and dist.is_initialized():
        gc.collect()  # reducers already released by the caller go now
        barrier(ctx)  # no collective of another process still in flight
        dist.destroy_process_group()


def barrier(ctx: DistContext) -> None:
    if ctx.distributed:
        if ctx.backend == "nccl":
            dist.barrier(device_ids=[ctx.device.index])
        else:
            dist.barrier()


def build_dataset_once(ctx: DistContext, make: Callable[[], object]):
    """``make()`` on rank 0 first (it pre-processes and writes the cache), then on the others.

    Processes that construct the same cached dataset at once would race on
    its cache files; this way the others only read what rank 0 wrote.
    """
    if ctx.is_main:
        dataset = make()
        barrier(ctx)
    else:
        barrier(ctx)
        dataset = make()
    return dataset


def distributed_loader(dataset, ctx: DistContext, batch_size: int = 1, shuffle: bool = True,
                       seed: int = 0, drop_last: bool = False, **kwargs) -> Tuple[object, object]:
    """A PyG :class:`~torch_geometric.loader.DataLoader` over this process's share.

    Returns ``(loader, sampler)``, a :class:`DistributedSampler` (also for a
    single process, where it covers the whole dataset); call
    ``sampler.set_epoch(epoch)`` every epoch so that the shuffle changes. The
    shares are disjoint and, without ``drop_last``, padded by repetition to
    equal length.
    """
    from torch.utils.data.distributed import DistributedSampler
    from torch_geometric.loader import DataLoader

    sampler = DistributedSampler(dataset, num_replicas=ctx.world_size, rank=ctx.rank,
                                 shuffle=shuffle, seed=seed, drop_last=drop_last)
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, **kwargs), sampler


def wrap_model(model: torch.nn.Module, ctx: DistContext, sync_batchnorm: bool = False,
               **ddp_kwargs) -> torch.nn.Module:
    """``model`` on this process's device, wrapped in DDP when distributed.

    DDP broadcasts rank 0's parameters and buffers at construction, so all
    processes start from the same model whatever their seeds.
    """
    model = model.to(ctx.device)
    if not ctx.distributed:
        return model
    if sync_batchnorm:
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    from torch.nn.parallel import DistributedDataParallel

    device_ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=device_ids, **ddp_kwargs)


def all_reduce_sum(values, ctx: DistContext) -> torch.Tensor:
    """Sum a list/tensor of numbers over the processes (float64, on CPU)."""
    t = torch.as_tensor(values, dtype=torch.float64)
    if ctx.distributed:
        t = t.to(ctx.device)
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t.cpu()


def unwrap(model: torch.nn.Module) -> torch.nn.Module:
    """The module inside a DDP wrapper (for saving a checkpoint)."""
    return getattr(model, "module", model)
