"""A run's process keeps the memory it frees: re-allocating it costs no page faults."""

import platform
import subprocess
import sys

import pytest

from viptl.core import allocator

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"

# Four rounds of 50 one-MiB arrays, written and then freed; prints the minor page faults of each round.
ROUNDS = """
import resource, sys
import numpy as np
if sys.argv[1] == "kept":
    from viptl.core.allocator import keep_freed_memory
    assert keep_freed_memory()
faults = []
for _ in range(4):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    blocks = [np.ones(1 << 17) for _ in range(50)]
    del blocks
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(*faults)
"""


def _faults(mode: str) -> list[int]:
    out = subprocess.run([sys.executable, "-c", ROUNDS, mode], capture_output=True, text=True, check=True).stdout
    return [int(v) for v in out.split()]


@pytest.mark.skipif(not GLIBC, reason="glibc's allocator only")
def test_freed_memory_is_reused_without_page_faults():
    pages = 50 * (1 << 20) // 4096  # 12,800 pages of 4 KiB a round
    default, kept = _faults("default"), _faults("kept")
    # glibc's defaults hand the 50 MiB back to the OS after each round, and every round faults it in again.
    assert all(f > 0.8 * pages for f in default), default
    # Kept: the first round faults its pages in once; later rounds reuse them.
    assert kept[0] > 0.8 * pages and max(kept[1:]) < 0.02 * pages, kept


@pytest.mark.skipif(not GLIBC, reason="glibc's allocator only")
def test_setting_the_thresholds_is_done_once(monkeypatch):
    monkeypatch.setattr(allocator, "_kept", False)
    assert allocator.keep_freed_memory() is True
    monkeypatch.setattr(allocator.ctypes, "CDLL", None)  # a second call does not reach the C library
    assert allocator.keep_freed_memory() is True


def test_nothing_is_changed_where_the_c_library_is_not_glibc(monkeypatch):
    monkeypatch.setattr(allocator, "_kept", False)
    monkeypatch.setattr(allocator.platform, "libc_ver", lambda: ("", ""))
    monkeypatch.setattr(allocator.ctypes, "CDLL", None)  # would raise if it were reached
    assert allocator.keep_freed_memory() is False
    assert allocator._kept is False
