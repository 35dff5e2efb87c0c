"""NumPy's and SciPy's BLAS on one thread within a block, restored after it."""

from __future__ import annotations

import numpy as np
import scipy.linalg  # noqa: F401  (loads SciPy's own OpenBLAS, if it has one)
from threadpoolctl import threadpool_info

from viptl.core.blas import single_threaded_blas


def _blas_threads() -> dict[str, int]:
    return {lib["filepath"]: lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}


def test_blas_runs_on_one_thread_inside_the_block_and_as_before_after_it():
    before = _blas_threads()
    assert before, "NumPy loads a BLAS library"
    with single_threaded_blas():
        assert set(_blas_threads().values()) == {1}
        a = np.random.default_rng(0).normal(size=(40, 40))
        np.testing.assert_allclose(a @ np.linalg.inv(a), np.eye(40), atol=1e-9)
    assert _blas_threads() == before
