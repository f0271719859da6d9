r"""Chebyshev filtering with H operators that share one sparsity pattern.

``edge_index [2, E]`` (source, target) and ``edge_weight [E, H]`` define
:math:`(\tilde L_h x)_i = \sum_{e:\,target_e = i} w_{e,h}\, x_{source_e}`.
The filter is

.. math::
    \mathrm{out} = x \Theta_0 + \sum_{h=1}^{H} \sum_{k=1}^{K-1}
    T_k(\tilde L_h)\, x\, \Theta_{h,k}.

:func:`acs_chebyshev_reference` is the plain-autograd definition.
:func:`acs_chebyshev` computes the same numbers with a custom autograd function
that keeps no Chebyshev term for the backward pass:

* **Layout.** Features of all angles are stored interleaved, ``[N, H, C]``
  (row ``i*H + h`` of an ``[N*H, C]`` matrix). Since the ``H`` operators share
  one pattern, they form a single sparse matrix on that layout, a
  block-diagonal matrix with permuted rows and columns (``B[(i,h),(j,h)] =
  L_h[i,j]``), stored as one CSR. One CSR product advances the recursion for
  all angles at once, and the result viewed as ``[N, H*C]`` is already the
  left operand of the dense product with ``Θ_k`` viewed as ``[H*C, C_out]``:
  one GEMM per order, with no permutes. (Gathering several orders into one
  wider GEMM was measured: no faster than one ``[N, H*C] x [H*C, C_out]``
  GEMM per order, which already runs near the machine's GEMM peak, and it
  costs a copy per order.) Two related CSRs on the same entries
  start the recursion from an untiled ``[N, C]`` input (``S[(i,h), j] =
  L_h[i,j]``) and sum a result over the angles (``R[i, (j,h)] =
  L_h[i,j]``). The transposed operators (for the backward pass) are built the
  same way from the transposed pattern; they are a permutation of the same
  values.
* **Recursion in place.** ``T_{k+1} = 2 B T_k - T_{k-1}`` is one
  ``addmm(beta=-1, alpha=2)`` written over ``T_{k-1}``'s buffer: two feature
  buffers live at a time, whatever ``K``.
* **Forward** runs the recursion on ``x`` (width ``H*C_in``) and accumulates
  ``T_k Θ_k`` into the output; when ``C_out < C_in`` it instead runs a Clenshaw
  recursion on ``y_k = x Θ_k`` (width ``H*C_out``).
* **Backward** saves only the inputs. The adjoint ``T_k(L)^T = T_k(L^T)`` and
  ``T_k(L^T) (G Θ^T) = (T_k(L^T) G) Θ^T`` give two schedules, picked by cost:

  - *adjoint*: one recursion ``U_k = T_k(L^T) G`` (width ``H*C_out``) yields
    both ``dΘ_{h,k} = x^T U_{h,k}`` and ``dx = G Θ_0^T + Σ_k U_k Θ_k^T``;
  - *recompute*: the forward recursion on ``x`` again for ``dΘ_{h,k} =
    (T_k(L_h) x)^T G``, and a Clenshaw recursion on ``G Θ_k^T`` with ``L^T`` for
    ``dx`` (both width ``H*C_in``: the choice when ``C_in`` is much smaller
    than ``C_out``, e.g. a first layer on 1 input channel).

* **Caching.** The CSR index arrays depend only on ``edge_index`` and are
  cached per tensor (looked up by identity and version counter, weakly
  referenced: an entry dies with its tensor; at most 4 entries); the CSR
  values per ``edge_weight`` tensor likewise, so all layers of a network,
  forward and backward, share one set. A hit is only used after its key
  tensors are compared, element for element, with a copy taken when the entry
  was built: a change that bypasses the version counter (through ``.data``, a
  numpy array or DLPack capsule sharing the memory, ``t.data = other``)
  rebuilds the operators instead of reusing stale ones. The comparison is one
  pass over ``edge_index`` and ``edge_weight``, far below one sparse product.
  Indices are int32 when they fit (what MKL's LP64
  interface takes; int64 indices would be converted on every product).
  Nothing is cached for tensors created in inference mode.
* **Double backward.** When the backward pass is itself recorded
  (``create_graph=True``: gradient penalties, Hessian-vector products) it is
  computed by differentiating :func:`acs_chebyshev_reference` with autograd
  instead of the fused backward: differentiable again, slower, same numbers.
* **torch.compile.** Under compilation the fast path is the custom operator
  ``torch_acs::acs_chebyshev`` (a fake kernel gives the output shape; its
  autograd formula calls ``torch_acs::acs_chebyshev_backward``), so dynamo
  traces the filter as one node, with no graph break. The operators run the
  same forward and backward as eager mode and share its caches; eager calls
  skip the dispatcher and use the autograd function directly.

Fallbacks to the reference (plain autograd): ``edge_weight.requires_grad``
(gradients for the operator itself), graphs with no nodes or no edges, and
dtypes without a sparse CSR product on the device (e.g. ``bfloat16`` on CPU).

Mixed precision: with ``gemm_dtype=torch.bfloat16`` (or inside
``torch.autocast`` with a 16-bit dtype) the dense products run in that dtype
(AMX/tensor cores), while the sparse recursion and every accumulation stay in
the input dtype; the output has the input dtype.

Everything is deterministic on CPU (MKL CSR products split rows over threads;
no atomics, no scatter-add).
"""
from __future__ import annotations

