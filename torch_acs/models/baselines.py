r"""ACSCNN and PyG baselines for dense shape correspondence, behind one factory.

Correspondence on FAUST is posed as vertex classification (Masci et al. 2015
and every paper since): vertex :math:`i` of a query shape is labelled with its
corresponding vertex on the reference shape, so there are as many classes as
reference vertices (6890).  Every model here maps a
:class:`~torch_geometric.data.Data` (or a :class:`~torch_geometric.data.Batch`)
to unnormalised class scores ``[num_nodes, num_classes]``; train with
:func:`torch.nn.functional.cross_entropy` (the same as PyG's example's
``log_softmax`` + ``nll_loss``).

**One dataset for all models.**
:func:`torch_acs.transforms.shared_pre_transform` computes, once per mesh,
everything any of them reads (``albo_*`` for ACSCNN, ``edge_index`` for GCN,
ChebNet and FeaStNet, ``edge_attr`` pseudo-coordinates for SplineCNN and MoNet).

**Shared backbone.**  All baselines are
:class:`MeshConvNet`: ``num_layers`` graph convolutions, each followed by ELU,
then the head ``Linear(width, head_hidden) -> ELU -> Dropout(dropout) ->
Linear(head_hidden, num_classes)``.  This is the network of PyG's
``examples/faust.py`` (six SplineConv layers, widths 32, 64, 64, 64, 64, 64,
head 256 -> 6890, dropout 0.5), and the default shape of
:class:`~torch_acs.models.acscnn.ACSCNN` (six layers of width 64, head 256,
dropout 0.5); only the convolution changes, so the comparison isolates it.
(ACSCNN itself follows its release inside the blocks: BatchNorm and ReLU after
each convolution, ReLU in the head; the baselines keep the example's ELU and
no normalisation.)  Widths default to ``hidden`` in every layer (as
:class:`~torch_acs.models.acscnn.ACSCNN`), except SplineCNN whose first layer
is ``hidden // 2`` as in the example.  What each model takes from its own
paper is noted on its builder below.

The builders are registered by name in :mod:`torch_acs.models.registry`
(:func:`~torch_acs.models.registry.build_model`).

**Training schedule** (the registry's ``lr``, used by :mod:`torch_acs.experiment`): Adam, batch of one shape, learning rate 0.01 for
SplineCNN (PyG's example) and 1e-3 for the others (ACSCNN's release and the
safer choice for GCN/ChebNet/FeaStNet/MoNet), multiplied by 0.1 after 60 % of
the epochs (the example trains 100 epochs and drops the rate at epoch 61).
"""
from __future__ import annotations

from typing import Callable, Sequence

import torch.nn.functional as F
from torch import Tensor, nn

from ..nn.spline_conv import make_spline_conv

__all__ = ["MeshConvNet", "ACSCNNNet", "count_parameters"]


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


class _Head(nn.Module):
    """``Linear -> ELU -> Dropout -> Linear``: per-vertex classifier of the
    SplineCNN FAUST network."""

    def __init__(self, width: int, head_hidden: int, num_classes: int, dropout: float):
        super().__init__()
        self.lin1 = nn.Linear(width, head_hidden)
        self.lin2 = nn.Linear(head_hidden, num_classes)
        self.dropout = dropout

    def forward(self, x: Tensor) -> Tensor:
        x = F.elu(self.lin1(x))
        x = F.dropout(x, p=self.dropout, training=self.training)
        return self.lin2(x)


