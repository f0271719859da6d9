"""torch_acs.viz: colours, renderer, kernels, and the pictures CLI."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
import torch

from conftest import FAUST_REG
from torch_acs import ACSChebConv
from torch_acs.geometry import primitives
from torch_acs.geometry.albo import albo_operators
from torch_acs.viz import (View, facing_view, heat_coefficients, impulse_responses,
                           kernel_data, position_colors, render_panels, scalar_colors,
                           transfer_colors)
from torch_acs.viz.kernels import operator_matrices


def _read_png(path):
    import matplotlib.image as mpimg

    return mpimg.imread(path)[:, :, :3]


# ---------------------------------------------------------------- colours

def test_transfer_identity_reproduces_reference_colours():
    pos, _ = primitives.icosphere(2)
    ref = position_colors(pos)
    assert ref.min() >= 0.1 - 1e-12 and ref.max() <= 0.95 + 1e-12
    np.testing.assert_array_equal(transfer_colors(ref, np.arange(len(pos))), ref)
    perm = np.random.default_rng(0).permutation(len(pos))
    np.testing.assert_array_equal(transfer_colors(ref, perm), ref[perm])
    with pytest.raises(ValueError):
        transfer_colors(ref, np.array([0, len(pos)]))


def test_position_colours_separate_extremes():
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    c = position_colors(pos)
    assert np.argmax(c[1]) == 0 and np.argmax(c[2]) == 1 and np.argmax(c[3]) == 2
    s = scalar_colors(np.array([0.0, 0.5, 1.0, 2.0]), "gray", 0.0, 1.0)
    np.testing.assert_allclose(s[:, 0], [0.0, 0.5, 1.0, 1.0], atol=0.01)


# ---------------------------------------------------------------- camera / renderer

@pytest.mark.parametrize("up", ["x", "y", "z"])
def test_view_rotation_is_proper(up):
    rot = View(azimuth=33.0, elevation=-20.0, up=up).rotation()
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    # screen-up is the world up axis at zero elevation
    assert View(azimuth=70.0, up=up).rotation()[1]["xyz".index(up)] == pytest.approx(1.0)


def test_facing_view_looks_along_the_normal():
    n = np.array([0.3, -0.5, 0.8])
    rot = facing_view(n).rotation()
    np.testing.assert_allclose(rot @ (n / np.linalg.norm(n)), [0, 0, 1], atol=1e-12)


def test_renderer_culls_and_sorts(tmp_path):
    """Front hemisphere red, back hemisphere blue: seen from +z only red may show."""
    pos, face = primitives.icosphere(3)
    colors = np.where(pos[:, 2:3] > 0, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    out = tmp_path / "sphere.png"
    size = render_panels(out, [dict(pos=pos, face=face, vertex_colors=colors)],
                         panel_size=(2.0, 2.0), backend="matplotlib")
    img = _read_png(out)
    assert img.shape[:2] == (size[1], size[0]) == (200, 200)
    assert np.all(img[2, 2] > 0.99)  # white corner
    centre = img[90:110, 90:110]
    assert np.all(centre[..., 0] > 0.3) and np.all(centre[..., 2] < 0.05)  # red, shaded
    # from behind (azimuth 180) it is blue
    render_panels(out, [dict(pos=pos, face=face, vertex_colors=colors, view=View(azimuth=180))],
                  panel_size=(2.0, 2.0), backend="matplotlib")
    centre = _read_png(out)[90:110, 90:110]
    assert np.all(centre[..., 2] > 0.3) and np.all(centre[..., 0] < 0.05)


def test_renderer_shades_towards_the_light(tmp_path):
    pos, face = primitives.icosphere(3)
    out = tmp_path / "grey.png"
    render_panels(out, [dict(pos=pos, face=face)], panel_size=(2.0, 2.0),
                  backend="matplotlib")
    img = _read_png(out).mean(2)
    # the default light comes from the upper left: upper-left brighter than lower-right
    assert img[60, 60] > img[140, 140] + 0.1


# ---------------------------------------------------------------- kernels

def test_heat_coefficients_reconstruct_the_filter():
    c = heat_coefficients(16, 4.0)
    mu = np.linspace(-1, 1, 201)
    approx = np.polynomial.chebyshev.chebval(mu, c)
    np.testing.assert_allclose(approx, np.exp(-4.0 * (mu + 1)), atol=1e-8)


@pytest.fixture(scope="module")
def torus_operators():
    pos, face = primitives.torus(24, 12)
    op = albo_operators(pos, face, 10.0, 3, 2)
    return pos, face, op


def test_impulse_response_matches_eigendecomposition(torus_operators):
    """g(L) delta from the spectrum: L~ = A^-1/2 Sym A^1/2 with A the lumped masses."""
    from torch_acs.geometry.mesh import vertex_masses

    pos, face, op = torus_operators
    n, vertex = len(pos), 17
    coeffs = heat_coefficients(8, 2.0)
    resp = impulse_responses(op.index, op.weight, n, vertex, coeffs)
    root = np.sqrt(vertex_masses(pos, face, n))
    for h, mat in enumerate(operator_matrices(op.index, op.weight, n)):
        sym = root[:, None] * mat.toarray() / root[None, :]
        np.testing.assert_allclose(sym, sym.T, atol=1e-12)
        lam, vec = np.linalg.eigh(sym)
        assert lam.min() > -1 - 1e-9 and lam.max() < 1 + 1e-9
        g = np.exp(-2.0 * (lam + 1))  # the filter itself, not its 8-term series
        delta = np.eye(n)[vertex]
        expected = (vec @ (g * (vec.T @ (root * delta)))) / root
        np.testing.assert_allclose(resp[:, h], expected, atol=2e-3)
        g8 = np.polynomial.chebyshev.chebval(lam, coeffs)
        expected8 = (vec @ (g8 * (vec.T @ (root * delta)))) / root
        np.testing.assert_allclose(resp[:, h], expected8, atol=1e-10)
    single = impulse_responses(op.index, op.weight, n, vertex, order=3)
    mat = operator_matrices(op.index, op.weight, n)[0].toarray()
    t3 = 4 * np.linalg.matrix_power(mat, 3) - 3 * mat
    np.testing.assert_allclose(single[:, 0], t3[:, vertex], atol=1e-12)


def test_kernel_is_what_the_layer_computes(torus_operators):
    """The drawn kernel equals ACSChebConv with the filter's coefficients."""
    pos, _, op = torus_operators
    n, vertex, K = len(pos), 5, 6
    coeffs = heat_coefficients(K, 1.5)
    resp = impulse_responses(op.index, op.weight, n, vertex, coeffs)
    conv = ACSChebConv(1, 1, K=K, num_angles=1, bias=False).double()
    with torch.no_grad():
        conv.weight_0.fill_(coeffs[0])
        conv.weight.copy_(torch.tensor(coeffs[1:]).view(K - 1, 1, 1, 1))
    x = torch.zeros(n, 1, dtype=torch.float64)
    x[vertex] = 1.0
    index = torch.from_numpy(op.index)
    weights = torch.from_numpy(op.weight)
    for h in range(op.weight.shape[1]):
        w = weights[:, h:h + 1]  # a strided view, as slicing albo_weight gives
        out = conv(x, index, w).detach().numpy()[:, 0]
        np.testing.assert_allclose(out, resp[:, h], atol=1e-10)
        assert x.sum() == 1.0 and x[vertex] == 1.0  # the layer left its input alone