import threading
import warnings
import weakref
from collections import OrderedDict
from typing import Callable, Iterator, Optional, Tuple

import torch
from torch import Tensor

__all__ = ["acs_chebyshev", "acs_chebyshev_reference", "propagate_all_angles",
           "clear_operator_cache", "operator_cache_nbytes"]


def propagate_all_angles(x: Tensor, edge_index: Tensor, edge_weight: Tensor) -> Tensor:
    """``[N, H, C] -> [N, H, C]``: apply each ``L~_h`` to its own slice (gather-scatter).

    Args:
        x: ``[N, H, C]`` features, one slice per angle.
        edge_index: ``[2, E]`` (source, target).
        edge_weight: ``[E, H]``.

    Returns: ``[N, H, C]``, slice ``h`` being ``L~_h x[:, h]``.
    """
    src, tgt = edge_index[0], edge_index[1]
    msg = x.index_select(0, src) * edge_weight.unsqueeze(-1)
    return torch.zeros_like(x).index_add_(0, tgt, msg)


def acs_chebyshev_reference(x: Tensor, edge_index: Tensor, edge_weight: Tensor,
                            weight_0: Tensor, weight: Tensor) -> Tensor:
    """Plain-autograd reference of the filter.

    Args:
        x: ``[N, C_in]``.
        edge_index: ``[2, E]``.
        edge_weight: ``[E, H]``.
        weight_0: ``[C_in, C_out]`` (:math:`\\Theta_0`, shared by all angles).
        weight: ``[K-1, H, C_in, C_out]`` (:math:`\\Theta_{h,k}`, k >= 1).

    Returns: ``[N, C_out]``.
    """
    num_angles = edge_weight.size(1)
    out = x @ weight_0
    if weight.size(0) == 0:
        return out
    t_prev = x.unsqueeze(1).expand(-1, num_angles, -1)
    t_curr = propagate_all_angles(t_prev, edge_index, edge_weight)
    out = out + torch.einsum("nhc,hco->no", t_curr, weight[0])
    for k in range(1, weight.size(0)):
        t_next = 2 * propagate_all_angles(t_curr, edge_index, edge_weight) - t_prev
        out = out + torch.einsum("nhc,hco->no", t_next, weight[k])
        t_prev, t_curr = t_curr, t_next
    return out


# --------------------------------------------------------------------------
# Operators on the interleaved [N*H, C] layout
# --------------------------------------------------------------------------

def _csr(crow: Tensor, col: Tensor, val: Tensor, size: Tuple[int, int]) -> Tensor:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Sparse CSR tensor support is in beta.*")
        return torch.sparse_csr_tensor(crow, col, val, size, check_invariants=False)


def _index_dtype(nnz: int, size: int) -> torch.dtype:
    """CSR index dtype: int32 when it fits. MKL (LP64, as in the PyTorch wheels)
    takes int32 indices; int64 ones would be converted on every product."""
    return torch.int32 if max(nnz, size) < 2**31 - 1 else torch.int64


