"""A trained correspondence network bundled with the pre-processing it was
trained with, so that it runs on any triangle mesh."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, Optional, Union

import numpy as np
import torch
from torch import Tensor
from torch_geometric.data import Data

from torch_acs.geometry.spikes import SPIKE_HEIGHT, SPIKE_SCORE
from torch_acs.utils.files import atomic_save, caller_stacklevel, fingerprint

__all__ = ["CorrespondenceModel", "faust_correspondence", "faust_acscnn_paper", "load_weights",
           "export_weights", "read_weights_file", "connectivity_signature", "WEIGHTS_FORMAT"]

WEIGHTS_FORMAT = "torch_acs-pretrained/1"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

MeshLike = Union[Data, str, os.PathLike]
#: ZoomOut's spectral sizes in :meth:`CorrespondenceModel.predict`: start, end, step.
ZOOMOUT_K = (20, 80, 5)
#: The torso of the reference for ``predict(orient=True)``, in the FAUST frame
#: (metres, +y up): vertices with ``TORSO_Y[0] < y < TORSO_Y[1]`` and
#: ``|x - median x| < TORSO_HALF_WIDTH`` (993 of the template's 6890: chest,
#: belly and back between hips and shoulders, no arms), the most rigid part of
#: a body, so its turn about the vertical axis is well defined in any pose.
TORSO_Y = (-0.25, 0.3)
TORSO_HALF_WIDTH = 0.15


def torso_mask(ref_pos: Tensor) -> Tensor:
    """Bool ``[N_R]``: the reference vertices of :data:`TORSO_Y` / :data:`TORSO_HALF_WIDTH`."""
    x, y = ref_pos[:, 0], ref_pos[:, 1]
    return (y > TORSO_Y[0]) & (y < TORSO_Y[1]) & ((x - x.median()).abs() < TORSO_HALF_WIDTH)


def _torso_pairs(pos: Tensor, ref_pos: Tensor, pred: Tensor, mask: Tensor):
    """``(X, Y)``: the points ``pos[i]`` with ``mask[pred[i]]`` and their predicted
    reference points ``ref_pos[pred[i]]``, each set centred, float64 ``[M, 3]``."""
    keep = mask[pred]
    X = pos[keep].double()
    Y = ref_pos[pred[keep]].double()
    return X - X.mean(0), Y - Y.mean(0)


def yaw_to_reference(pos: Tensor, ref_pos: Tensor, pred: Tensor, mask: Tensor) -> float:
    r"""Angle :math:`\varphi` (radians) of the rotation about the vertical axis ``+y``,
    :math:`(x, z) \mapsto (x\cos\varphi + z\sin\varphi, -x\sin\varphi + z\cos\varphi)`,
    that best turns the points ``pos[i]`` onto ``ref_pos[pred[i]]`` over the ``i``
    with ``mask[pred[i]]``, both sets centred (least squares in the ``xz`` plane:
    :math:`\varphi = \operatorname{atan2}(\sum X_z Y_x - X_x Y_z, \sum X_x Y_x + X_z Y_z)`).
    ``pos [N, 3]``, ``ref_pos [N_R, 3]``, ``pred [N]``, ``mask [N_R]`` bool."""
    X, Y = _torso_pairs(pos, ref_pos, pred, mask)
    sin = (X[:, 2] * Y[:, 0] - X[:, 0] * Y[:, 2]).sum()
    cos = (X[:, 0] * Y[:, 0] + X[:, 2] * Y[:, 2]).sum()
    return float(torch.atan2(sin, cos))


def torso_residual(pos: Tensor, ref_pos: Tensor, pred: Tensor, mask: Tensor,
                   angle: float) -> float:
    """How badly the torso points of ``pos`` (those with ``mask[pred[i]]``), turned by
    ``angle`` and scaled by the best factor, miss their predicted reference points,
    both sets centred: rms distance over the rms spread of the reference points
    (0 for a perfect map of a rigidly moved and scaled torso)."""
    X, Y = _torso_pairs(pos, ref_pos, pred, mask)
    X = rotate_about_y(X, angle)
    scale = (X * Y).sum() / (X * X).sum().clamp_min(1e-30)
    return float(((scale * X - Y) ** 2).sum(1).mean().sqrt() / (Y ** 2).sum(1).mean().sqrt())


def torso_fit(pos: Tensor, ref_pos: Tensor, pred: Tensor, mask: Tensor):
    r"""``(residual, rotation [3, 3] float64)``: the rotation :math:`R` and scale
    :math:`s` that best carry the torso points of ``pos`` (those with
    ``mask[pred[i]]``) onto their predicted reference points, both sets centred
    (least squares over all rotations, :math:`R = V \operatorname{diag}(1, 1,
    \det VU^\top) U^\top` from the SVD :math:`X^\top Y = U S V^\top`), and the
    rms distance of :math:`s R X` from :math:`Y` over the rms spread of
    :math:`Y`, as :func:`torso_residual`. A good map of any pose fits with a
    small residual; the network maps a body that is not +y up, or that faces
    away from the way its training shapes face, so badly that no rotation fits
    (measured in the README's "Up axis" table)."""
    X, Y = _torso_pairs(pos, ref_pos, pred, mask)
    U, S, Vt = torch.linalg.svd(X.T @ Y)
    d = torch.sign(torch.linalg.det(Vt.T @ U.T))
    D = torch.tensor([1.0, 1.0, float(d)], dtype=torch.float64)
    rotation = Vt.T @ torch.diag(D) @ U.T
    scale = (S * D).sum() / (X * X).sum().clamp_min(1e-30)
    residual = ((scale * X @ rotation.T - Y) ** 2).sum(1).mean().sqrt()
    return float(residual / (Y ** 2).sum(1).mean().sqrt()), rotation


#: The turns of ``predict(orient="upright")``: for each axis direction of a
#: mesh's frame, a rotation (applied as ``R @ p``) that takes it to +y, the
#: reference's up.
UP_TURNS = {
    "+y": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "-y": ((1, 0, 0), (0, -1, 0), (0, 0, -1)),
    "+z": ((1, 0, 0), (0, 0, 1), (0, -1, 0)),
    "-z": ((1, 0, 0), (0, 0, -1), (0, 1, 0)),
    "+x": ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    "-x": ((0, 1, 0), (-1, 0, 0), (0, 0, 1)),
}


def rotation_degrees(rotation: Tensor) -> float:
    r"""The angle (degrees, in [0, 180]) of the rotation ``[3, 3]`` about its axis:
    :math:`\arccos((\operatorname{tr} R - 1) / 2)`."""
    import math

    cos = (float(torch.as_tensor(rotation, dtype=torch.float64).trace()) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, cos))))


def turned_about_centroid(pos: Tensor, rotation) -> Tensor:
    """``pos [N, 3]`` rotated by ``rotation [3, 3]`` (``R @ p``) about its centroid,
    in float64, returned in ``pos``'s dtype."""
    rotation = torch.as_tensor(rotation, dtype=torch.float64)
    centre = pos.double().mean(0)
    return ((pos.double() - centre) @ rotation.T + centre).to(pos.dtype)


