r"""Off-screen pictures of triangle meshes with per-vertex colours.

Two backends draw the same picture description:

* ``"matplotlib"`` (always available, the default when Open3D is missing): a
  small software rasteriser on top of matplotlib. Vertices are projected by
  an orthographic camera, faces turned away from the camera are dropped, the
  rest are sorted back to front (painter's algorithm) and drawn as one
  :class:`matplotlib.collections.PolyCollection` with flat, Lambert-shaded
  per-face colours. No 3-D axes, so the aspect ratio is exact and nothing but
  the mesh is drawn.
* ``"open3d"`` (optional, used by ``"auto"`` when it works):
  :class:`open3d.visualization.rendering.OffscreenRenderer` (Filament) with
  per-vertex colours, smooth normals and the same framing, through a
  near-orthographic camera (2 degree field of view); needs an off-screen
  Vulkan or EGL driver (Mesa's lavapipe/llvmpipe is enough:
  ``apt-get install libegl1 libgl1-mesa-dri mesa-vulkan-drivers``). All panels
  of a figure go into one render (see :func:`render_open3d`). The light
  intensities can be tuned with ``TORCH_ACS_O3D_SUN`` / ``TORCH_ACS_O3D_IBL``.

Cameras are given as ``(azimuth, elevation)`` in degrees about a chosen up
axis; ``(0, 0)`` looks at the mesh from ``+z`` (the front of a FAUST body,
whose up axis is ``+y``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from torch_acs.geometry.mesh import face_rows

_UP = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class View:
    """An orthographic camera.

    Args:
        azimuth: rotation about the up axis in degrees; ``0`` looks from the
            axis after ``up`` in ``x, y, z`` order (``+z`` for ``up="y"``).
        elevation: degrees above the horizontal plane.
        up: ``"x"``, ``"y"`` or ``"z"``: the world axis shown as screen-up.
        center: world point at the middle of the picture (default: the
            middle of the mesh's bounding box).
        radius: half the height of the picture in world units (default: fit
            the whole mesh). With ``center``, a zoom onto a region.
    """

    azimuth: float = 0.0
    elevation: float = 0.0
    up: str = "y"
    center: Optional[Tuple[float, float, float]] = None
    radius: Optional[float] = None

    def rotation(self) -> np.ndarray:
        """``[3, 3]`` world -> camera: rows are screen-right, screen-up and towards-viewer."""
        if self.up not in _UP:
            raise ValueError(f"up must be one of {tuple(_UP)} (got {self.up!r})")
        u = _UP[self.up]
        # a right-handed world frame (right, up, front) with `up` the chosen axis
        right, front = (u + 2) % 3, (u + 1) % 3
        base = np.zeros((3, 3))
        base[0, right] = base[1, u] = base[2, front] = 1.0
        az, el = np.deg2rad(self.azimuth), np.deg2rad(self.elevation)
        ca, sa, ce, se = np.cos(az), np.sin(az), np.cos(el), np.sin(el)
        yaw = np.array([[ca, 0.0, -sa], [0.0, 1.0, 0.0], [sa, 0.0, ca]])
        pitch = np.array([[1.0, 0.0, 0.0], [0.0, ce, -se], [0.0, se, ce]])
        return pitch @ yaw @ base


def face_colors_from_vertices(vertex_colors: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Per-face RGB(A): the mean of the three corner colours."""
    return np.asarray(vertex_colors, dtype=np.float64)[face].mean(1)


def shade(face_rgb: np.ndarray, normals_cam: np.ndarray,
          light: Sequence[float] = (-0.4, 0.5, 1.0), ambient: float = 0.4,
          diffuse: float = 0.6) -> np.ndarray:
    """Flat Lambert shading: ``rgb * (ambient + diffuse * max(0, n . l))``.

    ``normals_cam`` are unit normals in camera coordinates, ``light`` a
    direction in camera coordinates (towards the light).
    """
    light = np.asarray(light, dtype=np.float64)
    light = light / np.linalg.norm(light)
    lambert = np.clip(normals_cam @ light, 0.0, 1.0)
    factor = ambient + diffuse * lambert
    out = np.array(face_rgb, dtype=np.float64, copy=True)
    out[:, :3] = np.clip(out[:, :3] * factor[:, None], 0.0, 1.0)
    return out


def vertex_normals_area(pos: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals ``[N, 3]``."""
    fn = np.cross(pos[face[:, 1]] - pos[face[:, 0]], pos[face[:, 2]] - pos[face[:, 0]])
    vn = np.zeros_like(pos)
    for c in range(3):
        np.add.at(vn, face[:, c], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(norm > 0, norm, 1.0)


def subdivide_linear(pos: np.ndarray, face: np.ndarray, *attributes: np.ndarray):
    """One 1-to-4 midpoint split; per-vertex ``attributes`` are interpolated linearly.

    Used for display only (smooth colour and normal interpolation with flat
    polygons), so edge midpoints are not shared between faces: every face
    gets its own three new vertices. Returns ``(pos, face, *attributes)``.
    """
    F = len(face)
    n = len(pos)

    def mid(x):
        x = np.asarray(x, dtype=np.float64)
        m = np.stack([(x[face[:, 1]] + x[face[:, 2]]) / 2, (x[face[:, 2]] + x[face[:, 0]]) / 2,
                      (x[face[:, 0]] + x[face[:, 1]]) / 2], axis=1)  # [F, 3, ...]
        return np.concatenate([x, m.reshape((3 * F,) + x.shape[1:])])

    m = n + 3 * np.arange(F)[:, None] + np.arange(3)[None, :]  # midpoints opposite corners
    a, b, c = face[:, 0], face[:, 1], face[:, 2]
    ma, mb, mc = m[:, 0], m[:, 1], m[:, 2]
    new_face = np.concatenate([np.stack([a, mc, mb], 1), np.stack([mc, b, ma], 1),
                               np.stack([mb, ma, c], 1), np.stack([ma, mb, mc], 1)])
    return (mid(pos), new_face) + tuple(mid(x) for x in attributes)


def _to_numpy_mesh(pos, face):
    pos = np.asarray(pos.detach().cpu() if hasattr(pos, "detach") else pos, dtype=np.float64)
    face = face_rows(face)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"need pos [N, 3] and face [F, 3] (got {pos.shape}, {face.shape})")
    return pos, face


def _framing(pos_cam: np.ndarray, view: View, rot: np.ndarray, aspect: float = 0.5):
    """Screen centre ``(x, y)`` and half-height of a picture of width/height ``aspect``."""
    if view.center is not None:
        c = rot @ np.asarray(view.center, dtype=np.float64)
        cx, cy = c[0], c[1]
    else:
        lo, hi = pos_cam.min(0), pos_cam.max(0)
        cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
    if view.radius is not None:
        r = float(view.radius)
    else:
        lo, hi = pos_cam.min(0), pos_cam.max(0)
        r = 0.5 * max(hi[1] - lo[1], (hi[0] - lo[0]) / aspect, 1e-12) * 1.03
    return cx, cy, r


def draw_mesh(ax, pos, face, vertex_colors=None, face_colors=None, view: View = View(),
              light: Sequence[float] = (-0.4, 0.5, 1.0), ambient: float = 0.4,
              diffuse: float = 0.6, cull_backfaces: bool = True, aspect: float = 0.5,
              background=(1.0, 1.0, 1.0), subdivisions: int = 1, smooth: bool = True):
    """Draw a shaded mesh into a 2-D matplotlib axes (matplotlib backend).

    Args:
        ax: a :class:`matplotlib.axes.Axes`; its axis is switched off.
        pos: ``[N, 3]`` vertices. face: ``[F, 3]`` (or PyG ``[3, F]``) triangles.
        vertex_colors: ``[N, 3|4]`` RGB(A) in ``[0, 1]``; faces take the corner mean.
        face_colors: ``[F, 3|4]``, instead of ``vertex_colors``.
        view: the camera. aspect: picture width / height, used for the x-limits.
        cull_backfaces: drop faces whose normal points away from the camera
            (right for closed, consistently oriented meshes; FAUST is one).
        subdivisions: 1-to-4 splits before drawing (with ``vertex_colors``):
            colours (and, with ``smooth``, normals) are interpolated across
            each original face, so coarse meshes do not look blocky.
        smooth: shade with interpolated vertex normals instead of face normals.
    Returns:
        the :class:`matplotlib.collections.PolyCollection` drawn.
    """
    from matplotlib.collections import PolyCollection

    pos, face = _to_numpy_mesh(pos, face)
    rot = view.rotation()
    pc = pos @ rot.T  # camera coordinates: x right, y up, z towards the viewer
    tri = pc[face]  # [F, 3, 3]
    geo_normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(geo_normal, axis=1)
    geo_normal = geo_normal / np.where(length > 0, length, 1.0)[:, None]
    keep = length > 0
    if cull_backfaces:
        keep &= geo_normal[:, 2] > 0
    cx, cy, r = _framing(pc, view, rot, aspect)
    half_w = r * aspect
    # drop faces entirely outside the picture (cheap zooms)
    xs, ys = tri[:, :, 0], tri[:, :, 1]
    keep &= (xs.max(1) >= cx - half_w) & (xs.min(1) <= cx + half_w)
    keep &= (ys.max(1) >= cy - r) & (ys.min(1) <= cy + r)
    idx = np.nonzero(keep)[0]

    if face_colors is not None:
        face_colors = np.asarray(face_colors, dtype=np.float64)
        if face_colors.shape[0] != len(face):
            raise ValueError(f"face_colors has {face_colors.shape[0]} rows for {len(face)} faces")
        colors, normal, tri = face_colors[idx], geo_normal[idx], tri[idx]
    else:
        if vertex_colors is None:
            vertex_colors = np.full((len(pos), 3), 0.78)
        vertex_colors = np.asarray(vertex_colors, dtype=np.float64)
        if vertex_colors.shape[0] != len(pos):
            raise ValueError(f"vertex_colors has {vertex_colors.shape[0]} rows for "
                             f"{len(pos)} vertices")
        vn = vertex_normals_area(pc, face)
        sub_pos, sub_face, sub_col, sub_n = pc, face[idx], vertex_colors, vn
        for _ in range(subdivisions):
            sub_pos, sub_face, sub_col, sub_n = subdivide_linear(sub_pos, sub_face, sub_col, sub_n)
        tri = sub_pos[sub_face]
        colors = sub_col[sub_face].mean(1)
        if smooth:
            normal = sub_n[sub_face].mean(1)
            normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
        else:
            normal = np.concatenate([geo_normal[idx]] * (4 ** subdivisions))
    if not cull_backfaces:  # two-sided lighting
        normal = normal * np.where(normal[:, 2] < 0, -1.0, 1.0)[:, None]
    order = np.argsort(tri[:, :, 2].mean(1), kind="stable")  # far to near
    colors = shade(colors[order], normal[order], light, ambient, diffuse)
    polys = tri[order][:, :, :2]
    coll = PolyCollection(polys, facecolors=colors, edgecolors=colors, linewidths=0.25,
                          antialiaseds=False)
    ax.add_collection(coll)
    ax.set_xlim(cx - half_w, cx + half_w)
    ax.set_ylim(cy - r, cy + r)
    ax.set_aspect("equal")
    ax.set_facecolor(background)
    ax.axis("off")
    return coll


def project(points, view: View) -> np.ndarray:
    """Screen ``(x, y)`` of world points ``[..., 3]`` under ``view`` (as :func:`draw_mesh`)."""
    return (np.asarray(points, dtype=np.float64) @ view.rotation().T)[..., :2]


# --------------------------------------------------------------------------
# Backends
# --------------------------------------------------------------------------

_O3D_STATE = {}


def open3d_available() -> bool:
    """Whether Open3D imports and can open an off-screen renderer here (probed once)."""
    if "available" not in _O3D_STATE:
        try:
            from open3d.visualization import rendering

            rendering.OffscreenRenderer(16, 16)  # raises without EGL / Vulkan
            _O3D_STATE["available"] = True
        except Exception:  # ImportError, a broken shared library, no driver
            _O3D_STATE["available"] = False
    return _O3D_STATE["available"]


def resolve_backend(backend: str = "auto") -> str:
    if backend == "auto":
        return "open3d" if open3d_available() else "matplotlib"
    if backend not in ("matplotlib", "open3d"):
        raise ValueError(f"backend must be 'auto', 'matplotlib' or 'open3d' (got {backend!r})")
    if backend == "open3d" and not open3d_available():
        raise RuntimeError("the open3d backend needs `pip install open3d` and an off-screen "
                           "driver (e.g. Mesa: apt-get install libegl1 libgl1-mesa-dri "
                           "mesa-vulkan-drivers)")
    return backend


def render_open3d(meshes: Sequence[tuple], aspect: float, px: int = 512,
                  background=(1.0, 1.0, 1.0)) -> list:
    """Pictures of several ``(pos, face, vertex_colors, view)`` in ONE Open3D render.

    Each mesh is moved into its own view's camera frame, framed as
    :func:`draw_mesh` frames it (width / height ``aspect``), scaled to unit
    half-height and placed side by side; one near-orthographic render of the
    strip is cut into ``[px, px * aspect, 3]`` uint8 pictures. (Open3D 0.20 on
    Mesa's lavapipe hung on the second ``render_to_image`` of a process,
    whether with a new renderer or a cleared scene, so a figure is one render
    and a process should draw one Open3D figure.)
    """
    from ..utils.imports import optional_import

    o3d = optional_import("open3d", "open3d", "the Open3D renderer")
    from open3d.visualization import rendering

    gap = 0.6  # > one border face, in units of the half-height
    width = 2 * aspect
    parts = []
    for i, (pos, face, colors, view) in enumerate(meshes):
        pos, face = _to_numpy_mesh(pos, face)
        rot = view.rotation()
        pc = pos @ rot.T
        cx, cy, r = _framing(pc, view, rot, aspect)
        local = (pc - np.array([cx, cy, pc[:, 2].mean()])) / r
        # keep only faces that reach into this panel, so none spills into a neighbour
        xy = local[face][:, :, :2]
        inside = ((xy[:, :, 0].max(1) >= -aspect) & (xy[:, :, 0].min(1) <= aspect)
                  & (xy[:, :, 1].max(1) >= -1) & (xy[:, :, 1].min(1) <= 1))
        face = face[inside]
        local[:, 0] += i * (width + gap)
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(local),
                                      o3d.utility.Vector3iVector(face.astype(np.int32)))
        m.vertex_colors = o3d.utility.Vector3dVector(
            np.clip(np.asarray(colors, dtype=np.float64)[:, :3], 0.0, 1.0))
        m.compute_vertex_normals()
        parts.append(m)
    n = len(parts)
    total_w = n * width + (n - 1) * gap
    W, H = int(round(px * total_w / 2)), px
    renderer = rendering.OffscreenRenderer(W, H)
    scene = renderer.scene
    scene.set_background(list(background) + [1.0])
    scene.view.set_post_processing(False)  # no tone mapping: white stays white
    scene.scene.set_indirect_light_intensity(float(os.environ.get("TORCH_ACS_O3D_IBL", 20000)))
    material = rendering.MaterialRecord()
    material.shader = "defaultLit"
    for i, m in enumerate(parts):
        scene.add_geometry(f"mesh{i}", m, material)
    # near-orthographic: a narrow vertical field of view from far away
    fov = 2.0
    dist = 1.0 / np.tan(np.deg2rad(fov / 2))
    center = np.array([(total_w - width) / 2, 0.0, 0.0])
    cam = scene.camera
    cam.set_projection(fov, W / H, dist - 5.0, dist + 5.0, rendering.Camera.FovType.Vertical)
    cam.look_at(center, center + np.array([0.0, 0.0, dist]), [0.0, 1.0, 0.0])
    scene.scene.set_sun_light([0.4, -0.5, -1.0], [1.0, 1.0, 1.0],
                              float(os.environ.get("TORCH_ACS_O3D_SUN", 50000)))
    scene.scene.enable_sun_light(True)
    image = np.asarray(renderer.render_to_image())[:, :, :3]
    step = image.shape[1] / total_w
    out = []
    for i in range(n):
        x0 = int(round(i * (width + gap) * step))
        out.append(image[:, x0:x0 + int(round(width * step))])
    return out


def render_panels(path, panels: Sequence[dict], ncols: Optional[int] = None,
                  panel_size: Tuple[float, float] = (2.0, 4.0), dpi: int = 100,
                  title: Optional[str] = None, backend: str = "auto",
                  colorbar: Optional[dict] = None):
    """Save a row/grid of mesh pictures to ``path`` (PNG).

    Each panel is a dict with ``pos``, ``face`` and ``vertex_colors`` (or
    ``face_colors``, matplotlib only), optional ``view`` (:class:`View`),
    ``title``, ``subdivisions`` (matplotlib, see :func:`draw_mesh`) and
    ``overlay`` (a callable ``overlay(ax, view)`` drawing on top, e.g.
    arrows; both backends). ``colorbar``: ``{"cmap", "vmin", "vmax",
    "label"}`` for a shared colour bar. Returns the figure's size in pixels.
    """
    from ..utils.imports import optional_import

    matplotlib = optional_import("matplotlib", "benchmark", "matplotlib figures")
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    backend = resolve_backend(backend)
    n = len(panels)
    ncols = ncols or n
    nrows = (n + ncols - 1) // ncols
    pw, ph = panel_size
    band = 0.24 if any(p.get("title") for p in panels) else 0.0  # inches under each picture
    extra_w = 0.7 if colorbar else 0.0
    extra_h = 0.35 if title else 0.0
    W, Hh = pw * ncols + extra_w, ph * nrows + extra_h
    fig = plt.figure(figsize=(W, Hh), dpi=dpi)
    img_h = ph - band
    o3d_images = None
    if backend == "open3d":
        todo = [i for i, p in enumerate(panels) if p.get("vertex_colors") is not None]
        pics = render_open3d([(panels[i]["pos"], panels[i]["face"], panels[i]["vertex_colors"],
                               panels[i].get("view", View())) for i in todo],
                             aspect=pw / img_h, px=int(2 * img_h * dpi))
        o3d_images = [None] * n
        for i, pic in zip(todo, pics):
            o3d_images[i] = pic
    for i, panel in enumerate(panels):
        row, col = divmod(i, ncols)
        bottom = Hh - extra_h - (row + 1) * ph
        ax = fig.add_axes([col * pw / W, (bottom + band) / Hh, pw / W, img_h / Hh])
        view = panel.get("view", View())
        if o3d_images is not None and o3d_images[i] is not None:
            rot = view.rotation()
            pc = np.asarray(panel["pos"], dtype=np.float64) @ rot.T
            cx, cy, r = _framing(pc, view, rot, pw / img_h)
            half_w = r * pw / img_h
            ax.imshow(o3d_images[i], extent=(cx - half_w, cx + half_w, cy - r, cy + r),
                      interpolation="antialiased")
            ax.set_xlim(cx - half_w, cx + half_w)
            ax.set_ylim(cy - r, cy + r)
            ax.axis("off")
        else:
            draw_mesh(ax, panel["pos"], panel["face"], panel.get("vertex_colors"),
                      panel.get("face_colors"), view=view, aspect=pw / img_h,
                      subdivisions=panel.get("subdivisions", 1))
        if panel.get("overlay") is not None:
            panel["overlay"](ax, view)
        if panel.get("title"):
            fig.text((col + 0.5) * pw / W, (bottom + 0.5 * band) / Hh, panel["title"],
                     ha="center", va="center", fontsize=8)
    if title:
        fig.text(0.5, 1 - 0.5 * extra_h / Hh, title, ha="center", va="center", fontsize=11)
    if colorbar:
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import Normalize

        cax = fig.add_axes([(pw * ncols + 0.08) / W, 0.2, 0.12 / W, 0.6])
        sm = ScalarMappable(norm=Normalize(colorbar["vmin"], colorbar["vmax"]),
                            cmap=colorbar["cmap"])
        cb = fig.colorbar(sm, cax=cax)
        cb.set_label(colorbar.get("label", ""), fontsize=8)
        cb.ax.tick_params(labelsize=7)
    fig.savefig(path, dpi=dpi, facecolor="white")
    size = fig.get_size_inches() * dpi
    plt.close(fig)
    return int(round(size[0])), int(round(size[1]))
