"""The fast Chebyshev filter (torch_acs.nn.functional.acs_chebyshev) against the reference."""
import itertools

import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from torch_acs import ACSChebConv, ALBOTransform
from torch_acs.geometry import primitives
from torch_acs.nn import functional as F
from torch_acs.nn.functional import acs_chebyshev, acs_chebyshev_reference

MODES = list(itertools.product(["recurrence", "clenshaw"], ["adjoint", "recompute"]))
DEFAULT_THREADS = torch.get_num_threads()


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny problems: one thread avoids OpenMP barriers stalling on a busy machine
    (the determinism test switches back to the default count)."""
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(DEFAULT_THREADS)


def random_operator(num_nodes, num_angles, density=0.25, seed=0, dtype=torch.float64):
    """Random pattern with one self-loop per node, sorted by (target, source); each
    ``L_h`` has max absolute row sum 1, so its spectrum lies in the unit disk."""
    gen = torch.Generator().manual_seed(seed)
    mask = torch.rand(num_nodes, num_nodes, generator=gen) < density
    mask |= torch.eye(num_nodes, dtype=torch.bool)
    tgt, src = mask.nonzero().t()  # row-major: sorted by target, then source
    weight = torch.randn(src.numel(), num_angles, generator=gen, dtype=dtype)
    row_sum = torch.zeros(num_nodes, num_angles, dtype=dtype).index_add_(0, tgt, weight.abs())
    weight = weight / row_sum[tgt]
    return torch.stack([src, tgt]), weight


def mesh_operator(subdivisions=1, num_angles=4):
    pos, face = primitives.icosphere(subdivisions)
    pos = pos * np.array([1.0, 0.8, 1.3]) * (1 + 0.1 * np.sin(3 * pos[:, :1]))
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T))
    data = ALBOTransform(num_angles=num_angles)(data)
    return data.albo_index, data.albo_weight.double(), data.num_nodes


def parameters(num_nodes, num_angles, K, c_in, c_out, seed=1, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(num_nodes, c_in, generator=gen, dtype=dtype)
    w0 = torch.randn(c_in, c_out, generator=gen, dtype=dtype)
    w = torch.randn(K - 1, num_angles, c_in, c_out, generator=gen, dtype=dtype)
    g = torch.randn(num_nodes, c_out, generator=gen, dtype=dtype)
    return x, w0, w, g


def value_and_grads(fn, x, w0, w, g, ew=None):
    leaves = [t.detach().clone().requires_grad_() for t in (x, w0, w)]
    if ew is not None:
        ew = ew.detach().clone().requires_grad_()
    out = fn(leaves[0], ew, leaves[1], leaves[2])
    grads = torch.autograd.grad(out, leaves + ([ew] if ew is not None else []), g,
                                allow_unused=True, materialize_grads=True)
    return out.detach(), grads


def assert_matches_reference(edge_index, edge_weight, x, w0, w, g, rtol=1e-10, **kw):
    fast = value_and_grads(lambda x, _, w0, w: acs_chebyshev(x, edge_index, edge_weight, w0, w, **kw),
                           x, w0, w, g)
    ref = value_and_grads(lambda x, _, w0, w: acs_chebyshev_reference(x, edge_index, edge_weight, w0, w),
                          x, w0, w, g)
    for a, b in zip((fast[0],) + tuple(fast[1]), (ref[0],) + tuple(ref[1])):
        torch.testing.assert_close(a, b, rtol=rtol, atol=rtol * max(1.0, float(b.abs().amax()) if b.numel() else 1.0))


@pytest.mark.parametrize("forward_mode,backward_mode", MODES)
@pytest.mark.parametrize("N,H,K,c_in,c_out", [(23, 3, 6, 4, 5), (17, 2, 5, 6, 2), (20, 1, 4, 3, 3),
                                              (15, 3, 2, 2, 4), (15, 2, 1, 3, 2), (30, 4, 9, 1, 7)])
def test_matches_reference_random(N, H, K, c_in, c_out, forward_mode, backward_mode):
    edge_index, edge_weight = random_operator(N, H, seed=N + H)
    x, w0, w, g = parameters(N, H, K, c_in, c_out)
    assert_matches_reference(edge_index, edge_weight, x, w0, w, g,
                             forward_mode=forward_mode, backward_mode=backward_mode)


@pytest.mark.parametrize("c_in,c_out", [(1, 8), (8, 8), (8, 3)])
def test_matches_reference_mesh(c_in, c_out):
    edge_index, edge_weight, N = mesh_operator(2, num_angles=4)
    x, w0, w, g = parameters(N, 4, 16, c_in, c_out)
    assert_matches_reference(edge_index, edge_weight, x, w0, w, g, rtol=1e-9)  # auto modes
    for fm, bm in MODES:
        assert_matches_reference(edge_index, edge_weight, x, w0, w, g, rtol=1e-9,
                                 forward_mode=fm, backward_mode=bm)


def test_matches_independent_dense_filter():
    from dense import chebyshev_dense, dense_operators
    edge_index, edge_weight, N = mesh_operator(1)
    x, w0, w, _ = parameters(N, 4, 7, 3, 5)
    L = torch.tensor(dense_operators(edge_index, edge_weight, N))
    torch.testing.assert_close(acs_chebyshev(x, edge_index, edge_weight, w0, w),
                               chebyshev_dense(x, L, w0, w), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("forward_mode,backward_mode", MODES)
def test_gradcheck(forward_mode, backward_mode):
    edge_index, edge_weight = random_operator(9, 2, density=0.3, seed=3)
    x, w0, w, _ = parameters(9, 2, 4, 2, 3)
    inputs = tuple(t.requires_grad_() for t in (x, w0, w))

    def fn(x, w0, w):
        return acs_chebyshev(x, edge_index, edge_weight, w0, w,
                             forward_mode=forward_mode, backward_mode=backward_mode)

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-7, rtol=1e-6)
    out = fn(*inputs)
    assert type(out.grad_fn).__name__.startswith("ACSChebyshevFunction")


def test_gradcheck_partial_requires_grad():
    """Only some inputs need grads (e.g. a first layer, a frozen filter)."""
    edge_index, edge_weight = random_operator(9, 2, density=0.3, seed=4)
    x, w0, w, g = parameters(9, 2, 5, 1, 4)
    for needs in [(False, True, True), (True, False, False), (False, False, True)]:
        inputs = [t.clone().requires_grad_(n) for t, n in zip((x, w0, w), needs)]
        fn = lambda *a: acs_chebyshev(a[0], edge_index, edge_weight, a[1], a[2])  # noqa: E731
        assert torch.autograd.gradcheck(fn, tuple(inputs), eps=1e-6, atol=1e-7, fast_mode=True)


def test_small_orders_and_one_angle():
    edge_index, edge_weight = random_operator(12, 1, seed=5)
    for K in (1, 2, 3):
        x, w0, w, g = parameters(12, 1, K, 3, 2)
        assert w.shape[0] == K - 1
        assert_matches_reference(edge_index, edge_weight, x, w0, w, g)
    x, w0, w, _ = parameters(12, 1, 1, 3, 2)
    torch.testing.assert_close(acs_chebyshev(x, edge_index, edge_weight, w0, w), x @ w0)


def test_empty_graphs():
    x, w0, w, _ = parameters(0, 2, 4, 3, 5)
    edge_index = torch.empty(2, 0, dtype=torch.long)
    edge_weight = torch.empty(0, 2, dtype=torch.float64)
    x.requires_grad_()
    out = acs_chebyshev(x, edge_index, edge_weight, w0, w)
    assert out.shape == (0, 5)
    out.sum().backward()
    assert x.grad.shape == (0, 3)
    # nodes but no edges: L = 0, so T_k x = 0 for odd k and (-1)^(k/2) x for even k
    x, w0, w, g = parameters(6, 2, 6, 3, 5)
    out = acs_chebyshev(x, edge_index, edge_weight, w0, w)
    expected = x @ w0 + x @ (-w[1].sum(0) + w[3].sum(0))
    torch.testing.assert_close(out, expected)


def test_edge_weight_requires_grad_falls_back_with_correct_grads():
    """Gradients w.r.t. the operator come from the reference path; check them
    against a dense, differentiable evaluation."""
    from dense import chebyshev_dense
    edge_index, edge_weight = random_operator(10, 2, seed=6)
    x, w0, w, g = parameters(10, 2, 5, 2, 3)

    def dense_fn(x, ew, w0, w):
        L = torch.zeros(2, 10, 10, dtype=ew.dtype).index_put(
            (torch.arange(2).repeat_interleave(ew.size(0)), edge_index[1].repeat(2),
             edge_index[0].repeat(2)), ew.t().reshape(-1), accumulate=True)
        return chebyshev_dense(x, L, w0, w)

    fast = value_and_grads(lambda x, ew, w0, w: acs_chebyshev(x, edge_index, ew, w0, w),
                           x, w0, w, g, ew=edge_weight)
    dense = value_and_grads(dense_fn, x, w0, w, g, ew=edge_weight)
    torch.testing.assert_close(fast[0], dense[0])
    for a, b in zip(fast[1], dense[1]):
        torch.testing.assert_close(a, b)
    assert fast[1][3].abs().sum() > 0
    ew = edge_weight.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda e: acs_chebyshev(x, edge_index, e, w0, w), (ew,))


def test_batched_union_equals_per_graph():
    graphs = [random_operator(14, 3, seed=7), random_operator(9, 3, seed=8)]
    mesh_index, mesh_weight, mesh_n = mesh_operator(1, num_angles=3)
    graphs.append((mesh_index, mesh_weight))
    sizes = [14, 9, mesh_n]
    offsets = np.cumsum([0] + sizes[:-1])
    edge_index = torch.cat([ei + int(o) for (ei, _), o in zip(graphs, offsets)], 1)
    edge_weight = torch.cat([ew for _, ew in graphs])
    x, w0, w, _ = parameters(sum(sizes), 3, 7, 4, 3)
    out = acs_chebyshev(x, edge_index, edge_weight, w0, w)
    parts = [acs_chebyshev(xs, ei, ew, w0, w)
             for (ei, ew), xs in zip(graphs, torch.split(x, sizes))]
    torch.testing.assert_close(out, torch.cat(parts), rtol=1e-12, atol=1e-12)


def test_unsorted_and_int32_edge_index():
    edge_index, edge_weight = random_operator(16, 2, seed=9)
    x, w0, w, g = parameters(16, 2, 6, 3, 3)
    perm = torch.randperm(edge_index.size(1), generator=torch.Generator().manual_seed(0))
    assert_matches_reference(edge_index[:, perm], edge_weight[perm], x, w0, w, g)
    assert_matches_reference(edge_index.int(), edge_weight, x, w0, w, g)


def test_cache_follows_in_place_changes():
    edge_index, edge_weight = random_operator(15, 2, seed=10)
    x, w0, w, _ = parameters(15, 2, 6, 3, 3)
    first = acs_chebyshev(x, edge_index, edge_weight, w0, w)
    edge_weight.mul_(0.5)  # same tensor, new version: the cached values must not be reused
    second = acs_chebyshev(x, edge_index, edge_weight, w0, w)
    torch.testing.assert_close(second, acs_chebyshev_reference(x, edge_index, edge_weight, w0, w))
    assert not torch.allclose(first, second)
    edge_index[0, :] = edge_index[0, torch.randperm(edge_index.size(1))]
    third = acs_chebyshev(x, edge_index, edge_weight, w0, w)
    torch.testing.assert_close(third, acs_chebyshev_reference(x, edge_index, edge_weight, w0, w))
    uncached = acs_chebyshev(x, edge_index, edge_weight, w0, w, cache=False)
    assert torch.equal(third, uncached)


@pytest.mark.parametrize("how", ["data", "numpy", "assign_data", "index_data"])
def test_cache_never_goes_stale(how):
    """Changes that bypass the version counter must not reuse stale operators."""
    edge_index, edge_weight = random_operator(15, 2, seed=13, dtype=torch.float32)
    x, w0, w, _ = (t.float() for t in parameters(15, 2, 6, 3, 3))
    acs_chebyshev(x, edge_index, edge_weight, w0, w)  # fills the cache
    version = (edge_index._version, edge_weight._version)
    if how == "data":
        edge_weight.data.mul_(-3.0)
    elif how == "numpy":
        edge_weight.numpy()[:] *= -3.0
    elif how == "assign_data":
        edge_weight.data = edge_weight.detach() * -3.0
    else:
        edge_index.data[0] = edge_index.data[0, torch.randperm(edge_index.size(1))]
    assert (edge_index._version, edge_weight._version) == version  # invisible to the key
    out = acs_chebyshev(x, edge_index, edge_weight, w0, w)
    torch.testing.assert_close(out, acs_chebyshev_reference(x, edge_index, edge_weight, w0, w),
                               rtol=1e-5, atol=1e-5)


def test_layer_cache_follows_changes_through_data():
    """The issue's case: a layer, its operator changed through ``.data`` between calls."""
    edge_index, edge_weight, N = mesh_operator(1, num_angles=4)
    edge_weight = edge_weight.float()
    conv = ACSChebConv(3, 4, K=6, num_angles=4)
    x = torch.randn(N, 3)
    conv(x, edge_index, edge_weight)
    edge_weight.data.copy_(torch.flip(edge_weight, [1]))
    out = conv(x, edge_index, edge_weight)
    ref = acs_chebyshev_reference(x, edge_index, edge_weight, conv.weight_0, conv.weight)
    torch.testing.assert_close(out, ref + conv.bias, rtol=1e-5, atol=1e-5)