#: ``predict`` warns when the torso of its map fits the reference's worse than
#: this (:func:`torso_fit`): the FAUST test shapes as given fitted at 0.57 or
#: less, the same shapes +z up, upside down or +x up at 0.75 or more (README,
#: "Up axis"; the earlier K = 8 shipped weights). With the shipped deeper weights
#: every map with mean error <= 0.02 fits at 0.35 or less, +z up at 0.70 or more.
UPRIGHT_RESIDUAL = 0.6
#: ``predict`` also warns when the torso fits only with the mesh turned by more
#: than this many degrees (the angle of :func:`torso_fit`'s rotation). With the
#: shipped deeper weights (results/remesh/upright_all_test.json, 120 maps: the
#: 20 FAUST test shapes as given, turned by 90/180/270 degrees about +y, +z up,
#: upside down) the 18 shapes as given that face like the template fit with
#: turns of 2-11 degrees, those 18 turned by 270 degrees with 80-90; FAUST's sideways
#: pose 8 (088, 098) fits at 131-137 degrees as given and is flagged although
#: mapped well (0.018, 0.012): its body does face away. No pair of limits on
#: these maps separates the good ones (mean error <= 0.02) from the bad (>= 0.05)
#: without flagging those two: the best pair (0.35, 42 degrees) flags the same
#: five good maps as (0.6, 45) (the other three are turned meshes, rightly named)
#: and also catches 088 turned by 180 degrees (fitted at 43 degrees, error
#: 0.095), a change decided by one map and not made.
TURNED_DEGREES = 45.0
#: A reference with fewer vertices in :func:`torso_mask` is not in the FAUST
#: frame (metres, +y up; the template has 993), and the check is skipped.
MIN_TORSO = 100


def turned_is_less_torn(mesh: Data, ref_pos: Tensor, given: Tensor, turned: Tensor) -> bool:
    """The choice of ``predict(orient="auto")`` between two maps of ``mesh`` to the
    reference (positions ``ref_pos``): whether ``turned`` (the map of the mesh
    turned by :meth:`CorrespondenceModel.oriented`) tears fewer edges than
    ``given`` (:func:`torch_acs.metrics.tear_fraction`; on a tie, ``given``)."""
    from torch_acs.metrics import tear_fraction

    tears = [tear_fraction(mesh.pos, mesh.face, ref_pos, m) for m in (given, turned)]
    return tears[1] < tears[0]


def about_y(angle: float) -> Tensor:
    """The rotation (float64 ``[3, 3]``, applied as ``R @ p``) by ``angle`` (radians,
    the convention of :func:`yaw_to_reference`) about the vertical axis +y."""
    import math

    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64)


def rotate_about_y(pos: Tensor, angle: float) -> Tensor:
    """``pos [N, 3]`` turned by ``angle`` (radians, the convention of
    :func:`yaw_to_reference`) about the vertical line through its centroid."""
    return turned_about_centroid(pos, about_y(angle))


def connectivity_signature(face: Tensor, num_nodes: int) -> Dict[str, Any]:
    """A summary of a triangulation that no vertex order changes: the numbers of
    vertices and faces and how many vertices have each valence (``face [3, F]``).
    A network trained on one fixed triangulation (the FAUST registrations with the
    paper's constant input) records its template's, and :meth:`CorrespondenceModel.prepare`
    refuses meshes whose summary differs."""
    from torch_acs.geometry import mesh_edges

    edges, _, _ = mesh_edges(face.detach().cpu().numpy().T, num_nodes)
    valence = np.bincount(edges.ravel(), minlength=num_nodes)
    counts = np.bincount(valence)
    return {"vertices": int(num_nodes), "faces": int(face.size(1)),
            "valence_counts": {str(v): int(c) for v, c in enumerate(counts) if c}}


def _read(path: MeshLike) -> Data:
    from torch_acs.io import read_mesh

    return read_mesh(path, dtype=torch.float64)  # far-off scans are centred in float64


#: Holes longer than this many sqrt(area) mean a partial scan (warned about).
PARTIAL_SCAN_RIM = 2.0
#: Meshes with fewer vertices than this fraction of the model's remesh target
#: are warned about as too coarse (the shipped model: 1000 of 4000; measured in
#: a review: 967 vertices 0.042, 462 vertices 0.123, against 0.023 as given).
COARSE_FRACTION = 0.25
#: A mesh whose centroid lies farther from the origin than this many times its
#: bounding-box diagonal is centred in float64 before anything else (float32
#: positions there would round away its detail).
FAR_FROM_ORIGIN = 100.0


def far_offset(pos: np.ndarray) -> Optional[np.ndarray]:
    """The float64 centroid of ``pos [N, 3]`` if the mesh lies far from the origin
    (:data:`FAR_FROM_ORIGIN`), else ``None`` (the mesh is used as given)."""
    if len(pos) == 0:
        return None
    pos = np.asarray(pos, dtype=np.float64)
    if not np.isfinite(pos).all():
        return None  # named by the mesh checks
    centre = pos.mean(axis=0)
    diagonal = float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0)))
    return centre if np.linalg.norm(centre) > FAR_FROM_ORIGIN * max(diagonal, 1e-300) else None


#: Boundary vertices closer than this fraction of the bounding-box diagonal are
#: welded by :meth:`CorrespondenceModel.predict` (2 micrometres on a 2 m body; a
#: scan's vertices lie a millimetre or more apart).
WELD_TOLERANCE = 1e-6


#: Connected pieces of at least this fraction of the largest one's area are
#: bodies (or large objects) for the multi-piece warning of :meth:`CorrespondenceModel.prepare`.
LARGE_PIECE_FRACTION = 0.1


def large_pieces(pos: np.ndarray, face: np.ndarray) -> int:
    """Number of connected pieces of the mesh ``pos [N, 3]``, ``face [F, 3]`` whose
    area is at least :data:`LARGE_PIECE_FRACTION` of the largest one's."""
    from torch_acs.geometry.holes import piece_areas

    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    if len(face) == 0:
        return 0
    _, area = piece_areas(np.asarray(pos, dtype=np.float64), face)
    return int((area >= LARGE_PIECE_FRACTION * area.max()).sum())


def check_mesh_data(mesh: Data) -> None:
    """Type and layout of ``mesh.pos`` / ``mesh.face`` for :meth:`CorrespondenceModel.predict`,
    with errors that name the fix; a :class:`~torch_geometric.data.Batch` of
    several meshes is refused (one body per call)."""
    pos, face = mesh.pos, mesh.face
    for name, value in (("pos", pos), ("face", face)):
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"data.{name} must be a torch.Tensor, got {type(value).__name__}"
                            + ("; wrap it with torch.from_numpy" if isinstance(value, np.ndarray)
                               else ""))
    if pos.dim() != 2 or pos.size(1) != 3:
        raise ValueError(f"data.pos must be [N, 3], got {list(pos.shape)}")
    if face.dim() != 2 or face.size(0) != 3:
        hint = ("; it looks like [F, 3]: pass data.face.t() (PyG's data.face is [3, F])"
                if face.dim() == 2 and face.size(1) == 3 else "")
        raise ValueError(f"data.face must be [3, F] with triangles, got {list(face.shape)}"
                         + hint)
    graphs = getattr(mesh, "num_graphs", None)
    if graphs is not None and graphs > 1:
        raise ValueError(f"predict maps one mesh per call; this Batch holds {graphs}: call it "
                         f"on each of batch.to_data_list()")


