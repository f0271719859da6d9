"""One reading of a face array for every consumer: ``[F, 3]`` or torch_geometric's
``[3, F]``, with the 3 × 3 case (three triangles) decided by the array's type."""
import numpy as np
import pytest
import torch

from torch_acs.geometry import face_rows
from torch_acs.metrics import GeodesicDistances
from torch_acs.metrics.distortion import tear_fraction
from torch_acs.refine.symmetry import consistently_oriented
from torch_acs.refine.zoomout import cotangent_stiffness
from torch_acs.viz.render import _to_numpy_mesh

# An open pyramid: apex 0 above the triangle 1, 2, 3, three faces wound outwards.
POS = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [-0.5, 0.9, 0.0], [-0.5, -0.9, 0.0]])
FAN = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1]])


def test_layouts_and_types():
    strip = np.array([[0, 1, 2], [2, 1, 3], [2, 3, 4], [4, 3, 5], [4, 5, 6]])
    for given in (strip, strip.T, torch.from_numpy(strip), torch.from_numpy(strip).T,
                  strip.tolist(), strip.astype(np.int32), np.asfortranarray(strip)):
        got = face_rows(given)
        assert got.dtype == np.int64 and got.flags.c_contiguous
        np.testing.assert_array_equal(got, strip)


def test_three_by_three_is_read_by_type():
    pyg = torch.from_numpy(FAN.T.copy())  # what data.face holds for the three triangles
    np.testing.assert_array_equal(face_rows(pyg), FAN)
    np.testing.assert_array_equal(face_rows(FAN), FAN)
    np.testing.assert_array_equal(face_rows(FAN.tolist()), FAN)
    assert not np.array_equal(FAN, FAN.T)  # the two readings really differ


def test_empty_and_bad_shapes():
    assert face_rows(np.zeros((0, 3))).shape == (0, 3)
    assert face_rows(torch.zeros(3, 0, dtype=torch.long)).shape == (0, 3)
    with pytest.raises(ValueError, match=r"\[F, 3\] or \[3, F\].*\[5, 4\]"):
        face_rows(np.zeros((5, 4), dtype=np.int64))
    with pytest.raises(ValueError, match=r"\[F, 3\] or \[3, F\]"):
        face_rows(np.arange(6))
    with pytest.raises(TypeError, match="integer vertex indices"):
        face_rows(FAN.astype(np.float64))


def test_consumers_read_pyg_faces_of_three_triangles():
    pyg = torch.from_numpy(FAN.T.copy())
    # cotangent stiffness: the same matrix from both layouts, and it is the
    # fan's (vertex 0 joined to every other vertex, row sums zero)
    want = cotangent_stiffness(POS, FAN)
    assert abs(cotangent_stiffness(POS, pyg) - want).max() == 0
    assert (want.toarray()[0, 1:] != 0).all()
    np.testing.assert_allclose(np.asarray(want.sum(axis=1)).ravel(), 0, atol=1e-12)
    # winding: the fan is consistent; its transpose would hold the degenerate (0, 0, 0)
    assert consistently_oriented(pyg) and consistently_oriented(FAN)
    np.testing.assert_array_equal(_to_numpy_mesh(POS, pyg)[1], FAN)
    identity = np.arange(len(POS))
    assert tear_fraction(POS, pyg, POS, identity) == tear_fraction(POS, FAN, POS, identity) == 0
    geodesic = GeodesicDistances(POS, pyg, use_cache=False, progress=False)
    np.testing.assert_array_equal(geodesic.face, FAN)
    # the apex is one edge from every base vertex, the heat method's distance clamped to it
    np.testing.assert_allclose(geodesic.matrix[0, 1:], np.linalg.norm(POS[1:] - POS[0], axis=1),
                               rtol=0.05)
