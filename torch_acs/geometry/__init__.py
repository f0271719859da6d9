"""Mesh geometry in plain numpy/scipy: curvature, FEM operators, the ALBO."""
from .albo import ALBO, albo_operators, angles
from .curvature import PrincipalDirections, curvature_tensors, principal_directions
from .holes import (FilledMesh, RepairedSurface, boundary_loops, fill_holes, repaired_surface,
                    unpinched)
from .scans import scanned_faces, view_directions, visible_faces
from .smoothing import adaptive_smoothed, roughness, taubin_smoothed
from .spikes import SPIKE_SCORE, despiked, spike_scores
from .validation import MeshWarning, check_mesh, clean_mesh
from .mesh import (face_areas, face_normals, face_rows, mesh_edges, signed_dihedral_angles,
                   vertex_masses, vertex_normals)

__all__ = [
    "MeshWarning", "check_mesh", "clean_mesh",
    "ALBO", "albo_operators", "angles",
    "PrincipalDirections", "curvature_tensors", "principal_directions",
    "FilledMesh", "RepairedSurface", "boundary_loops", "fill_holes", "repaired_surface",
    "unpinched", "scanned_faces", "view_directions", "visible_faces",
    "SPIKE_SCORE", "despiked", "spike_scores", "adaptive_smoothed", "roughness",
    "taubin_smoothed",
    "face_areas", "face_normals", "face_rows", "mesh_edges", "signed_dihedral_angles",
    "vertex_masses", "vertex_normals",
]