class CorrespondenceModel(torch.nn.Module):
    """A network and its run configuration: :meth:`predict` applies the
    configuration's pre-transform (remesh, operators, input features) to a
    mesh, runs the network and returns, for every vertex of the mesh as given,
    the reference vertex it corresponds to.

    Args:
        net (torch.nn.Module): The trained network (``forward(data) -> [N, C]``).
        config (dict): Its :class:`~torch_acs.experiment.RunConfig` as a dict.
        info (dict, optional): Provenance and measured accuracy (shown by ``repr``).
        max_hole_perimeter (float, optional): Holes of the mesh (boundary loops)
            whose perimeter is at most this many times the square root of the
            mesh's area are closed before the features are computed
            (:func:`torch_acs.geometry.holes.fill_holes`); ``None`` leaves every
            hole open. The networks were trained on closed bodies and their
            spectral input features change over the whole surface when it has a
            hole. (default: ``inf``, every hole: for the shipped network,
            trained on closed bodies, closing even the long rims that two or
            four views around a body leave between them was better than
            leaving them open on 5 of 20 such scans and worse on one; holes
            longer than 2 square roots of the area are named in the warning
            as the sign of a partial scan. :func:`load_weights` sets it to the
            run's ``scan_hole_limit`` for a network trained on simulated
            scans, whose holes were repaired that way)
        min_piece_area (float, optional): Connected pieces of the mesh with
            less than this fraction of the largest piece's area are left out of
            the network's input (scanned debris, props, floor fragments), and
            so are fins as small on non-manifold edges
            (:func:`~torch_acs.geometry.holes.fins`); their vertices get the map
            of the closest point of the rest. ``None`` keeps every piece (each
            then gets its own spectrum) and every fin. (default: ``0.1``)
        hole_filling (str, optional): How holes are closed: ``"fan"`` (a fan
            from a new vertex at each hole's centre) or ``"ears"`` (ear
            clipping without new vertices, which zips slits across their
            width); see :func:`~torch_acs.geometry.holes.fill_holes`.
            (default: ``"ears"``)
        weld_tolerance (float, optional): Boundary vertices closer than this
            fraction of the mesh's bounding-box diagonal are welded into one
            (:func:`~torch_acs.geometry.canonical.snapped_rims`), as vertices at
            one position always are: files that write every triangle with its
            own corners (STL) can round them apart. ``0`` welds identical
            positions only. (default: :data:`WELD_TOLERANCE`)
        max_spike_score (float, optional): Vertices that stand out of the
            surface by more than this many times the spread of their
            neighbours and by more than
            :data:`~torch_acs.geometry.spikes.SPIKE_HEIGHT` median edge
            lengths (a scanner's outliers kept in the mesh) are moved to the
            mean of their neighbours for the network's input and the
            refinement's basis, with a :class:`~torch_acs.geometry.MeshWarning`,
            and get the map there (:func:`~torch_acs.geometry.spikes.despiked`).
            ``None`` keeps them. (default:
            :data:`~torch_acs.geometry.spikes.SPIKE_SCORE`; README, "Depth
            noise, jitter and spikes")
        smoothing (int or str, optional): Steps of Taubin's λ|μ smoothing
            (:func:`~torch_acs.geometry.smoothing.taubin_smoothed`) applied to
            the positions, after the spikes are moved, for the network's input
            and the refinement's basis; the map is still that of the vertices
            as given. ``"auto"`` takes steps only while each lowers the mesh's
            :func:`~torch_acs.geometry.smoothing.roughness` (how far vertices
            stand off their neighbours' surface, in edge lengths) by at least
            a tenth (:func:`~torch_acs.geometry.smoothing.adaptive_smoothed`),
            with a :class:`~torch_acs.geometry.MeshWarning` when it smooths: a
            step lowers a clean mesh's roughness by under 7 % (a partial scan's
            by under 9.5 %), so clean meshes are mapped as given (0 steps on
            the FAUST registrations, FAUST_r, SCAPE and remeshes of 500-12k
            vertices, whole, scanned from 1-4 views, holed, with debris or a
            fin), and
            noisy ones get more steps the larger the noise against the edge
            length (README, "On a finer mesh, and smoothed": at 12k
            vertices, normal noise of σ = 10 mm takes the mean error from
            0.0110 to 0.0937 unsmoothed, 0.0119 with ``"auto"``, 0.0143 with
            5 steps, which cost clean meshes detail: 0.0110 → 0.0134). An int
            takes that many steps; ``0`` leaves the positions as they are.
            (default: ``"auto"``)
    """

    def __init__(self, net: torch.nn.Module, config: Dict[str, Any],
                 info: Optional[Dict[str, Any]] = None,
                 max_hole_perimeter: Optional[float] = float("inf"),
                 min_piece_area: Optional[float] = 0.1, hole_filling: str = "ears",
                 weld_tolerance: Optional[float] = None,
                 max_spike_score: Optional[float] = SPIKE_SCORE,
                 smoothing: Union[int, str] = "auto"):
        super().__init__()
        from torch_acs.experiment import RunConfig

        self.net = net.eval()
        self.config = RunConfig.from_dict(config)
        self.info = dict(info or {})
        self.max_hole_perimeter = max_hole_perimeter
        self.min_piece_area = min_piece_area
        if hole_filling not in ("fan", "ears"):
            raise ValueError(f"hole_filling must be 'fan' or 'ears', got {hole_filling!r}")
        self.hole_filling = hole_filling
        weld_tolerance = WELD_TOLERANCE if weld_tolerance is None else float(weld_tolerance)
        if not 0 <= weld_tolerance < 0.01:
            raise ValueError(f"weld_tolerance is a fraction of the bounding-box diagonal in "
                             f"[0, 0.01), got {weld_tolerance!r}")
        self.weld_tolerance = weld_tolerance
        if max_spike_score is not None and not max_spike_score > 0:
            raise ValueError(f"max_spike_score must be positive or None, got {max_spike_score!r}")
        self.max_spike_score = max_spike_score
        self.smoothing = smoothing
        self.remesh_cache = None

    @property
    def remesh_cache(self) -> Optional[Path]:
        """Folder where the remeshes of the network's input are cached
        (:func:`~torch_acs.geometry.remesh.isotropic_remesh`'s ``cache_dir``,
        files named by a hash of the mesh), or None: not cached (the default).
        Set it to map the same meshes more than once (other options, a folder
        of scans matched to several targets): the remesh takes seconds on most
        meshes, but minutes on those where the remesher hangs and its fallback
        runs (:func:`~torch_acs.geometry.remesh.isotropic_remesh`)."""
        return self._remesh_cache

    @remesh_cache.setter
    def remesh_cache(self, folder: Optional[Union[str, os.PathLike]]) -> None:
        from torch_acs.experiment.data import pre_transform_for

        self._remesh_cache = None if folder is None else Path(folder)
        self.pre_transform = pre_transform_for(self.config, "test",
                                               remesh_cache=self._remesh_cache)

    @property
    def smoothing(self) -> Union[int, str]:
        """Steps of Taubin smoothing of the network's input positions, or
        ``"auto"`` (see the class)."""
        return self._smoothing

    @smoothing.setter
    def smoothing(self, steps: Union[int, str]) -> None:
        from torch_acs.geometry.smoothing import whole_steps

        if isinstance(steps, str):
            if steps != "auto":
                raise ValueError(f"smoothing must be a whole number of steps >= 0 or 'auto', "
                                 f"got {steps!r}")
            self._smoothing = steps
        else:
            self._smoothing = whole_steps(steps, "smoothing")

    @property
    def num_classes(self) -> int:
        """Number of reference vertices the network predicts."""
        return int(self.info["num_classes"])

    def prepare(self, mesh: MeshLike, _warn: bool = True, _is_canonical: bool = False,
                _variant: int = 0) -> Data:
        """The network's input for ``mesh`` (a ``Data`` with ``pos [N, 3]`` and
        ``face [3, F]``, or a path to a mesh file read by
        :func:`torch_acs.io.read_mesh` with ``dtype=torch.float64``, so that a
        scan far from the origin keeps its detail, and otherwise its defaults;
        for other reading options, e.g. ``polygons='fan'``, pass
        ``read_mesh(path, ...)``).

        The pre-transform runs on the mesh's canonical representative
        (:func:`torch_acs.geometry.canonical.canonical_mesh`): vertices at one
        position welded, vertices and faces sorted, faces wound outward. The
        isotropic remesher depends on the order of its input and the operators on
        the winding sense, so without this a permuted vertex list, a file that
        winds its triangles clockwise or one split at texture seams would get
        another map. ``data.vertex_map [N]`` is the canonical vertex of each
        vertex of ``mesh``. Vertices in no face get the map of their closest
        surface point, with a :class:`~torch_acs.geometry.MeshWarning`.

        Then spikes (vertices standing out of the surface, ``max_spike_score``)
        are moved to the mean of their neighbours, the positions are smoothed
        (``smoothing``: by default only where they are noisy), pieces smaller than
        ``min_piece_area`` lose their faces (their
        vertices are mapped like vertices in no face) and holes up to
        ``max_hole_perimeter`` are closed (where holes touch at a vertex, the
        smaller fans of faces there are left out first:
        :func:`~torch_acs.geometry.holes.unpinched`), each with a
        :class:`~torch_acs.geometry.MeshWarning`; the vertices this adds come
        after the canonical ones and ``vertex_map`` never points to them.

        A mesh far from the origin (centroid beyond :data:`FAR_FROM_ORIGIN`
        times its bounding-box diagonal, as georeferenced scans are) is centred
        in float64 first. Warned about (:class:`~torch_acs.geometry.MeshWarning`)
        as less reliable: several large pieces (two bodies, a body on a floor),
        fewer vertices than :data:`COARSE_FRACTION` of the remesh target, float16 positions. A
        :class:`~torch_geometric.data.Batch` of several meshes, numpy arrays and
        ``face`` in ``[F, 3]`` layout are errors that name the fix.
        """
        from torch_acs.experiment import with_input

        if _is_canonical:  # a canonical mesh is its own canonical representative
            pos, face, index = mesh.pos, mesh.face, torch.arange(mesh.num_nodes)
        else:
            canon = self._canonical(mesh, _warn)
            pos, index = torch.from_numpy(canon.pos), torch.from_numpy(canon.index)
            face = torch.from_numpy(canon.face.T.copy())
        pos, face, _ = self._repaired(pos.detach().cpu().double().numpy(),
                                      face.detach().cpu().numpy().T)
        data = Data(pos=torch.from_numpy(pos).to(torch.float32),
                    face=torch.from_numpy(face.T.copy()))
        data = with_input(self._pre_transform(_variant)(data), self.config.input)
        data.vertex_map = index
        return data

    def _pre_transform(self, variant: int):
        """The pre-transform of remesh ``variant``: 0 is the deterministic remesh
        (:attr:`pre_transform`), ``v >= 1`` a jittered one, seeded by ``v`` (made
        anew for every mesh: a seeded remesher draws another remesh at each call)."""
        if variant == 0:
            return self.pre_transform
        from torch_acs.experiment.data import pre_transform_for

        return pre_transform_for(self.config, "test", variant, remesh_cache=self.remesh_cache)

    def _repaired(self, pos: np.ndarray, face: np.ndarray, fill: bool = True,
                  method: Optional[str] = None):
        """``(pos, face, notes)``: the canonical mesh ``pos [N, 3]`` (its spikes
        moved, :meth:`_despiked`), ``face [F, 3]``
        without the faces of pieces smaller than ``min_piece_area`` (their
        vertices stay, in no face) and, if ``fill``, with the holes up to
        ``max_hole_perimeter`` closed by ``method`` (default ``hole_filling``;
        centres appended); ``notes``: what was done, for a warning.

        The last result is kept, keyed by the mesh and the repair settings:
        :meth:`predict` asks for the same repair up to three times (for the
        warnings about the mesh as given, for the network's input, for the
        refinement's basis)."""
        import hashlib

        method = self.hole_filling if method is None else method
        digest = hashlib.sha256(repr((fill, self.min_piece_area, self.max_hole_perimeter,
                                      method, self.max_spike_score,
                                      self.smoothing)).encode())
        digest.update(np.ascontiguousarray(pos, dtype=np.float64).tobytes())
        digest.update(np.ascontiguousarray(face, dtype=np.int64).tobytes())
        key = (digest.digest(), np.shape(pos), np.shape(face))
        last = getattr(self, "_last_repair", None)
        if last is None or last[0] != key:
            last = (key, self._repair(pos, face, fill, method))
            self._last_repair = last
        out_pos, out_face, notes = last[1]
        return out_pos.copy(), out_face.copy(), list(notes)

    def _repair(self, pos: np.ndarray, face: np.ndarray, fill: bool, method: str):
        """:meth:`_repaired` without the memory."""
        from torch_acs.geometry.holes import boundary_loops, loop_length, repaired_surface

        notes = []
        if self.max_spike_score is not None:
            pos, note = self._despiked(pos, face)
            notes += note
        if self.smoothing == "auto":
            from torch_acs.geometry.smoothing import _adaptive_smoothed

            smoothed, steps, before, after = _adaptive_smoothed(pos, face)
            if steps:
                notes.append(
                    f"the mesh's positions are noisy (smoothing='auto'): smoothed by {steps} "
                    f"Taubin steps for the network's input, each of which took a tenth or "
                    f"more of their roughness out ({before:.3g} -> {after:.3g} median edge "
                    f"lengths off the surface); smoothing=0 keeps the positions as given")
                pos = smoothed
        elif self.smoothing:
            from torch_acs.geometry.smoothing import taubin_smoothed

            pos = taubin_smoothed(pos, face, self.smoothing)
        if not fill:
            if self.min_piece_area is None:
                return pos, face, notes
            out = repaired_surface(pos, face, self.min_piece_area, None)
        else:
            out = repaired_surface(pos, face, self.min_piece_area, self.max_hole_perimeter,
                                   method=method)
        large = large_pieces(pos, face)
        if large > 1:
            notes.append(
                f"the mesh has {large} connected pieces of at least {LARGE_PIECE_FRACTION:g} "
                f"of the largest one's area, mapped in one pass: the network was trained on one "
                f"body per mesh, and two bodies (or a body and a large object such as a floor) "
                f"together are mapped at about chance level; predict each body separately "
                f"(torch_acs.geometry.canonical.face_components numbers them) or cut the "
                f"object away")
        if out.fin_faces:
            notes.append(
                f"{out.fin_faces} faces of the mesh hang on non-manifold edges (edges of three "
                f"or more faces) as fins of less than {self.min_piece_area:g} of the largest "
                f"piece's area and were left out of the network's input (the remesher needs "
                f"two faces per edge); their other vertices get the map of the closest point "
                f"of the rest")
        if out.small_pieces:
            notes.append(
                f"{out.small_pieces} of the mesh's {out.pieces} connected pieces have less "
                f"than {self.min_piece_area:g} of the largest one's area and were left out "
                f"of the network's input (debris, props): their "
                f"{out.left_out_vertices} vertices get the map of the closest point of "
                f"the rest")
        if not fill:
            return out.pos, out.face, notes
        if out.filled is None:
            loops = boundary_loops(out.face, len(out.pos))
            if loops:
                notes.append(f"the mesh has {len(loops)} holes (boundary loops), left open "
                             f"(max_hole_perimeter=None): the spectral features change over "
                             f"the whole surface")
            return out.pos, out.face, notes
        if out.unpinched_faces:
            notes.append(f"holes of the mesh touch at vertices: {out.unpinched_faces} faces "
                         f"there (the smaller open fans of faces around each such vertex) were "
                         f"left out so that the holes' rims can be followed")
        filled, limit = out.filled, out.limit
        if filled.loops or filled.skipped:
            lengths = sorted((loop_length(out.pos, loop) for loop in filled.loops), reverse=True)
            rims = lengths + [loop_length(out.pos, loop) for loop in filled.left_open]
            sizes = ", ".join(f"{length:.3g}" for length in lengths[:8])
            more = f" and {len(lengths) - 8} more" if len(lengths) > 8 else ""
            up_to = f"up to {limit:.3g} long " if np.isfinite(limit) else ""
            note = (f"the mesh has {len(filled.loops) + filled.skipped} holes (boundary loops): "
                    f"{len(filled.loops)} {up_to}were closed before computing the features"
                    + (f" (perimeters {sizes}{more})" if filled.loops else ""))
            if filled.skipped:
                note += (f"; {filled.skipped} longer stayed open: the map near them, and the "
                         f"spectral features everywhere, are less reliable")
            large = sum(length > PARTIAL_SCAN_RIM * out.root_area for length in rims)
            if large:
                note += (f"; {large} of the holes (closed or not) are longer than "
                         f"{PARTIAL_SCAN_RIM:g} sqrt(area): a large part of the surface is "
                         f"missing (a partial scan), and the map is less reliable (a network "
                         f"trained on closed bodies maps a single-view scan at about chance "
                         f"level)")
            notes.append(note)
        return out.pos, out.face, notes

    def _despiked(self, pos: np.ndarray, face: np.ndarray):
        """``(pos, notes)``: ``pos`` with the spikes above ``max_spike_score`` moved."""
        from torch_acs.geometry.spikes import despiked

        out = despiked(pos, face, self.max_spike_score)
        if not len(out.moved):
            return pos, []
        return out.pos, [
            f"{len(out.moved)} vertices of the mesh stand out of the surface as spikes "
            f"(farther from their neighbours' mean than {self.max_spike_score:g} times the "
            f"neighbours' spread and {SPIKE_HEIGHT:g} median edge lengths: a scanner's "
            f"outliers) and were moved to the mean of their neighbours for the network's "
            f"input and a refinement's basis; each gets the map there (which ones: "
            f"torch_acs.geometry.spikes.despiked; max_spike_score=None keeps them)"]

    def _canonical(self, mesh: MeshLike, warn: bool = True):
        """:func:`~torch_acs.geometry.canonical.canonical_mesh` of ``mesh``, after
        the checks of :meth:`prepare`, with its warnings (unless ``warn=False``:
        :meth:`predict` warns once, about the mesh as given)."""
        import warnings

        from torch_acs.geometry import MeshWarning
        from torch_acs.geometry.canonical import canonical_mesh
        from torch_acs.geometry.validation import describe_indices

        if not isinstance(mesh, Data):
            mesh = _read(mesh)
        if getattr(mesh, "pos", None) is None or getattr(mesh, "face", None) is None:
            raise ValueError("predict needs a triangle mesh: data.pos [N, 3] and data.face "
                             "[3, F]")
        check_mesh_data(mesh)
        required = self.info.get("connectivity")
        if required is not None:
            found = connectivity_signature(mesh.face, mesh.pos.size(0))
            if found != required:
                raise ValueError(
                    f"this network was trained on one triangulation ({self.info.get('trained_on')}) "
                    f"and is valid only on meshes with it, in any vertex order: "
                    f"{required['vertices']} vertices, {required['faces']} faces, valences "
                    f"{required['valence_counts']}; this mesh has {found['vertices']} vertices, "
                    f"{found['faces']} faces, valences {found['valence_counts']}. For meshes of "
                    f"any connectivity use torch_acs.pretrained.faust_correspondence()")
        pos = mesh.pos.detach().cpu()
        if pos.dtype == torch.bfloat16:
            raise TypeError("pos is bfloat16: its 8 significant bits round a body's coordinates "
                            "to about 4 mm and merge neighbouring vertices; pass float32 or "
                            "float64 positions")
        notes = []
        if pos.dtype == torch.float16:
            notes.append("pos is float16: its 11 significant bits round a body's coordinates "
                         "to about 1 mm, which collapses small faces and tears the surface "
                         "(the map is then worse); pass float32 or float64 positions")
        pos_np = pos.numpy()
        offset = far_offset(pos_np)
        if offset is not None:  # far from the origin: centre in float64 first
            pos_np = pos_np.astype(np.float64) - offset
        canon = canonical_mesh(pos_np, mesh.face.detach().cpu().numpy().T,
                               weld_tolerance=self.weld_tolerance)
        coarse = COARSE_FRACTION * (self.config.remesh or 0)
        if len(canon.pos) < coarse:
            notes.append(f"the mesh has only {len(canon.pos)} vertices: below about "
                         f"{coarse:.0f} ({COARSE_FRACTION:g} of the {self.config.remesh} vertices the "
                         f"network's input is remeshed to) the remesh cannot restore the detail "
                         f"the network reads, and the map is less reliable")
        if len(canon.isolated):
            notes.append(f"{describe_indices(canon.isolated, 'vertices')} of the mesh are in no "
                         f"(non-degenerate) face: each gets the map of its closest surface point")
        if canon.dropped:
            notes.append(f"{canon.dropped} faces of the mesh were left out (zero area, repeated, "
                         f"or collapsed where seam vertices were welded)")
        if canon.reoriented:
            notes.append(f"{canon.reoriented} faces of the mesh were wound against their "
                         f"neighbours and were reversed")
        if warn:
            notes += self._repaired(canon.pos, canon.face)[2]
        for note in notes if warn else ():
            warnings.warn(note, MeshWarning, stacklevel=caller_stacklevel())
        return canon

    def _canonical_shape(self, mesh: MeshLike, warn: bool = True):
        """``(shape, index)``: the canonical mesh of ``mesh`` as a ``Data`` (``pos`` in
        the dtype given, exact: its positions are the input's, boundary vertices
        welded within ``weld_tolerance`` aside; for a mesh far from
        the origin, centred and in float64, see :func:`far_offset`) and the
        canonical vertex of each input vertex."""
        shape = mesh if isinstance(mesh, Data) else _read(mesh)
        canon = self._canonical(shape, warn)
        dtype = shape.pos.dtype if shape.pos.dtype.is_floating_point else torch.float64
        if isinstance(shape.pos, torch.Tensor) and far_offset(shape.pos.detach().cpu().numpy()) \
                is not None:
            dtype = torch.float64  # centred in float64: keep what the centring gained
        return (Data(pos=torch.from_numpy(canon.pos).to(dtype),
                     face=torch.from_numpy(canon.face.T.copy())),
                torch.from_numpy(canon.index))

    def scores(self, mesh: MeshLike, remeshes: int = 1) -> Tensor:
        """Class scores ``[N, num_classes]`` on the vertices of ``mesh`` as given
        (``remeshes``: as for :meth:`predict`; above 1 the scores are the log of
        the mean class probabilities)."""
        return self._scores(mesh, warn=True, remeshes=remeshes)

    @torch.no_grad()
    def _scores(self, mesh: MeshLike, warn: bool, is_canonical: bool = False,
                remeshes: int = 1) -> Tensor:
        """:meth:`scores`; ``is_canonical``: ``mesh`` is a canonical mesh (of
        :meth:`_canonical_shape`), which :meth:`prepare` need not compute again."""
        from torch_acs.experiment.training import autocast
        from torch_acs.transforms.remesh import to_original_vertices

        self._check_remeshes(remeshes)
        if remeshes > 1 and not is_canonical:  # one canonical mesh for all the remeshes
            shape, index = self._canonical_shape(mesh, warn)
            return self._scores(shape, False, True, remeshes)[index]
        device = next(self.net.parameters()).device
        self.net.eval()
        total = None
        for variant in range(remeshes):
            data = self.prepare(mesh, _warn=warn, _is_canonical=is_canonical, _variant=variant)
            with autocast(self.config.precision, device):
                out = self.net(data.to(device))
            out = out.float()
            if getattr(data, "orig_index", None) is not None:
                out = to_original_vertices(out, data.orig_index, data.orig_bary)
            out = out.cpu()[data.vertex_map.cpu()]
            if remeshes == 1:
                return out
            total = out.softmax(dim=1) if total is None else total + out.softmax(dim=1)
        return (total / remeshes).log()

    def _check_remeshes(self, remeshes: int) -> None:
        if not isinstance(remeshes, int) or isinstance(remeshes, bool) or remeshes < 1:
            raise ValueError(f"remeshes must be a positive int, got {remeshes!r}")
        if remeshes > 1 and not (self.config.remesh and self.config.remesh_jitter > 0):
            raise ValueError("remeshes > 1 needs a model that remeshes its input with a "
                             "jittered edge length (config remesh and remesh_jitter > 0); this "
                             f"one has remesh={self.config.remesh}, "
                             f"remesh_jitter={self.config.remesh_jitter}")

    def predict(self, mesh: MeshLike, refine: Optional[str] = None,
                reference: Optional[MeshLike] = None,
                orient: Union[bool, str] = False, remeshes: int = 1) -> Tensor:
        """The corresponding reference vertex (0-based) of every vertex of
        ``mesh`` (a ``Data`` or a mesh file, as for :meth:`prepare`):
        LongTensor ``[N]``.

        ``orient=True`` first turns the mesh about the vertical axis to face
        like the reference (:meth:`oriented`: four first passes, the mesh
        turned by 0, 90, 180 and 270 degrees; for each, the turn that best
        aligns its torso with the reference's, :func:`yaw_to_reference` on
        :func:`torso_mask`; the start whose aligned torso fits best,
        :func:`torso_residual`, wins), then runs the network on the mesh so
        turned (the answer still indexes the vertices as given): five passes
        in all. The network's input includes coordinates and it was trained on
        bodies that mostly face one way; this makes the map independent of
        which way the mesh faces. On meshes that already face like FAUST's it
        changes little, and combined with ZoomOut it was worse on sideways
        poses (see the README's facing-direction table). It needs the
        reference like ``refine`` does, in the FAUST frame (+y up).

        ``orient="auto"`` computes the network's maps of the mesh as given and
        of the mesh so turned, keeps the one that tears fewer edges
        (:func:`torch_acs.metrics.tear_fraction` on the reference; the map as
        given on a tie; no ground truth involved) and refines that one if
        ``refine`` is set: six passes. The choice is made on the network's maps
        because refined maps are smooth by construction, and a smooth map can
        still be a mirror image of the right one.

        ``orient="upright"`` also finds which way is up: the network maps the
        mesh under each of the 24 rotations that take one of its axis
        directions to +y and then turn it about +y by a multiple of 90 degrees
        (:data:`UP_TURNS`), the map whose torso fits the reference's best
        (:func:`torso_fit`, a rotation fitted by least squares) wins, and the
        network runs on the mesh turned by that rotation and the fitted one
        (:meth:`_upright`): 25 passes. For meshes whose up axis is unknown
        (+z up from many scanners, upside down). Without it, a map whose torso
        fits worse than :data:`UPRIGHT_RESIDUAL`, or fits only turned by more
        than :data:`TURNED_DEGREES`, is warned about (such a mesh is not +y up,
        or faces another way; the check needs the reference).

        ``refine="zoomout"`` refines the network's map by ZoomOut
        (:func:`torch_acs.refine.zoomout`, unit-area Laplace–Beltrami bases,
        ``k`` = 20 → 80 in steps of 5): smoother, fewer far-off vertices,
        fewer exact hits (see the README's remeshing table).
        ``refine="symmetric-zoomout"`` (:func:`torch_acs.refine.symmetric_zoomout`)
        also undoes parts that the network or ZoomOut mirrored left for right
        (swapped legs of sideways poses, a whole mirror image), through the
        reference's left–right symmetry (:func:`torch_acs.refine.reflective_symmetry`,
        computed once per reference); the better of the two for bodies. Both are
        bounded by their 80-function basis (about 0.019 mean error on FAUST_r):
        they improve maps worse than that and make better ones worse (the
        shipped network's FAUST_r maps: 0.0152 alone, 0.0188 refined; README).
        Both need the
        reference mesh, ``reference`` (a ``Data`` or a mesh file; default: the
        FAUST template ``tr_reg_000`` read from ``$TORCH_ACS_FAUST``, which
        cannot ship with the package).

        ``remeshes=R`` (``R > 1``) averages the network's class probabilities
        over ``R`` remeshes of the mesh: the deterministic one and ``R - 1``
        with the jittered edge length of the model's training (seeded, so the
        answer is reproducible). The remeshes see different triangulations of
        one surface, and their errors partly cancel; it costs ``R`` network
        passes (with ``orient``, ``R`` for the final map(s); the turn is
        estimated with one remesh each). Measured in the README's
        test-time-remeshing rows.
        """
        self._check_refine(refine)
        self._check_orient(orient)
        self._check_remeshes(remeshes)
        # Every step (the turn, the choice of "auto", the refinement) works on the
        # canonical mesh (seams welded, winding coherent and outward), and the map is
        # handed back to the vertices as given at the end.
        # (A turned copy is canonicalised again: the turn changes the order of its
        # positions, and the measured figures come from that path.)
        shape, index = self._canonical_shape(mesh)
        shape, scores = self._oriented_scores(shape, orient, remeshes, reference)
        pred = scores.argmax(dim=1)
        if orient != "upright":
            self._warn_if_posed_unlike_training(shape, pred, reference)
        if refine is None:
            return pred[index]
        from torch_acs.refine import laplacian_basis, refine_point_map

        start_map = pred.numpy().copy()
        keep, pos, face = self._refinable(shape)
        _, ref = self._reference(reference)
        basis = laplacian_basis(pos, face, ZOOMOUT_K[1], unit_area=True)
        out = refine_point_map(refine, start_map[keep], (pos, face, basis),
                               (ref.pos, ref.face, self._reference_basis(reference)),
                               lambda: self._reference_symmetry(reference), *ZOOMOUT_K)
        start_map[keep] = out
        return torch.from_numpy(start_map)[index]

    def _check_refine(self, refine) -> None:
        from torch_acs.refine import check_refinement

        check_refinement(refine)

    def _check_orient(self, orient) -> None:
        if orient not in (False, True, "auto", "upright"):
            raise ValueError(f"orient must be False, True, 'auto' or 'upright', got {orient!r}")

    def _oriented_scores(self, shape: Data, orient: Union[bool, str], remeshes: int,
                         reference: Optional[MeshLike]):
        """``(shape', scores [N, num_classes])`` of :meth:`predict`'s ``orient``
        for a canonical ``shape``: ``shape'`` is ``shape`` or its turned copy
        (same vertices), the scores the network's on it."""
        if orient == "auto":
            _, ref = self._reference(reference)
            candidates = (shape, self._oriented(shape, reference))
            scores = [self._scores(c, warn=False, is_canonical=c is shape, remeshes=remeshes)
                      for c in candidates]
            chosen = int(turned_is_less_torn(shape, ref.pos,
                                             *(s.argmax(dim=1) for s in scores)))
            return candidates[chosen], scores[chosen]
        if orient == "upright":
            shape = self._upright(shape, reference)
        elif orient:
            shape = self._oriented(shape, reference)
        return shape, self._scores(shape, warn=False, is_canonical=not orient,
                                   remeshes=remeshes)

    def _refinable(self, shape: Data):
        """``(keep [N] bool, pos [N', 3], face [F', 3])``: the vertices of a
        canonical ``shape`` that a spectral refinement moves (those in a face of
        the network's input; vertices in no face, and those of small pieces left
        out, have no basis entries and keep the network's map) and that part as
        a mesh of its own, with the network input's repair: spikes moved (the
        positions are those of the network's input), holes up to
        ``max_hole_perimeter`` closed by ear clipping. The caps add no vertex (a
        hole that only a fan with a new centre would close stays open): the map
        stays on the vertices of ``shape``, while the basis is that of the
        closed surface, as the other mesh's. Open, the rims make the spectrum of each
        scan its own (README: ZoomOut between 4-view scans of consecutive
        FAUST_r test shapes 0.0263 mean error with open rims, 0.0198 capped,
        the class map 0.0224)."""
        pos = shape.pos.double().numpy()
        repaired_pos, face_c, _ = self._repaired(pos, shape.face.numpy().T, method="ears")
        pos = repaired_pos[:len(pos)]  # the spikes moved; hole caps add no vertex
        face_c = face_c[(face_c < len(pos)).all(axis=1)]  # no cap around a new centre
        keep = np.zeros(shape.num_nodes, dtype=bool)
        keep[face_c.ravel()] = True
        compact = np.cumsum(keep) - 1
        return keep, pos[keep], compact[face_c]

    def match(self, source: MeshLike, target: MeshLike, refine: Optional[str] = "zoomout",
              orient: Union[bool, str] = False, remeshes: int = 1,
              reference: Optional[MeshLike] = None) -> Tensor:
        """For every vertex of ``source``, the corresponding vertex of ``target``
        (0-based, ``target``'s numbering as given): LongTensor ``[N_source]``.
        Both are meshes as for :meth:`predict` (a ``Data`` or a file); see
        :func:`torch_acs.pretrained.matching.match_meshes` for the method
        (through the network's reference classes, then ZoomOut between the two
        meshes themselves) and the README for its measured accuracy. ``orient``
        and ``remeshes`` apply to both meshes as in :meth:`predict`;
        ``refine``: ``"zoomout"`` (default), ``"symmetric-zoomout"`` (with the
        target's own left–right symmetry) or ``None``. Needs no reference mesh
        unless ``orient`` is set."""
        from .matching import match_meshes

        return match_meshes(self, source, target, refine, orient, remeshes, reference)

    def oriented(self, mesh: MeshLike, reference: Optional[MeshLike] = None) -> Data:
        """A copy of ``mesh`` turned about the vertical axis so that its torso faces
        like the reference's (the first passes of ``predict(orient=True)``), with
        the turn (radians) in its ``yaw``; the mesh itself (``yaw = 0``) when no
        start maps at least 10 vertices to the torso. The turn is found on the
        canonical mesh (:meth:`prepare`), so seam copies of a vertex count once.
        A path is read as in :meth:`prepare` (``pos`` float64)."""
        shape = mesh if isinstance(mesh, Data) else _read(mesh)
        yaw = self._oriented(self._canonical_shape(shape)[0], reference).yaw
        pos = shape.pos.detach().cpu()
        if not pos.dtype.is_floating_point:
            pos = pos.double()
        out = Data(pos=rotate_about_y(pos, yaw) if yaw else shape.pos, face=shape.face)
        out.yaw = yaw
        return out

    def _oriented(self, shape: Data, reference: Optional[MeshLike]) -> Data:
        """:meth:`oriented` for a canonical ``shape``."""
        import math

        _, ref = self._reference(reference)
        mask = torso_mask(ref.pos)
        pos = shape.pos.detach().cpu()
        best = None
        for start in (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi):
            turned = rotate_about_y(pos, start)
            pred = self._scores(Data(pos=turned, face=shape.face), warn=False).argmax(dim=1)
            if int(mask[pred].sum()) < 10:
                continue
            angle = yaw_to_reference(turned, ref.pos, pred, mask)
            residual = torso_residual(turned, ref.pos, pred, mask, angle)
            if best is None or residual < best[0]:
                best = (residual, start + angle)
        if best is None:
            out = Data(pos=shape.pos, face=shape.face)
            out.yaw = 0.0
            return out
        yaw = math.remainder(best[1], 2 * math.pi)
        out = Data(pos=rotate_about_y(pos, yaw), face=shape.face)
        out.yaw = yaw
        return out

    def _upright(self, shape: Data, reference: Optional[MeshLike]) -> Data:
        """``predict(orient="upright")``'s turn of a canonical ``shape``: the
        network's map of the shape under each of the 24 rotations that take an
        axis direction to +y (:data:`UP_TURNS`) and then turn about +y by 0, 90,
        180 or 270 degrees; the map whose torso fits the reference's best
        (:func:`torso_fit`) wins, and the shape is turned by that rotation
        followed by the fit's own. The rotation (``R @ p`` about the centroid,
        float64 ``[3, 3]``) is in the result's ``rotation``; the shape itself
        when no map puts 10 vertices on the torso."""
        import math

        _, ref = self._reference(reference)
        mask = torso_mask(ref.pos)
        pos = shape.pos.detach().cpu()
        best = None
        for turn in UP_TURNS.values():
            for start in (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi):
                start_rotation = about_y(start) @ torch.tensor(turn, dtype=torch.float64)
                turned = turned_about_centroid(pos, start_rotation)
                pred = self._scores(Data(pos=turned, face=shape.face), warn=False).argmax(dim=1)
                if int(mask[pred].sum()) < 10:
                    continue
                residual, fitted = torso_fit(turned, ref.pos, pred, mask)
                if best is None or residual < best[0]:
                    best = (residual, fitted @ start_rotation)
        rotation = torch.eye(3, dtype=torch.float64) if best is None else best[1]
        out = Data(pos=turned_about_centroid(pos, rotation), face=shape.face)
        out.rotation = rotation
        return out

    def _warn_if_posed_unlike_training(self, shape: Data, pred: Tensor,
                                       reference: Optional[MeshLike]) -> None:
        """A :class:`~torch_acs.geometry.MeshWarning` when the torso of the map
        ``pred`` of ``shape`` fits the reference's worse than
        :data:`UPRIGHT_RESIDUAL` (:func:`torso_fit`): a body that is not +y up
        or faces another way than the training shapes is mapped at about chance;
        or, fitting well enough, only with ``shape`` turned by more than
        :data:`TURNED_DEGREES`: the body faces another way than the reference,
        and the network, trained on bodies that mostly face like it, maps it
        worse (often with a residual under the first limit). Skipped when the
        reference cannot be read (the default one is the FAUST template of
        ``$TORCH_ACS_FAUST``) or is not in the FAUST frame (fewer than
        :data:`MIN_TORSO` vertices in :func:`torso_mask`)."""
        import warnings

        from torch_acs.geometry import MeshWarning

        try:
            _, ref = self._reference(reference)
        except (OSError, ValueError):
            return
        mask = torso_mask(ref.pos)
        if int(mask.sum()) < MIN_TORSO:
            return
        if int(mask[pred].sum()) < 10:
            residual, turn = float("inf"), 0.0
        else:
            residual, rotation = torso_fit(shape.pos.detach().cpu(), ref.pos, pred, mask)
            turn = rotation_degrees(rotation)
        if residual > UPRIGHT_RESIDUAL:
            warnings.warn(
                f"the map's torso fits the reference's torso badly (residual "
                f"{residual:.2f} > {UPRIGHT_RESIDUAL:g}, torso_fit): the body is probably not "
                f"+y up, or faces another way than the training shapes, and is then mapped "
                f"at about chance level; predict(mesh, orient='upright') searches 24 "
                f"rotations, orient=True turns about +y only", MeshWarning,
                stacklevel=caller_stacklevel())
        elif turn > TURNED_DEGREES:
            warnings.warn(
                f"the map's torso fits the reference's torso only with the mesh turned by "
                f"{turn:.0f} degrees (> {TURNED_DEGREES:g}, torso_fit): the body faces another "
                f"way than the reference, and the network maps such bodies worse; if the "
                f"mesh was turned (rather than the body posed so), predict(mesh, orient=True) "
                f"turns it about +y to face the reference first, orient='upright' also finds "
                f"the up axis", MeshWarning, stacklevel=caller_stacklevel())

    def _reference(self, reference: Optional[MeshLike]):
        """``(key, Data)`` of the reference mesh; the default FAUST template is read
        once per model (keyed by its location), a file once while its path, size
        and modification time stay the same; all but the default are keyed by
        their content."""
        if reference is None:
            from torch_acs.datasets.faust import default_faust_root, load_faust_mesh

            key = f"faust-template:{default_faust_root()}"
            cached = getattr(self, "_ref_mesh", None)
            if cached is None or cached[0] != key:
                self._ref_mesh = (key, load_faust_mesh(0))
            reference = self._ref_mesh[1]
        else:
            if not isinstance(reference, Data):
                stat = os.stat(reference)
                file_key = (os.path.abspath(reference), stat.st_size, stat.st_mtime_ns)
                cached = getattr(self, "_ref_file", None)
                if cached is None or cached[0] != file_key:
                    self._ref_file = (file_key, _read(reference))
                reference = self._ref_file[1]
            key = fingerprint((reference.pos, reference.face))
        if reference.num_nodes != self.num_classes:
            raise ValueError(f"the reference has {reference.num_nodes} vertices, the network "
                             f"predicts {self.num_classes} classes")
        return key, reference

    def _reference_basis(self, reference: Optional[MeshLike]):
        from torch_acs.refine import laplacian_basis

        key, reference = self._reference(reference)
        cached = getattr(self, "_ref_basis", None)
        if cached is not None and cached[0] == key:
            return cached[1]
        basis = laplacian_basis(reference.pos, reference.face, ZOOMOUT_K[1], unit_area=True)
        self._ref_basis = (key, basis)
        return basis

    def _reference_symmetry(self, reference: Optional[MeshLike]):
        from torch_acs.refine import reflective_symmetry

        key, reference = self._reference(reference)
        cached = getattr(self, "_ref_symmetry", None)
        if cached is not None and cached[0] == key:
            return cached[1]
        symmetry = reflective_symmetry(reference.pos, reference.face, k=ZOOMOUT_K[1])
        self._ref_symmetry = (key, symmetry)
        return symmetry

    def forward(self, mesh: MeshLike) -> Tensor:
        return self.predict(mesh)

    def extra_repr(self) -> str:
        keys = ("trained_on", "epochs", "faust_r_test")
        shown = [f"{k}={self.info[k]!r}" for k in keys if k in self.info]
        return ", ".join(shown + [f"max_hole_perimeter={self.max_hole_perimeter!r}",
                                  f"min_piece_area={self.min_piece_area!r}",
                                  f"hole_filling={self.hole_filling!r}",
                                  f"weld_tolerance={self.weld_tolerance!r}",
                                  f"max_spike_score={self.max_spike_score!r}",
                                  f"smoothing={self.smoothing!r}"])


