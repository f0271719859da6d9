"""The released ACSCNN layer's algorithm, re-implemented for comparison.

Written from the description of the released code (not from it):

* the input is tiled ``H`` times to ``[N, H*C]``;
* the ``H`` operators form one block-diagonal sparse matrix of size ``HN x HN``
  (block ``h`` holds ``L~_h``; rows ``h*N + i``), a ``torch.sparse_coo_tensor``;
* the Chebyshev recursion runs on the tiled features (laid out ``[H*N, C]``
  for the sparse product) with plain autograd, so every ``T_k`` stays alive
  for the backward pass;
* each order ``k`` has its own ``Linear(H*C_in, C_out)`` applied to the
  ``[N, H*C]`` concatenation, and the ``K`` results are summed.

For ``k = 0`` the tiled input makes the ``H`` blocks of the first Linear enter
only as their sum, which is :class:`torch_acs.nn.ACSChebConv`'s ``Θ_0``; see
:func:`to_acs_weights` for the map between the two parameterisations.
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor


def block_operator(edge_index: Tensor, edge_weight: Tensor, num_nodes: int) -> Tensor:
    """``[H*N, H*N]`` coalesced COO: ``A[h*N + i, h*N + j] = L~_h[i, j]``."""
    num_angles = edge_weight.size(1)
    src, tgt = edge_index[0].long(), edge_index[1].long()
    offset = (torch.arange(num_angles, device=src.device) * num_nodes).unsqueeze(1)
    rows = (tgt.unsqueeze(0) + offset).reshape(-1)
    cols = (src.unsqueeze(0) + offset).reshape(-1)
    values = edge_weight.t().reshape(-1)
    size = (num_angles * num_nodes, num_angles * num_nodes)
    return torch.sparse_coo_tensor(torch.stack([rows, cols]), values, size,
                                   check_invariants=False).coalesce()


class ReleasedACSConv(torch.nn.Module):
    """``out = sum_k Linear_k(concat_h T_k(L~_h) x) + b`` with all ``T_k`` kept."""

    def __init__(self, in_channels: int, out_channels: int, K: int = 16,
                 num_angles: int = 8, bias: bool = True):
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        self.K, self.num_angles = K, num_angles
        self.lins = torch.nn.ModuleList(
            [torch.nn.Linear(num_angles * in_channels, out_channels, bias=False)
             for _ in range(K)])
        self.bias = torch.nn.Parameter(torch.zeros(out_channels)) if bias else None

    def forward(self, x: Tensor, operator: Tensor) -> Tensor:
        """``x [N, C_in]``, ``operator`` from :func:`block_operator`."""
        N, C, H = x.size(0), x.size(1), self.num_angles

        def to_blocks(t):  # [N, H*C] -> [H*N, C]
            return t.view(N, H, C).transpose(0, 1).reshape(H * N, C)

        def to_concat(t):  # [H*N, C] -> [N, H*C]
            return t.view(H, N, C).transpose(0, 1).reshape(N, H * C)

        tiled = x.repeat(1, H)
        out = self.lins[0](tiled)
        if self.K > 1:
            t_prev = to_blocks(tiled)
            t_curr = torch.sparse.mm(operator, t_prev)
            out = out + self.lins[1](to_concat(t_curr))
            for lin in self.lins[2:]:
                t_next = 2 * torch.sparse.mm(operator, t_curr) - t_prev
                out = out + lin(to_concat(t_next))
                t_prev, t_curr = t_curr, t_next
        if self.bias is not None:
            out = out + self.bias
        return out


def linear_to_acs(lin_weights, num_angles: int, in_channels: int, out_channels: int,
                  gradient: bool = False):
    """Map per-order ``Linear(H*C_in, C_out)`` weights ``[C_out, H*C_in]`` (or their
    gradients) to ``(weight_0 [C_in, C_out], weight [K-1, H, C_in, C_out])``.

    ``Linear_k.weight`` acts on the concatenation ``(h, c)``, so ``Θ_{h,k} =
    Linear_k.weight[:, h*C_in:(h+1)*C_in]^T``; ``Θ_0`` is the sum over ``h`` of the
    ``k = 0`` blocks. For gradients (``gradient=True``) the ``k = 0`` blocks all
    receive ``dΘ_0`` itself, so their mean is taken instead of their sum.
    """
    blocks = torch.stack([w.detach().view(out_channels, num_angles, in_channels).permute(1, 2, 0)
                          for w in lin_weights])  # [K, H, C_in, C_out]
    weight_0 = blocks[0].mean(0) if gradient else blocks[0].sum(0)
    return weight_0, blocks[1:].contiguous()


@torch.no_grad()
def to_acs_weights(released: ReleasedACSConv) -> Tuple[Tensor, Tensor, Optional[Tensor]]:
    """``(weight_0, weight, bias)`` of the equivalent :class:`ACSChebConv`."""
    weight_0, weight = linear_to_acs([lin.weight for lin in released.lins], released.num_angles,
                                     released.in_channels, released.out_channels)
    bias = released.bias.detach().clone() if released.bias is not None else None
    return weight_0, weight, bias


@torch.no_grad()
def load_into_acs(released: ReleasedACSConv, conv) -> None:
    """Copy ``released``'s parameters into an :class:`ACSChebConv` ``conv``."""
    weight_0, weight, bias = to_acs_weights(released)
    conv.weight_0.copy_(weight_0)
    conv.weight.copy_(weight)
    if conv.bias is not None:
        conv.bias.copy_(bias if bias is not None else torch.zeros_like(conv.bias))


@torch.no_grad()
def load_from_acs(conv, released: ReleasedACSConv) -> None:
    """Copy an :class:`ACSChebConv`'s parameters into ``released`` (``Θ_0`` split
    evenly over the ``H`` blocks of the ``k = 0`` Linear)."""
    H, c_in, c_out = released.num_angles, released.in_channels, released.out_channels
    blocks = torch.cat([(conv.weight_0 / H).expand(H, c_in, c_out).unsqueeze(0), conv.weight])
    for lin, theta in zip(released.lins, blocks):  # theta [H, C_in, C_out]
        lin.weight.copy_(theta.permute(2, 0, 1).reshape(c_out, H * c_in))
    if released.bias is not None:
        released.bias.copy_(conv.bias if conv.bias is not None else torch.zeros_like(released.bias))


class ReleasedConvAdapter(torch.nn.Module):
    """:class:`ReleasedACSConv` behind ``ACSChebConv``'s call signature
    ``(x, albo_index, albo_weight)``; the block COO operator is built once per
    ``(albo_index, albo_weight)`` pair (the released code precomputes it with
    the data) and reused."""

    def __init__(self, released: ReleasedACSConv):
        super().__init__()
        self.released = released
        self._key = None
        self._operator = None

    def forward(self, x: Tensor, albo_index: Tensor, albo_weight: Tensor) -> Tensor:
        key = (albo_index, albo_weight, albo_weight._version, x.size(0))
        if self._key is None or any(a is not b for a, b in zip(self._key[:2], key[:2])) \
                or self._key[2:] != key[2:]:
            self._operator = block_operator(albo_index, albo_weight.to(x.dtype), x.size(0))
            self._key = key
        return self.released(x, self._operator)
