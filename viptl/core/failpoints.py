"""Fault injection for the crash tests: kill the run at a named point of its write path.

``VIPTL_FAILPOINTS="row_write:3"`` makes the process kill itself (SIGKILL, as a pre-empted job
or a power cut would end it: no ``finally``, no flush) the 3rd time it reaches the point
``row_write``; several are separated by commas. Unset (every real run), :func:`failpoint` is a
dictionary lookup. The points, in the order a trial reaches them:

    cache_build     an artefact was built to its temporary file, before it is renamed into place
    trial           a trial was executed and scored, before anything of it is written
    features        its objective features were appended to ``features.jsonl``, before its row
    row_write       half of its ``trials.csv`` row was written (the rest never is)
    row             its row was written, before ``best_policy.npz`` and the recording
"""

from __future__ import annotations

import os
import signal
from collections import Counter
from collections.abc import Callable

ENV = "VIPTL_FAILPOINTS"
POINTS = ("cache_build", "trial", "features", "row_write", "row")

_hits: Counter[str] = Counter()


def _armed() -> dict[str, int]:
    spec = os.environ.get(ENV, "")
    armed = {}
    for item in filter(None, (s.strip() for s in spec.split(","))):
        name, _, count = item.partition(":")
        if name not in POINTS or not count.isdigit() or int(count) < 1:
            raise ValueError(
                f"{ENV}={spec!r}: each item must be <point>:<n> with n >= 1 and point one of {', '.join(POINTS)}."
            )
        armed[name] = int(count)
    return armed


def failpoint(name: str, before_kill: Callable[[], None] | None = None) -> None:
    """Count a pass through point ``name``; on the armed pass call ``before_kill`` and SIGKILL this process."""
    if ENV not in os.environ:
        return
    if name not in POINTS:
        raise ValueError(f"Unknown failpoint {name!r}; the points are {', '.join(POINTS)}.")
    _hits[name] += 1
    if _armed().get(name) == _hits[name]:
        if before_kill is not None:
            before_kill()
        os.kill(os.getpid(), signal.SIGKILL)
