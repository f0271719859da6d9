"""torch_acs.pretrained.faust_acscnn_paper: the shipped paper-setting FAUST model
reproduces the committed test predictions of its run, follows a reordering of
the vertices, and refuses meshes of another triangulation."""
import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from conftest import REPO, requires_faust
from torch_acs.pretrained import faust_acscnn_paper

PREDICTIONS = REPO / "results" / "faust" / "acscnn_paper_s0_predictions.npz"

pytestmark = requires_faust


@pytest.fixture(scope="module")
def model():
    return faust_acscnn_paper()


@pytest.fixture(scope="module")
def committed():
    stored = np.load(PREDICTIONS)
    return {str(n): (p, t) for n, p, t in zip(stored["names"], stored["pred"], stored["target"])}


def test_reproduces_the_committed_predictions(model, committed):
    """All 20 test registrations: the loader's predict (its own pre-transform from
    the mesh file's data) gives the predictions the training run saved."""
    from torch_acs.datasets.faust import load_faust_mesh

    assert sorted(committed) == [f"tr_reg_{i:03d}" for i in range(80, 100)]
    same = hits = total = 0
    for i in range(80, 100):
        saved, target = committed[f"tr_reg_{i:03d}"]
        pred = model.predict(load_faust_mesh(i)).numpy()
        same += int((pred == saved).sum())
        hits += int((pred == target).sum())
        total += len(pred)
    # Bit-identical on the machine that trained it; the margin allows summation-order
    # round-off of another BLAS or thread count to flip a near-tie here and there.
    assert same / total > 0.9995, same / total
    recorded = model.info["test_accuracy"]["r=0"]
    assert hits / total == pytest.approx(recorded, abs=2e-4), (hits / total, recorded)
    assert recorded > 0.985


def test_any_vertex_order(model):
    from torch_acs.datasets.faust import load_faust_mesh

    mesh = load_faust_mesh(91)
    pred = model.predict(mesh)
    perm = torch.randperm(mesh.num_nodes, generator=torch.Generator().manual_seed(1))
    shuffled = Data(pos=mesh.pos[perm], face=torch.argsort(perm)[mesh.face])
    assert (model.predict(shuffled) == pred[perm]).float().mean() > 0.999


def test_refuses_another_triangulation(model):
    """A registration decimated to 5000 vertices: a clear error, not a wrong map."""
    from benchmarks.resolution import remeshed_shape
    from torch_acs.datasets.faust import load_faust_mesh

    reg = load_faust_mesh(85)
    mesh, _ = remeshed_shape(reg.pos.double().numpy(), reg.face.numpy().T, 5000, seed=0)
    with pytest.raises(ValueError, match="faust_correspondence"):
        model.predict(mesh)
    assert model.info["connectivity"]["vertices"] == 6890
    assert model.info["connectivity"]["faces"] == 13776


def test_no_test_time_remeshes_without_a_remeshing_model(model):
    from torch_acs.datasets.faust import load_faust_mesh

    with pytest.raises(ValueError, match="remeshes > 1 needs a model that remeshes"):
        model.predict(load_faust_mesh(85), remeshes=2)
