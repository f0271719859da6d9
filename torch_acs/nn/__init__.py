"""Neural-network layers: :class:`ACSChebConv`, the anisotropic Chebyshev
spectral convolution, and its filter in :mod:`torch_acs.nn.functional`."""
from .acs_cheb_conv import ACSChebConv

__all__ = ["ACSChebConv"]