def export_weights(path: Union[str, os.PathLike], net: torch.nn.Module, config: Dict[str, Any],
                   info: Dict[str, Any]) -> None:
    """Write ``net``'s weights (float32), its configuration and ``info`` to ``path``."""
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    atomic_save({"format": WEIGHTS_FORMAT, "config": dict(config), "info": dict(info),
                 "state_dict": state}, Path(path))


def read_weights_file(path: Union[str, os.PathLike], map_location: str = "cpu") -> Dict[str, Any]:
    """The stored dict (``config``, ``info``, ``state_dict``) of a file written by
    :func:`export_weights`; :class:`ValueError` for any other file."""
    stored = torch.load(path, map_location=map_location, weights_only=True)
    if not isinstance(stored, dict) or stored.get("format") != WEIGHTS_FORMAT:
        raise ValueError(f"{path} is not a {WEIGHTS_FORMAT} file")
    return stored


def load_weights(path: Union[str, os.PathLike], map_location: str = "cpu") -> CorrespondenceModel:
    """A :class:`CorrespondenceModel` from a file written by :func:`export_weights`."""
    from torch_acs.experiment import RunConfig, build_run_model

    stored = read_weights_file(path, map_location)
    cfg = RunConfig.from_dict(stored["config"])
    num_classes = int(stored["info"]["num_classes"])
    net = build_run_model(cfg, num_classes)
    net.load_state_dict(stored["state_dict"])
    # a network trained on simulated scans runs with the hole repair of its training
    limit = cfg.hole_limit() if cfg.scan_view_counts() else float("inf")
    return CorrespondenceModel(net, stored["config"], stored["info"], max_hole_perimeter=limit)