class _Side:
    """Index arrays of one direction of the pattern (``L`` or ``L^T``).

    ``rows``/``cols`` are the entries sorted by (row, col); ``perm`` maps them
    to positions in ``edge_index`` (``None``: already in that order).
    """

    def __init__(self, rows: Tensor, cols: Tensor, perm: Optional[Tensor],
                 num_nodes: int, num_angles: int):
        self.num_nodes, self.num_angles = num_nodes, num_angles
        self.rows, self.cols, self.perm = rows, cols, perm
        deg = torch.bincount(rows, minlength=num_nodes)
        self.deg = deg
        self.seg = torch.zeros(num_nodes + 1, dtype=torch.long, device=rows.device)
        torch.cumsum(deg, 0, out=self.seg[1:])
        self._block = None
        self._reduce = None

    def _flat_source(self) -> Tensor:
        """``[E, H]``: position in ``edge_weight.reshape(-1)`` of sorted entry (e, h)."""
        e = self.perm if self.perm is not None else torch.arange(
            self.rows.numel(), device=self.rows.device)
        h = torch.arange(self.num_angles, device=self.rows.device)
        return e.unsqueeze(1) * self.num_angles + h

    def block(self):
        """``(crow, col_block, col_stack, gather)`` of ``B`` (rows ``(i,h)``, cols
        ``(j,h)``) and ``S`` (rows ``(i,h)``, cols ``j``); both share ``crow`` and
        the value order ``edge_weight.reshape(-1)[gather]``."""
        if self._block is None:
            N, H = self.num_nodes, self.num_angles
            dev = self.rows.device
            E = self.rows.numel()
            h = torch.arange(H, device=dev)
            row_start = self.seg[self.rows]
            offset = torch.arange(E, device=dev) - row_start
            # entry (e, h) goes to row (i, h), whose entries start at seg[i]*H + h*deg[i]
            pos = (row_start * H + offset).unsqueeze(1) + h * self.deg[self.rows].unsqueeze(1)
            pos = pos.reshape(-1)
            gather = torch.empty(E * H, dtype=torch.long, device=dev)
            gather[pos] = self._flat_source().reshape(-1)
            col_block = torch.empty(E * H, dtype=torch.long, device=dev)
            col_block[pos] = (self.cols.unsqueeze(1) * H + h).reshape(-1)
            col_stack = torch.empty(E * H, dtype=torch.long, device=dev)
            col_stack[pos] = self.cols.unsqueeze(1).expand(E, H).reshape(-1)
            crow = torch.empty(N * H + 1, dtype=torch.long, device=dev)
            crow[:-1] = (self.seg[:-1].unsqueeze(1) * H + h * self.deg.unsqueeze(1)).reshape(-1)
            crow[-1] = E * H
            idx = _index_dtype(E * H, N * H)
            self._block = (crow.to(idx), col_block.to(idx), col_stack.to(idx), gather.to(idx))
        return self._block

    def reduce(self):
        """``(crow, col, gather)`` of ``R`` (rows ``i``, cols ``(j,h)``): ``R b =
        sum_h L_h b_h``. ``gather`` is ``None`` when the values are
        ``edge_weight.reshape(-1)`` as is."""
        if self._reduce is None:
            H = self.num_angles
            h = torch.arange(H, device=self.rows.device)
            crow = self.seg * H
            col = (self.cols.unsqueeze(1) * H + h).reshape(-1)
            idx = _index_dtype(col.numel(), self.num_nodes * H)
            gather = None if self.perm is None else self._flat_source().reshape(-1).to(idx)
            self._reduce = (crow.to(idx), col.to(idx), gather)
        return self._reduce

    def nbytes(self) -> int:
        ts = [self.rows, self.cols, self.deg, self.seg]
        if self.perm is not None:
            ts.append(self.perm)
        for group in (self._block, self._reduce):
            if group is not None:
                ts.extend(t for t in group if t is not None)
        return sum(t.numel() * t.element_size() for t in ts)


class _Pattern:
    """Everything derived from ``edge_index`` alone."""

    def __init__(self, edge_index: Tensor, num_nodes: int, num_angles: int):
        # copies: nothing here may keep edge_index alive (see _IdentityCache)
        src = edge_index[0].to(torch.long, copy=True)
        tgt = edge_index[1].to(torch.long, copy=True)
        n = num_nodes
        key = tgt * n + src
        perm_f = None
        if key.numel() > 1 and not bool((key[1:] >= key[:-1]).all()):
            perm_f = torch.argsort(key, stable=True)
        perm_t = torch.argsort(src * n + tgt, stable=True)
        fwd_rows, fwd_cols = (tgt, src) if perm_f is None else (tgt[perm_f], src[perm_f])
        self.sides = {
            "fwd": _Side(fwd_rows, fwd_cols, perm_f, num_nodes, num_angles),
            "bwd": _Side(src[perm_t], tgt[perm_t], perm_t, num_nodes, num_angles),
        }
        self.num_nodes, self.num_angles = num_nodes, num_angles

    def nbytes(self) -> int:
        return sum(s.nbytes() for s in self.sides.values())


class _Operators:
    """The CSR operators of one (pattern, edge_weight, dtype), built on demand."""

    def __init__(self, pattern: _Pattern):
        # No reference to edge_weight is kept (not even a view), so that the
        # cache entry dies with the tensor it was built from.
        self.pattern = pattern
        self._ops = {}

    @staticmethod
    def _values(edge_weight: Tensor, gather: Optional[Tensor]) -> Tensor:
        flat = edge_weight.reshape(-1)
        return flat.clone() if gather is None else flat.index_select(0, gather)

    def get(self, kind: str, side: str, edge_weight: Tensor) -> Tensor:
        """``kind`` in ``block`` ([NH, NH]), ``stack`` ([NH, N]), ``reduce`` ([N, NH]);
        ``edge_weight`` must be the tensor these operators were cached for."""
        op = self._ops.get((kind, side))
        if op is None:
            s = self.pattern.sides[side]
            N, H = s.num_nodes, s.num_angles
            if kind == "reduce":
                crow, col, gather = s.reduce()
                op = _csr(crow, col, self._values(edge_weight, gather), (N, N * H))
            else:
                crow, col_block, col_stack, gather = s.block()
                other = self._ops.get(("stack" if kind == "block" else "block", side))
                vals = other.values() if other is not None else self._values(edge_weight, gather)
                if kind == "block":
                    op = _csr(crow, col_block, vals, (N * H, N * H))
                else:
                    op = _csr(crow, col_stack, vals, (N * H, N))
            self._ops[(kind, side)] = op
        return op

    def nbytes(self) -> int:
        seen, total = set(), 0
        for op in self._ops.values():
            v = op.values()
            if v.data_ptr() not in seen:
                seen.add(v.data_ptr())
                total += v.numel() * v.element_size()
        return total


