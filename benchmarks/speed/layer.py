"""Speed and memory of one ACSChebConv layer against the released algorithm and PyG ChebConv.

    python -m benchmarks speed layer                       # FAUST tr_reg_000
    python -m benchmarks speed layer --synthetic --n 2000 --reps 5
    python -m benchmarks speed layer --device cuda --out results/layer_speed_cuda.json
    python -m benchmarks speed layer --threads 1      # on a busy machine (see below)

On a machine shared with other jobs, two OpenMP threads on two cores stall at
every barrier whenever another process holds a core (small ops then take
milliseconds); ``--threads 1`` gives steadier, if slower, numbers.

Methods (all in one process, timed interleaved, medians after warm-up):

* ``acs``: :class:`torch_acs.nn.ACSChebConv` (the fast autograd function);
* ``acs_bf16``: the same layer under ``torch.autocast(dtype=torch.bfloat16)``
  (dense products in bf16, sparse recursion in fp32);
* ``reference`` (only with ``--methods``): :func:`torch_acs.nn.functional.acs_chebyshev_reference`
  (gather/scatter with plain autograd, the layer's previous implementation);
* ``released``: the released ACSCNN algorithm
  (:mod:`benchmarks.speed.released_acscnn`: tiled features, one block-diagonal COO
  operator, all ``T_k`` kept by autograd, one ``Linear(H*C, C)`` per order);
* ``chebconv_xH``: ``H`` PyG ``ChebConv(C, C, K)`` calls, one per angle, summed;
* ``chebconv_x1``: one PyG ``ChebConv(C, C, K)``.

PyG's ChebConv builds its own operator from ``edge_index``/``edge_weight``
(``normalization='sym'``: ``-D^-1/2 W D^-1/2`` after the ``2/lambda_max``
rescaling), and ``D^-1/2`` needs non-negative weights, so it cannot take the
signed, non-symmetric ALBO. Each angle's call gets the mesh edges (the ALBO
pattern without its self-loops) weighted by ``|L~_h|``: the same graph and the
same work per call (normalisation, ``K-1`` propagations over the edges, ``K``
dense products) as filtering with that angle's operator.

Measured per method:

* ``fwd``: forward with autograd recording (a training forward), ``x`` and the
  parameters requiring grad; ``infer``: forward under ``torch.no_grad()``;
  ``fwd+bwd``: forward and ``out.backward(g)`` for a fixed random ``g``;
* ``saved``: bytes of the unique storages that autograd saves for backward
  during one forward, collected with ``torch.autograd.graph.saved_tensors_hooks``
  (sparse tensors count their index and value storages; inputs and parameters
  count when saved). The fast path also keeps CSR operators in a cache shared
  by all calls on the same ``edge_index``/``edge_weight``; their size is
  reported separately (``operator cache``);
* ``peak``: on CPU, in a fresh subprocess per method: one warm-up forward +
  backward, ``malloc_trim``, then the high-water mark of the resident set
  (``VmHWM``, reset through ``/proc/self/clear_refs``) during one forward +
  backward, minus the resident set just before it: the extra memory one
  training step of the layer needs. On CUDA, ``torch.cuda.max_memory_allocated``
  minus the allocation before the step.

It also checks that ``acs`` and ``released`` give the same output and input
gradient (to ``--tol`` relative, with the released weights mapped onto
``ACSChebConv``'s parameters) and reports the bf16 path's error against a
float64 evaluation.
"""
from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch


from benchmarks import REPO  # noqa: E402
from benchmarks.report import script_command, write_json  # noqa: E402
from benchmarks.timing import cpu_model, rotated, timed  # noqa: E402
from benchmarks.speed.released_acscnn import ReleasedACSConv, block_operator, load_into_acs  # noqa: E402
from torch_acs import ACSChebConv, ALBOTransform  # noqa: E402
from torch_acs.nn import functional as acs_functional  # noqa: E402

FAUST_DEFAULT = Path(os.environ.get("TORCH_ACS_FAUST", REPO.parent / "shared" / "data" / "MPI-FAUST"))
FAUST_DEFAULT = FAUST_DEFAULT / "training" / "registrations" / "tr_reg_000.ply"  # the data README's layout
ALL_METHODS = ["acs", "acs_bf16", "reference", "released", "chebconv_xH", "chebconv_x1"]
DEFAULT_METHODS = ["acs", "acs_bf16", "released", "chebconv_xH", "chebconv_x1"]
MiB = 2.0 ** 20


# --------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------

