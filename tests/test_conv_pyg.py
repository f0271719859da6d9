"""ACSChebConv as a PyG layer: the adjacency formats, lazy shapes, explainers,
hooks, double backward, autocast and jit.trace, in the manner of PyG's own
layer tests (``test/nn/conv/test_cheb_conv.py``)."""
import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from torch_acs import ACSChebConv, ALBOTransform
from torch_acs.geometry import primitives
from torch_acs.nn import acs_cheb_conv
from torch_acs.nn.functional import acs_chebyshev_reference

try:
    from torch_geometric import EdgeIndex
except ImportError:  # pragma: no cover
    EdgeIndex = None

H = 4


@pytest.fixture(scope="module")
def mesh():
    pos, face = primitives.icosphere(1)
    pos = pos * np.array([1.0, 0.8, 1.3])
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T.copy()))
    return ALBOTransform(num_angles=H, curvature_smoothing=2)(data)


def _conv(c_in=3, c_out=5, K=4, **kwargs):
    torch.manual_seed(0)
    return ACSChebConv(c_in, c_out, K=K, num_angles=H, **kwargs)


def _x(mesh, c=3, seed=1):
    return torch.randn(mesh.num_nodes, c, generator=torch.Generator().manual_seed(seed))


def _expected(conv, x, mesh):
    return acs_chebyshev_reference(x, mesh.albo_index, mesh.albo_weight, conv.weight_0,
                                   conv.weight) + conv.bias


def _coo(mesh):
    n = mesh.num_nodes
    index = mesh.albo_index.flip(0)  # adj_t[target, source]
    return torch.sparse_coo_tensor(index, mesh.albo_weight, (n, n, H))


def test_edge_index_and_edge_weight(mesh):
    conv = _conv()
    x = _x(mesh)
    out = conv(x, mesh.albo_index, mesh.albo_weight)
    assert out.size() == (mesh.num_nodes, 5)
    torch.testing.assert_close(out, _expected(conv, x, mesh), rtol=1e-5, atol=1e-5)
    assert str(conv) == "ACSChebConv(3, 5, K=4, num_angles=4)"


@pytest.mark.skipif(EdgeIndex is None, reason="needs torch_geometric.EdgeIndex")
def test_edge_index_class(mesh):
    conv = _conv()
    x = _x(mesh)
    n = mesh.num_nodes
    ei = EdgeIndex(mesh.albo_index, sparse_size=(n, n), sort_order="col")
    torch.testing.assert_close(conv(x, ei, mesh.albo_weight),
                               conv(x, mesh.albo_index, mesh.albo_weight))