class _IdentityCache:
    """A small LRU keyed by tensor identity and version counter, verified by content.

    Entries hold weak references to the key tensors: an entry is dropped as
    soon as one of its tensors is freed (so a reused ``id`` never hits a stale
    entry, and operators of meshes no longer in use do not linger), and an
    in-place change (which bumps ``_version``) misses. Changes that leave the
    version counter alone (``t.data.mul_()``, a numpy view, ``t.data = u``)
    are caught by comparing the key tensors with the copies stored in the
    entry (:func:`torch.equal`, plus shape, dtype and device). Cached values
    must not reference the key tensors.
    """

    def __init__(self, maxsize: int):
        self.maxsize = maxsize
        self._data: "OrderedDict[tuple, tuple]" = OrderedDict()
        self._lock = threading.RLock()  # weakref callbacks may run while it is held

    @staticmethod
    def _key(tensors, extra) -> Optional[tuple]:
        try:
            return tuple((id(t), t._version) for t in tensors) + tuple(extra)
        except RuntimeError:  # inference tensors have no version counter
            return None

    @staticmethod
    def _copy(t: Tensor):
        return t.detach().clone()

    @staticmethod
    def _same(copies, tensors) -> bool:
        return all(c.shape == t.shape and c.dtype == t.dtype and c.device == t.device
                   and torch.equal(c, t) for c, t in zip(copies, tensors))

    def get(self, tensors, extra, build: Callable):
        key = self._key(tensors, extra)
        if key is None or self.maxsize <= 0:
            return build()
        with self._lock:
            hit = self._data.get(key)
            if hit is not None:
                refs, copies, value = hit
                if all(r() is t for r, t in zip(refs, tensors)) and self._same(copies, tensors):
                    self._data.move_to_end(key)
                    return value
                del self._data[key]
        value = build()
        def discard(_ref, key=key, data=self._data, lock=self._lock):
            with lock:
                data.pop(key, None)

        try:
            refs = tuple(weakref.ref(t, discard) for t in tensors)
        except TypeError:
            return value
        copies = tuple(self._copy(t) for t in tensors)
        with self._lock:
            self._data[key] = (refs, copies, value)
            while len(self._data) > self.maxsize:
                self._data.popitem(last=False)
        return value

    def __len__(self):
        return len(self._data)

    def values(self):
        with self._lock:
            return [v for refs, _, v in self._data.values() if all(r() is not None for r in refs)]

    def copies_nbytes(self) -> int:
        """Bytes of the key copies kept for verification."""
        with self._lock:
            return sum(c.numel() * c.element_size()
                       for _, copies, _ in self._data.values() for c in copies)

    def clear(self):
        with self._lock:
            self._data.clear()


_PATTERNS = _IdentityCache(maxsize=4)
_OPERATORS = _IdentityCache(maxsize=4)


def clear_operator_cache():
    """Drop every cached pattern and operator."""
    _PATTERNS.clear()
    _OPERATORS.clear()


def operator_cache_nbytes() -> int:
    """Bytes held by the operator caches (index arrays, CSR values and the
    copies of the key tensors that every hit is checked against)."""
    return (sum(p.nbytes() for p in _PATTERNS.values())
            + sum(o.nbytes() for o in _OPERATORS.values())
            + _PATTERNS.copies_nbytes() + _OPERATORS.copies_nbytes())


def _operators(edge_index: Tensor, edge_weight: Tensor, num_nodes: int,
               cache: bool) -> _Operators:
    H = edge_weight.size(1)
    if not cache:
        return _Operators(_Pattern(edge_index, num_nodes, H))
    pattern = _PATTERNS.get((edge_index,), (num_nodes, H, str(edge_index.device)),
                            lambda: _Pattern(edge_index, num_nodes, H))
    return _OPERATORS.get((edge_index, edge_weight),
                          (num_nodes, H, edge_weight.dtype, str(edge_weight.device)),
                          lambda: _Operators(pattern))


# --------------------------------------------------------------------------
# Recursions
# --------------------------------------------------------------------------

def _spmm(a: Tensor, b: Tensor) -> Tensor:
    """``a @ b`` for a CSR ``a``, into a fresh uninitialised buffer (``beta=0``:
    MKL and cuSPARSE do not read it). ``torch.mm`` would zero-fill a result,
    compute into a temporary and copy it over: three passes instead of one."""
    out = torch.empty(a.size(0), b.size(1), dtype=b.dtype, device=b.device)
    return torch.addmm(out, a, b, beta=0, alpha=1, out=out)


