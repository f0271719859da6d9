r"""The pictures of ``python -m benchmarks pictures``, as functions of arrays.

* :func:`transfer_figure`: colour transfer through predicted correspondences;
* :func:`error_figure`: per-vertex geodesic error on the test shapes;
* :func:`kernel_figure`: oriented ALBO kernels at one vertex for several
  :math:`\theta` (the paper's Figure 1), next to the isotropic kernel.

All take numpy arrays (``pos [N, 3]``, ``face [F, 3]``) and write one PNG.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np

from .colors import position_colors, scalar_colors, transfer_colors
from .kernels import heat_coefficients, impulse_responses, principal_axes
from .render import View, project, render_panels


def facing_view(normal, center=None, radius=None, up: str = "y") -> View:
    """A :class:`View` looking straight at a surface whose outward normal is ``normal``."""
    if up != "y":
        raise NotImplementedError("facing_view supports up='y' (FAUST's convention)")
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    azimuth = np.degrees(np.arctan2(n[0], n[2]))
    elevation = np.degrees(np.arcsin(np.clip(n[1], -1.0, 1.0)))
    return View(azimuth=float(azimuth), elevation=float(elevation), up=up,
                center=None if center is None else tuple(np.asarray(center, float)),
                radius=radius)


def transfer_figure(path, reference_pos, face, shapes: Sequence[np.ndarray],
                    preds: Sequence[np.ndarray], names: Sequence[str], ncols: int = 6,
                    view: View = View(), backend: str = "auto",
                    reference_name: str = "reference", title: Optional[str] = None):
    """Reference coloured by position, then each test shape coloured through its map.

    ``preds[i][v]`` is the reference vertex that vertex ``v`` of
    ``shapes[i]`` is matched to.
    """
    ref_colors = position_colors(reference_pos)
    panels = [dict(pos=reference_pos, face=face, vertex_colors=ref_colors, view=view,
                   title=reference_name)]
    for pos, pred, name in zip(shapes, preds, names):
        panels.append(dict(pos=pos, face=face, vertex_colors=transfer_colors(ref_colors, pred),
                           view=view, title=str(name)))
    return render_panels(path, panels, ncols=min(ncols, len(panels)), backend=backend,
                         title=title)


def error_figure(path, shapes: Sequence[np.ndarray], face, errors: Sequence[np.ndarray],
                 names: Sequence[str], vmax: float = 0.1, ncols: int = 6,
                 view: View = View(), backend: str = "auto", cmap: str = "YlOrRd",
                 label: str = "geodesic error", title: Optional[str] = None):
    """Each test shape coloured by its per-vertex error, on a shared scale ``[0, vmax]``."""
    panels = []
    for pos, err, name in zip(shapes, errors, names):
        err = np.asarray(err, dtype=np.float64)
        panels.append(dict(pos=pos, face=face, view=view,
                           vertex_colors=scalar_colors(err, cmap, 0.0, vmax),
                           title=f"{name}  mean {err.mean():.3f}"))
    return render_panels(path, panels, ncols=min(ncols, len(panels)), backend=backend,
                         title=title, colorbar=dict(cmap=cmap, vmin=0.0, vmax=vmax,
                                                    label=label))


def signed_kernel_colors(values, base=(0.82, 0.82, 0.82), cmap: str = "RdBu_r",
                         gamma: float = 0.7) -> np.ndarray:
    """Grey near 0, red for positive and blue for negative values (scaled by max ``|v|``)."""
    v = np.asarray(values, dtype=np.float64)
    s = np.abs(v) / max(np.abs(v).max(), 1e-300)
    s = s ** gamma
    hot = scalar_colors(np.sign(v) * (0.25 + 0.75 * s), cmap, -1.0, 1.0)
    w = np.clip(s * 4.0, 0.0, 1.0)[:, None]
    return (1.0 - w) * np.asarray(base)[None, :] + w * hot


def kernel_colors(values, base=(0.82, 0.82, 0.82), cmap: str = "YlOrRd",
                  gamma: float = 0.7) -> np.ndarray:
    """Grey where the (max-normalised, non-negative part of the) kernel is ~0, ``cmap`` above."""
    v = np.clip(np.asarray(values, dtype=np.float64), 0.0, None)
    s = v / max(v.max(), 1e-300)
    s = s ** gamma
    hot = scalar_colors(0.2 + 0.8 * s, cmap, 0.0, 1.0)
    w = np.clip(s * 4.0, 0.0, 1.0)[:, None]
    return (1.0 - w) * np.asarray(base)[None, :] + w * hot


def kernel_data(pos, face, vertex: int, alpha: float = 10.0, num_angles: int = 4,
                K: int = 16, t: float = 6.0, curvature_smoothing: int = 10,
                directions: str = "robust", order: Optional[int] = None) -> Dict[str, object]:
    r"""Kernels :math:`g(\tilde L_\theta)\delta_x` for ``num_angles`` angles and :math:`\alpha = 0`.

    ``g`` is the ``K``-term Chebyshev heat filter of time ``t``
    (:func:`~torch_acs.viz.kernels.heat_coefficients`), or the single
    polynomial :math:`T_{order}` if ``order`` is given. Returns a dict with
    ``theta [H]``, ``responses [N, H]``, ``isotropic [N]``, ``fast_axis
    [H, 3]`` (the tangent direction :math:`n \times a_\theta` along which
    the operator diffuses fastest, at the vertex), ``major_axis [H, 3]`` and
    ``elongation [H]`` (measured from the second moment of each kernel's
    positive part),
    ``isotropic_elongation``, ``normal [3]`` and ``lambda_max [H]``.
    """
    from ..geometry.albo import albo_operators
    from ..geometry.curvature import principal_directions
    from ..geometry.mesh import vertex_normals

    pos = np.asarray(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64)
    n = len(pos)
    coeffs = None if order is not None else heat_coefficients(K, t)
    op = albo_operators(pos, face, alpha, num_angles, curvature_smoothing, directions)
    iso = albo_operators(pos, face, 0.0, 1, curvature_smoothing, directions)
    responses = impulse_responses(op.index, op.weight, n, vertex, coeffs, order)
    isotropic = impulse_responses(iso.index, iso.weight, n, vertex, coeffs, order)[:, 0]
    normal = vertex_normals(pos, face)[vertex]
    u = principal_directions(pos, face, curvature_smoothing, directions).u_max[vertex]
    u = u - (u @ normal) * normal
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    fast, major, ratio = [], [], []
    for h, th in enumerate(op.theta):
        a = np.cos(th) * u + np.sin(th) * v
        fast.append(np.cross(normal, a))
        m, r = principal_axes(pos, responses[:, h], vertex, normal)
        major.append(m)
        ratio.append(r)
    _, iso_ratio = principal_axes(pos, isotropic, vertex, normal)
    return dict(theta=op.theta, responses=responses, isotropic=isotropic,
                fast_axis=np.array(fast), major_axis=np.array(major),
                elongation=np.array(ratio), isotropic_elongation=iso_ratio,
                normal=normal, lambda_max=op.lambda_max)


def _axis_overlay(point, direction, length, color="#08306b"):
    def overlay(ax, view):
        ends = np.stack([point - direction * length, point + direction * length])
        xy = project(ends, view)
        ax.annotate("", xy=xy[1], xytext=xy[0],
                    arrowprops=dict(arrowstyle="<->", color=color, lw=1.6,
                                    shrinkA=0, shrinkB=0))
    return overlay


def kernel_figure(path, pos, face, vertex: int, alpha: float = 10.0, num_angles: int = 4,
                  K: int = 16, t: float = 6.0, radius: float = 0.11,
                  curvature_smoothing: int = 10, order: Optional[int] = None,
                  backend: str = "auto", title: Optional[str] = None, data=None):
    r"""Isotropic kernel, then the anisotropic kernel for each :math:`\theta_h`.

    Zoomed on ``vertex`` (``radius`` in mesh units), seen along its normal;
    the double arrow is the operator's fast-diffusion axis
    :math:`n \times a_\theta`, which rotates with :math:`\theta`. Heat
    kernels are drawn grey to red; a single :math:`T_{order}` (signed) blue
    (negative) to red (positive). Returns the
    :func:`kernel_data` dict (also accepted as ``data`` to skip recomputing).
    """
    pos = np.asarray(pos, dtype=np.float64)
    if data is None:
        data = kernel_data(pos, face, vertex, alpha, num_angles, K, t, curvature_smoothing,
                           order=order)
    view = facing_view(data["normal"], center=pos[vertex], radius=radius)
    arrow = 0.45 * radius
    colour = kernel_colors if order is None else signed_kernel_colors  # T_k changes sign
    panels = [dict(pos=pos, face=face, view=view, vertex_colors=colour(data["isotropic"]),
                   title=r"isotropic ($\alpha=0$)", subdivisions=2)]
    for h, th in enumerate(data["theta"]):
        k = int(round(th / np.pi * 180))
        panels.append(dict(pos=pos, face=face, view=view,
                           vertex_colors=colour(data["responses"][:, h]),
                           overlay=_axis_overlay(pos[vertex], data["fast_axis"][h], arrow,
                                                 "#08306b" if order is None else "#1b7837"),
                           title=rf"$\theta={k}^\circ$", subdivisions=2))
    render_panels(path, panels, ncols=len(panels), panel_size=(2.0, 2.0), backend=backend,
                  title=title)
    return data