def test_kernel_turns_with_theta_on_a_cylinder():
    """On a cylinder u_max is circumferential: theta=0 diffuses along the axis."""
    pos, face = primitives.cylinder(48, 60, radius=1.0, height=8.0)
    vertex = 30 * 48  # middle ring
    data = kernel_data(pos, face, vertex, alpha=10.0, num_angles=2, K=16, t=4.0,
                       curvature_smoothing=2)
    axis = np.array([0.0, 0.0, 1.0])
    along_0 = abs(data["major_axis"][0] @ axis)
    along_90 = abs(data["major_axis"][1] @ axis)
    assert along_0 > 0.95, along_0
    assert along_90 < 0.2, along_90
    assert abs(data["fast_axis"][0] @ axis) > 0.95
    assert data["elongation"].min() > 1.5
    assert data["isotropic_elongation"] < 1.3 < data["elongation"].min()


# ---------------------------------------------------------------- CLI on FAUST

def _faust_or_skip():
    if not (FAUST_REG / "tr_reg_000.ply").exists():
        pytest.skip("FAUST not available")


def _run_pictures(capsys, *args):
    """``python -m benchmarks pictures ARGS`` in this process; returns its stdout."""
    from benchmarks import pictures

    pictures.main(list(args))
    return capsys.readouterr().out


