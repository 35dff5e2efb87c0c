"""NumPy's and SciPy's BLAS on one thread, for a stretch of small linear algebra.

NumPy and SciPy each load their own OpenBLAS, which starts one thread per core. On matrices of a
few dozen rows (scipy's L-BFGS-B on a GP's hyper-parameters) those threads cost more than the
arithmetic, and far more when another process keeps the cores busy, as a sweep's second job does
(measured in ``benchmarks/results/trial_profile.md``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from functools import lru_cache

from threadpoolctl import ThreadpoolController


@lru_cache(maxsize=1)
def _controller() -> ThreadpoolController:
    """The loaded BLAS libraries, found once per process (about 15 ms)."""
    return ThreadpoolController()


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Within the block every BLAS library loaded when it starts runs on one thread (torch's own threads are
    untouched); the previous thread counts are restored after it."""
    with _controller().limit(limits=1, user_api="blas"):
        yield
