"""Product manifold filter (torch_acs.refine.pmf)."""
import numpy as np
import scipy.sparse as sp
import pytest

from conftest import bumpy_sphere
from torch_acs.geometry.mesh import vertex_masses
from torch_acs.metrics.geodesic import heat_geodesic_matrix
from torch_acs.refine import (gaussian_kernel, laplacian_basis, nearest_spacing,
                              product_manifold_filter, spectral_product_manifold_filter)


@pytest.fixture(scope='module')
def pair():
    """Reference and a rotated copy with permuted labels; shape vertex i is reference perm[i]."""
    pos, face = bumpy_sphere(3)
    rng = np.random.default_rng(1)
    perm = rng.permutation(len(pos))
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pos_s, face_s = pos[perm] @ rot.T, np.argsort(perm)[face]
    return dict(perm=perm, pos_s=pos_s, face_s=face_s,
                d_ref=heat_geodesic_matrix(pos, face, progress=False),
                d_shape=heat_geodesic_matrix(pos_s, face_s, progress=False),
                mass=vertex_masses(pos_s, face_s, len(pos_s)),
                b_ref=laplacian_basis(pos, face, 30), b_shape=laplacian_basis(pos_s, face_s, 30))


def _corrupt(perm, fraction, seed, local_to=None):
    rng = np.random.default_rng(seed)
    pred = perm.copy()
    bad = rng.random(len(perm)) < fraction
    if local_to is None:  # anywhere on the surface
        pred[bad] = rng.integers(0, len(perm), bad.sum())
    else:  # a nearby wrong vertex (within ~3 rings), the network's typical error
        d = local_to[perm[bad]]
        near = [np.flatnonzero((row > 0) & (row < 3.5 * nearest_spacing(local_to)))
                for row in d]
        pred[bad] = [rng.choice(n) for n in near]
    return pred


def test_gaussian_kernel_is_the_dense_formula_cut_off():
    rng = np.random.default_rng(0)
    d = np.abs(rng.normal(size=(50, 40)))
    k = gaussian_kernel(d, 0.4, cutoff=2.0, block=7).toarray()
    expected = np.where(d < 0.8, np.exp(-d ** 2 / (2 * 0.4 ** 2)), 0.0)
    np.testing.assert_allclose(k, expected, rtol=1e-12, atol=0)


def test_geodesic_pmf_repairs_local_errors_exactly(pair):
    perm = pair['perm']
    pred = _corrupt(perm, 0.3, seed=0, local_to=pair['d_ref'])
    assert (pred == perm).mean() < 0.75
    out = product_manifold_filter(pred, pair['d_shape'], pair['d_ref'], pair['mass'])
    assert len(np.unique(out)) == len(out)  # one-to-one
    assert (out == perm).mean() > 0.99


def test_geodesic_pmf_keeps_the_true_map(pair):
    out = product_manifold_filter(pair['perm'], pair['d_shape'], pair['d_ref'], pair['mass'])
    assert (out == pair['perm']).mean() > 0.99


def test_precomputed_reference_kernels_give_the_same_map(pair):
    perm, d_ref = pair['perm'], pair['d_ref']
    pred = _corrupt(perm, 0.3, seed=5, local_to=d_ref)
    sigmas = [s * nearest_spacing(d_ref) for s in (3.0, 2.0, 1.0)]
    kernels = [gaussian_kernel(d_ref, s) for s in sigmas]
    built = product_manifold_filter(pred, pair['d_shape'], d_ref, pair['mass'], sigmas=sigmas)
    reused = product_manifold_filter(pred, pair['d_shape'], d_ref, pair['mass'], sigmas=sigmas,
                                     ref_kernels=kernels)
    np.testing.assert_array_equal(built, reused)
    # the given kernels are the ones used: identity kernels leave no overlap to vote with
    eye = [sp.identity(len(d_ref), format='csr') for _ in sigmas]
    blind = product_manifold_filter(pred, pair['d_shape'], d_ref, pair['mass'], sigmas=sigmas,
                                    ref_kernels=eye)
    assert (blind == perm).mean() < (reused == perm).mean() - 0.05


def test_geodesic_pmf_is_label_equivariant(pair):
    """Relabelling the reference relabels the refined map the same way."""
    perm, d_ref = pair['perm'], pair['d_ref']
    pred = _corrupt(perm, 0.3, seed=2, local_to=d_ref)
    relabel = np.random.default_rng(3).permutation(len(perm))  # old label -> new label
    inverse = np.argsort(relabel)
    d_new = d_ref[np.ix_(inverse, inverse)]
    out = product_manifold_filter(pred, pair['d_shape'], d_ref, pair['mass'])
    out_new = product_manifold_filter(relabel[pred], pair['d_shape'], d_new, pair['mass'])
    assert (relabel[out] == out_new).mean() > 0.99


def test_spectral_pmf_repairs_gross_errors(pair):
    perm = pair['perm']
    pred = _corrupt(perm, 0.5, seed=4)
    out, history = spectral_product_manifold_filter(pred, pair['b_shape'], pair['b_ref'],
                                                    return_history=True)
    assert len(history) == 5 and np.array_equal(history[-1], out)
    assert len(np.unique(out)) == len(out)
    error = pair['d_ref'][out, perm] / nearest_spacing(pair['d_ref'])
    before = pair['d_ref'][pred, perm] / nearest_spacing(pair['d_ref'])
    assert np.median(error) < 1.5 and error.mean() < 0.25 * before.mean()
    # and the geodesic filter finishes the job from there
    final = product_manifold_filter(out, pair['d_shape'], pair['d_ref'], pair['mass'])
    assert (final == perm).mean() > 0.97


def test_argument_checks(pair):
    d_s, d_r = pair['d_shape'], pair['d_ref']
    n = len(d_s)
    with pytest.raises(ValueError, match='entries'):
        product_manifold_filter(np.zeros(n - 1, int), d_s, d_r)
    with pytest.raises(ValueError, match='outside'):
        product_manifold_filter(np.full(n, n), d_s, d_r)
    with pytest.raises(ValueError, match='N_S <= N_R'):
        product_manifold_filter(np.zeros(n, int), d_s, d_r[:10, :10])
    with pytest.raises(ValueError, match='sigmas'):
        product_manifold_filter(pair['perm'], d_s, d_r, sigmas=[0.1, -1.0])
    with pytest.raises(ValueError, match='shape_mass'):
        product_manifold_filter(pair['perm'], d_s, d_r, shape_mass=np.full(n, np.nan))
    with pytest.raises(ValueError, match='needs the sigmas'):
        product_manifold_filter(pair['perm'], d_s, d_r, ref_kernels=[sp.identity(n)])
    with pytest.raises(ValueError, match='one \\['):
        product_manifold_filter(pair['perm'], d_s, d_r, sigmas=[0.1, 0.05],
                                ref_kernels=[sp.identity(n)])
    with pytest.raises(ValueError, match='one \\['):
        product_manifold_filter(pair['perm'], d_s, d_r, sigmas=[0.1],
                                ref_kernels=[sp.identity(n - 1)])
    with pytest.raises(TypeError, match='SpectralBasis'):
        spectral_product_manifold_filter(pair['perm'], pair['b_shape'].evecs, pair['b_ref'])
    with pytest.raises(ValueError, match='times'):
        spectral_product_manifold_filter(pair['perm'], pair['b_shape'], pair['b_ref'],
                                         times=[np.inf])