def test_deterministic_on_cpu():
    """Two runs give bitwise-equal outputs and gradients (a size where the
    products run multi-threaded)."""
    torch.set_num_threads(DEFAULT_THREADS)
    edge_index, edge_weight = random_operator(1500, 4, density=0.004, seed=11, dtype=torch.float32)
    x, w0, w, g = parameters(1500, 4, 8, 16, 16, dtype=torch.float32)
    runs = []
    for cache in (True, True, False):
        F.clear_operator_cache()
        out, grads = value_and_grads(
            lambda x, _, w0, w: acs_chebyshev(x, edge_index, edge_weight, w0, w, cache=cache),
            x, w0, w, g)
        runs.append((out,) + tuple(grads))
    for other in runs[1:]:
        for a, b in zip(runs[0], other):
            assert torch.equal(a, b)


def test_float32_close_to_float64():
    edge_index, edge_weight, N = mesh_operator(2, num_angles=4)
    x, w0, w, g = parameters(N, 4, 16, 8, 8)
    out64, grads64 = value_and_grads(
        lambda x, _, w0, w: acs_chebyshev(x, edge_index, edge_weight, w0, w), x, w0, w, g)
    out32, grads32 = value_and_grads(
        lambda x, _, w0, w: acs_chebyshev(x, edge_index, edge_weight.float(), w0, w),
        x.float(), w0.float(), w.float(), g.float())
    for a, b in zip((out32,) + tuple(grads32), (out64,) + tuple(grads64)):
        assert a.dtype == torch.float32
        assert (a.double() - b).norm() / b.norm() < 1e-5


