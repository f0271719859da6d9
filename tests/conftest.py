import os
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
FAUST_ROOT = Path(os.environ.get("TORCH_ACS_FAUST", REPO.parent / "shared" / "data" / "MPI-FAUST"))
FAUST_REG = FAUST_ROOT / "training" / "registrations"
#: Mark of test modules that need the FAUST registrations.
requires_faust = pytest.mark.skipif(not (FAUST_REG / "tr_reg_000.ply").exists(),
                                    reason="FAUST not available")


def faust_mesh(i: int):
    from torch_acs.io.ply import read_ply

    path = FAUST_REG / f"tr_reg_{i:03d}.ply"
    if not path.exists():
        pytest.skip(f"FAUST not found at {FAUST_ROOT} (set TORCH_ACS_FAUST)")
    return read_ply(path)


def write_off(path, pos, face):
    """Write an OFF file: ``pos [N, 3]`` and ``face [F, 3]`` (arrays, tensors or
    lists), coordinates written so that they read back exactly; makes the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pos, face = np.asarray(pos, dtype=np.float64).reshape(-1, 3), np.asarray(face).reshape(-1, 3)
    lines = ["OFF", f"{len(pos)} {len(face)} 0"]
    lines += [" ".join(repr(float(c)) for c in p) for p in pos]
    lines += [f"3 {a} {b} {c}" for a, b, c in face.tolist()]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="session")
def faust0():
    return faust_mesh(0)


def bumpy_sphere(subdivisions=2, seed=0):
    """A noisy, non-symmetric ellipsoidal icosphere: every principal direction is defined."""
    from torch_acs.geometry import primitives

    pos, face = primitives.icosphere(subdivisions)
    rng = np.random.default_rng(seed)
    pos = pos * (1 + 0.15 * np.sin(3 * pos[:, :1]) * np.cos(2 * pos[:, 1:2])
                 + 0.02 * rng.normal(size=(len(pos), 1)))
    return pos * np.array([1.0, 0.8, 1.3]), face


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def split_at_seam(pos, face):
    """The surface cut along a thin slab across x (as exporters split it at texture
    seams): the slab's vertices get copies, used by the faces on one side.
    ``(pos, face, source)``, ``source`` the vertex of the input each vertex copies."""
    x = pos[:, 0]
    seam = torch.nonzero((x - x.median()).abs() < 0.01 * (x.max() - x.min())).ravel()
    copy = torch.full((len(pos),), -1, dtype=torch.long)
    copy[seam] = len(pos) + torch.arange(len(seam))
    side = pos[face].mean(0)[:, 0] > x.median()
    split = face.clone()
    split[:, side] = torch.where(copy[face[:, side]] >= 0, copy[face[:, side]], face[:, side])
    assert len(seam) > 10 and int((copy[face[:, side]] >= 0).sum()) > 10
    return torch.cat([pos, pos[seam]]), split, torch.cat([torch.arange(len(pos)), seam])