@pytest.mark.parametrize("layout", ["coo", "coo_uncoalesced", "csr"])
def test_torch_sparse_adjacency(mesh, layout):
    conv = _conv()
    x = _x(mesh)
    adj_t = _coo(mesh)
    if layout == "coo":
        adj_t = adj_t.coalesce()
    elif layout == "csr":
        adj_t = adj_t.coalesce().to_sparse_csr()
        assert adj_t.values().shape == mesh.albo_weight.shape
    expected = conv(x, mesh.albo_index, mesh.albo_weight)
    torch.testing.assert_close(conv(x, adj_t), expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(conv(x, adj_t), expected, rtol=1e-5, atol=1e-5)  # cached


def test_torch_sparse_adjacency_follows_in_place_changes(mesh):
    conv = _conv()
    x = _x(mesh)
    adj_t = _coo(mesh).coalesce()
    conv(x, adj_t)
    adj_t.values().mul_(-1.0)
    expected = conv(x, mesh.albo_index, -mesh.albo_weight)
    torch.testing.assert_close(conv(x, adj_t), expected, rtol=1e-5, atol=1e-5)


def test_sparse_adjacency_errors(mesh):
    conv = _conv()
    x = _x(mesh)
    n = mesh.num_nodes
    scalar = torch.sparse_coo_tensor(mesh.albo_index.flip(0), mesh.albo_weight[:, 0], (n, n))
    with pytest.raises(ValueError, match=r"\[N, N, num_angles\]"):
        conv(x, scalar)
    with pytest.raises(ValueError, match="not as edge_weight"):
        conv(x, _coo(mesh), mesh.albo_weight)
    with pytest.raises(ValueError, match="dense"):
        conv(x, torch.zeros(n, n, dtype=torch.long), mesh.albo_weight)
    with pytest.raises(ValueError, match="needs edge_weight"):
        conv(x, mesh.albo_index)


def test_torch_sparse_sparse_tensor(mesh):
    torch_sparse = pytest.importorskip("torch_sparse")
    conv = _conv()
    x = _x(mesh)
    n = mesh.num_nodes
    adj_t = torch_sparse.SparseTensor(row=mesh.albo_index[1], col=mesh.albo_index[0],
                                      value=mesh.albo_weight, sparse_sizes=(n, n))
    torch.testing.assert_close(conv(x, adj_t), conv(x, mesh.albo_index, mesh.albo_weight))


def test_lazy_in_channels(mesh):
    conv = ACSChebConv(-1, 5, K=4, num_angles=H)
    assert conv.is_lazy
    assert str(conv) == "ACSChebConv(-1, 5, K=4, num_angles=4)"
    x = _x(mesh, 7)
    out = conv(x, mesh.albo_index, mesh.albo_weight)
    assert not conv.is_lazy and conv.in_channels == 7
    assert conv.weight.shape == (3, H, 7, 5) and out.shape == (mesh.num_nodes, 5)
    torch.testing.assert_close(out, _expected(conv, x, mesh), rtol=1e-5, atol=1e-5)
    # a lazy module takes its shapes from a state dict
    other = ACSChebConv(-1, 5, K=4, num_angles=H)
    other.load_state_dict(conv.state_dict())
    assert other.in_channels == 7
    torch.testing.assert_close(other(x, mesh.albo_index, mesh.albo_weight), out)
    # an optimizer over materialized parameters trains them
    opt = torch.optim.SGD(other.parameters(), lr=0.1)
    other(x, mesh.albo_index, mesh.albo_weight).square().sum().backward()
    opt.step()
    assert not torch.equal(other.weight, conv.weight)


def test_lazy_double_before_first_call(mesh):
    conv = ACSChebConv(-1, 5, K=3, num_angles=H).double()
    out = conv(_x(mesh).double(), mesh.albo_index, mesh.albo_weight.double())
    assert out.dtype == torch.float64 and conv.weight.dtype == torch.float64


def _tiny_model(mesh):
    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.conv1 = ACSChebConv(3, 8, K=3, num_angles=H)
            self.conv2 = ACSChebConv(8, 2, K=3, num_angles=H)

        def forward(self, x, edge_index, edge_weight):
            x = self.conv1(x, edge_index, edge_weight).relu()
            return self.conv2(x, edge_index, edge_weight).log_softmax(-1)

    torch.manual_seed(0)
    return Net()


def test_gnn_explainer(mesh):
    from torch_geometric.explain import Explainer, GNNExplainer

    model = _tiny_model(mesh)
    x = _x(mesh)
    explainer = Explainer(model=model, algorithm=GNNExplainer(epochs=3), explanation_type="model",
                          node_mask_type="attributes", edge_mask_type="object",
                          model_config=dict(mode="multiclass_classification",
                                            task_level="node", return_type="log_probs"))
    explanation = explainer(x, mesh.albo_index, edge_weight=mesh.albo_weight, index=0)
    assert explanation.edge_mask.shape == (mesh.albo_index.size(1),)
    assert explanation.node_mask.shape == x.shape
    # node 0's prediction depends on edges within K - 1 = 2 + 2 hops only
    assert explanation.edge_mask.max() > 0 and (explanation.edge_mask == 0).any()
    # explain mode is switched off again: the fast path is back
    assert not any(m._explain for m in model.modules() if isinstance(m, ACSChebConv))


def test_explain_mode_takes_exact_propagate_path(mesh):
    conv = _conv()
    x = _x(mesh)
    fast = conv(x, mesh.albo_index, mesh.albo_weight)
    conv.explain = True
    conv._edge_mask = torch.ones(mesh.albo_index.size(1), requires_grad=True)
    conv._apply_sigmoid = False
    out = conv(x, mesh.albo_index, mesh.albo_weight)
    torch.testing.assert_close(out, fast, rtol=1e-5, atol=1e-5)
    out.sum().backward()
    assert conv._edge_mask.grad is not None and conv._edge_mask.grad.abs().sum() > 0
    conv.explain = False


def test_propagate_hooks_fire(mesh):
    conv = _conv(K=4)
    x = _x(mesh)
    fast = conv(x, mesh.albo_index, mesh.albo_weight)
    calls = []
    handles = [
        conv.register_propagate_forward_hook(lambda m, inputs, out: calls.append("propagate")),
        conv.register_message_forward_hook(lambda m, inputs, out: calls.append("message")),
    ]
    out = conv(x, mesh.albo_index, mesh.albo_weight)
    assert calls.count("propagate") == 3 and calls.count("message") == 3  # K - 1 orders
    torch.testing.assert_close(out, fast, rtol=1e-5, atol=1e-5)
    for h in handles:
        h.remove()
    calls.clear()
    conv(x, mesh.albo_index, mesh.albo_weight)
    assert calls == []


@pytest.mark.parametrize("implementation", ["fused", "propagate", "reference"])
def test_implementations_agree(mesh, implementation):
    conv = _conv(implementation=implementation)
    x = _x(mesh).requires_grad_()
    out = conv(x, mesh.albo_index, mesh.albo_weight)
    out.square().sum().backward()
    ref = _conv(implementation="reference")
    xr = x.detach().clone().requires_grad_()
    ref_out = ref(xr, mesh.albo_index, mesh.albo_weight)
    ref_out.square().sum().backward()
    torch.testing.assert_close(out, ref_out, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(x.grad, xr.grad, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(conv.weight.grad, ref.weight.grad, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="implementation must be"):
        ACSChebConv(1, 1, implementation="fast")


def _gradient_penalty(conv, x, mesh):
    x = x.clone().requires_grad_()
    out = conv(x, mesh.albo_index, mesh.albo_weight)
    (gx,) = torch.autograd.grad(out.square().sum(), x, create_graph=True)
    penalty = gx.square().sum()
    conv.zero_grad()
    penalty.backward()
    return penalty.detach(), conv.weight.grad.clone(), conv.weight_0.grad.clone()


def test_double_backward_gradient_penalty(mesh):
    x = _x(mesh).double()
    fused = _conv().double()
    ref = _conv(implementation="reference").double()
    w = mesh.albo_weight.double()
    m = Data(albo_index=mesh.albo_index, albo_weight=w)
    for a, b in zip(_gradient_penalty(fused, x, m), _gradient_penalty(ref, x, m)):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)


def test_double_backward_gradgradcheck():
    from torch_acs.nn.functional import acs_chebyshev

    g = torch.Generator().manual_seed(3)
    n, e = 6, 14
    edge_index = torch.randint(0, n, (2, e), generator=g)
    edge_weight = torch.randn(e, 2, generator=g, dtype=torch.float64) * 0.3
    x = torch.randn(n, 2, generator=g, dtype=torch.float64, requires_grad=True)
    w0 = torch.randn(2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    w = torch.randn(2, 2, 2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    fn = lambda x, w0, w: acs_chebyshev(x, edge_index, edge_weight, w0, w)  # noqa: E731
    assert torch.autograd.gradgradcheck(fn, (x, w0, w), eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("bias", [True, False])
def test_autocast_output_dtype_as_chebconv(mesh, bias):
    from torch_geometric.nn import ChebConv

    x = _x(mesh)
    conv = _conv(bias=bias)
    cheb = ChebConv(3, 5, K=2, bias=bias)
    edge_index = mesh.albo_index[:, mesh.albo_index[0] != mesh.albo_index[1]]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv(x, mesh.albo_index, mesh.albo_weight)
        expected_dtype = cheb(x, edge_index).dtype
    assert out.dtype == expected_dtype
    exact = conv(x, mesh.albo_index, mesh.albo_weight)
    assert (out.float() - exact).norm() / exact.norm() < 2e-2
    with torch.autocast("cpu", dtype=torch.bfloat16):  # float64 is not autocast
        out64 = conv.double()(x.double(), mesh.albo_index, mesh.albo_weight.double())
    assert out64.dtype == torch.float64


def test_jit_trace(mesh):
    conv = _conv()
    x = _x(mesh)
    expected = conv(x, mesh.albo_index, mesh.albo_weight)
    traced = torch.jit.trace(conv, (x, mesh.albo_index, mesh.albo_weight), check_trace=False)
    torch.testing.assert_close(traced(x, mesh.albo_index, mesh.albo_weight), expected)
    xg = x.clone().requires_grad_()
    traced(xg, mesh.albo_index, mesh.albo_weight).sum().backward()
    xe = x.clone().requires_grad_()
    conv(xe, mesh.albo_index, mesh.albo_weight).sum().backward()
    torch.testing.assert_close(xg.grad, xe.grad, rtol=1e-5, atol=1e-5)


def test_empty_and_error_paths_keep_pyg_shapes():
    conv = ACSChebConv(3, 4, K=3, num_angles=2)
    out = conv(torch.zeros(0, 3), torch.zeros(2, 0, dtype=torch.long), torch.zeros(0, 2))
    assert out.shape == (0, 4)
    with pytest.raises(TypeError, match="edge_index must be a tensor"):
        conv(torch.zeros(2, 3), [[0], [1]], torch.zeros(1, 2))


def test_module_sparse_cache_is_bounded():
    assert acs_cheb_conv._SPARSE.maxsize <= 8
