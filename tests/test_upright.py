"""The rotation fit behind predict's upright warning and orient="upright"
(torch_acs.pretrained.model.torso_fit, UP_TURNS), on synthetic point sets."""
import math

import numpy as np
import pytest
import torch

from torch_acs.pretrained.model import (TURNED_DEGREES, UP_TURNS, rotate_about_y,
                                        rotation_degrees, torso_fit, torso_mask,
                                        turned_about_centroid)


@pytest.fixture(scope="module")
def reference():
    """Points of a body-sized box (metres, +y up) and its torso mask."""
    gen = torch.Generator().manual_seed(0)
    pos = (torch.rand(3000, 3, generator=gen, dtype=torch.float64) - 0.5) \
        * torch.tensor([0.6, 1.7, 0.3], dtype=torch.float64)
    mask = torso_mask(pos)
    assert 200 < int(mask.sum()) < 3000
    return pos, mask


def _rotation(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return torch.from_numpy(q * np.linalg.det(q))  # proper


def _axis_angle(axis, degrees):
    """Rodrigues' rotation by ``degrees`` about ``axis`` (any length)."""
    k = torch.as_tensor(axis, dtype=torch.float64)
    k = k / k.norm()
    K = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]],
                     dtype=torch.float64)
    a = math.radians(degrees)
    return torch.eye(3, dtype=torch.float64) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


@pytest.mark.parametrize("degrees", [0.0, 1e-3, 30.0, 90.0, 135.0, 179.9, 180.0])
def test_rotation_degrees_is_the_angle_about_the_axis(degrees):
    for axis in ([0.0, 1.0, 0.0], [1.0, -2.0, 0.5]):
        R = _axis_angle(axis, degrees)
        assert rotation_degrees(R) == pytest.approx(degrees, abs=1e-5)
        assert rotation_degrees(R.T) == pytest.approx(degrees, abs=1e-5)  # the inverse


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_rigidly_moved_and_scaled_copy_fits_exactly(reference, seed):
    ref, mask = reference
    R = _rotation(seed)
    pos = 1.7 * ref @ R.T + torch.tensor([3.0, -1.0, 0.5], dtype=torch.float64)
    residual, rotation = torso_fit(pos, ref, torch.arange(len(ref)), mask)
    assert residual < 1e-10
    # the fit carries the mesh onto the reference: its rotation undoes R
    torch.testing.assert_close(rotation, R.T, atol=1e-10, rtol=0)
    assert abs(float(torch.linalg.det(rotation)) - 1) < 1e-12


def test_a_mirror_image_is_not_fitted_by_a_reflection(reference):
    """The fit is over rotations only: a mirrored copy (which a reflection would
    fit exactly) leaves a residual."""
    ref, mask = reference
    mirrored = ref * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    residual, rotation = torso_fit(mirrored, ref, torch.arange(len(ref)), mask)
    assert residual > 0.1 and float(torch.linalg.det(rotation)) > 0


def test_a_scrambled_map_fits_badly(reference):
    ref, mask = reference
    pred = torch.randperm(len(ref), generator=torch.Generator().manual_seed(1))
    assert torso_fit(ref, ref, pred, mask)[0] > 0.9


def test_up_turns_are_rotations_taking_their_axis_to_plus_y():
    axes = {"x": 0, "y": 1, "z": 2}
    assert sorted(UP_TURNS) == sorted(f"{s}{a}" for s in "+-" for a in "xyz")
    for name, turn in UP_TURNS.items():
        R = torch.tensor(turn, dtype=torch.float64)
        torch.testing.assert_close(R @ R.T, torch.eye(3, dtype=torch.float64))
        assert float(torch.linalg.det(R)) == 1.0
        up = torch.zeros(3, dtype=torch.float64)
        up[axes[name[1]]] = 1.0 if name[0] == "+" else -1.0
        torch.testing.assert_close(R @ up, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))


def test_turning_about_the_centroid(reference):
    ref, _ = reference
    R = _rotation(3)
    out = turned_about_centroid(ref.float(), R)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out.double().mean(0), ref.mean(0), atol=1e-5, rtol=0)
    torch.testing.assert_close(out.double() - out.double().mean(0),
                               (ref - ref.mean(0)) @ R.T, atol=1e-5, rtol=0)
    # the same turn as rotate_about_y for a turn about +y
    c, s = math.cos(0.7), math.sin(0.7)
    about_y = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    torch.testing.assert_close(turned_about_centroid(ref, about_y), rotate_about_y(ref, 0.7))


class _Stub:
    """What CorrespondenceModel._warn_if_posed_unlike_training reads of a model."""

    def __init__(self, ref=None):
        self.ref = ref

    def _reference(self, reference):
        if self.ref is None:
            raise FileNotFoundError("no template here")
        return "key", self.ref


def _check(stub, pos, pred):
    import warnings

    from torch_geometric.data import Data

    from torch_acs.pretrained.model import CorrespondenceModel

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        CorrespondenceModel._warn_if_posed_unlike_training(stub, Data(pos=pos), pred, None)
    return [str(w.message) for w in caught]


def test_the_upright_warning(reference):
    from torch_geometric.data import Data

    ref, _ = reference
    stub = _Stub(Data(pos=ref))
    identity = torch.arange(len(ref))
    # a good map of a scaled copy, turned by less than TURNED_DEGREES: silent
    small = _axis_angle([0.3, 1.0, -0.2], 0.8 * TURNED_DEGREES)
    assert _check(stub, 2.0 * ref @ small.T, identity) == []
    scrambled = torch.randperm(len(ref), generator=torch.Generator().manual_seed(2))
    messages = _check(stub, ref, scrambled)
    assert len(messages) == 1 and "badly" in messages[0] and "orient='upright'" in messages[0]
    # a good map of a copy that faces another way: the torso fits, but turned
    for degrees in (1.2 * TURNED_DEGREES, 90.0, 270.0):
        messages = _check(stub, rotate_about_y(ref, math.radians(degrees)), identity)
        turn = min(degrees, 360.0 - degrees)
        assert len(messages) == 1 and f"turned by {turn:.0f} degrees" in messages[0]
        assert "orient=True" in messages[0]
    assert _check(_Stub(), ref, scrambled) == []  # no reference to compare with
    assert _check(_Stub(Data(pos=1000 * ref)), ref, scrambled) == []  # not the FAUST frame
