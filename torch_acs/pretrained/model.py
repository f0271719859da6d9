"""A trained correspondence network bundled with the pre-processing it was
trained with, so that it runs on any triangle mesh."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, Optional, Union

import torch
from torch import Tensor
from torch_geometric.data import Data

from torch_acs.utils.files import atomic_save

__all__ = ["CorrespondenceModel", "faust_correspondence", "load_weights", "export_weights",
           "WEIGHTS_FORMAT"]

WEIGHTS_FORMAT = "torch_acs-pretrained/1"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

MeshLike = Union[Data, str, os.PathLike]
#: ZoomOut's spectral sizes in :meth:`CorrespondenceModel.predict`: start, end, step.
ZOOMOUT_K = (20, 80, 5)


def _read(path: MeshLike) -> Data:
    from torch_acs.io import read_mesh

    return read_mesh(path)


class CorrespondenceModel(torch.nn.Module):
    """A network and its run configuration: :meth:`predict` applies the
    configuration's pre-transform (remesh, operators, input features) to a
    mesh, runs the network and returns, for every vertex of the mesh as given,
    the reference vertex it corresponds to.

    Args:
        net (torch.nn.Module): The trained network (``forward(data) -> [N, C]``).
        config (dict): Its :class:`~torch_acs.experiment.RunConfig` as a dict.
        info (dict, optional): Provenance and measured accuracy (shown by ``repr``).
    """

    def __init__(self, net: torch.nn.Module, config: Dict[str, Any],
                 info: Optional[Dict[str, Any]] = None):
        super().__init__()
        from torch_acs.experiment import RunConfig
        from torch_acs.experiment.data import pre_transform_for

        self.net = net.eval()
        self.config = RunConfig.from_dict(config)
        self.info = dict(info or {})
        self.pre_transform = pre_transform_for(self.config, "test")

    @property
    def num_classes(self) -> int:
        """Number of reference vertices the network predicts."""
        return int(self.info["num_classes"])

    def prepare(self, mesh: MeshLike) -> Data:
        """The network's input for ``mesh`` (a ``Data`` with ``pos [N, 3]`` and
        ``face [3, F]``, or a path to a mesh file read by
        :func:`torch_acs.io.read_mesh`)."""
        from torch_acs.experiment import with_input

        if not isinstance(mesh, Data):
            from torch_acs.io import read_mesh
            mesh = read_mesh(mesh)
        if getattr(mesh, "pos", None) is None or getattr(mesh, "face", None) is None:
            raise ValueError("predict needs a triangle mesh: data.pos [N, 3] and data.face "
                             "[3, F]")
        data = Data(pos=mesh.pos.detach().to(torch.float32).cpu(), face=mesh.face.detach().cpu())
        data = self.pre_transform(data)
        return with_input(data, self.config.input)

    @torch.no_grad()
    def scores(self, mesh: MeshLike) -> Tensor:
        """Class scores ``[N, num_classes]`` on the vertices of ``mesh`` as given."""
        from torch_acs.transforms.remesh import to_original_vertices

        data = self.prepare(mesh)
        device = next(self.net.parameters()).device
        self.net.eval()
        from torch_acs.experiment.training import autocast

        with autocast(self.config.precision, device):
            out = self.net(data.to(device))
        out = out.float()
        if getattr(data, "orig_index", None) is not None:
            out = to_original_vertices(out, data.orig_index, data.orig_bary)
        return out.cpu()

    def predict(self, mesh: MeshLike, refine: Optional[str] = None,
                reference: Optional[MeshLike] = None) -> Tensor:
        """The corresponding reference vertex (0-based) of every vertex of
        ``mesh``: LongTensor ``[N]``.

        ``refine="zoomout"`` refines the network's map by ZoomOut
        (:func:`torch_acs.refine.zoomout`, unit-area Laplace–Beltrami bases,
        ``k`` = 20 → 80 in steps of 5): smoother, fewer far-off vertices,
        fewer exact hits (see the README's remeshing table).  It needs the
        reference mesh, ``reference`` (a ``Data`` or a mesh file; default: the
        FAUST template ``tr_reg_000`` read from ``$TORCH_ACS_FAUST``, which
        cannot ship with the package).
        """
        if refine is None:
            return self.scores(mesh).argmax(dim=1)
        if refine != "zoomout":
            raise ValueError(f"refine must be None or 'zoomout', got {refine!r}")
        from torch_acs.refine import laplacian_basis, zoomout

        ref_basis = self._reference_basis(reference)
        shape = mesh if isinstance(mesh, Data) else _read(mesh)
        pred = self.scores(shape).argmax(dim=1)
        basis = laplacian_basis(shape.pos.detach().cpu(), shape.face.detach().cpu(),
                                ZOOMOUT_K[1], unit_area=True)
        start, end, step = ZOOMOUT_K
        return torch.from_numpy(zoomout(pred.numpy(), basis, ref_basis, start, end, step))

    def _reference_basis(self, reference: Optional[MeshLike]):
        from torch_acs.refine import laplacian_basis

        cached = getattr(self, "_ref_basis", None)
        if reference is None:  # the FAUST template: keyed by its location, read once
            from torch_acs.datasets.faust import default_faust_root, load_faust_mesh

            key = f"faust-template:{default_faust_root()}"
            if cached is not None and cached[0] == key:
                return cached[1]
            reference = load_faust_mesh(0)
        else:
            import hashlib

            if not isinstance(reference, Data):
                reference = _read(reference)
            key = hashlib.sha1(reference.pos.detach().cpu().numpy().tobytes()
                               + reference.face.detach().cpu().numpy().tobytes()).hexdigest()
            if cached is not None and cached[0] == key:
                return cached[1]
        if reference.num_nodes != self.num_classes:
            raise ValueError(f"the reference has {reference.num_nodes} vertices, the network "
                             f"predicts {self.num_classes} classes")
        basis = laplacian_basis(reference.pos, reference.face, ZOOMOUT_K[1], unit_area=True)
        self._ref_basis = (key, basis)
        return basis

    def forward(self, mesh: MeshLike) -> Tensor:
        return self.predict(mesh)

    def extra_repr(self) -> str:
        keys = ("trained_on", "epochs", "faust_r_test")
        return ", ".join(f"{k}={self.info[k]!r}" for k in keys if k in self.info)


def export_weights(path: Union[str, os.PathLike], net: torch.nn.Module, config: Dict[str, Any],
                   info: Dict[str, Any]) -> None:
    """Write ``net``'s weights (float32), its configuration and ``info`` to ``path``."""
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    atomic_save({"format": WEIGHTS_FORMAT, "config": dict(config), "info": dict(info),
                 "state_dict": state}, Path(path))


def load_weights(path: Union[str, os.PathLike], map_location: str = "cpu") -> CorrespondenceModel:
    """A :class:`CorrespondenceModel` from a file written by :func:`export_weights`."""
    from torch_acs.experiment import RunConfig, build_run_model

    stored = torch.load(path, map_location=map_location, weights_only=True)
    if not isinstance(stored, dict) or stored.get("format") != WEIGHTS_FORMAT:
        raise ValueError(f"{path} is not a {WEIGHTS_FORMAT} file")
    cfg = RunConfig.from_dict(stored["config"])
    num_classes = int(stored["info"]["num_classes"])
    net = build_run_model(cfg, num_classes)
    net.load_state_dict(stored["state_dict"])
    return CorrespondenceModel(net, stored["config"], stored["info"])


def faust_correspondence(map_location: str = "cpu") -> CorrespondenceModel:
    """ACSCNN trained on the 80 FAUST training registrations to map any human
    body mesh to the FAUST template (the 6,890 vertices of ``tr_reg_000``).

    ``model.predict(mesh)`` takes a :class:`~torch_geometric.data.Data` with
    ``pos`` and ``face`` or a mesh file (.off, .obj, .ply), of any resolution,
    connectivity, vertex order, scale and position, in the FAUST axes (y up,
    facing +z as the FAUST scans), and returns a LongTensor ``[N]``: for every
    vertex, the 0-based index of the corresponding template vertex.  It
    remeshes the input isotropically, computes the operators and input
    features the network was trained with, and carries the class scores back
    to the input's own vertices.  How it was trained and its measured accuracy
    on meshes it never saw: ``model.info`` and the README ("Meshes of other
    resolution and connectivity").
    """
    path = WEIGHTS_DIR / "faust_correspondence.pt"
    if not path.exists():
        raise FileNotFoundError(f"the bundled weights are missing ({path}); reinstall torch_acs")
    return load_weights(path, map_location)