def test_bf16_gemms_and_autocast():
    edge_index, edge_weight, N = mesh_operator(2, num_angles=4)
    x, w0, w, g = (t.float() for t in parameters(N, 4, 8, 8, 8))
    ew = edge_weight.float()
    exact = acs_chebyshev(x, edge_index, ew, w0, w)
    low = acs_chebyshev(x, edge_index, ew, w0, w, gemm_dtype=torch.bfloat16)
    assert low.dtype == torch.float32
    err = (low - exact).norm() / exact.norm()
    assert 0 < err < 2e-2
    with torch.autocast("cpu", dtype=torch.bfloat16):
        auto = acs_chebyshev(x, edge_index, ew, w0, w)
    assert torch.equal(auto, low)
    xr = x.clone().requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = acs_chebyshev(xr, edge_index, ew, w0, w)
    assert out.dtype == torch.float32
    out.backward(g)
    xe = x.clone().requires_grad_()
    acs_chebyshev(xe, edge_index, ew, w0, w).backward(g)
    assert 0 < (xr.grad - xe.grad).norm() / xe.grad.norm() < 2e-2


def test_layer_uses_fast_path_and_non_contiguous_grads():
    edge_index, edge_weight, N = mesh_operator(1, num_angles=4)
    conv = ACSChebConv(3, 4, K=5, num_angles=4).double()
    x = torch.randn(N, 3, dtype=torch.float64, requires_grad=True)
    out = conv(x, edge_index, edge_weight)
    assert any("ACSChebyshevFunction" in type(fn).__name__
               for fn in _graph_nodes(out.grad_fn))
    out.sum().backward()  # expanded (stride-0) incoming gradient
    gx = x.grad.clone()
    x.grad = None
    acs_chebyshev_reference(x, edge_index, edge_weight, conv.weight_0, conv.weight).sum().backward()
    torch.testing.assert_close(gx, x.grad)