def _recurrence(stack: Tensor, block: Tensor, z: Tensor, n: int) -> Iterator[Tuple[int, Tensor]]:
    """Yields ``(k-1, T_k(L) z)`` for ``k = 1..n`` as ``[N*H, C]`` (all angles).

    The yielded buffer is overwritten two steps later: consume it at once.
    """
    N, C = z.shape
    H = stack.size(0) // max(N, 1)
    t_curr = _spmm(stack, z)
    yield 0, t_curr
    if n == 1:
        return
    t_prev = torch.empty(N * H, C, dtype=z.dtype, device=z.device)  # T_0 tiled; never a view of z
    t_prev.view(N, H, C).copy_(z.unsqueeze(1))
    for k in range(1, n):
        torch.addmm(t_prev, block, t_curr, beta=-1, alpha=2, out=t_prev)
        t_prev, t_curr = t_curr, t_prev
        yield k, t_curr


def _clenshaw(block: Tensor, reduce: Tensor, y: Callable[[int], Tensor],
              add_y: Callable[[int, Tensor], None], n: int, N: int, H: int) -> Tensor:
    """``sum_h sum_{k=1}^n T_k(A_h) y_k`` as ``[N, C]``.

    ``y(k-1)`` returns a fresh ``y_k`` ``[N*H, C]``; ``add_y(k-1, buf)`` adds it
    into ``buf``. ``b_k = y_k + 2 A b_{k+1} - b_{k+2}`` and the sum is
    ``A b_1 - b_2`` (no ``k = 0`` term), summed over the angles by ``reduce``.
    """
    b_next = y(n - 1)  # b_n
    if n == 1:
        return _spmm(reduce, b_next)
    b_curr = y(n - 2)  # b_{n-1} = y_{n-1} + 2 A b_n
    torch.addmm(b_curr, block, b_next, beta=1, alpha=2, out=b_curr)
    for k in range(n - 2, 0, -1):
        torch.addmm(b_next, block, b_curr, beta=-1, alpha=2, out=b_next)
        add_y(k - 1, b_next)
        b_curr, b_next = b_next, b_curr
    out = _spmm(reduce, b_curr)
    out -= b_next.view(N, H, -1).sum(1)
    return out


class _Gemm:
    """Dense products, optionally with operands cast to a 16-bit dtype."""

    def __init__(self, dtype: Optional[torch.dtype]):
        self.dtype = dtype

    def cast(self, t: Tensor) -> Tensor:
        return t if self.dtype is None else t.to(self.dtype)

    def mm(self, a: Tensor, b: Tensor, out_dtype: torch.dtype) -> Tensor:
        """``a @ b``; operands are already cast."""
        r = torch.mm(a, b)
        return r if r.dtype == out_dtype else r.to(out_dtype)

    def addmm_(self, out: Tensor, a: Tensor, b: Tensor) -> None:
        """``out += a @ b``; operands are already cast."""
        if self.dtype is None:
            out.addmm_(a, b)
        else:
            out += torch.mm(a, b)


def _cost(width: int) -> int:
    """Relative cost of one pass of CSR products at this feature width."""
    return width + 4


def _forward(x: Tensor, weight_0: Tensor, weight: Tensor, ops: _Operators, ew: Tensor,
             gemm: _Gemm, mode: str) -> Tensor:
    N, c_in = x.shape
    n, H, _, c_out = weight.shape
    xg = gemm.cast(x)
    out = gemm.mm(xg, gemm.cast(weight_0), x.dtype)
    if n == 0:
        return out
    if mode == "auto":
        mode = "recurrence" if _cost(c_in) <= _cost(c_out) else "clenshaw"
    if mode == "recurrence":
        wk = gemm.cast(weight).reshape(n, H * c_in, c_out)
        for k, t in _recurrence(ops.get("stack", "fwd", ew), ops.get("block", "fwd", ew), x, n):
            gemm.addmm_(out, gemm.cast(t.view(N, H * c_in)), wk[k])
    elif mode == "clenshaw":
        # y_k[(i,h), o] = (x Θ_{h,k})[i, o]: x @ P_k with P_k[c, (h,o)] = Θ_{h,k}[c, o]
        p = gemm.cast(weight.permute(0, 2, 1, 3).reshape(n, c_in, H * c_out))

        def y(k):
            return gemm.mm(xg, p[k], x.dtype).view(N * H, c_out)

        def add_y(k, buf):
            gemm.addmm_(buf.view(N, H * c_out), xg, p[k])

        out += _clenshaw(ops.get("block", "fwd", ew), ops.get("reduce", "fwd", ew), y, add_y, n, N, H)
    else:
        raise ValueError(f"unknown forward mode {mode!r}")
    return out


