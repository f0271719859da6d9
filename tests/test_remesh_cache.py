"""The remesh cache: hits skip the remesher and return what it returned, keys
separate every input that changes the remesh, bad files are recomputed, and
dataset caches keyed by the transform's fingerprint do not see the folder."""
import os
import warnings

import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from torch_acs.geometry import primitives
from torch_acs.geometry import remesh as rm
from torch_acs.geometry.validation import MeshWarning
from torch_acs.transforms import RemeshTransform
from torch_acs.utils.files import fingerprint


@pytest.fixture
def torus():
    pos, face = primitives.torus(40, 20)
    return pos, face, rm.resolution_edge_length(pos, face, 500)


def _no_remesher(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the remesher ran although the cache holds this remesh")

    monkeypatch.setattr(rm, "_guarded_botsch", refuse)
    monkeypatch.setattr(rm, "_stepwise_botsch", refuse)


def test_a_hit_returns_the_stored_remesh_without_remeshing(torus, tmp_path, monkeypatch):
    pos, face, h = torus
    plain = rm.isotropic_remesh(pos, face, h, iterations=6)
    jittered = {seed: rm.isotropic_remesh(pos, face, h, iterations=6, seed=seed, jitter=0.1)
                for seed in (1, 2)}
    first = rm.isotropic_remesh(pos, face, h, iterations=6, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    _no_remesher(monkeypatch)
    second = rm.isotropic_remesh(pos, face, h, iterations=6, cache_dir=tmp_path)
    for a, b, c in zip(plain, first, second):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    assert second[0].dtype == np.float64 and second[1].dtype == np.int64
    # the jitter is drawn afresh on the cached remesh: the same as without a cache
    for seed, want in jittered.items():
        got = rm.isotropic_remesh(pos, face, h, iterations=6, seed=seed, jitter=0.1,
                                  cache_dir=tmp_path)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    assert not np.allclose(jittered[1][0], jittered[2][0])


def test_every_input_of_the_remesh_has_its_own_entry(torus, tmp_path, monkeypatch):
    pos, face, h = torus
    runs = [(pos, face, h, 6, True), (pos, face, 1.1 * h, 6, True), (pos, face, h, 5, True),
            (pos, face, h, 6, False), (pos * 1.01, face, h, 6, True),
            (pos, face[:, [0, 2, 1]], h, 6, True)]
    counts = []
    for p, f, length, iterations, fallback in runs:
        rm.isotropic_remesh(p, f, length, iterations=iterations, fallback=fallback,
                            cache_dir=tmp_path)
        counts.append(len(list(tmp_path.glob("*.npz"))))
    assert counts == list(range(1, len(runs) + 1))
    # a changed key version or library version means other files
    first = rm._remesh_cache_path(tmp_path, *rm._as_mesh(pos, face), h, 6, True)
    assert first.exists()
    old = rm.REMESH_CACHE_VERSION
    try:
        rm.REMESH_CACHE_VERSION = old + 1
        assert rm._remesh_cache_path(tmp_path, *rm._as_mesh(pos, face), h, 6, True) != first
    finally:
        rm.REMESH_CACHE_VERSION = old
    assert rm._remesher_version() not in ("", "unknown")
    monkeypatch.setattr(rm, "_remesher_version", lambda: "0.0.0-other")
    assert rm._remesh_cache_path(tmp_path, *rm._as_mesh(pos, face), h, 6, True) != first


@pytest.mark.parametrize("damage", ["truncated", "garbage", "no faces", "bad index", "nan",
                                    "float face"])
def test_a_bad_cache_file_is_recomputed_with_a_warning(torus, tmp_path, damage):
    pos, face, h = torus
    want = rm.isotropic_remesh(pos, face, h, iterations=6, cache_dir=tmp_path)
    (path,) = tmp_path.glob("*.npz")
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:100])
    elif damage == "garbage":
        path.write_bytes(b"not an npz file")
    else:
        bad_pos, bad_face = want[0].copy(), want[1].copy()
        if damage == "no faces":
            bad_face = bad_face[:0]
        elif damage == "bad index":
            bad_face[0, 0] = len(bad_pos)
        elif damage == "float face":
            bad_face = bad_face.astype(np.float64)
        else:
            bad_pos[3, 1] = np.nan
        with open(path, "wb") as stream:
            np.savez(stream, pos=bad_pos, face=bad_face)
    with pytest.warns(MeshWarning, match="cache file .* computing the remesh again") as caught:
        got = rm.isotropic_remesh(pos, face, h, iterations=6, cache_dir=tmp_path)
    assert caught[0].filename == __file__
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    with warnings.catch_warnings():  # replaced by a good file
        warnings.simplefilter("error")
        again = rm.isotropic_remesh(pos, face, h, iterations=6, cache_dir=tmp_path)
    np.testing.assert_array_equal(again[1], want[1])