def load_operator(args):
    """``(albo_index, albo_weight, N, description)``."""
    from torch_geometric.data import Data

    if not args.synthetic and Path(args.mesh).exists():
        from torch_acs.io.ply import read_ply
        pos, face = read_ply(args.mesh)
        name = Path(args.mesh).name
    else:
        from torch_acs.geometry import primitives
        minor = max(3, round((args.n / 2) ** 0.5))
        major = max(3, round(args.n / minor))
        pos, face = primitives.torus(major, minor)
        name = f"synthetic torus {major}x{minor}" + (
            "" if args.synthetic else f" ({args.mesh} not found)")
    data = Data(pos=torch.as_tensor(pos, dtype=torch.float32),
                face=torch.as_tensor(face, dtype=torch.long).t().contiguous())
    data = ALBOTransform(num_angles=args.H)(data)
    return data.albo_index, data.albo_weight, data.pos.size(0), name


class Problem:
    """Everything one method needs, built identically in the parent and in the
    memory subprocesses (same seed)."""

    def __init__(self, args, albo_index, albo_weight, num_nodes):
        self.args = args
        self.device = torch.device(args.device)
        self.dtype = getattr(torch, args.dtype)
        self.N, self.H, self.K = num_nodes, args.H, args.K
        self.c_in, self.c_out = args.c_in or args.C, args.c_out or args.C
        dev, dt = self.device, self.dtype
        self.albo_index = albo_index.to(dev)
        self.albo_weight = albo_weight.to(dev, dt)
        gen = torch.Generator().manual_seed(args.seed)
        self.x = torch.randn(self.N, self.c_in, generator=gen).to(dev, dt).requires_grad_()
        self.grad = torch.randn(self.N, self.c_out, generator=gen).to(dev, dt)
        torch.manual_seed(args.seed)
        # The released layer owns the reference parameters; ACSChebConv gets them mapped.
        self.released = ReleasedACSConv(self.c_in, self.c_out, self.K, self.H).to(dev, dt)
        with torch.no_grad():
            self.released.bias.uniform_(-0.1, 0.1)
        self.acs = ACSChebConv(self.c_in, self.c_out, K=self.K, num_angles=self.H).to(dev, dt)
        load_into_acs(self.released, self.acs)
        self._block_coo = None
        self._cheb = None

    # -- methods --------------------------------------------------------------
    def block_coo(self):
        if self._block_coo is None:
            self._block_coo = block_operator(self.albo_index, self.albo_weight, self.N)
        return self._block_coo

    def chebconvs(self):
        if self._cheb is None:
            from torch_geometric.nn import ChebConv
            src, tgt = self.albo_index
            keep = src != tgt
            edge_index = self.albo_index[:, keep]
            weights = self.albo_weight[keep].abs()
            convs = torch.nn.ModuleList(
                [ChebConv(self.c_in, self.c_out, K=self.K, normalization="sym")
                 for _ in range(self.H)]).to(self.device, self.dtype)
            self._cheb = (convs, edge_index, [weights[:, h].contiguous() for h in range(self.H)])
        return self._cheb

    def params(self, method):
        if method in ("acs", "acs_bf16", "reference"):
            return list(self.acs.parameters())
        if method == "released":
            return list(self.released.parameters())
        if method.startswith("chebconv"):
            convs = self.chebconvs()[0]
            return list(convs.parameters() if method == "chebconv_xH" else convs[0].parameters())
        raise KeyError(method)

    def forward(self, method):
        x = self.x
        if method == "acs":
            return self.acs(x, self.albo_index, self.albo_weight)
        if method == "acs_bf16":
            with torch.autocast(self.device.type, dtype=torch.bfloat16):
                return self.acs(x, self.albo_index, self.albo_weight)
        if method == "reference":
            c = self.acs
            return acs_functional.acs_chebyshev_reference(
                x, self.albo_index, self.albo_weight, c.weight_0, c.weight) + c.bias
        if method == "released":
            return self.released(x, self.block_coo())
        if method == "chebconv_xH":
            convs, edge_index, weights = self.chebconvs()
            out = convs[0](x, edge_index, weights[0])
            for conv, w in zip(convs[1:], weights[1:]):
                out = out + conv(x, edge_index, w)
            return out
        if method == "chebconv_x1":
            convs, edge_index, weights = self.chebconvs()
            return convs[0](x, edge_index, weights[0])
        raise KeyError(method)

    def zero_grad(self, method):
        self.x.grad = None
        for p in self.params(method):
            p.grad = None

    def step(self, method):
        self.zero_grad(method)
        out = self.forward(method)
        out.backward(self.grad)
        return out

    def prepare(self, method):
        """Build what a method precomputes once per mesh (outside the timings)."""
        if method == "released":
            self.block_coo()
        elif method.startswith("chebconv"):
            self.chebconvs()