def _backward(grad: Tensor, x: Tensor, weight_0: Tensor, weight: Tensor, ops: _Operators,
              ew: Tensor, gemm: _Gemm, mode: str, need_x: bool, need_w0: bool, need_w: bool):
    N, c_in = x.shape
    n, H, _, c_out = weight.shape
    gg, xg = gemm.cast(grad), gemm.cast(x)
    grad_x = gemm.mm(gg, gemm.cast(weight_0).t(), x.dtype) if need_x else None
    grad_w0 = gemm.mm(xg.t(), gg, x.dtype) if need_w0 else None
    grad_w = None
    if n == 0:
        return grad_x, grad_w0, (weight.new_zeros(weight.shape) if need_w else None)
    if not (need_x or need_w):
        return grad_x, grad_w0, grad_w
    if mode == "auto":
        adjoint = _cost(c_out)
        recompute = _cost(c_in) * (int(need_w) + int(need_x))
        mode = "adjoint" if adjoint <= recompute else "recompute"
    if need_w:
        grad_w = torch.empty(weight.shape, dtype=weight.dtype, device=weight.device)
    if mode == "adjoint":
        # U_k = T_k(L^T) G: dΘ_{h,k} = x^T U_{h,k}, dx += sum_h U_{h,k} Θ_{h,k}^T
        q = gemm.cast(weight.transpose(-1, -2).reshape(n, H * c_out, c_in)) if need_x else None
        for k, u in _recurrence(ops.get("stack", "bwd", ew), ops.get("block", "bwd", ew), grad, n):
            ug = gemm.cast(u.view(N, H * c_out))
            if need_w:
                gw = gemm.mm(xg.t(), ug, weight.dtype)  # [c_in, (h, o)]
                grad_w[k].copy_(gw.view(c_in, H, c_out).transpose(0, 1))
            if need_x:
                gemm.addmm_(grad_x, ug, q[k])
    elif mode == "recompute":
        if need_w:  # dΘ_{h,k} = (T_k(L_h) x)^T G
            for k, t in _recurrence(ops.get("stack", "fwd", ew), ops.get("block", "fwd", ew), x, n):
                gw = gemm.mm(gemm.cast(t.view(N, H * c_in)).t(), gg, weight.dtype)
                grad_w[k].view(H * c_in, c_out).copy_(gw)
        if need_x:  # dx += sum_h sum_k T_k(L_h^T) (G Θ_{h,k}^T), Clenshaw with L^T
            m = gemm.cast(weight.reshape(n, H * c_in, c_out))

            def y(k):
                return gemm.mm(gg, m[k].t(), x.dtype).view(N * H, c_in)

            def add_y(k, buf):
                gemm.addmm_(buf.view(N, H * c_in), gg, m[k].t())

            grad_x += _clenshaw(ops.get("block", "bwd", ew), ops.get("reduce", "bwd", ew),
                                y, add_y, n, N, H)
    else:
        raise ValueError(f"unknown backward mode {mode!r}")
    return grad_x, grad_w0, grad_w


class ACSChebyshevFunction(torch.autograd.Function):
    """The fast filter; saves only its inputs (``x``, ``Θ``, ``edge_weight``).

    Its backward is the fused one; when the backward itself is recorded
    (``create_graph=True``, e.g. a gradient penalty), it is instead computed
    by differentiating :func:`acs_chebyshev_reference` with plain autograd,
    which is differentiable again (slower, same numbers)."""

    @staticmethod
    def forward(ctx, x, weight_0, weight, edge_weight, ops, gemm_dtype, forward_mode,
                backward_mode, edge_index):
        gemm = _Gemm(gemm_dtype)
        out = _forward(x, weight_0, weight, ops, edge_weight, gemm, forward_mode)
        ctx.save_for_backward(x, weight_0, weight, edge_weight, edge_index)
        ctx.ops, ctx.gemm, ctx.backward_mode = ops, gemm, backward_mode
        return out

    @staticmethod
    def backward(ctx, grad_out):
        x, weight_0, weight, edge_weight, edge_index = ctx.saved_tensors
        need_x, need_w0, need_w = ctx.needs_input_grad[:3]
        if torch.is_grad_enabled():  # create_graph=True: a differentiable backward
            return _differentiable_backward(grad_out, x, weight_0, weight, edge_weight,
                                            edge_index, (need_x, need_w0, need_w))
        with torch.autocast(grad_out.device.type, enabled=False):
            gx, gw0, gw = _backward(grad_out.contiguous().to(x.dtype), x, weight_0, weight,
                                    ctx.ops, edge_weight, ctx.gemm, ctx.backward_mode,
                                    need_x, need_w0, need_w)
        return gx, gw0, gw, None, None, None, None, None, None