def test_an_unwritable_cache_folder_warns_and_still_remeshes(torus, tmp_path, monkeypatch):
    pos, face, h = torus
    blocker = tmp_path / "a file"
    blocker.write_text("in the way")
    with pytest.warns(MeshWarning, match="could not write the cache file .* remesh"):
        got = rm.isotropic_remesh(pos, face, h, iterations=6, cache_dir=blocker / "remesh")
    want = rm.isotropic_remesh(pos, face, h, iterations=6)
    np.testing.assert_array_equal(got[1], want[1])


def test_failures_are_not_cached(torus, tmp_path, monkeypatch):
    pos, face, h = torus
    monkeypatch.setattr(rm, "_botsch_child", lambda *a: os._exit(3))
    with pytest.raises(rm.RemeshError):
        rm.isotropic_remesh(pos, face, h, iterations=6, fallback=False, cache_dir=tmp_path)
    assert not list(tmp_path.glob("*.npz"))


def test_the_transform_caches_and_its_fingerprint_ignores_the_folder(torus, tmp_path,
                                                                    monkeypatch):
    pos, face, _ = torus
    y = torch.arange(len(pos))
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T), y=y)
    plain = RemeshTransform(500, length_jitter=0.1, seed=4)(data.clone())
    cached_transform = RemeshTransform(500, length_jitter=0.1, seed=4, cache_dir=tmp_path)
    cached = cached_transform(data.clone())
    assert fingerprint(cached_transform) == fingerprint(RemeshTransform(500, length_jitter=0.1,
                                                                        seed=4))
    assert repr(cached_transform) == repr(RemeshTransform(500, length_jitter=0.1, seed=4))
    assert fingerprint(RemeshTransform(500)) != fingerprint(RemeshTransform(600))
    _no_remesher(monkeypatch)
    again = RemeshTransform(500, length_jitter=0.1, seed=4, cache_dir=tmp_path)(data.clone())
    for out in (cached, again):
        for key in ("pos", "face", "y", "orig_index", "orig_bary"):
            assert torch.equal(out[key], plain[key]), key
    # the next draw of the seeded stream is another target length: a miss
    with pytest.raises(AssertionError, match="the remesher ran"):
        cached_transform(data.clone())


def test_runs_cache_their_remeshes_under_the_cache_folder(tmp_path, monkeypatch):
    from torch_acs.experiment.config import RunConfig
    from torch_acs.experiment.data import pre_transform_for, remesh_cache_dir

    cfg = RunConfig(dataset="synthetic", remesh=300, cache=str(tmp_path / "cache"))
    assert remesh_cache_dir(cfg) == tmp_path / "cache" / "remesh"
    monkeypatch.setenv("TORCH_ACS_CACHE", str(tmp_path / "root"))
    assert remesh_cache_dir(RunConfig(dataset="synthetic", remesh=300)) == \
        tmp_path / "root" / "remesh"
    read_only = tmp_path / "read-only"
    read_only.mkdir()
    read_only.chmod(0o555)
    try:
        monkeypatch.setenv("TORCH_ACS_CACHE", str(read_only / "cache"))
        assert remesh_cache_dir(RunConfig(dataset="synthetic", remesh=300)) is None
    finally:
        read_only.chmod(0o755)
    transform = pre_transform_for(cfg, "train", 1, remesh_cache=remesh_cache_dir(cfg))
    remesh = [t for t in transform.transforms if isinstance(t, RemeshTransform)]
    assert remesh and remesh[0].cache_dir == tmp_path / "cache" / "remesh"
    # the dataset cache key (the pre-transform's fingerprint) is that of an uncached run
    assert fingerprint(transform) == fingerprint(pre_transform_for(cfg, "train", 1))
