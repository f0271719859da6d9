"""Post-hoc refinement of predicted point-to-point maps."""
from torch_acs.refine.pmf import (default_times, gaussian_kernel, nearest_spacing,
                                  product_manifold_filter, spectral_product_manifold_filter)
from torch_acs.refine.zoomout import (SpectralBasis, cotangent_stiffness, functional_map,
                                      laplacian_basis, point_map, zoomout)
from torch_acs.refine.symmetry import (consistently_oriented, map_dirichlet_energy,
                                       orientation_reversed, reflective_symmetry,
                                       reversed_fraction, symmetric_zoomout)
from torch_acs.refine.dispatch import (SPECTRAL_REFINEMENTS, check_refinement,
                                       refine_point_map)

__all__ = ['SpectralBasis', 'cotangent_stiffness', 'functional_map', 'laplacian_basis',
           'point_map', 'zoomout', 'product_manifold_filter', 'spectral_product_manifold_filter',
           'gaussian_kernel', 'nearest_spacing', 'default_times', 'symmetric_zoomout',
           'reflective_symmetry', 'orientation_reversed', 'reversed_fraction',
           'map_dirichlet_energy', 'consistently_oriented', 'SPECTRAL_REFINEMENTS',
           'check_refinement', 'refine_point_map']
