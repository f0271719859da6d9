"""The lambda* iteration of albo_operators runs with one BLAS thread."""
import numpy as np
import pytest
from threadpoolctl import threadpool_info

from conftest import bumpy_sphere
from torch_acs.geometry import albo, albo_operators


def _blas_threads():
    return {lib["filepath"]: lib["num_threads"] for lib in threadpool_info()
            if lib["user_api"] == "blas"}


def test_single_threaded_blas_limits_and_restores():
    before = _blas_threads()
    if not before:
        pytest.skip("no BLAS library visible to threadpoolctl")
    with albo.single_threaded_blas():
        assert set(_blas_threads().values()) == {1}
    assert _blas_threads() == before


def test_lambda_iteration_sees_one_thread_and_same_operator(monkeypatch):
    """Inside albo_operators the eigen-solver sees one BLAS thread; the result
    equals the one computed without the limit."""
    pos, face = bumpy_sphere(2)
    seen = []
    original = albo._top_eigenpair

    def spy(*args, **kwargs):
        seen.append(set(_blas_threads().values()))
        return original(*args, **kwargs)

    monkeypatch.setattr(albo, "_top_eigenpair", spy)
    op = albo_operators(pos, face, num_angles=3)
    assert len(seen) == 3 and all(s <= {1} for s in seen)

    class NoLimit:
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

    monkeypatch.setattr(albo, "single_threaded_blas", lambda: NoLimit())
    free = albo_operators(pos, face, num_angles=3)
    np.testing.assert_allclose(op.lambda_max, free.lambda_max, rtol=1e-12)
    np.testing.assert_allclose(op.weight, free.weight, rtol=1e-10, atol=1e-14)