# --------------------------------------------------------------------------
# Measurements
# --------------------------------------------------------------------------

def _storages(t):
    if t.layout == torch.strided:
        return [t.untyped_storage()]
    if t.layout == torch.sparse_coo:
        return [t._indices().untyped_storage(), t._values().untyped_storage()]
    if t.layout in (torch.sparse_csr, torch.sparse_csc, torch.sparse_bsr, torch.sparse_bsc):
        idx = (t.crow_indices(), t.col_indices()) if t.layout in (torch.sparse_csr, torch.sparse_bsr) \
            else (t.ccol_indices(), t.row_indices())
        return [i.untyped_storage() for i in idx] + [t.values().untyped_storage()]
    return []


def saved_tensor_bytes(problem, method) -> int:
    """Unique storage bytes saved by autograd during one forward."""
    seen = {}

    def pack(t):
        for s in _storages(t):
            if s.nbytes() > 0:
                seen[(s.device.type, s.device.index, s.data_ptr())] = s.nbytes()
        return t

    problem.zero_grad(method)
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        out = problem.forward(method)
    del out
    return sum(seen.values())


def time_all(problem, methods, reps, warmup):
    """Interleaved timings; returns ``{method: {phase: [seconds]}}``."""
    dev = problem.device
    samples = {m: {"fwd": [], "infer": [], "fwd+bwd": []} for m in methods}

    for rep in range(warmup + reps):
        for m in rotated(methods, rep):
            problem.zero_grad(m)
            t_fwd, out = timed(lambda: problem.forward(m), dev)
            del out
            with torch.no_grad():
                t_inf, out = timed(lambda: problem.forward(m), dev)
            del out
            t_fb, out = timed(lambda: problem.step(m), dev)
            del out
            if rep >= warmup:
                samples[m]["fwd"].append(t_fwd)
                samples[m]["infer"].append(t_inf)
                samples[m]["fwd+bwd"].append(t_fb)
    return samples


def _proc_status_kib(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise KeyError(field)


def peak_child(args):
    """Run inside a subprocess: print the peak memory of one training step of a method."""
    saved = torch.load(args._operator)
    problem = Problem(args, saved["index"], saved["weight"], saved["num_nodes"])
    m = args._peak_method
    problem.prepare(m)
    out = problem.step(m)  # warm-up: caches, allocator, lazy initialisation
    del out
    problem.zero_grad(m)
    gc.collect()
    result = {"method": m}
    if problem.device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
        problem.step(m)
        torch.cuda.synchronize()
        result.update(kind="cuda max_memory_allocated delta",
                      peak_bytes=torch.cuda.max_memory_allocated() - base)
    else:
        try:
            ctypes.CDLL("libc.so.6").malloc_trim(0)
        except OSError:
            pass
        base_kib = _proc_status_kib("VmRSS")
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")  # reset VmHWM to the current RSS
            kind = "VmHWM - VmRSS (clear_refs)"
        except OSError:
            kind = "VmHWM - VmRSS (HWM not reset: lower bound may include setup)"
        problem.step(m)  # the high-water mark covers everything it allocated
        peak_kib = _proc_status_kib("VmHWM")
        result.update(kind=kind, peak_bytes=max(0, peak_kib - base_kib) * 1024,
                      base_rss_bytes=base_kib * 1024)
    print("PEAK_JSON " + json.dumps(result))


def peak_memory(args, methods, operator_path):
    out = {}
    for m in methods:
        cmd = [sys.executable, "-m", "benchmarks", "speed", "layer", "--_peak-method", m,
               "--_operator", operator_path] + _forwarded_args(args)
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("PEAK_JSON ")]
        if proc.returncode != 0 or not line:
            out[m] = {"error": (proc.stderr or proc.stdout)[-2000:]}
        else:
            out[m] = json.loads(line[-1][len("PEAK_JSON "):])
    return out


def _forwarded_args(args):
    keys = ["K", "H", "C", "c_in", "c_out", "device", "dtype", "seed", "threads"]
    res = []
    for k in keys:
        v = getattr(args, k)
        if v is not None:
            res += ["--" + k.replace("_", "-"), str(v)]
    return res


def rel_err(a, b):
    a, b = a.detach().double(), b.detach().double()
    denom = b.abs().max().clamp_min(1e-300)
    return {"max_abs_over_max": float((a - b).abs().max() / denom),
            "fro": float((a - b).norm() / b.norm().clamp_min(1e-300))}


