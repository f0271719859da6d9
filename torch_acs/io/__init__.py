"""Mesh files: :func:`read_mesh` (``.off``, ``.obj``, ``.ply``, ``.stl`` to a PyG
:class:`~torch_geometric.data.Data`) and :func:`read_ply` (numpy arrays)."""
from torch_acs.io.common import MeshFormatError, polygons_to_triangles
from torch_acs.io.mesh import MESH_EXTENSIONS, read_mesh
from torch_acs.io.ply import PLYError, read_ply

__all__ = ['read_mesh', 'read_ply', 'MeshFormatError', 'PLYError', 'MESH_EXTENSIONS',
           'polygons_to_triangles']
