r"""The anisotropic Laplace–Beltrami operator (ALBO) and its normalisation.

For an angle :math:`\theta` the per-face conductivity is
:math:`D_f = \frac{1}{1+\alpha} a a^\top + b b^\top`, where :math:`(a, b)` is
the face's principal frame :math:`(u_M, u_m)` rotated by :math:`\theta` about
the face normal. Linear FEM gives the stiffness
:math:`S_{ij} = \sum_f \mathrm{area}_f \nabla\phi_i^\top D_f \nabla\phi_j` and
the lumped mass :math:`a_i = \sum_{f \ni i} \mathrm{area}_f / 3`. With
:math:`d = \mathrm{diag}(S)` and :math:`\lambda^*` the largest eigenvalue of
:math:`D^{-1/2} S D^{-1/2}`, the operator the network filters is

.. math::
    \tilde{L}_{ij} = \frac{2}{\lambda^*} \frac{S_{ij}}{\sqrt{d_i d_j}}
    \sqrt{\frac{a_j}{a_i}} - \delta_{ij},

similar to :math:`2 D^{-1/2} S D^{-1/2} / \lambda^* - I`, so its spectrum lies
in :math:`[-1, 1]`.
"""
from __future__ import annotations

import numbers
import warnings
from contextlib import contextmanager
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg.blas import daxpy, ddot

from .curvature import DIRECTIONS, direction_confidence, principal_directions
from .mesh import (SYM3_LOWER, cross3, directed_pattern, dot3, face_normals, norm3, pattern_csr,
                   sym3_eigh_lower)
from .validation import (MeshWarning, check_finite_operator, check_mesh, clean_mesh,
                         describe_indices, log_ramp, normalize_scale, positions_roundoff)


class ALBO(NamedTuple):
    index: np.ndarray   # [2, E'] int64: (source, target), sorted by target then source
    weight: np.ndarray  # [E', H] float64: L~_h[target, source]
    lambda_max: np.ndarray  # [H] largest eigenvalue of D^-1/2 S D^-1/2 per angle
    theta: np.ndarray   # [H] angles in [0, pi)


def angles(num_angles: int) -> np.ndarray:
    """``theta_h = h * pi / H``: the operator has period pi in theta."""
    return np.arange(num_angles) * (np.pi / num_angles)


#: Per-face frame confidence ramps (see :func:`face_frames`): relative gap of
#: the corners' line tensor (two perpendicular corner lines have none), and
#: coherence of the sign-aligned sum (it cancels, or points along the normal).
#: FAUST registrations stay >= 1e-2 and >= 6e-3 (``'released'``).
FRAME_GAP = (1e-7, 1e-5)
FRAME_COHERENCE = (1e-7, 1e-5)
#: Corners whose direction is this close to perpendicular to the dominant line
#: (``|cos|``) are faded out of the sum: their sign is undefined. FAUST
#: registrations stay >= 1e-5.
FRAME_PERPENDICULAR = (1e-9, 1e-7)