def check_equal(problem, tol):
    """``acs`` vs ``released`` (and vs the reference), output and gradients."""
    res = {}
    outs, grads = {}, {}
    for m in ("acs", "released", "reference"):
        out = problem.step(m)
        outs[m] = out.detach().clone()
        grads[m] = problem.x.grad.detach().clone()
    for other in ("released", "reference"):
        res[f"acs_vs_{other}"] = {"out": rel_err(outs["acs"], outs[other]),
                                  "grad_x": rel_err(grads["acs"], grads[other])}
    # released Linear_k weight grads -> ACS parameter grads
    problem.step("released")
    from benchmarks.speed.released_acscnn import linear_to_acs
    gw0, gw = linear_to_acs([lin.weight.grad for lin in problem.released.lins], problem.H,
                            problem.c_in, problem.c_out, gradient=True)
    problem.step("acs")
    res["acs_vs_released"]["grad_weight_0"] = rel_err(problem.acs.weight_0.grad, gw0)
    res["acs_vs_released"]["grad_weight"] = rel_err(problem.acs.weight.grad, gw)
    worst = max(v["max_abs_over_max"] for k, d in res.items() if k == "acs_vs_released"
                for v in d.values())
    res["tolerance"] = tol
    res["acs_equals_released"] = bool(worst <= tol)
    res["worst_relative"] = worst
    return res


def bf16_accuracy(problem):
    """Errors of the fp32 and bf16 fast paths against a float64 evaluation."""
    dev = problem.device
    x64 = problem.x.detach().double().requires_grad_()
    c = problem.acs
    w0 = c.weight_0.detach().double().requires_grad_()
    w = c.weight.detach().double().requires_grad_()
    ew = problem.albo_weight.double()
    out64 = acs_functional.acs_chebyshev(x64, problem.albo_index, ew, w0, w)
    g64 = torch.autograd.grad(out64, (x64, w0, w), problem.grad.double())
    res = {}
    for m in ("acs", "acs_bf16"):
        if m == "acs_bf16" and dev.type not in ("cpu", "cuda"):
            continue
        out = problem.step(m) - c.bias.detach()
        gx, gw0, gw = problem.x.grad, c.weight_0.grad, c.weight.grad
        res[m] = {"out": rel_err(out, out64), "grad_x": rel_err(gx, g64[0]),
                  "grad_weight_0": rel_err(gw0, g64[1]), "grad_weight": rel_err(gw, g64[2])}
    return res


# --------------------------------------------------------------------------