def test_cli_kernel_on_faust(tmp_path, capsys):
    _faust_or_skip()
    stdout = _run_pictures(capsys, "kernel", "--out", str(tmp_path), "--backend", "matplotlib")
    img = _read_png(tmp_path / "kernel.png")
    assert img.shape[:2] == (235, 1000)
    # the printed check: every anisotropic kernel's long axis follows the fast axis
    cosines = [float(line.rsplit(" ", 1)[1]) for line in stdout.splitlines()
               if line.startswith("theta=")]
    assert len(cosines) == 4 and min(cosines) > 0.9


def test_cli_transfer_on_faust(tmp_path, capsys):
    _faust_or_skip()
    n = 6890
    names = np.array(["tr_reg_080", "tr_reg_081"])
    good = tmp_path / "good.npz"
    np.savez(good, pred=np.tile(np.arange(n), (2, 1)), target=np.tile(np.arange(n), (2, 1)),
             names=names)
    bad = tmp_path / "bad.npz"
    np.savez(bad, pred=np.zeros((2, n), dtype=np.int64), names=names)
    for name, npz in (("g", good), ("b", bad)):
        _run_pictures(capsys, "transfer", "--pred", str(npz), "--out", str(tmp_path / name),
                      "--backend", "matplotlib")
    g, b = _read_png(tmp_path / "g" / "transfer.png"), _read_png(tmp_path / "b" / "transfer.png")
    assert g.shape == b.shape == (400, 600, 3)

    def hue_spread(img):  # spread of chromaticity (shading divided out) over coloured pixels
        img = img[:350, 200:]  # the two test shapes, without their titles
        px = img[img.min(2) < 0.9]
        px = px[px.max(1) - px.min(1) > 0.05]
        chroma = px / px.sum(1, keepdims=True)
        return chroma.std(0).mean(), len(px)

    (g_spread, g_n), (b_spread, b_n) = hue_spread(g), hue_spread(b)
    assert g_n > 5000 and b_n > 5000
    # the identity map carries the reference's colour ramp; a constant map one colour
    assert g_spread > 5 * b_spread, (g_spread, b_spread)


def test_open3d_backend_if_available(tmp_path):
    """Optional backend: same framing as matplotlib (front hemisphere red)."""
    from torch_acs.viz.render import open3d_available

    if not open3d_available():
        pytest.skip("open3d (with an off-screen driver) not installed")
    pos, face = primitives.icosphere(3)
    colors = np.where(pos[:, 2:3] > 0, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    out = tmp_path / "o3d.png"
    render_panels(out, [dict(pos=pos, face=face, vertex_colors=colors)],
                  panel_size=(2.0, 2.0), backend="open3d")
    img = _read_png(out)
    assert np.all(img[2, 2] > 0.95)
    centre = img[90:110, 90:110]
    assert np.all(centre[..., 0] > 0.3) and np.all(centre[..., 2] < 0.2)
