"""Independent dense references for the tests."""
import numpy as np


def dense_operators(index, weight, num_nodes):
    """``[H, N, N]`` with ``L[h, target, source] = weight[e, h]``."""
    index = np.asarray(index)
    weight = np.asarray(weight, dtype=np.float64)
    out = np.zeros((weight.shape[1], num_nodes, num_nodes))
    for h in range(weight.shape[1]):
        np.add.at(out[h], (index[1], index[0]), weight[:, h])
    return out


def cotangent_laplacian(pos, face):
    """Dense cotangent stiffness from the angle formula ``-1/2 (cot a + cot b)``."""
    n = len(pos)
    S = np.zeros((n, n))
    for tri in face:
        for k in range(3):
            i, j, o = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
            u, v = pos[i] - pos[o], pos[j] - pos[o]
            cot = np.dot(u, v) / np.linalg.norm(np.cross(u, v))
            S[i, j] -= 0.5 * cot
            S[j, i] -= 0.5 * cot
    S[np.diag_indices(n)] = -S.sum(1)
    return S


def isotropic_albo(pos, face, masses):
    """The alpha = 0 operator, dense: the cotangent stiffness normalised by its
    diagonal, ``N = D^-1/2 S D^-1/2``, similarity-scaled by the vertex masses
    and mapped to [-1, 1] by its largest eigenvalue ``lam``; returns
    ``(operator [N, N], lam)``."""
    S = cotangent_laplacian(pos, face)
    d = np.diag(S)
    N = S / np.sqrt(np.outer(d, d))
    lam = np.linalg.eigvalsh(N)[-1]
    return (2 / lam) * N * np.sqrt(masses[None, :] / masses[:, None]) - np.eye(len(pos)), lam


def chebyshev_dense(x, L, weight_0, weight):
    """``x W0 + sum_h sum_k T_k(L_h) x W[k-1, h]`` with dense tensors."""
    out = x @ weight_0
    for h in range(L.shape[0]):
        t_prev, t_curr = x, L[h] @ x
        for k in range(weight.shape[0]):
            if k > 0:
                t_prev, t_curr = t_curr, 2 * L[h] @ t_curr - t_prev
            out = out + t_curr @ weight[k, h]
    return out


def anisotropic_albo(pos, face, u, v, face_alpha, theta):
    """The ALBO at angle ``theta``, dense, assembled face by face from its
    definition: conductivity ``a a^T / (1 + alpha) + b b^T`` with ``a = cos(theta) u
    + sin(theta) v`` and ``b = n x a`` in each face, linear FEM stiffness
    ``S_ij = area * grad(phi_i)^T D grad(phi_j)``, lumped masses, then
    ``(2 / lam) D^-1/2 S D^-1/2 sqrt(m_j / m_i) - I``; returns ``(operator, lam)``."""
    n_v = len(pos)
    S = np.zeros((n_v, n_v))
    mass = np.zeros(n_v)
    alpha = np.broadcast_to(np.asarray(face_alpha, dtype=np.float64), (len(face),))
    for f, tri in enumerate(face):
        p = pos[tri]
        normal = np.cross(p[1] - p[0], p[2] - p[0])
        area = 0.5 * np.linalg.norm(normal)
        normal /= 2 * area
        a = np.cos(theta) * u[f] + np.sin(theta) * v[f]
        b = np.cross(normal, a)
        D = np.outer(a, a) / (1 + alpha[f]) + np.outer(b, b)
        # gradient of the hat function of corner c: n x (opposite edge) / (2 area)
        grads = [np.cross(normal, p[(c + 2) % 3] - p[(c + 1) % 3]) / (2 * area)
                 for c in range(3)]
        for i in range(3):
            mass[tri[i]] += area / 3
            for j in range(3):
                S[tri[i], tri[j]] += area * grads[i] @ D @ grads[j]
    d = np.diag(S)
    N = S / np.sqrt(np.outer(d, d))
    lam = np.linalg.eigvalsh(N)[-1]
    return (2 / lam) * N * np.sqrt(mass[None, :] / mass[:, None]) - np.eye(n_v), lam