def faust_correspondence(map_location: str = "cpu") -> CorrespondenceModel:
    """ACSCNN trained on the 80 FAUST training registrations to map any human
    body mesh to the FAUST template (the 6,890 vertices of ``tr_reg_000``).

    ``model.predict(mesh)`` takes a :class:`~torch_geometric.data.Data` with
    ``pos`` and ``face`` or a mesh file (.off, .obj, .ply, .stl), of any resolution,
    connectivity, vertex order, scale and position, in the FAUST axes (y up,
    facing +z as the FAUST scans), and returns a LongTensor ``[N]``: for every
    vertex, the 0-based index of the corresponding template vertex.  It
    remeshes the input isotropically, computes the operators and input
    features the network was trained with, and carries the class scores back
    to the input's own vertices.  How it was trained and its measured accuracy
    on meshes it never saw: ``model.info`` and the README ("Meshes of other
    resolution and connectivity").
    """
    return _bundled("faust_correspondence.pt", map_location)


def faust_acscnn_paper(map_location: str = "cpu") -> CorrespondenceModel:
    """The paper's FAUST model: the released ACSCNN architecture (6 ACSChebConv
    layers, K = 16, H = 8 angles, width 64, head 256) trained with the paper's
    constant input on the 80 FAUST training registrations, 30 epochs (Adam
    1e-3, x0.1 from epoch 26: a schedule that fits 2.5 hours on two CPU
    cores).  For scoring on the FAUST registrations and for fine-tuning
    (``model.net``, or ``python -m benchmarks train --init-weights`` with
    ``WEIGHTS_DIR / "faust_acscnn_paper.pt"``).

    With a constant input the network sees the operators only, and those of a
    degree-normalised ALBO encode the triangulation: the model is valid on
    meshes with the FAUST registrations' triangulation (any vertex order, any
    pose) and nowhere else; :meth:`~CorrespondenceModel.predict` raises
    :class:`ValueError` for a mesh of other connectivity (use
    :func:`faust_correspondence` there).  Its measured accuracy on the 20 FAUST
    test registrations: ``model.info["test_accuracy"]`` and the README ("The
    full ACSCNN").
    """
    return _bundled("faust_acscnn_paper.pt", map_location)


def _bundled(name: str, map_location: str) -> CorrespondenceModel:
    path = WEIGHTS_DIR / name
    if not path.exists():
        raise FileNotFoundError(f"the bundled weights are missing ({path}); reinstall torch_acs")
    return load_weights(path, map_location)
