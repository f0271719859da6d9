from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor
from torch.nn import Parameter
from torch.nn.parameter import UninitializedParameter
from torch_geometric.nn.conv import MessagePassing

from .functional import (_autocast_dtype, _IdentityCache, _is_compiling, acs_chebyshev,
                         acs_chebyshev_reference)

try:  # PyG >= 2.5
    from torch_geometric import EdgeIndex
except ImportError:  # pragma: no cover - older PyG
    EdgeIndex = None

try:  # optional: accept torch_sparse.SparseTensor adjacency as PyG layers do
    from torch_sparse import SparseTensor
except ImportError:  # pragma: no cover - depends on the environment
    SparseTensor = None


class ACSChebConv(MessagePassing):
    r"""The anisotropic Chebyshev spectral convolution from the
    `"Shape correspondence using anisotropic Chebyshev spectral CNNs"
    <https://openaccess.thecvf.com/content_CVPR_2020/html/Li_Shape_Correspondence_Using_Anisotropic_Chebyshev_Spectral_CNNs_CVPR_2020_paper.html>`_
    paper (Li, Liu, Hu, Liu, CVPR 2020)

    .. math::
        \mathbf{X}^{\prime} = \mathbf{X} \mathbf{\Theta}_0 +
        \sum_{h=1}^{H} \sum_{k=1}^{K-1} T_k(\tilde{\mathbf{L}}_{\theta_h})
        \mathbf{X} \mathbf{\Theta}_{h,k} + \mathbf{b}

    where :math:`T_0(\tilde{L}) = I`, :math:`T_1(\tilde{L}) = \tilde{L}` and
    :math:`T_k = 2 \tilde{L} T_{k-1} - T_{k-2}`, and
    :math:`\tilde{\mathbf{L}}_{\theta_h}` is the normalised anisotropic
    Laplace–Beltrami operator at angle :math:`\theta_h`, precomputed by
    :class:`torch_acs.transforms.ALBOTransform` as :obj:`albo_index` /
    :obj:`albo_weight`. All :math:`H` operators share one sparsity pattern, and
    the normalisation is baked into the weights, so batched graphs need no
    per-graph scalars.

    :math:`T_0 = \mathbf{X}` is the same for every angle, so the layer keeps a
    single :math:`\mathbf{\Theta}_0` (the released code's :math:`H` copies of
    it only ever enter as their sum: the same model, :math:`(H-1)
    C_{in} C_{out}` fewer parameters).

    The layer accepts the adjacency in every form PyG's layers take: an
    :obj:`edge_index` :math:`[2, |\mathcal{E}|]` (or a
    :class:`torch_geometric.EdgeIndex`) with :obj:`edge_weight`
    :math:`[|\mathcal{E}|, H]`, or a transposed sparse adjacency
    (:obj:`adj_t[target, source]`) whose values are :math:`[|\mathcal{E}|, H]`:
    a :class:`torch_sparse.SparseTensor`, or a hybrid :obj:`torch.sparse` COO or
    CSR tensor of shape :math:`[N, N, H]`.

    Implementations (all give the same numbers):

    * the fused filter of :func:`torch_acs.nn.functional.acs_chebyshev` (the
      default; its backward is itself differentiable, through a recomputation
      with plain autograd, so gradient penalties work);
    * a :meth:`propagate`-based evaluation (:meth:`message` per Chebyshev
      order: slow, exact), taken automatically while PyG's explain mode is on
      (:class:`torch_geometric.explain.Explainer`) or any propagate, message or
      aggregate hook is registered, so that explainers and hooks see every
      message; :obj:`implementation="propagate"` forces it;
    * :obj:`implementation="reference"`: the plain-autograd reference
      (:func:`~torch_acs.nn.functional.acs_chebyshev_reference`).

    Under :obj:`torch.autocast` the dense products run in the autocast dtype
    and the filter's output has that dtype, as a :class:`torch.nn.Linear`
    would give; the bias is then added as in PyG's
    :class:`~torch_geometric.nn.conv.ChebConv` (the output dtype matches
    ChebConv's with and without bias). :func:`torch.jit.trace` records the
    fused filter as the custom operator :obj:`torch_acs::acs_chebyshev`.

    Args:
        in_channels (int): Size of each input sample, or :obj:`-1` to derive
            it from the first input (lazy initialization).
        out_channels (int): Size of each output sample.
        K (int, optional): Number of Chebyshev terms :math:`T_0 \ldots T_{K-1}`
            (the released ACSCNN uses 16). (default: :obj:`16`)
        num_angles (int, optional): Number of operators :math:`H`; must equal
            :obj:`albo_weight.size(1)`. (default: :obj:`8`)
        bias (bool, optional): If set to :obj:`False`, the layer will not learn
            an additive bias. (default: :obj:`True`)
        implementation (str, optional): :obj:`"auto"`, :obj:`"fused"`,
            :obj:`"propagate"` or :obj:`"reference"`, see above;
            :obj:`"auto"` is the fused filter unless explain mode or hooks are
            active. (default: :obj:`"auto"`)
        **kwargs (optional): Additional arguments of
            :class:`torch_geometric.nn.conv.MessagePassing`.

    Shapes:
        - **input:**
          node features :math:`(|\mathcal{V}|, F_{in})`,
          edge indices :math:`(2, |\mathcal{E}|)` (source, target) or
          :class:`~torch_geometric.EdgeIndex`, or a transposed
          :class:`torch_sparse.SparseTensor` / :obj:`torch.sparse` tensor
          :math:`(|\mathcal{V}|, |\mathcal{V}|, H)`,
          edge weights :math:`(|\mathcal{E}|, H)` (only with edge indices)
        - **output:** node features :math:`(|\mathcal{V}|, F_{out})`
    """

    IMPLEMENTATIONS = ("auto", "fused", "propagate", "reference")

    def __init__(self, in_channels: int, out_channels: int, K: int = 16,
                 num_angles: int = 8, bias: bool = True, implementation: str = "auto",
                 **kwargs):
        kwargs.setdefault("aggr", "add")
        super().__init__(**kwargs)
        if K < 1:
            raise ValueError(f"K must be at least 1 (got {K})")
        if num_angles < 1:
            raise ValueError(f"num_angles must be at least 1 (got {num_angles})")
        if implementation not in self.IMPLEMENTATIONS:
            raise ValueError(f"implementation must be one of {self.IMPLEMENTATIONS} "
                             f"(got {implementation!r})")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.K = K
        self.num_angles = num_angles
        self.implementation = implementation
        if in_channels > 0:
            self.weight_0 = Parameter(torch.empty(in_channels, out_channels))
            self.weight = Parameter(torch.empty(K - 1, num_angles, in_channels, out_channels))
        else:  # lazy: shapes are known at the first forward (or load_state_dict)
            self.weight_0 = UninitializedParameter()
            self.weight = UninitializedParameter()
            self._lazy_hook = self.register_forward_pre_hook(self._lazy_forward_hook,
                                                             with_kwargs=True)
        self._register_load_state_dict_pre_hook(self._lazy_load_hook)
        if bias:
            self.bias = Parameter(torch.empty(out_channels))
        else:
            self.register_parameter("bias", None)
        self.reset_parameters()

    @property
    def is_lazy(self) -> bool:
        """Whether :obj:`in_channels` is still unknown (``in_channels=-1``, no input yet)."""
        return isinstance(self.weight_0, UninitializedParameter)

    def _materialize(self, in_channels: int):
        self.in_channels = int(in_channels)
        self.weight_0.materialize((self.in_channels, self.out_channels))
        self.weight.materialize((self.K - 1, self.num_angles, self.in_channels,
                                 self.out_channels))
        self._reset_weights()
        hook = getattr(self, "_lazy_hook", None)
        if hook is not None:
            hook.remove()
            del self._lazy_hook

    def _lazy_forward_hook(self, module, args, kwargs):
        x = args[0] if args else kwargs.get("x")
        if self.is_lazy and isinstance(x, Tensor):
            if x.dim() != 2:
                raise ValueError(f"x must have shape [num_nodes, in_channels] "
                                 f"(got {list(x.shape)})")
            self._materialize(x.size(-1))

    def _lazy_load_hook(self, state_dict, prefix, *args):
        weight_0 = state_dict.get(prefix + "weight_0")
        if self.is_lazy and isinstance(weight_0, Tensor) and \
                not isinstance(weight_0, UninitializedParameter):
            self._materialize(weight_0.size(0))

    def _reset_weights(self):
        # Glorot on every (C_in x C_out) matrix, as PyG's ChebConv does per order.
        bound = math.sqrt(6.0 / (self.in_channels + self.out_channels))
        torch.nn.init.uniform_(self.weight_0, -bound, bound)
        torch.nn.init.uniform_(self.weight, -bound, bound)

    def reset_parameters(self):
        """Re-draws :obj:`weight_0` and :obj:`weight` (Glorot uniform per
        :math:`C_{in} \\times C_{out}` matrix) and zeroes the bias."""
        super().reset_parameters()
        if not self.is_lazy:
            self._reset_weights()
        if self.bias is not None:
            torch.nn.init.zeros_(self.bias)

    def forward(self, x: Tensor, edge_index, edge_weight: Optional[Tensor] = None) -> Tensor:
        """Filters :obj:`x` with the :math:`H` operators.

        Args:
            x (torch.Tensor): Node features :math:`[N, C_{in}]`.
            edge_index (torch.Tensor or EdgeIndex or SparseTensor): The
                operators' pattern :math:`[2, E]` (source, target), or a
                transposed sparse adjacency whose values are :math:`[E, H]`.
            edge_weight (torch.Tensor, optional): :math:`[E, H]`
                (:obj:`data.albo_weight`); required with an :obj:`edge_index`,
                not allowed with a sparse adjacency.

        Returns:
            torch.Tensor: :math:`[N, C_{out}]`.
        """
        edge_index, edge_weight = self._adjacency(edge_index, edge_weight)
        self._check_inputs(x, edge_index, edge_weight)
        impl = self.implementation
        if impl == "auto":
            impl = "propagate" if self._wants_propagate() else "fused"
        if impl == "fused":
            out = acs_chebyshev(x, edge_index, edge_weight.to(x.dtype), self.weight_0,
                                self.weight)
        else:
            # Exact paths: no fused kernel, so they follow autocast like plain ops would,
            # but run in full precision (as the fused path's sparse recursion does).
            with torch.autocast(x.device.type, enabled=False):
                w = edge_weight.to(x.dtype)
                if impl == "reference":
                    out = acs_chebyshev_reference(x, edge_index, w, self.weight_0.to(x.dtype),
                                                  self.weight.to(x.dtype))
                else:
                    out = self._propagate_filter(x, edge_index, w)
        out_dtype = _autocast_dtype(x.device.type)
        if out_dtype is not None and x.dtype != torch.float64 and out.dtype != out_dtype:
            out = out.to(out_dtype)  # as torch.nn.Linear / F.linear under autocast
        if self.bias is not None:
            out = out + self.bias
        return out

    def _wants_propagate(self) -> bool:
        """Explain mode or a registered propagate / message / aggregate hook."""
        if self._explain:
            return True
        return any(len(getattr(self, name, ())) > 0 for name in (
            "_propagate_forward_pre_hooks", "_propagate_forward_hooks",
            "_message_forward_pre_hooks", "_message_forward_hooks",
            "_aggregate_forward_pre_hooks", "_aggregate_forward_hooks"))

    def _propagate_filter(self, x: Tensor, edge_index: Tensor, edge_weight: Tensor) -> Tensor:
        """The filter with one :meth:`propagate` per Chebyshev order; features of
        all angles side by side, ``[N, H * C_in]``."""
        N, H = x.size(0), self.num_angles
        weight_0, weight = self.weight_0.to(x.dtype), self.weight.to(x.dtype)
        out = x @ weight_0
        if self.K == 1:
            return out
        wk = weight.reshape(self.K - 1, H * self.in_channels, self.out_channels)
        t_prev = x.repeat(1, H)
        t_curr = self.propagate(edge_index, x=t_prev, edge_weight=edge_weight, size=(N, N))
        out = out + t_curr @ wk[0]
        for k in range(1, self.K - 1):
            t_next = 2 * self.propagate(edge_index, x=t_curr, edge_weight=edge_weight,
                                        size=(N, N)) - t_prev
            out = out + t_next @ wk[k]
            t_prev, t_curr = t_curr, t_next
        return out

    def message(self, x_j: Tensor, edge_weight: Tensor) -> Tensor:
        """Messages of all angles, ``[E, H * C]``: ``x_j`` of angle ``h`` scaled by
        ``edge_weight[:, h]``."""
        E = x_j.size(0)
        return (x_j.view(E, self.num_angles, -1) * edge_weight.unsqueeze(-1)).view(E, -1)

    def _adjacency(self, edge_index, edge_weight):
        """``(edge_index [2, E], edge_weight [E, H])`` from any accepted adjacency."""
        if EdgeIndex is not None and isinstance(edge_index, EdgeIndex):
            edge_index = edge_index.as_tensor()
        sparse_tensor = SparseTensor is not None and isinstance(edge_index, SparseTensor)
        if sparse_tensor or (isinstance(edge_index, Tensor) and edge_index.layout in (
                torch.sparse_coo, torch.sparse_csr)):
            if edge_weight is not None:
                raise ValueError("pass the weights as the sparse adjacency's values "
                                 "([num_edges, num_angles]), not as edge_weight, when "
                                 "edge_index is a sparse tensor")
            return _SPARSE.get((edge_index,), (), lambda: _from_sparse(edge_index))
        if isinstance(edge_index, Tensor) and edge_index.layout != torch.strided:
            raise ValueError(f"sparse adjacency layout {edge_index.layout} is not supported: "
                             f"use torch.sparse_coo or torch.sparse_csr (values "
                             f"[num_edges, num_angles]), or edge_index + edge_weight")
        if edge_weight is None:
            raise ValueError("ACSChebConv needs edge_weight [E, num_angles] "
                             "(data.albo_weight from ALBOTransform), or a sparse adjacency "
                             "with values [E, num_angles]")
        return edge_index, edge_weight

    def _check_inputs(self, x: Tensor, edge_index: Tensor, edge_weight: Tensor):
        if not isinstance(edge_index, Tensor):
            raise TypeError(f"edge_index must be a tensor [2, num_edges], an EdgeIndex or a "
                            f"sparse adjacency (got {type(edge_index).__name__})")
        if x.dim() != 2 or x.size(1) != self.in_channels:
            raise ValueError(f"x must have shape [num_nodes, {self.in_channels}] "
                             f"(got {list(x.shape)})")
        if not x.is_floating_point():
            raise TypeError(f"x must be a floating point tensor (got {x.dtype})")
        if edge_index.dim() != 2 or edge_index.size(0) != 2:
            hint = ""
            if edge_index.dim() == 2 and edge_index.size(0) == edge_index.size(1) == x.size(0):
                hint = ("; a dense [N, N] adjacency is not accepted: pass edge_index + "
                        "edge_weight or a sparse [N, N, num_angles] tensor")
            raise ValueError(f"edge_index must have shape [2, num_edges] "
                             f"(got {list(edge_index.shape)}){hint}")
        if edge_index.dtype not in (torch.int64, torch.int32):
            raise TypeError(f"edge_index must be an integer tensor (got {edge_index.dtype})")
        if edge_weight.dim() != 2 or edge_weight.size(0) != edge_index.size(1):
            raise ValueError(f"edge_weight must have shape [num_edges={edge_index.size(1)}, "
                             f"num_angles] (got {list(edge_weight.shape)})")
        if edge_weight.size(1) != self.num_angles:
            raise ValueError(f"edge_weight has {edge_weight.size(1)} angles but the layer "
                             f"was built with num_angles={self.num_angles}")
        if not edge_weight.is_floating_point():
            raise TypeError(f"edge_weight must be floating point (got {edge_weight.dtype})")
        devices = {t.device for t in (x, edge_index, edge_weight, self.weight)}
        if len(devices) > 1:
            raise ValueError(f"x, edge_index, edge_weight and the layer's parameters "
                             f"must be on one device (got {sorted(map(str, devices))})")
        if x.dtype != self.weight.dtype:
            raise TypeError(f"x has dtype {x.dtype} but the layer's parameters are "
                            f"{self.weight.dtype}")
        if edge_index.numel() > 0 and x.size(0) == 0:
            raise IndexError("edge_index is not empty but x has no nodes")
        # The index range is data, not a shape: under torch.compile checking it
        # would break the graph (and sync with the device), so it is left out there.
        if edge_index.numel() > 0 and not (_is_compiling() or torch.jit.is_tracing()):
            lo, hi = int(edge_index.min()), int(edge_index.max())
            if lo < 0 or hi >= x.size(0):
                raise IndexError(f"edge_index refers to node {hi if hi >= x.size(0) else lo} "
                                 f"but x has {x.size(0)} nodes")

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"K={self.K}, num_angles={self.num_angles})")