def _differentiable_backward(grad_out, x, weight_0, weight, edge_weight, edge_index, needs):
    """``(dx, dΘ_0, dΘ)`` as functions of the inputs and of ``grad_out``, by plain autograd."""
    with torch.enable_grad(), torch.autocast(grad_out.device.type, enabled=False):
        inputs = [t if t.requires_grad else t.detach().requires_grad_(True)
                  for t in (x, weight_0, weight)]
        out = acs_chebyshev_reference(inputs[0], edge_index, edge_weight, inputs[1], inputs[2])
        wanted = [t for t, need in zip(inputs, needs) if need]
        grads = iter(torch.autograd.grad(out, wanted, grad_out.to(out.dtype),
                                         create_graph=True, allow_unused=True))
    gx, gw0, gw = (next(grads) if need else None for need in needs)
    return gx, gw0, gw, None, None, None, None, None, None


# --------------------------------------------------------------------------
# torch.compile: the fast filter as a custom operator
# --------------------------------------------------------------------------
#
# Dynamo cannot trace the fast path (the identity caches, .item() and
# data-dependent shapes while building the CSR index arrays), so under
# torch.compile the filter is one opaque operator, ``torch_acs::acs_chebyshev``,
# with a fake kernel (the output shape) and an autograd formula whose backward
# is a second operator, ``torch_acs::acs_chebyshev_backward``, running the same
# backward as ACSChebyshevFunction. Eager calls keep using the autograd
# function directly (no dispatcher overhead). Both operators build or look up
# the CSR operators themselves, in the same caches as the eager path.

def _is_compiling() -> bool:
    compiler = getattr(torch, "compiler", None)
    if compiler is not None and hasattr(compiler, "is_compiling"):
        return compiler.is_compiling()
    dynamo = getattr(torch, "_dynamo", None)  # older torch
    return bool(dynamo is not None and hasattr(dynamo, "is_compiling") and dynamo.is_compiling())


def _op_forward(x: Tensor, edge_index: Tensor, edge_weight: Tensor, weight_0: Tensor,
                weight: Tensor, gemm_dtype: Optional[torch.dtype], cache: bool,
                forward_mode: str, backward_mode: str) -> Tensor:
    """``torch_acs::acs_chebyshev``: inputs already in ``x``'s dtype, a non-empty
    graph (the fallbacks are decided before the operator is called)."""
    with torch.autocast(x.device.type, enabled=False):
        ops = _operators(edge_index, edge_weight, x.size(0), cache)
        return _forward(x, weight_0, weight, ops, edge_weight, _Gemm(gemm_dtype), forward_mode)


def _op_backward(grad: Tensor, x: Tensor, edge_index: Tensor, edge_weight: Tensor,
                 weight_0: Tensor, weight: Tensor, gemm_dtype: Optional[torch.dtype],
                 cache: bool, backward_mode: str, need_x: bool, need_w0: bool,
                 need_w: bool) -> Tuple[Tensor, Tensor, Tensor]:
    """``torch_acs::acs_chebyshev_backward``: ``(dx, dΘ_0, dΘ)``; a gradient that
    is not needed is an empty tensor."""
    with torch.autocast(x.device.type, enabled=False):
        ops = _operators(edge_index, edge_weight, x.size(0), cache)
        gx, gw0, gw = _backward(grad.contiguous().to(x.dtype), x, weight_0, weight, ops,
                                edge_weight, _Gemm(gemm_dtype), backward_mode,
                                need_x, need_w0, need_w)
    return (x.new_empty(0) if gx is None else gx,
            weight_0.new_empty(0) if gw0 is None else gw0,
            weight.new_empty(0) if gw is None else gw)


def _op_forward_fake(x, edge_index, edge_weight, weight_0, weight, gemm_dtype, cache,
                     forward_mode, backward_mode):
    return x.new_empty(x.shape[0], weight_0.shape[1])


def _op_backward_fake(grad, x, edge_index, edge_weight, weight_0, weight, gemm_dtype, cache,
                      backward_mode, need_x, need_w0, need_w):
    return (x.new_empty(x.shape) if need_x else x.new_empty(0),
            weight_0.new_empty(weight_0.shape) if need_w0 else weight_0.new_empty(0),
            weight.new_empty(weight.shape) if need_w else weight.new_empty(0))


def _op_setup_context(ctx, inputs, output):
    x, edge_index, edge_weight, weight_0, weight, gemm_dtype, cache, _, backward_mode = inputs
    ctx.save_for_backward(x, edge_index, edge_weight, weight_0, weight)
    ctx.gemm_dtype, ctx.cache, ctx.backward_mode = gemm_dtype, cache, backward_mode


def _op_autograd(ctx, grad):
    x, edge_index, edge_weight, weight_0, weight = ctx.saved_tensors
    need_x, need_w0, need_w = (ctx.needs_input_grad[i] for i in (0, 3, 4))
    if not (need_x or need_w0 or need_w):
        return (None,) * 9
    gx, gw0, gw = acs_chebyshev_op_backward(grad, x, edge_index, edge_weight, weight_0, weight,
                                            ctx.gemm_dtype, ctx.cache, ctx.backward_mode,
                                            need_x, need_w0, need_w)
    return (gx if need_x else None, None, None, gw0 if need_w0 else None,
            gw if need_w else None, None, None, None, None)


