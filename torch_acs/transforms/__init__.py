"""PyG transforms: the ALBO operators, the shared pre-transform of every model, remeshing
and spectral input features, SHOT descriptors, simulated partial scans, parallel
pre-processing."""
from .albo import ALBOTransform
from .features import SpectralFeatures
from .parallel import parallel_pre_transform
from .remesh import RemeshTransform, to_original_vertices
from .scan import SimulatedScan
from .shared import shared_pre_transform
from .shot import SHOTTransform

__all__ = ["ALBOTransform", "SpectralFeatures", "RemeshTransform", "to_original_vertices",
           "parallel_pre_transform", "shared_pre_transform", "SHOTTransform",
           "SimulatedScan"]