def _sparse_parts(adj):
    """The dense tensors a sparse adjacency consists of (what its cache entry checks)."""
    if SparseTensor is not None and isinstance(adj, SparseTensor):
        row, col, value = adj.coo()
        return (row, col) + (() if value is None else (value,))
    if adj.layout == torch.sparse_csr:
        return adj.crow_indices(), adj.col_indices(), adj.values()
    return adj._indices(), adj._values()


def _from_sparse(adj):
    """``(edge_index, edge_weight)`` of a transposed sparse adjacency ``adj_t[target, source]``."""
    if SparseTensor is not None and isinstance(adj, SparseTensor):
        row, col, value = adj.coo()
        size = adj.sizes()
    elif adj.layout == torch.sparse_csr:
        crow, col, value = adj.crow_indices(), adj.col_indices(), adj.values()
        row = torch.repeat_interleave(torch.arange(crow.numel() - 1, device=crow.device),
                                      crow[1:] - crow[:-1], output_size=col.numel())
        size = list(adj.shape)
    else:
        row, col = adj._indices()
        value, size = adj._values(), list(adj.shape)
    if value is None or value.dim() != 2 or len(size) != 3 or size[0] != size[1]:
        raise ValueError(f"a sparse adjacency for ACSChebConv must be [N, N, num_angles] "
                         f"with values [num_edges, num_angles] (a hybrid tensor: "
                         f"torch.sparse_coo_tensor(indices, values, (N, N, H)); got shape "
                         f"{list(size)}, values "
                         f"{None if value is None else list(value.shape)})")
    return torch.stack([col, row]), value


class _SparseCache(_IdentityCache):
    """Conversions of sparse adjacencies, so that converting the same sparse tensor
    again returns the same ``(edge_index, edge_weight)`` tensors (and the operator
    caches downstream hit). Verified against the adjacency's parts like the
    operator caches."""

    @staticmethod
    def _key(tensors, extra):
        try:
            return tuple((id(t), getattr(t, "_version", 0)) for t in tensors) + tuple(extra)
        except RuntimeError:  # inference tensors
            return None

    @staticmethod
    def _copy(t):
        return tuple(p.detach().clone() for p in _sparse_parts(t))

    @staticmethod
    def _same(copies, tensors) -> bool:
        return all(_IdentityCache._same(c, _sparse_parts(t)) for c, t in zip(copies, tensors))


_SPARSE = _SparseCache(maxsize=4)