def face_frames(pos: np.ndarray, face: np.ndarray, vertex_u_max: np.ndarray,
                vertex_weight: np.ndarray | None = None):
    """Per-face ``(u_M, u_m, n_f, w_f)``: frame, normal and anisotropy weight in ``[0, 1]``.

    The three vertex directions are line directions (their signs are the
    eigen-solver's choice), so they are sign-aligned before averaging: each is
    flipped into the half-space of the corners' dominant line (the leading
    eigenvector of ``sum_c w_c^2 u_c u_c^T``), summed with weights ``w_c``
    (``vertex_weight``, default 1), projected onto the face plane and
    normalised. A corner perpendicular to the dominant line (within
    :data:`FRAME_PERPENDICULAR`) is faded out of the sum, since its sign is
    arbitrary there. The result depends neither on the solver's signs nor on the
    corner order.

    ``w_f`` is the mean corner weight times two ramps that vanish where the
    average is undefined: the relative eigen-gap of the line tensor
    (:data:`FRAME_GAP`) and the length of the aligned sum over the total
    weight (:data:`FRAME_COHERENCE`). Where ``w_f = 0`` the frame is the
    face's first edge direction (any frame gives ``D = I`` there).
    """
    n = face_normals(pos, face)
    u = vertex_u_max[face]  # [F, 3 corners, 3]
    if vertex_weight is None:
        total = np.full(len(face), 3.0)
    else:
        w = vertex_weight[face]
        total = w[:, 0] + w[:, 1] + w[:, 2]
        if not (w == 1.0).all():
            u = u * w[:, :, None]
    u0, u1, u2 = u[:, 0], u[:, 1], u[:, 2]
    # Lower triangle of the line tensor sum_c u_c u_c^T.
    lower = np.empty((len(face), 6))
    for k, (i, j) in enumerate(SYM3_LOWER):
        lower[:, k] = u0[:, i] * u0[:, j] + u1[:, i] * u1[:, j] + u2[:, i] * u2[:, j]
    evals, evecs = sym3_eigh_lower(lower)
    along = dot3(u, evecs[:, None, :, 2])  # [F, 3]: each corner along the dominant line
    sign = np.where(along < 0, -1.0, 1.0)
    # A corner (nearly) perpendicular to the dominant line has no defined sign:
    # fade it out so that the sum stays continuous when round-off flips it.
    length = norm3(u)
    fade = log_ramp(np.abs(along) / np.where(length > 0, length, 1.0), *FRAME_PERPENDICULAR)
    if not (fade == 1.0).all():
        sign = sign * fade
    u_major = u0 * sign[:, 0, None] + u1 * sign[:, 1, None] + u2 * sign[:, 2, None]
    u_major -= dot3(u_major, n)[:, None] * n
    norm = norm3(u_major)
    u_major /= np.maximum(norm, 1e-300)[:, None]

    trace = evals[:, 0] + evals[:, 1] + evals[:, 2]
    line_gap = (evals[:, 2] - evals[:, 1]) / np.where(trace > 0, trace, 1.0)
    coherence = norm / np.where(total > 0, total, 1.0)
    weight = ((total / 3.0) * log_ramp(line_gap, *FRAME_GAP)
              * log_ramp(coherence, *FRAME_COHERENCE))
    undefined = weight <= 0
    if undefined.any():
        p = pos[face[undefined]]
        edge = p[:, 1] - p[:, 0]
        u_major[undefined] = edge / norm3(edge)[:, None]
    u_minor = cross3(n, u_major)
    return u_major, u_minor, n, weight


def _stiffness_parts(pos, face, area, u, v, alpha, face_edge, num_edges):
    p0, p1, p2 = pos[face[:, 0]], pos[face[:, 1]], pos[face[:, 2]]
    e = np.stack([p2 - p1, p0 - p2, p1 - p0], axis=1)  # [F, corner, 3]: opposite edges
    eu = dot3(e, u[:, None, :])
    ev = dot3(e, v[:, None, :])
    k = 1.0 / (1.0 + np.asarray(alpha, dtype=np.float64))
    if np.ndim(k):
        k = k[:, None]
    inv4a = (1.0 / (4.0 * area))[:, None]
    # Off-diagonal pairs (i, j) = (c + 1, c + 2) % 3, i.e. the edge opposite corner c.
    ui, uj, vi, vj = eu[:, [1, 2, 0]], eu[:, [2, 0, 1]], ev[:, [1, 2, 0]], ev[:, [2, 0, 1]]
    flat_edge, flat_vertex = face_edge.ravel(), face.ravel()
    num_nodes = len(pos)
    edge = np.empty((3, num_edges))
    diag = np.empty((3, num_nodes))
    for row, (uu, vv, uv) in enumerate(((ui * uj, vi * vj, ui * vj + vi * uj),
                                        (eu * eu, ev * ev, 2.0 * (eu * ev)))):
        parts = ((uu + k * vv) * inv4a, (vv + k * uu) * inv4a, ((1.0 - k) * uv) * inv4a)
        out, where, size = (edge, flat_edge, num_edges) if row == 0 else \
            (diag, flat_vertex, num_nodes)
        for r, part in enumerate(parts):
            out[r] = np.bincount(where, weights=part.ravel(), minlength=size)
    return edge, diag


