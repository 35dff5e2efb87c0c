"""Read a viptl Rerun recording back without the viewer: which entities, which trials, which values.

    python -m viptl.recording.read outputs/runs/<run>/recording.rrd     (or the run folder)

prints the entities with their row counts and the scores per trial. Works on the recording of a
run that failed, was killed or is still running (no footer yet), and reads a resumed run's
segments (``recording.2.rrd``, ...) together with the first.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from viptl.recording.chunks import chunks
from viptl.recording.layout import FIRST_SEGMENT, FRAME, SCORE, TRIAL, as_read, existing_segments


@dataclass
class RecordingContents:
    """What a recording holds.

    Attributes:
        rows: rows logged per entity path (``/world/executed`` -> 50).
        static: entity paths logged as static (shown on every timeline).
        scalars: per scalar entity (``/scalars/score``) a dict trial -> value.
        trial_rows: per entity path, the ``trial`` indices its rows carry.
        frames: per entity path, the ``frame`` indices its rows carry.
        texts: per text entity, its text (the last one logged).
    """

    rows: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    static: set[str] = field(default_factory=set)
    scalars: dict[str, dict[int, float]] = field(default_factory=lambda: defaultdict(dict))
    trial_rows: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))
    frames: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))
    texts: dict[str, str] = field(default_factory=dict)

    @property
    def trials(self) -> list[int]:
        """The trial indices recorded (those with a score)."""
        return sorted(self.scalars.get(as_read(SCORE), {}))


def segments(path: str | Path) -> list[Path]:
    """A recording's files in order: ``recording.rrd``, then the segments resumes added (``recording.2.rrd``, ...).

    ``path`` is the first segment's name (it need not exist when the run was first killed before
    it recorded anything) or the run folder itself.
    """
    path = Path(path)
    if path.is_dir():
        path = path / FIRST_SEGMENT
    found = [p for _, p in existing_segments(path)]
    if not found:
        raise FileNotFoundError(f"No recording at {path}: a run with logger=rerun writes <run dir>/{FIRST_SEGMENT}.")
    return found


def read_recording(path: str | Path) -> RecordingContents:
    """Load a recording (a ``.rrd`` or a run folder) and its resume segments, and index them
    (see :class:`RecordingContents`).

    A segment that ends in a cut-off chunk (the run was killed while writing it) is read up to it.
    """
    out = RecordingContents()
    for segment in segments(path):
        _read_segment(segment, out)
    return out


def read_segment(path: str | Path) -> RecordingContents:
    """Index one ``.rrd`` file only (one segment of a recording)."""
    out = RecordingContents()
    _read_segment(Path(path), out)
    return out


def _read_segment(path: Path, out: RecordingContents) -> None:
    for chunk in chunks(path):
        entity = str(chunk.entity_path)
        if entity.startswith("/__"):
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        out.rows[entity] += batch.num_rows
        if chunk.is_static:
            out.static.add(entity)
        trials = batch.column(TRIAL).to_pylist() if TRIAL in names else []
        out.trial_rows[entity].extend(trials)
        if FRAME in names:
            out.frames[entity].extend(batch.column(FRAME).to_pylist())
        if "Scalars:scalars" in names:
            for trial, value in zip(trials, batch.column("Scalars:scalars").to_pylist()):
                out.scalars[entity][trial] = float(value[0])
        for text_col in ("TextDocument:text", "TextLog:text"):
            if text_col in names:
                out.texts[entity] = str(batch.column(text_col).to_pylist()[-1][0])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m viptl.recording.read <recording.rrd | run dir>", file=sys.stderr)
        return 2
    try:
        contents = read_recording(argv[0])
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for entity in sorted(contents.rows):
        kind = "static" if entity in contents.static else f"{len(set(contents.trial_rows[entity]))} trials"
        print(f"{entity:32s} {contents.rows[entity]:6d} rows  ({kind})")
    scores = contents.scalars.get(as_read(SCORE), {})
    print(f"{len(scores)} trials recorded" + (f"; highest score executed {max(scores.values()):.3f}" if scores else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
