"""The meshes the per-mesh timing benchmarks (``speed shot``, ``speed remesh_cache``) read."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Dict, Optional, Sequence

if TYPE_CHECKING:
    from torch_geometric.data import Data


def default_meshes():
    """FAUST tr_reg_000 and 080, FAUST_r tr_reg_080, SCAPE mesh000, where the datasets'
    own default locations put them (:func:`torch_acs.datasets.default_faust_root` etc.)."""
    from torch_acs.datasets import (default_faust_remeshed_root, default_faust_root,
                                    default_scape_root)

    faust = default_faust_root() / "training" / "registrations"
    return [str(faust / "tr_reg_000.ply"), str(faust / "tr_reg_080.ply"),
            str(default_faust_remeshed_root() / "vtx_5k" / "tr_reg_080.off"),
            str(default_scape_root() / "meshes" / "mesh000.off")]


def read_meshes(paths: Optional[Sequence[str]] = None) -> Dict[str, "Data"]:
    """``{"<folder>/<file>": Data}`` of the mesh files ``paths`` (default:
    :func:`default_meshes`), in order; a missing file is reported and skipped."""
    from torch_acs.io import read_mesh

    meshes = {}
    for path in paths or default_meshes():
        if not Path(path).exists():
            print(f"skipped (not found): {path}")
            continue
        meshes[Path(path).parent.name + "/" + Path(path).name] = read_mesh(path)
    return meshes