#: Residual tolerance for ``lambda*``: the iteration stops when ``||N x - theta x||
#: <= tol * theta``, which bounds the relative error of ``lambda*`` by ``tol``
#: whatever the spectral gap (the actual error is about ``tol^2 theta / gap``:
#: below 1e-14 on FAUST).
LAMBDA_TOL = 1e-8
#: The plain Lanczos iteration (:func:`_lanczos`) stops at this fraction of the
#: tolerance, so that ARPACK accepts its vector at once.
LANCZOS_MARGIN = 0.5
#: Plain Lanczos keeps at most this many basis vectors (and about
#: ``LANCZOS_BASIS_BYTES``) before restarting from its Ritz vector.
LANCZOS_MAX_BASIS = 128
LANCZOS_BASIS_BYTES = 64 * 2 ** 20
#: At most this many matrix products per eigenvalue in :func:`_lanczos`.
LANCZOS_MAXITER = 5000
#: ARPACK's basis size (``ncv``) should it have to iterate on its own.
LANCZOS_NCV = 12
#: Weight of the fixed pseudo-random vector added to the previous angle's
#: eigenvector when it warm-starts the next angle (keeps a generic component
#: along every eigenvector).
WARM_START_MIX = 0.1


def _lanczos_start(n: int) -> np.ndarray:
    # A fixed pseudo-random start: deterministic, yet with a generic component
    # along every eigenvector. (A smooth start such as ones + ramp can be
    # orthogonal to the top eigenvector of a symmetric mesh, e.g. a cylinder's
    # oscillating one, and Lanczos then returns a smaller eigenvalue.)
    return np.random.default_rng(0).standard_normal(n)


def _top_ritz(alpha: np.ndarray, beta: np.ndarray):
    """Largest eigenvalue of the symmetric tridiagonal matrix (``alpha`` diagonal,
    ``beta`` off-diagonal) and its unit eigenvector: LAPACK's bisection and
    inverse iteration (``stebz`` + ``stein``, as ``eigh_tridiagonal`` with
    ``select='i'`` calls them, without its checks, which cost more here)."""
    from scipy.linalg import eigh_tridiagonal, lapack

    m = len(alpha)
    if m == 1:
        return float(alpha[0]), np.ones(1)
    count, w, block, split, info = lapack.dstebz(alpha, beta, 2, 0.0, 0.0, m, m, 0.0, "B")
    if info == 0 and count == 1:
        z, info = lapack.dstein(alpha, beta, w[:1], block, split)
        if info == 0:
            return float(w[0]), z[:, 0]
    w, z = eigh_tridiagonal(alpha, beta, select="i", select_range=(m - 1, m - 1))
    return float(w[0]), z[:, 0]


