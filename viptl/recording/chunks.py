"""The chunks of one ``.rrd`` file, read up to where a kill cut the file off.

Used by the reader (:mod:`viptl.recording.read`) and by the recorder of a resumed run, which
asks the earlier segments which trials they hold (:func:`logged_trials`).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

from rerun.chunk import RrdReader

from viptl.recording.layout import TRIAL, as_read


def chunks(path: Path) -> Iterator:
    """The ``rerun.chunk`` chunks of one ``.rrd``; stops at a chunk cut off by a kill.

    A file still being written (or killed) has no footer yet: it is read whole.
    """
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="RRD file has no footer")
            stream = iter(RrdReader(path).stream().to_chunks())
    except Exception:  # noqa: BLE001 - cut off before its first chunk
        return
    while True:
        try:
            yield next(stream)
        except StopIteration:
            return
        except Exception:  # noqa: BLE001 - a truncated file: keep what was read
            return


def logged_trials(path: Path, entity: str) -> list[int]:
    """The ``trial`` indices of the rows of ``entity`` (a logged path, e.g. ``log``) in one ``.rrd``, in order."""
    wanted = as_read(entity)
    out: list[int] = []
    for chunk in chunks(path):
        if str(chunk.entity_path) == wanted:
            batch = chunk.to_record_batch()
            if TRIAL in batch.schema.names:
                out.extend(batch.column(TRIAL).to_pylist())
    return out
