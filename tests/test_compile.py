"""torch.compile: ACSChebConv gives the eager result, forward and backward.

PyG's own check (``test_compile_conv``) is that ``torch._dynamo.explain``
finds no graph break. Under compilation the layer's fast filter is the custom
operator ``torch_acs::acs_chebyshev`` (fake kernel + autograd formula), so the
whole layer is one graph; its fallbacks (``edge_weight.requires_grad``, empty
graphs) trace through the plain-autograd reference.
"""
import pytest
import torch
from torch_geometric.data import Data

from torch_acs import ACSChebConv, ALBOTransform
from torch_acs.geometry import primitives
from torch_acs.nn import functional as F
from torch_acs.nn.functional import acs_chebyshev_reference

pytestmark = pytest.mark.skipif(not hasattr(torch, "compile"), reason="needs torch.compile")


@pytest.fixture(scope="module")
def mesh():
    pos, face = primitives.torus(24, 12)
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T.copy()))
    return ALBOTransform(num_angles=4, curvature_smoothing=2)(data)


def _inputs(mesh, c_in=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(mesh.num_nodes, c_in, generator=g), mesh.albo_index, mesh.albo_weight


def _fwd_bwd(module, x, index, weight):
    x = x.clone().requires_grad_(True)
    module.zero_grad(set_to_none=True)
    out = module(x, index, weight)
    (out.square().sum() + out.sum()).backward()
    grads = {name.removeprefix("_orig_mod."): p.grad.clone()
             for name, p in module.named_parameters()}
    return out.detach(), x.grad.clone(), grads


def _assert_same_fwd_bwd(compiled, eager):
    """Outputs, input gradients and parameter gradients of two ``_fwd_bwd`` results agree."""
    (out_c, gx_c, gw_c), (out_e, gx_e, gw_e) = compiled, eager
    torch.testing.assert_close(out_c, out_e, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(gx_c, gx_e, rtol=1e-4, atol=1e-4)
    for name in gw_e:
        torch.testing.assert_close(gw_c[name], gw_e[name], rtol=1e-4, atol=1e-3)


@pytest.fixture(autouse=True)
def _fresh_dynamo():
    torch._dynamo.reset()
    yield
    torch._dynamo.reset()


class _Reference(torch.nn.Module):
    """ACSChebConv's parameters applied through the plain-autograd reference."""

    def __init__(self, conv):
        super().__init__()
        self.conv = conv

    def forward(self, x, index, weight):
        return acs_chebyshev_reference(x, index, weight, self.conv.weight_0,
                                       self.conv.weight) + self.conv.bias


def test_reference_filter_compiles_without_graph_breaks(mesh):
    torch.manual_seed(0)
    model = _Reference(ACSChebConv(8, 16, K=3, num_angles=4))
    x, index, weight = _inputs(mesh)
    explanation = torch._dynamo.explain(model)(x, index, weight)
    assert explanation.graph_break_count == 0, explanation.break_reasons
    compiled = torch.compile(model, fullgraph=True, backend="aot_eager")  # inductor: below
    eager = _fwd_bwd(model, x, index, weight)
    _assert_same_fwd_bwd(_fwd_bwd(compiled, x, index, weight), eager)


# both forward schedules; inductor once, the cheaper aot_eager backend for the other
@pytest.mark.parametrize("c_in,c_out,backend", [(1, 16, "inductor"), (16, 4, "aot_eager")])
def test_compiled_layer_matches_eager(mesh, c_in, c_out, backend):
    torch.manual_seed(0)
    conv = ACSChebConv(c_in, c_out, K=5, num_angles=4)
    x, index, weight = _inputs(mesh, c_in)
    eager = _fwd_bwd(conv, x, index, weight)
    compiled = torch.compile(conv, fullgraph=True, backend=backend)
    for _ in range(2):  # the second call runs the cached graphs
        _assert_same_fwd_bwd(_fwd_bwd(compiled, x, index, weight), eager)


needs_custom_op = pytest.mark.skipif(F.acs_chebyshev_op is None,
                                     reason="needs torch.library.custom_op (torch >= 2.4)")


@needs_custom_op
def test_layer_compiles_without_graph_breaks(mesh):
    conv = ACSChebConv(8, 16, K=5, num_angles=4)
    x, index, weight = _inputs(mesh)
    explanation = torch._dynamo.explain(conv)(x, index, weight)
    assert explanation.graph_break_count == 0, explanation.break_reasons
    assert explanation.graph_count == 1
    # the fast filter, not the reference, is what the graph calls
    targets = [n.target for n in explanation.graphs[0].graph.nodes if n.op == "call_function"]
    assert torch.ops.torch_acs.acs_chebyshev.default in targets
    assert not any("index_add" in str(t) for t in targets)


@needs_custom_op
def test_compiled_layer_new_mesh_sizes_and_k1(mesh):
    """Another mesh (a recompilation with dynamic shapes) and K = 1 (no recursion)."""
    pos, face = primitives.torus(16, 10)
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T.copy()))
    other = ALBOTransform(num_angles=4, curvature_smoothing=2)(data)
    for K in (4, 1):
        torch._dynamo.reset()
        torch.manual_seed(K)
        conv = ACSChebConv(6, 5, K=K, num_angles=4)
        compiled = torch.compile(conv, fullgraph=True, backend="aot_eager")
        for m in (mesh, other, mesh):
            x, index, weight = _inputs(m, 6, seed=K)
            eager = _fwd_bwd(conv, x, index, weight)
            _assert_same_fwd_bwd(_fwd_bwd(compiled, x, index, weight), eager)


def test_compiled_fallbacks_match_eager(mesh):
    """edge_weight.requires_grad (gradients for the operator) and empty graphs."""
    torch.manual_seed(0)
    conv = ACSChebConv(8, 16, K=4, num_angles=4)
    x, index, weight = _inputs(mesh)
    compiled = torch.compile(conv, fullgraph=True, backend="aot_eager")
    results = []
    for module in (conv, compiled):
        ew = weight.clone().requires_grad_(True)
        out = module(x, index, ew)
        out.square().sum().backward()
        results.append((out.detach(), ew.grad))
    torch.testing.assert_close(results[1][0], results[0][0], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(results[1][1], results[0][1], rtol=1e-4, atol=1e-4)

    no_edges = (torch.empty(2, 0, dtype=torch.long), torch.empty(0, 4))
    for n in (mesh.num_nodes, 0):
        xe = torch.randn(n, 8)
        torch.testing.assert_close(compiled(xe, *no_edges), conv(xe, *no_edges))
