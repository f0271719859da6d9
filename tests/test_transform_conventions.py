"""ALBOTransform follows PyG's transform conventions and is never silently wrong."""
import numpy as np
import pytest
import torch
from torch_geometric.data import Batch, Data
from torch_geometric.loader import DataLoader

from torch_acs import ALBOTransform
from torch_acs.geometry import primitives

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def mesh(subdivisions=1, scale=(1.0, 0.8, 1.3), dtype=torch.float32):
    pos, face = primitives.icosphere(subdivisions)
    pos = pos * np.asarray(scale) * (1 + 0.1 * np.sin(3 * pos[:, :1]))
    return Data(pos=torch.tensor(pos, dtype=dtype), face=torch.tensor(face.T.copy()))


def transform():
    return ALBOTransform(num_angles=4, curvature_smoothing=2)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_outputs_follow_pos_dtype_and_device(dtype, device):
    data = mesh(dtype=dtype).to(device)
    out = transform()(data)
    assert out.albo_weight.dtype == dtype and out.albo_weight.device == data.pos.device
    assert out.albo_index.dtype == torch.long and out.albo_index.device == data.pos.device
    same_pos = mesh(dtype=dtype)
    ref = transform()(Data(pos=same_pos.pos.double(), face=same_pos.face))
    assert torch.equal(out.albo_index.cpu(), ref.albo_index)
    # float64 pos keeps every bit of the float64 computation; float32 is its rounding
    torch.testing.assert_close(out.albo_weight.cpu(), ref.albo_weight.to(dtype), rtol=0, atol=0)


def test_float64_pos_gives_more_than_float32():
    w64 = transform()(mesh(dtype=torch.float64)).albo_weight
    assert w64.dtype == torch.float64
    assert not torch.equal(w64, w64.float().double())  # not float32 values in disguise


def _graphs():
    return [mesh(1), mesh(2, scale=(1.2, 1.0, 0.7)), mesh(1, scale=(2.0, 0.5, 1.0))]


def _assert_per_graph(batch, graphs):
    t = transform()
    singles = [t(g.clone()) for g in graphs]
    ref = Batch.from_data_list(singles)
    assert torch.equal(batch.albo_index, ref.albo_index)
    torch.testing.assert_close(batch.albo_weight, ref.albo_weight, rtol=0, atol=0)
    for part, single in zip(batch.to_data_list(), singles):
        assert torch.equal(part.albo_index, single.albo_index)
        assert torch.equal(part.albo_weight, single.albo_weight)


def test_batch_gets_per_graph_operators():
    graphs = _graphs()
    batch = transform()(Batch.from_data_list([g.clone() for g in graphs]))
    _assert_per_graph(batch, graphs)


def test_dataloader_batch_as_transform():
    graphs = _graphs()
    batch = next(iter(DataLoader([g.clone() for g in graphs], batch_size=3)))
    _assert_per_graph(transform()(batch), graphs)


def test_batch_to_data_list_keeps_fields_and_rebatches():
    batch = transform()(Batch.from_data_list(_graphs()))
    parts = batch.to_data_list()
    assert all({"albo_index", "albo_weight"} <= set(p.keys()) for p in parts)
    again = Batch.from_data_list(parts)
    assert torch.equal(again.albo_index, batch.albo_index)
    assert torch.equal(again.albo_weight, batch.albo_weight)


def test_data_with_several_graphs_in_batch_vector_raises():
    graphs = _graphs()[:2]
    merged = Batch.from_data_list(graphs)
    plain = Data(pos=merged.pos, face=merged.face, batch=merged.batch)
    with pytest.raises(ValueError, match="several graphs"):
        transform()(plain)
    single = mesh(1)
    single.batch = torch.zeros(single.num_nodes, dtype=torch.long)
    assert transform()(single).albo_weight.shape[1] == 4


def test_pos_requiring_grad_is_not_silently_detached():
    data = mesh(0)
    data.pos.requires_grad_(True)
    with pytest.raises(ValueError, match="not differentiable with respect to pos"):
        transform()(data)
    data.pos = data.pos.detach()
    out = transform()(data)
    assert not out.albo_weight.requires_grad


def test_faces_3_by_0_raise():
    data = mesh(0)
    data.face = torch.zeros(3, 0, dtype=torch.long)
    with pytest.raises(ValueError, match="needs a triangle mesh"):
        transform()(data)


def test_cache_dir_keeps_dtype(tmp_path):
    t = ALBOTransform(num_angles=4, curvature_smoothing=2, cache_dir=str(tmp_path))
    first = t(mesh(dtype=torch.float64))
    second = t(mesh(dtype=torch.float64))  # from the cache file
    assert second.albo_weight.dtype == torch.float64
    assert torch.equal(first.albo_weight, second.albo_weight)
    assert t(mesh()).albo_weight.dtype == torch.float32