class MeshConvNet(nn.Module):
    r"""``len(widths)`` graph convolutions with ELU, then the correspondence head.

    Args:
        make_conv (callable): ``make_conv(c_in, c_out) -> MessagePassing``.
        inputs (str): Which graph fields the convolution takes:
            ``"edge_index"`` (``conv(x, edge_index)``) or ``"pseudo"``
            (``conv(x, edge_index, edge_attr)``).
        in_channels (int): Input feature size.
        widths (list of int): Output width of every convolution.
        num_classes (int): Number of reference vertices.
        head_hidden (int): Hidden width of the head. (default: :obj:`256`)
        dropout (float): Dropout before the last linear layer. (default: :obj:`0.5`)
        name (str): Label used in ``repr``.
    """

    def __init__(self, make_conv: Callable[[int, int], nn.Module], inputs: str, in_channels: int,
                 widths: Sequence[int], num_classes: int, head_hidden: int = 256,
                 dropout: float = 0.5, name: str = "mesh"):
        super().__init__()
        if inputs not in ("edge_index", "pseudo"):
            raise ValueError(f"inputs must be 'edge_index' or 'pseudo' (got {inputs!r})")
        if not widths:
            raise ValueError("need at least one convolution")
        self.inputs = inputs
        self.name = name
        dims = [in_channels, *widths]
        self.convs = nn.ModuleList(make_conv(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.head = _Head(widths[-1], head_hidden, num_classes, dropout)

    def forward(self, data) -> Tensor:
        x, edge_index = data.x, data.edge_index
        if x is None or edge_index is None:
            raise ValueError(f"{self.name} needs data.x and data.edge_index "
                             f"(use shared_pre_transform)")
        if self.inputs == "pseudo":
            pseudo = data.edge_attr
            if pseudo is None:
                raise ValueError(f"{self.name} needs pseudo-coordinates data.edge_attr "
                                 f"(T.Cartesian; use shared_pre_transform)")
            for conv in self.convs:
                x = F.elu(conv(x, edge_index, pseudo))
        else:
            for conv in self.convs:
                x = F.elu(conv(x, edge_index))
        return self.head(x)

    def extra_repr(self) -> str:
        return f"name={self.name!r}"


class ACSCNNNet(nn.Module):
    """:class:`torch_acs.models.acscnn.ACSCNN` behind the common
    ``forward(data)``: reads ``data.x``, ``data.albo_index``, ``data.albo_weight``."""

    def __init__(self, in_channels: int, num_classes: int, **kwargs):
        super().__init__()
        from .acscnn import ACSCNN  # imported here: the module is optional for the baselines
        self.net = ACSCNN(in_channels=in_channels, num_classes=num_classes, **kwargs)
        self.name = "acscnn"

    def forward(self, data) -> Tensor:
        if getattr(data, "albo_index", None) is None or getattr(data, "albo_weight", None) is None:
            raise ValueError("ACSCNN needs data.albo_index and data.albo_weight "
                             "(ALBOTransform; use shared_pre_transform)")
        return self.net(data.x, data.albo_index, data.albo_weight)


# --------------------------------------------------------------------------- builders
def gcn_net(in_channels, num_classes, hidden, num_layers, head_hidden, dropout):
    """GCN (Kipf & Welling, ICLR 2017): ``GCNConv`` with self-loops and
    symmetric normalisation, the isotropic one-hop baseline.  The GCN paper has
    no FAUST setup; it takes the shared backbone."""
    from torch_geometric.nn import GCNConv
    return MeshConvNet(lambda a, b: GCNConv(a, b), "edge_index", in_channels,
                       [hidden] * num_layers, num_classes, head_hidden, dropout, "gcn")


def cheb_net(in_channels, num_classes, hidden, num_layers, head_hidden, dropout, K=16):
    """ChebNet (Defferrard et al., NeurIPS 2016): ``ChebConv`` with ``K``
    Chebyshev terms of the symmetric normalised graph Laplacian
    (:math:`\\lambda_{max} = 2`).  This is ACSCNN's isotropic, combinatorial
    counterpart (same polynomial filter, no geometry, one operator), so it gets
    ACSCNN's ``K`` (16 in the release) and backbone."""
    from torch_geometric.nn import ChebConv
    return MeshConvNet(lambda a, b: ChebConv(a, b, K=K), "edge_index", in_channels,
                       [hidden] * num_layers, num_classes, head_hidden, dropout, "cheb")


def spline_net(in_channels, num_classes, hidden, num_layers, head_hidden, dropout, kernel_size=5,
            degree=1, spline_backend="auto", widths=None):
    """SplineCNN (Fey et al., CVPR 2018) as in PyG's ``examples/faust.py``:
    ``SplineConv(dim=3, kernel_size=5, degree=1, aggr='add')`` on Cartesian
    pseudo-coordinates, open B-splines, root weight and bias, widths 32, 64, 64,
    64, 64, 64 (``hidden // 2`` then ``hidden``), ELU, head 256, dropout 0.5;
    trained with Adam at 0.01, dropped to 0.001 for the last 40 of 100 epochs.
    The layer is PyG's when its compiled backend (pyg-lib) imports, else
    :class:`torch_acs.nn.spline_conv.SplineConv` (same maths, tested against
    torch-spline-conv); ``spline_backend='torch'`` or ``'pyg'`` forces one."""
    if widths is None:
        widths = [max(hidden // 2, 1)] + [hidden] * (num_layers - 1)
    return MeshConvNet(lambda a, b: make_spline_conv(a, b, dim=3, kernel_size=kernel_size,
                                                     degree=degree, aggr="add",
                                                     backend=spline_backend),
                       "pseudo", in_channels, list(widths), num_classes, head_hidden, dropout,
                       "spline")


def feast_net(in_channels, num_classes, hidden, num_layers, head_hidden, dropout, heads=9):
    """FeaStNet (Verma, Boyer, Verbeek, CVPR 2018): ``FeaStConv`` with
    ``heads`` soft-assigned weight matrices (M = 9 heads in the paper's FAUST
    network, kept here), mean aggregation with self-loops.  The paper's own
    FAUST network is shallower (three FeaSt layers after a linear layer, with
    xyz input); here it takes the shared backbone."""
    from torch_geometric.nn import FeaStConv
    return MeshConvNet(lambda a, b: FeaStConv(a, b, heads=heads), "edge_index", in_channels,
                       [hidden] * num_layers, num_classes, head_hidden, dropout, "feast")


def gmm_net(in_channels, num_classes, hidden, num_layers, head_hidden, dropout, kernel_size=10):
    """MoNet (Monti et al., CVPR 2017): ``GMMConv`` with ``kernel_size``
    learnable diagonal Gaussians over 3-D pseudo-coordinates, mean
    aggregation, root weight.  MoNet's FAUST experiments used geodesic polar
    pseudo-coordinates (which need local geodesic patches); here it uses the
    same Cartesian pseudo-coordinates as SplineCNN, so the two differ only in
    the kernel family (Gaussian mixture vs B-splines).  ``kernel_size=10`` is
    our choice, not the paper's."""
    from torch_geometric.nn import GMMConv
    return MeshConvNet(lambda a, b: GMMConv(a, b, dim=3, kernel_size=kernel_size), "pseudo",
                       in_channels, [hidden] * num_layers, num_classes, head_hidden, dropout,
                       "gmm")


def acscnn_net(in_channels, num_classes, hidden, num_layers, head_hidden, dropout, K=16,
            num_angles=8):
    """ACSCNN (Li, Liu, Hu, Liu, CVPR 2020):
    :class:`~torch_acs.models.acscnn.ACSCNN` — ``num_layers`` ACSChebConv
    layers with ``K`` Chebyshev terms on ``num_angles`` anisotropic operators,
    then the same head.  ``num_angles`` must match the ALBOTransform of the
    data."""
    return ACSCNNNet(in_channels, num_classes, hidden=hidden, num_layers=num_layers, K=K,
                     num_angles=num_angles, head_hidden=head_hidden, dropout=dropout)
