"""Post-hoc refinement of predicted point-to-point maps."""
from torch_acs.refine.pmf import (default_times, gaussian_kernel, nearest_spacing,
                                  product_manifold_filter, spectral_product_manifold_filter)
from torch_acs.refine.zoomout import (SpectralBasis, cotangent_stiffness, functional_map,
                                      laplacian_basis, point_map, zoomout)

__all__ = ['SpectralBasis', 'cotangent_stiffness', 'functional_map', 'laplacian_basis',
           'point_map', 'zoomout', 'product_manifold_filter', 'spectral_product_manifold_filter',
           'gaussian_kernel', 'nearest_spacing', 'default_times']