def _graph_nodes(fn, seen=None):
    seen = set() if seen is None else seen
    if fn is None or fn in seen:
        return seen
    seen.add(fn)
    for nxt, _ in fn.next_functions:
        _graph_nodes(nxt, seen)
    return seen


def test_saves_no_chebyshev_terms():
    """Only the inputs are saved for backward, whatever K (edge_index: for a
    differentiable backward, see test_double_backward*)."""
    edge_index, edge_weight = random_operator(40, 3, seed=12)
    x, w0, w, _ = parameters(40, 3, 12, 4, 4)
    x.requires_grad_()
    saved = []
    with torch.autograd.graph.saved_tensors_hooks(lambda t: saved.append(t) or t, lambda t: t):
        acs_chebyshev(x, edge_index, edge_weight, w0.requires_grad_(), w.requires_grad_())
    ptrs = {t.untyped_storage().data_ptr() for t in saved}
    assert ptrs <= {t.untyped_storage().data_ptr()
                    for t in (x, w0, w, edge_weight, edge_index)}


def test_cache_entries_die_with_their_tensors():
    F.clear_operator_cache()
    edge_index, edge_weight = random_operator(20, 2, seed=13)
    x, w0, w, g = parameters(20, 2, 5, 3, 3)
    x.requires_grad_()
    acs_chebyshev(x, edge_index, edge_weight, w0, w).backward(g)
    assert len(F._PATTERNS) == 1 and len(F._OPERATORS) == 1
    assert F.operator_cache_nbytes() > 0
    del edge_index, edge_weight
    import gc
    gc.collect()
    assert len(F._PATTERNS) == 0 and len(F._OPERATORS) == 0


