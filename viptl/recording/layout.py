"""How a viptl Rerun recording is named and laid out: application id, timelines, entity paths, segment files.

The writer (:mod:`viptl.recording.rerun_recorder`) and the reader (:mod:`viptl.recording.read`)
both import these names; neither imports the other. Standard library only.
"""

from __future__ import annotations

from pathlib import Path

APPLICATION_ID = "viptl"
FIRST_SEGMENT = "recording.rrd"  # the recording's file in the run folder (``logger.file``)

# Timelines: ``trial`` (1, 2, ...) and ``frame`` ((trial - 1) * N_s + i for the i-th aligned frame pair).
TRIAL, FRAME = "trial", "frame"

# Entity paths as logged. Read back, an entity path starts with "/" (:func:`as_read`).
LOG = "log"  # one text line per trial
SCORE = "scalars/score"  # the evaluation score (0..1) per trial


def as_read(entity: str) -> str:
    """The entity path ``entity`` as a reader sees it (``log`` -> ``/log``)."""
    return "/" + entity.lstrip("/")


def segment_path(first: Path, segment: int) -> Path:
    """The file of recording segment ``segment`` (1: ``first`` itself, n: ``<stem>.<n>.rrd``)."""
    return first if segment == 1 else first.with_name(f"{first.stem}.{segment}{first.suffix}")


def existing_segments(first: Path) -> list[tuple[int, Path]]:
    """The segments of the recording ``first`` (its segment 1) that exist, as (number, path) in order."""
    found = [(1, first)] if first.is_file() else []
    for candidate in first.parent.glob(f"{first.stem}.*{first.suffix}"):
        number = candidate.name[len(first.stem) + 1 : -len(first.suffix)]
        if number.isdigit() and int(number) > 1:
            found.append((int(number), candidate))
    return sorted(found)
