"""Holes in a surface: its boundary loops, and closing the small ones.

Shapes: ``pos [N, 3]`` float, ``face [F, 3]`` int, coherently wound.

Scanned bodies have holes (soles, armpits, the top of the head, occlusions);
the FAUST and SCAPE meshes a model is trained on are closed.  Spectral
descriptors see a hole everywhere, not only around it (the Laplacian's low
eigenfunctions change shape), so a network fed with them maps a holed scan
worse than the same scan closed; capping small holes first removes most of
that (measured in the README).
"""
from __future__ import annotations

from typing import List, NamedTuple

import numpy as np

from .mesh import norm3


class FilledMesh(NamedTuple):
    """What :func:`fill_holes` returns."""

    pos: np.ndarray      # [N + H, 3]: the input's vertices, then one centre per filled hole
    face: np.ndarray     # [F + sum of the filled loops' lengths, 3]: the input's faces first
    loops: List[np.ndarray]  # the boundary loops that were filled (vertex indices, in order)
    skipped: int         # loops of boundary_loops left open (longer than max_length)


def boundary_loops(face: np.ndarray, num_nodes: int) -> List[np.ndarray]:
    """The boundary of ``face`` as closed loops of vertex indices ``[L]``, each
    in the direction its faces run along it (so the surface lies to the left
    seen from the side the normals point to).

    A boundary half-edge ``a -> b`` is a face's edge whose reverse ``b -> a``
    is in no face. Loops through a vertex with more than one outgoing boundary
    half-edge (surfaces touching at a vertex) are not returned: where such a
    loop continues is ambiguous."""
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    if not len(face):
        return []
    half = np.concatenate([face[:, [0, 1]], face[:, [1, 2]], face[:, [2, 0]]])
    n = np.int64(num_nodes)
    key = half[:, 0] * n + half[:, 1]
    reverse = half[:, 1] * n + half[:, 0]
    boundary = half[~np.isin(reverse, key)]
    if not len(boundary):
        return []
    out_degree = np.bincount(boundary[:, 0], minlength=num_nodes)
    successor = np.full(num_nodes, -1, dtype=np.int64)
    simple = out_degree[boundary[:, 0]] == 1
    successor[boundary[simple, 0]] = boundary[simple, 1]
    ambiguous = out_degree > 1
    visited = np.zeros(num_nodes, dtype=bool)
    loops = []
    for start in boundary[simple, 0]:
        if visited[start]:
            continue
        loop, v = [], int(start)
        while v >= 0 and not visited[v] and not ambiguous[v]:
            visited[v] = True
            loop.append(v)
            v = int(successor[v])
        if v == start:
            loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def loop_length(pos: np.ndarray, loop: np.ndarray) -> float:
    """Length of the closed polygon ``pos[loop]``."""
    p = pos[loop]
    return float(norm3(np.roll(p, -1, axis=0) - p).sum())


def fill_holes(pos: np.ndarray, face: np.ndarray, max_length: float) -> FilledMesh:
    """Close every boundary loop (:func:`boundary_loops`) no longer than
    ``max_length`` with a fan of triangles from a new vertex at the loop's
    centre (the length-weighted mean of its edges' midpoints), wound like the
    faces around it.

    The caps are flat-ish fans meant for a remesher to even out, not a
    reconstruction of the missing surface; loops longer than ``max_length``
    (the rim of a partial scan) stay open."""
    pos = np.asarray(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    loops = boundary_loops(face, len(pos))
    filled, centres, caps = [], [], []
    for loop in loops:
        if len(loop) < 3 or loop_length(pos, loop) > max_length:
            continue
        p, q = pos[loop], pos[np.roll(loop, -1)]
        weight = norm3(q - p)
        centre = len(pos) + len(centres)
        centres.append((weight[:, None] * (p + q) / 2).sum(axis=0) / max(weight.sum(), 1e-300))
        # the boundary runs a -> b along its faces; the cap's triangle runs b -> a
        caps.append(np.stack([np.roll(loop, -1), loop, np.full(len(loop), centre)], axis=1))
        filled.append(loop)
    if not filled:
        return FilledMesh(pos, face, [], len(loops))
    return FilledMesh(np.concatenate([pos, np.asarray(centres)]),
                      np.concatenate([face] + caps), filled, len(loops) - len(filled))