def test_non_contiguous_weights_and_bad_modes():
    edge_index, edge_weight = random_operator(12, 2, seed=14)
    x, w0, w, g = parameters(12, 2, 5, 3, 4)
    w_t = w.transpose(-1, -2).contiguous().transpose(-1, -2)  # same values, other strides
    w0_t = w0.t().contiguous().t()
    assert not w_t.is_contiguous()
    for fm, bm in MODES:
        assert_matches_reference(edge_index, edge_weight, x, w0_t, w_t, g,
                                 forward_mode=fm, backward_mode=bm)
    with pytest.raises(ValueError, match="forward_mode"):
        acs_chebyshev(x, edge_index, edge_weight, w0, w, forward_mode="fast")
    with pytest.raises(ValueError, match="backward_mode"):
        acs_chebyshev(x, edge_index, edge_weight, w0, w, backward_mode="fast")


@pytest.mark.skipif(F.acs_chebyshev_op is None, reason="needs torch.library.custom_op")
def test_custom_op_opcheck_and_matches_reference():
    """``torch_acs::acs_chebyshev`` (what torch.compile sees): schema, fake kernel,
    autograd registration; called eagerly it gives the reference's values and grads."""
    edge_index, edge_weight = random_operator(14, 2, seed=15)
    x, w0, w, g = parameters(14, 2, 4, 3, 2)
    x, w0, w = (t.requires_grad_() for t in (x, w0, w))
    for fm, bm in MODES[:1] + MODES[-1:]:
        torch.library.opcheck(F.acs_chebyshev_op, (x, edge_index, edge_weight, w0, w, None, True, fm, bm))
    torch.library.opcheck(F.acs_chebyshev_op_backward,
                          (g, x.detach(), edge_index, edge_weight, w0.detach(), w.detach(),
                           None, True, "auto", True, False, True))
    for fm, bm in MODES:
        op = value_and_grads(lambda x, _, w0, w: F.acs_chebyshev_op(
            x, edge_index, edge_weight, w0, w, None, True, fm, bm), x, w0, w, g)
        ref = value_and_grads(lambda x, _, w0, w: acs_chebyshev_reference(
            x, edge_index, edge_weight, w0, w), x, w0, w, g)
        for a, b in zip((op[0],) + tuple(op[1]), (ref[0],) + tuple(ref[1])):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)
    # only some inputs need a gradient (a first layer: x is data)
    out = F.acs_chebyshev_op(x.detach(), edge_index, edge_weight, w0, w, None, False, "auto", "auto")
    gw0, gw = torch.autograd.grad(out, (w0, w), g)
    ref = acs_chebyshev_reference(x.detach(), edge_index, edge_weight, w0, w)
    rw0, rw = torch.autograd.grad(ref, (w0, w), g)
    torch.testing.assert_close(gw0, rw0)
    torch.testing.assert_close(gw, rw)