if hasattr(torch.library, "custom_op"):  # torch >= 2.4
    acs_chebyshev_op = torch.library.custom_op(
        "torch_acs::acs_chebyshev", _op_forward, mutates_args=())
    acs_chebyshev_op_backward = torch.library.custom_op(
        "torch_acs::acs_chebyshev_backward", _op_backward, mutates_args=())
    acs_chebyshev_op.register_fake(_op_forward_fake)
    acs_chebyshev_op_backward.register_fake(_op_backward_fake)
    acs_chebyshev_op.register_autograd(_op_autograd, setup_context=_op_setup_context)
else:  # pragma: no cover - old torch: compiled code calls the autograd function
    acs_chebyshev_op = acs_chebyshev_op_backward = None


def _has_fast_path(x: Tensor) -> bool:
    """Whether the device has the sparse CSR products the fused path needs for ``x``'s dtype."""
    return x.device.type in ("cpu", "cuda") and x.dtype in (torch.float32, torch.float64)


def _autocast_dtype(device_type: str) -> Optional[torch.dtype]:
    try:
        if torch.is_autocast_enabled(device_type):
            return torch.get_autocast_dtype(device_type)
    except (TypeError, RuntimeError, AttributeError):  # older torch / unknown device
        pass
    return None


def acs_chebyshev(x: Tensor, edge_index: Tensor, edge_weight: Tensor,
                  weight_0: Tensor, weight: Tensor, *,
                  gemm_dtype: Optional[torch.dtype] = None, cache: bool = True,
                  forward_mode: str = "auto", backward_mode: str = "auto") -> Tensor:
    """The filter (same contract as :func:`acs_chebyshev_reference`).

    Args:
        x: ``[N, C_in]``.
        edge_index: ``[2, E]`` (source, target).
        edge_weight: ``[E, H]``.
        weight_0: ``[C_in, C_out]``.
        weight: ``[K-1, H, C_in, C_out]``.
        gemm_dtype: run the dense products in this dtype (e.g.
            :obj:`torch.bfloat16`); default: the autocast dtype inside
            :obj:`torch.autocast`, else the input dtype.
        cache: reuse the CSR operators built for these very ``edge_index`` /
            ``edge_weight`` tensors.
        forward_mode: ``"auto"``, ``"recurrence"`` or ``"clenshaw"``.
        backward_mode: ``"auto"``, ``"adjoint"`` or ``"recompute"``.

    Returns: ``[N, C_out]`` in ``x``'s dtype (also under autocast; the layer
    casts to the autocast dtype).

    ``edge_weight.requires_grad`` selects the plain-autograd reference (the
    fast path has no gradient for the operator); so do empty graphs and dtypes
    without a sparse CSR product on the device. The backward is differentiable
    (double backward, through the reference) when recorded with
    ``create_graph=True``. Under :func:`torch.jit.trace` and
    :func:`torch.compile` the fast path is the custom operator
    ``torch_acs::acs_chebyshev``.
    """
    if forward_mode not in ("auto", "recurrence", "clenshaw"):
        raise ValueError(f"forward_mode must be 'auto', 'recurrence' or 'clenshaw' "
                         f"(got {forward_mode!r})")
    if backward_mode not in ("auto", "adjoint", "recompute"):
        raise ValueError(f"backward_mode must be 'auto', 'adjoint' or 'recompute' "
                         f"(got {backward_mode!r})")
    num_nodes = x.size(0)
    if gemm_dtype is None:
        gemm_dtype = _autocast_dtype(x.device.type)
    if (edge_weight.requires_grad or num_nodes == 0 or edge_index.size(1) == 0
            or not _has_fast_path(x)):
        if gemm_dtype is not None and x.is_floating_point() and x.dtype != gemm_dtype:
            with torch.autocast(x.device.type, enabled=False):
                return acs_chebyshev_reference(x, edge_index, edge_weight.to(x.dtype),
                                               weight_0.to(x.dtype), weight.to(x.dtype))
        return acs_chebyshev_reference(x, edge_index, edge_weight, weight_0, weight)
    if gemm_dtype == x.dtype:
        gemm_dtype = None
    with torch.autocast(x.device.type, enabled=False):
        w = edge_weight if edge_weight.dtype == x.dtype else edge_weight.to(x.dtype)
        if acs_chebyshev_op is not None and (_is_compiling() or torch.jit.is_tracing()):
            return acs_chebyshev_op(x, edge_index, w, weight_0.to(x.dtype), weight.to(x.dtype),
                                    gemm_dtype, cache, forward_mode, backward_mode)
        ops = _operators(edge_index, w, num_nodes, cache)
        return ACSChebyshevFunction.apply(x, weight_0.to(x.dtype), weight.to(x.dtype), w, ops,
                                          gemm_dtype, forward_mode, backward_mode, edge_index)