def _lanczos_workspace(n: int) -> np.ndarray:
    """Basis storage for :func:`_lanczos`: ``[size, n]``, ``size`` from
    :data:`LANCZOS_MAX_BASIS` and :data:`LANCZOS_BASIS_BYTES`."""
    size = int(min(LANCZOS_MAX_BASIS, max(16, LANCZOS_BASIS_BYTES // (8 * max(n, 1))), n))
    return np.empty((size, n))


def _lanczos_step(matrix, q: np.ndarray, previous, b: float):
    """One step of the three-term recurrence from the unit vector ``q``:
    ``(alpha, w, beta)`` with ``alpha = q^T A q``, ``w = A q - alpha q - b
    previous`` (no ``previous`` term for ``None``, the first step) and
    ``beta = |w|``; ``w`` is a new array (``q`` and ``previous`` are not written)."""
    w = np.asarray(matrix @ q, dtype=np.float64)
    a = float(ddot(w, q))
    w = daxpy(q, w, a=-a)  # in place on w (w -= a q)
    if previous is not None:
        w = daxpy(previous, w, a=-b)
    return a, w, float(np.sqrt(ddot(w, w)))


def _lanczos(matrix, v0: np.ndarray, tol: float, maxiter: int = LANCZOS_MAXITER,
             basis: np.ndarray | None = None):
    """Largest eigenpair of a symmetric matrix by plain Lanczos: ``(theta, x, converged)``.

    The three-term recurrence without reorthogonalisation: cheap per step
    (one product and four vector operations; ARPACK reorthogonalises against
    its whole basis at every step, which costs more than the product here).
    Lost orthogonality only adds copies of converged Ritz values (Paige), so
    the largest Ritz value and its residual estimate ``|beta_j s_j|`` stay
    valid. Stops when that residual is at most ``tol * |theta|``; it is
    checked where its geometric decay predicts convergence (at most 16 steps
    apart). A full basis (:data:`LANCZOS_MAX_BASIS`) restarts from the
    current Ritz vector. ``basis`` optionally passes the workspace, ``[size, n]``
    from :func:`_lanczos_workspace` (reusing it spares the page faults of a
    fresh allocation on large meshes).
    """
    n = matrix.shape[0]
    if basis is None or basis.shape[1] != n:
        basis = _lanczos_workspace(n)
    size = len(basis)
    x = v0 / np.linalg.norm(v0)
    theta, products = -np.inf, 0
    while products < maxiter:
        basis[0] = x
        alpha, beta = np.empty(size), np.empty(size)
        b, next_check, last_res = 0.0, min(8, size - 1), None
        for j in range(size):
            a, w, b = _lanczos_step(matrix, basis[j], basis[j - 1] if j else None, b)
            products += 1
            alpha[j], beta[j] = a, b
            last = j == size - 1 or products >= maxiter or not b > tol * abs(a)
            if last or j >= next_check:
                theta, s = _top_ritz(alpha[:j + 1], beta[:j])
                res = abs(b * s[-1])
                if res <= tol * abs(theta) or last:
                    x = s @ basis[:j + 1]
                    x /= np.linalg.norm(x)
                    if res <= tol * abs(theta):
                        return theta, x, True
                    break
                # Geometric extrapolation of the residual to the tolerance.
                step = 4
                if last_res is not None and 0 < res < last_res[0]:
                    rate = np.log(res / last_res[0]) / (j - last_res[1])
                    step = int(np.clip(np.log(tol * abs(theta) / res) / rate, 1, 16))
                last_res, next_check = (res, j), j + step
            if j + 1 < size:
                np.multiply(w, 1.0 / b, out=basis[j + 1])
    return theta, x, False


def _top_eigenpair(matrix, v0, tol, maxiter, stacklevel=3, bound=None, workspace=None):
    """``(lambda, x)``: largest eigenvalue and its eigenvector (``None`` after a fallback).

    Plain Lanczos (:func:`_lanczos`) does the work; ARPACK (``eigsh``,
    implicitly restarted and fully reorthogonalised) then certifies the pair
    from that vector, in about three products with a two-vector basis (if
    that does not settle within 50 restarts, or the vector has not converged,
    ARPACK iterates on its own from it with :data:`LANCZOS_NCV`). ARPACK's
    failure, or a value above the Gershgorin bound, falls back to that bound
    with a :class:`MeshWarning`. ``bound``:
    ``max_i sum_j |M_ij|`` if known; ``workspace``: see :func:`_lanczos`.
    """
    n = matrix.shape[0]
    if n == 0:
        return 0.0, None
    if n <= 64:
        w, x = np.linalg.eigh(matrix.toarray())
        return float(w[-1]), x[:, -1]
    if bound is None:
        bound = float(np.asarray(abs(matrix).sum(axis=1)).max())
    try:
        _, x, converged = _lanczos(matrix, v0, tol * LANCZOS_MARGIN, basis=workspace)
        if not np.isfinite(x).all():
            x, converged = v0, False
        w = None
        if converged:  # certify: from a converged vector ARPACK stops after ~3 products
            try:
                w, x = spla.eigsh(matrix, k=1, which="LA", v0=x, tol=tol, maxiter=50, ncv=2)
            except spla.ArpackNoConvergence:
                w = None
        if w is None:  # ARPACK on its own, from Lanczos's best vector
            w, x = spla.eigsh(matrix, k=1, which="LA", v0=x, tol=tol, maxiter=maxiter,
                              ncv=min(LANCZOS_NCV, n))
        lam = float(w[0])
        if np.isfinite(lam) and lam <= bound * (1 + 1e-9):
            return lam, x[:, 0]
        err = f"got {lam} above the Gershgorin bound"
    except (spla.ArpackNoConvergence, spla.ArpackError) as exc:
        err = exc
    warnings.warn(f"Lanczos failed for the largest eigenvalue ({err}); "
                  f"using the Gershgorin bound {bound:.6g} instead", MeshWarning,
                  stacklevel=stacklevel + 1)
    return bound, None


def largest_eigenvalue(matrix: sp.spmatrix, tol: float = 1e-10, maxiter: int = 500,
                       v0: np.ndarray | None = None) -> float:
    """Largest eigenvalue of a symmetric sparse matrix (Lanczos, fixed start).

    ``v0`` optionally replaces the fixed pseudo-random start. Should Lanczos
    fail (no convergence within ``maxiter`` restarts, or a value above the
    bound), the Gershgorin bound ``max_i sum_j |M_ij|`` (never below the
    largest eigenvalue, so the operator's spectrum stays within ``[-1, 1]``)
    is returned with a :class:`MeshWarning`.
    """
    v0 = _lanczos_start(matrix.shape[0]) if v0 is None else v0
    return _top_eigenpair(matrix, v0, tol, maxiter)[0]


#: Probability, over start vectors uniform on the sphere, that
#: :func:`lanczos_upper_bound` returns a value below the largest eigenvalue.
LAMBDA_BOUND_FAILURE = 1e-6
#: Largest relative overestimate ``lambda_bound`` may ask for.
MAX_LAMBDA_BOUND = 0.1


def lanczos_bound_steps(n: int, eps: float, failure: float = LAMBDA_BOUND_FAILURE) -> int:
    r"""Lanczos steps (matrix products) after which, for a positive
    semidefinite ``n x n`` matrix, the largest Ritz value :math:`\theta` from a
    start uniformly distributed on the unit sphere satisfies :math:`\theta >
    (1 - \epsilon)\lambda_{max}` except with probability at most ``failure``,
    whatever the spectrum.

    Kuczyński and Woźniakowski (SIAM J. Matrix Anal. Appl. 13(4), 1992,
    Theorem 4.2) bound that probability after ``k`` products by
    :math:`1.648 \sqrt{n}\, e^{-\sqrt{\epsilon}(2k - 1)}`, for the Ritz value of
    the Krylov space of dimension ``k`` (ours after ``k`` products too); this
    returns the smallest such ``k`` plus one spare step.
    """
    if not 0 < eps < 1 or not 0 < failure < 1:
        raise ValueError(f"need 0 < eps < 1 and 0 < failure < 1, got {eps}, {failure}")
    k = (np.log(1.648 * np.sqrt(max(n, 1)) / failure) / np.sqrt(eps) + 1) / 2
    return int(np.ceil(k)) + 1


def lanczos_upper_bound(matrix, eps: float, v0: np.ndarray,
                        failure: float = LAMBDA_BOUND_FAILURE) -> tuple:
    r"""``(bound, steps)``: an upper bound on the largest eigenvalue of the
    positive semidefinite ``matrix``, at most a factor :math:`1/(1 - \epsilon)`
    above it.

    A fixed number of plain Lanczos steps (:func:`lanczos_bound_steps`, three
    vectors, no basis kept) from ``v0``; the largest Ritz value never exceeds
    the largest eigenvalue and, for all but a fraction ``failure`` of start
    vectors, is above :math:`(1 - \epsilon)` times it, so :math:`\theta / (1 -
    \epsilon)` bounds it from above whatever the spectral gap (with a
    clustered top spectrum, iterating to convergence takes several times
    more products). ``v0`` should be a generic (pseudo-random) vector: for a
    start chosen against the matrix (orthogonal to the top eigenvector) no
    number of steps suffices in exact arithmetic. A Krylov space
    that becomes invariant ends the iteration early (its Ritz values are
    then eigenvalues).
    """
    n = matrix.shape[0]
    steps = min(lanczos_bound_steps(n, eps, failure), n)
    q = v0 / np.linalg.norm(v0)
    previous = None
    alpha, beta = np.empty(steps), np.empty(steps)
    b, done = 0.0, 0
    for j in range(steps):
        a, w, b = _lanczos_step(matrix, q, previous, b)
        alpha[j], beta[j], done = a, b, j + 1
        if not b > 1e-12 * max(abs(a), 1e-300):
            break
        previous, q = q, w / b
    theta, _ = _top_ritz(alpha[:done], beta[:done - 1])
    return theta / (1.0 - eps), done


def check_albo_parameters(alpha: float, num_angles: int, curvature_smoothing: int,
                          directions: str, lambda_bound=None) -> None:
    """The one validation of the ALBO's hyperparameters (used by
    :func:`albo_operators` and :class:`~torch_acs.transforms.ALBOTransform`).

    ``alpha`` must be finite and ``> -1`` (the conductivity
    ``a a^T / (1 + alpha) + b b^T`` is then positive definite; ``alpha < 0``
    swaps the fast and slow axes), ``num_angles`` a positive integer,
    ``curvature_smoothing`` an integer ``>= 0``, ``directions`` one of
    :data:`~torch_acs.geometry.curvature.DIRECTIONS`, ``lambda_bound``
    :obj:`None` or a number in ``(0, MAX_LAMBDA_BOUND]``.  Raises :class:`ValueError`.
    """
    if not (np.isfinite(alpha) and alpha > -1):
        raise ValueError(f"alpha must be a finite number > -1 (got {alpha})")
    if int(num_angles) != num_angles or num_angles < 1:
        raise ValueError(f"num_angles must be a positive integer (got {num_angles})")
    if int(curvature_smoothing) != curvature_smoothing or curvature_smoothing < 0:
        raise ValueError(f"curvature_smoothing must be an integer >= 0 "
                         f"(got {curvature_smoothing})")
    if directions not in DIRECTIONS:
        raise ValueError(f"directions must be one of {DIRECTIONS} (got {directions!r})")
    if lambda_bound is not None and not (isinstance(lambda_bound, numbers.Real)
                                         and not isinstance(lambda_bound, (bool, np.bool_))
                                         and 0 < lambda_bound <= MAX_LAMBDA_BOUND):
        raise ValueError(f"lambda_bound must be None (lambda* to full precision) or a "
                         f"relative overestimate in (0, {MAX_LAMBDA_BOUND}] (got "
                         f"{lambda_bound!r})")


_BLAS_CONTROLLER = None


@contextmanager
def single_threaded_blas():
    """BLAS (numpy's and scipy's OpenBLAS or MKL) and OpenMP limited to one
    thread inside the block.  The Lanczos iteration for ``lambda*`` is a chain
    of operations on vectors of ``N`` entries: threads gain little on them and,
    on a machine whose cores are busy, their wake-ups and spinning made
    :func:`albo_operators` several times slower with the default thread
    settings than with ``OMP_NUM_THREADS=1`` (``python -m benchmarks speed
    albo --threads 1 default`` measures both)."""
    global _BLAS_CONTROLLER
    from threadpoolctl import ThreadpoolController

    if _BLAS_CONTROLLER is None:
        _BLAS_CONTROLLER = ThreadpoolController()
    with _BLAS_CONTROLLER.limit(limits=1):
        yield


def albo_operators(pos: np.ndarray, face: np.ndarray, alpha: float = 10.0,
                   num_angles: int = 8, curvature_smoothing: int = 10,
                   directions: str = "robust", theta=None, roundoff=None,
                   lambda_bound=None) -> ALBO:
    """All ``num_angles`` normalised ALBOs of one mesh, on a shared pattern.

    Args:
        pos: ``[N, 3]`` vertex positions.
        face: ``[F, 3]`` triangles.
        alpha: anisotropy (0 gives the isotropic cotangent Laplacian); any
            finite ``alpha > -1`` gives a positive definite conductivity.
        num_angles: ``H``; angles ``h pi / H``.
        curvature_smoothing: 1-ring averaging passes of the curvature tensor.
        directions: ``'robust'``, ``'released'`` or ``'tangent'`` (see
            :func:`torch_acs.geometry.principal_directions`).
        theta: optional ``[H]`` angles overriding ``h pi / num_angles``.
        roundoff: unit roundoff of the coordinates as measured (default: that
            of ``pos``'s dtype, :func:`~torch_acs.geometry.validation.unit_roundoff`):
            a face whose area rounding could have made of zero is dropped as
            zero-area (:func:`~torch_acs.geometry.validation.degenerate_faces`).
        lambda_bound: :obj:`None` (default): ``lambda*`` to full precision. A
            number ``eps`` in ``(0, 0.1]``: each ``lambda*`` is replaced by an
            upper bound at most ``1 / (1 - eps)`` times it
            (:func:`lanczos_upper_bound`, a fixed number of Lanczos steps from a
            fixed pseudo-random start; below ``lambda*`` for at most a fraction
            :data:`LAMBDA_BOUND_FAILURE` of start vectors), so each operator's
            spectrum stays in ``[-1, 1]`` and its top lies in ``[1 - 2 eps, 1]``
            instead of at 1. Cheaper on large meshes with a clustered top
            spectrum; the operators then differ from the exact ones by up to
            ``eps`` relative, and ``lambda*`` depends on the vertex order at
            that level. Meshes of at most 64 vertices keep the exact value.

    The mesh is validated and cleaned first
    (:func:`torch_acs.geometry.validation.check_mesh`, which raises on
    malformed input, and :func:`~torch_acs.geometry.validation.clean_mesh`,
    which drops zero-area and repeated faces and makes the orientation
    coherent, with a :class:`~torch_acs.geometry.validation.MeshWarning`).
    Then:

    * the pattern holds the directed edges of the kept faces and a self-loop
      per vertex (``N`` of them, so ``index`` always covers every vertex);
    * isolated vertices (in no kept face) have zero rows and columns, their
      self-loop weight included; ``lambda_max`` is that of the other vertices;
    * without any kept face (``N = 0`` or ``F = 0``) all weights are zero and
      ``lambda_max`` is 0;
    * faces whose principal frame is undefined (flat or umbilic corners,
      corner directions that cancel; see
      :func:`torch_acs.geometry.curvature.direction_confidence` and
      :func:`face_frames`) get less anisotropy, down to ``D = I``; on a
      generic curved mesh nothing changes;
    * ``lambda_max`` is global over all connected components.

    The weights are always finite (a ``FloatingPointError`` is raised
    otherwise, which would be a bug).

    Cost: the stiffness of all angles comes from three assemblies
    (:func:`_stiffness_parts`); each angle's ``lambda*`` (residual tolerance
    :data:`LAMBDA_TOL`) is a plain Lanczos iteration started from the previous
    angle's eigenvector (:data:`WARM_START_MIX`), which ARPACK then certifies
    (:func:`_top_eigenpair`). Every step is linear in the mesh size but the
    sorts of the edge table and of the pattern; the number of Lanczos steps
    grows slowly on finer meshes, whose spectrum is denser at the top
    (``python -m benchmarks speed albo`` measures it).
    """
    check_albo_parameters(alpha, 1 if theta is not None else num_angles, curvature_smoothing,
                          directions, lambda_bound)
    if theta is None:
        theta = angles(int(num_angles))
    else:
        theta = np.asarray(theta, dtype=np.float64).ravel()
        if not np.isfinite(theta).all():
            raise ValueError("theta must be finite")
    num_angles = len(theta)
    if roundoff is None:
        roundoff = positions_roundoff(pos)
    pos, face = check_mesh(pos, face)
    pos = normalize_scale(pos)
    clean = clean_mesh(pos, face, roundoff=roundoff)
    face, area, active = clean.face, clean.area, clean.active
    num_nodes = len(pos)
    edges, face_edge = clean.topology.edges, clean.topology.face_edge
    num_edges = len(edges)
    pattern = directed_pattern(edges, num_nodes)
    index, to_small, to_large, loop = pattern
    num_entries = index.shape[1]
    if not active.any():
        return ALBO(index, np.zeros((num_entries, num_angles)), np.zeros(num_angles), theta)
    mass = np.bincount(face.ravel(), weights=np.repeat(area / 3.0, 3), minlength=num_nodes)

    if alpha == 0:
        # D = identity in every tangent plane: no curvature, any orthonormal frame.
        u_major = pos[face[:, 1]] - pos[face[:, 0]]
        u_major /= norm3(u_major)[:, None]
        u_minor = cross3(face_normals(pos, face), u_major)
        face_alpha = 0.0
    else:
        dirs = principal_directions(pos, face, curvature_smoothing, directions,
                                    validate=False, topology=clean.topology, pattern=pattern)
        u_major, u_minor, _, aniso = face_frames(pos, face, dirs.u_max,
                                                 direction_confidence(dirs))
        face_alpha = alpha if (aniso == 1.0).all() else alpha * aniso
    part_edge, part_diag = _stiffness_parts(pos, face, area, u_major, u_minor, face_alpha,
                                            face_edge, num_edges)
    if alpha == 0:  # P = Q, R = 0: the same operator for every angle
        stiff_edge = np.broadcast_to(part_edge[0], (num_angles, num_edges))
        diag = np.broadcast_to(part_diag[0], (num_angles, num_nodes))
    else:
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        stiff_edge = (c * c) * part_edge[0] + (s * s) * part_edge[1] + (c * s) * part_edge[2]
        diag = (c * c) * part_diag[0] + (s * s) * part_diag[1] + (c * s) * part_diag[2]

    all_active = bool(active.all())
    positive = diag > 0 if all_active else diag[:, active] > 0
    if not positive.all():  # cannot happen for positive areas and conductivities
        bad = np.flatnonzero(active & ~(diag > 0).all(axis=0))
        raise FloatingPointError(f"non-positive stiffness diagonal at "
                                 f"{describe_indices(bad, 'vertices')}; please report this mesh")
    if all_active:
        inv_sqrt_d = 1.0 / np.sqrt(diag)
        sqrt_mass = np.sqrt(mass)
    else:  # isolated vertices: zero rows and columns
        inv_sqrt_d = np.zeros((num_angles, num_nodes))
        inv_sqrt_d[:, active] = 1.0 / np.sqrt(diag[:, active])
        sqrt_mass = np.where(active, np.sqrt(mass), 1.0)
        keep = np.flatnonzero(active)
    # D^-1/2 S D^-1/2, symmetric: one value per undirected edge (i < j) and per loop.
    small, large = edges[:, 0], edges[:, 1]
    norm_edge = stiff_edge * inv_sqrt_d[:, small] * inv_sqrt_d[:, large]  # [H, E]
    norm_loop = diag * inv_sqrt_d * inv_sqrt_d                             # [H, N]
    # Gershgorin bounds max_i sum_j |N_ij| (the Lanczos fallback), all angles at once.
    abs_edge = np.abs(norm_edge)
    bounds = np.abs(norm_loop)
    for h in range(num_angles):
        bounds[h] += (np.bincount(small, weights=abs_edge[h], minlength=num_nodes)
                      + np.bincount(large, weights=abs_edge[h], minlength=num_nodes))
    bounds = bounds.max(axis=1)

    indptr, indices = pattern_csr(index, num_nodes)
    lam = np.empty(num_angles)
    with single_threaded_blas():
        v0 = start = None
        for h in range(num_angles):
            if alpha == 0 and h:  # the same matrix for every angle
                lam[h] = lam[0]
                continue
            data = np.empty(num_entries)
            data[to_small] = norm_edge[h]
            data[to_large] = norm_edge[h]
            data[loop] = norm_loop[h]
            matrix = sp.csr_matrix((data, indices, indptr), shape=(num_nodes, num_nodes))
            if not all_active:
                matrix = matrix[keep][:, keep]
            if start is None:
                start = _lanczos_start(matrix.shape[0])
                start /= np.linalg.norm(start) if len(start) else 1.0
                v0 = start
                workspace = _lanczos_workspace(matrix.shape[0]) \
                    if matrix.shape[0] > 64 and lambda_bound is None else None
            if lambda_bound is not None and matrix.shape[0] > 64:
                lam[h] = min(lanczos_upper_bound(matrix, lambda_bound, start)[0],
                             float(bounds[h]))
                continue
            lam[h], vec = _top_eigenpair(matrix, v0, LAMBDA_TOL, 500, stacklevel=2,
                                         bound=float(bounds[h]), workspace=workspace)
            # Warm start: neighbouring angles often share their top eigenvector.
            v0 = start if vec is None else vec + WARM_START_MIX * start

    # L~_ij = (2 / lambda) N_ij sqrt(a_j / a_i) - delta_ij, written as [E', H].
    scaled = (norm_edge * (2.0 / lam)[:, None]).T  # [E, H]
    weight = np.empty((num_entries, num_angles))
    weight[to_small] = scaled * (sqrt_mass[large] / sqrt_mass[small])[:, None]  # target small
    weight[to_large] = scaled * (sqrt_mass[small] / sqrt_mass[large])[:, None]
    weight[loop] = (norm_loop * (2.0 / lam)[:, None]).T - active[:, None]
    check_finite_operator(weight, index)
    return ALBO(index, weight, lam, theta)
