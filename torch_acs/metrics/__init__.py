"""Correspondence metrics: geodesic distances, the Princeton benchmark curve, and
how torn a map is without ground truth."""
from torch_acs.metrics.distortion import tear_fraction
from torch_acs.metrics.geodesic import (GeodesicDistances, default_geodesic_cache_dir,
                                        heat_geodesic_matrix)
from torch_acs.metrics.princeton import (REPORT_RADII, default_thresholds, error_scores,
                                         geodesic_errors, normalisation_scale,
                                         princeton_curve, princeton_scores)

__all__ = [
    'GeodesicDistances', 'default_geodesic_cache_dir', 'heat_geodesic_matrix',
    'REPORT_RADII', 'default_thresholds', 'error_scores', 'geodesic_errors', 'normalisation_scale',
    'princeton_curve', 'princeton_scores', 'tear_fraction',
]