def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--mesh", default=str(FAUST_DEFAULT), help="a .ply mesh (default: FAUST tr_reg_000)")
    p.add_argument("--synthetic", action="store_true", help="use a generated torus of about --n vertices")
    p.add_argument("--n", type=int, default=6890, help="vertices of the synthetic mesh")
    p.add_argument("--K", type=int, default=16)
    p.add_argument("--H", type=int, default=8)
    p.add_argument("--C", type=int, default=64, help="channels in and out")
    p.add_argument("--c-in", type=int, default=None)
    p.add_argument("--c-out", type=int, default=None)
    p.add_argument("--reps", type=int, default=7)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    p.add_argument("--methods", default=",".join(DEFAULT_METHODS),
                   help=f"comma-separated, from {','.join(ALL_METHODS)} (reference is slow: "
                        "several seconds per step)")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tol", type=float, default=1e-5)
    p.add_argument("--no-peak", action="store_true", help="skip the peak-memory subprocesses")
    p.add_argument("--out", default=str(REPO / "results" / "layer_speed.json"))
    p.add_argument("--_peak-method", dest="_peak_method", default=None, help=argparse.SUPPRESS)
    p.add_argument("--_operator", dest="_operator", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args._peak_method:
        return peak_child(args)
    if args.device == "cuda" and not torch.cuda.is_available():
        p.error("--device cuda: CUDA is not available")

    methods = [m for m in args.methods.split(",") if m]
    unknown = set(methods) - set(ALL_METHODS)
    if unknown:
        p.error(f"unknown methods {sorted(unknown)}; choose from {ALL_METHODS}")

    t0 = time.perf_counter()
    albo_index, albo_weight, num_nodes, mesh_name = load_operator(args)
    print(f"mesh: {mesh_name}, N={num_nodes}, pattern nnz={albo_index.size(1)}, "
          f"H={args.H} ({time.perf_counter() - t0:.2f} s)")
    problem = Problem(args, albo_index, albo_weight, num_nodes)
    for m in methods:
        problem.prepare(m)
    print(f"K={args.K}, {problem.c_in}->{problem.c_out}, device={args.device}, "
          f"dtype={args.dtype}, threads={torch.get_num_threads()}, load={os.getloadavg()}")

    checks = check_equal(problem, args.tol)
    print(f"acs vs released: worst relative difference {checks['worst_relative']:.2e} "
          f"(out, grad x, grad weights; tol {args.tol:g}) -> "
          f"{'SAME' if checks['acs_equals_released'] else 'DIFFERENT'}")
    accuracy = bf16_accuracy(problem) if "acs_bf16" in methods else None
    if accuracy:
        for m, d in accuracy.items():
            print(f"{m} vs float64: " + ", ".join(
                f"{k} {v['fro']:.1e}" for k, v in d.items()) + " (relative Frobenius)")

    saved = {m: saved_tensor_bytes(problem, m) for m in methods}
    cache_bytes = acs_functional.operator_cache_nbytes()

    load_before = os.getloadavg()
    samples = time_all(problem, methods, args.reps, args.warmup)
    load_after = os.getloadavg()

    peaks = {}
    if not args.no_peak:
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "operator.pt")
            torch.save({"index": albo_index, "weight": albo_weight, "num_nodes": num_nodes}, path)
            peaks = peak_memory(args, methods, path)

    med = {m: {ph: statistics.median(v) for ph, v in s.items()} for m, s in samples.items()}
    ratios = {}
    for base in ("released", "chebconv_xH"):
        if base in med:
            ratios[base] = {m: {ph: med[m][ph] / med[base][ph] for ph in med[m]} for m in med}
            ratios[base + "_saved"] = {m: (saved[m] / saved[base] if saved[base] else None)
                                       for m in saved}

    # ---- table
    hdr = (f"{'method':<13}{'fwd ms':>9}{'infer ms':>10}{'fwd+bwd ms':>12}{'saved MiB':>11}"
           f"{'peak MiB':>10}{'fb/released':>13}{'fb/chebxH':>11}{'saved/rel':>11}")
    print()
    print(hdr)
    print("-" * len(hdr))
    for m in methods:
        pk = peaks.get(m, {}).get("peak_bytes")
        r_rel = ratios.get("released", {}).get(m, {}).get("fwd+bwd")
        r_cheb = ratios.get("chebconv_xH", {}).get(m, {}).get("fwd+bwd")
        r_saved = ratios.get("released_saved", {}).get(m)
        f = lambda v, spec: (format(v, spec) if v is not None else "-")  # noqa: E731
        print(f"{m:<13}{med[m]['fwd'] * 1e3:>9.1f}{med[m]['infer'] * 1e3:>10.1f}"
              f"{med[m]['fwd+bwd'] * 1e3:>12.1f}{saved[m] / MiB:>11.2f}"
              f"{f(pk / MiB if pk is not None else None, '.1f'):>10}"
              f"{f(r_rel, '.3f'):>13}{f(r_cheb, '.3f'):>11}{f(r_saved, '.4f'):>11}")
    print(f"(medians of {args.reps} interleaved reps after {args.warmup} warm-up; "
          f"load average {load_before[0]:.1f} -> {load_after[0]:.1f} on {os.cpu_count()} CPUs; "
          f"fast-path operator cache {cache_bytes / MiB:.1f} MiB, shared by all layers on this mesh)")
    for m, d in peaks.items():
        if "error" in d:
            print(f"peak memory of {m} failed: {d['error'][-300:]}")

    result = {
        "config": {"mesh": mesh_name, "N": num_nodes, "nnz_pattern": int(albo_index.size(1)),
                   "K": args.K, "H": args.H, "c_in": problem.c_in, "c_out": problem.c_out,
                   "device": args.device, "dtype": args.dtype, "reps": args.reps,
                   "warmup": args.warmup, "threads": torch.get_num_threads(),
                   "torch": torch.__version__, "python": platform.python_version(),
                   "cpu": cpu_model(),
                   "cuda_device": (torch.cuda.get_device_name() if args.device == "cuda" else None),
                   "load_average_before": load_before, "load_average_after": load_after,
                   "command": script_command(argv, "speed layer")},
        "median_ms": {m: {ph: v * 1e3 for ph, v in d.items()} for m, d in med.items()},
        "samples_ms": {m: {ph: [x * 1e3 for x in v] for ph, v in d.items()} for m, d in samples.items()},
        "saved_for_backward_bytes": saved,
        "operator_cache_bytes": cache_bytes,
        "peak_memory": peaks,
        "ratios": ratios,
        "checks": checks,
        "bf16_accuracy": accuracy,
    }
    write_json(args.out, result)
    print(f"wrote {args.out}")
    return result
