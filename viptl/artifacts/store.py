"""Artefacts (demos, play data, keypoint models, play keypoints) cached on disk, keyed by what made them.

An artefact's key is a hash of its inputs (see :mod:`viptl.artifacts.keys`, which says what they are)
plus a version constant, so every seed and optimizer of a sweep shares one copy, and a changed
input makes a new one. Beside each artefact, ``<key>.json`` records its kind, the cache version
and the inputs it was made from; artefacts of an older cache version are never read (their keys
differ) and are reported once, so that their disk space can be reclaimed.
Builders write to a temporary file that is renamed into place under an exclusive file lock, so
parallel jobs never see a half-written file and never build the same artefact twice. The sidecar
also records the artefact's SHA-256 and size: a file that does not match them (cut short,
damaged, replaced) is never loaded; it is deleted and rebuilt with a warning. A full disk while
building is reported as such, and leaves the cache as it was.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import logging
import os
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from viptl.core.failpoints import failpoint

log = logging.getLogger(__name__)

CACHE_VERSION = 3
"""Bump when the format, the generating code or the keying of cached artefacts changes: the artefacts
of another version are reported and never read.

3: every setting enters its artefact's key as it is (:mod:`viptl.artifacts.keys`).
"""

_reported_stale: set[Path] = set()
_verified: dict[Path, tuple[int, int]] = {}  # path -> (mtime_ns, size) checked against its sidecar in this process


def _sidecar_tmp(side: Path) -> Path:
    return side.with_name(f".{side.name}.{os.getpid()}.tmp")


def _write_sidecar(side: Path, sidecar: dict) -> None:
    """Write a sidecar atomically (a temporary file renamed into place)."""
    tmp = _sidecar_tmp(side)
    tmp.write_text(json.dumps(sidecar, indent=2, sort_keys=True, default=str))
    os.replace(tmp, side)


class CacheDiskFull(OSError):
    """The disk of the cache folder filled up while an artefact was written."""


def file_digest(path: Path) -> str:
    """The SHA-256 of a file's bytes, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            digest.update(chunk)
    return digest.hexdigest()


def stale_sidecars(folder: Path) -> list[Path]:
    """The sidecars (``<key>.json``) in ``folder`` of artefacts written by another cache version."""
    stale = []
    for sidecar in sorted(folder.glob("*.json")):
        if sidecar.name.endswith(".training.json"):
            continue
        try:
            version = json.loads(sidecar.read_text()).get("cache_version")
        except (OSError, ValueError, AttributeError):
            version = None
        if version != CACHE_VERSION:
            stale.append(sidecar)
    return stale


def cache_key(kind: str, spec: dict[str, Any]) -> str:
    """A 16-hex-digit key of an artefact ``kind`` made from ``spec`` (JSON-serialisable)."""
    blob = json.dumps({"kind": kind, "version": CACHE_VERSION, "spec": spec}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class ArtifactCache:
    """A folder of artefacts: ``<root>/<kind>/<key><suffix>`` with ``<key>.json`` beside it."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    def path(self, kind: str, spec: dict[str, Any], suffix: str = ".npz") -> Path:
        return self.root / kind / f"{cache_key(kind, spec)}{suffix}"

    def get_or_create(
        self, kind: str, spec: dict[str, Any], build: Callable[[Path], None], suffix: str = ".npz"
    ) -> Path:
        """The artefact's path, building it with ``build(tmp_path)`` first if it is missing or damaged.

        ``build`` must write the artefact to the path it is given; it is renamed into place
        only if ``build`` returns normally.

        Raises:
            CacheDiskFull: the disk filled up while building; the partial file is removed.
        """
        return self.get_or_create_many(kind, [spec], lambda missing, tmps: build(tmps[0]), suffix)[0]

    def get_or_create_many(
        self,
        kind: str,
        specs: Sequence[dict[str, Any]],
        build: Callable[[list[int], list[Path]], None],
        suffix: str = ".npz",
    ) -> list[Path]:
        """The paths of several artefacts of ``kind`` that are cheaper built together (in one pool of processes).

        ``build(missing, tmps)`` must write the artefact of ``specs[missing[i]]`` to ``tmps[i]``; it is
        called once, with the artefacts that are missing or damaged (never with none). While it runs, the
        lock of each of them is held, so a parallel job asking for any of them waits and then reuses it;
        the locks are taken in key order, so two jobs asking for overlapping sets cannot deadlock.
        Each artefact is renamed into place only if ``build`` returns normally.

        Raises:
            CacheDiskFull: the disk filled up while building; the partial files are removed.
        """
        targets = [self.path(kind, spec, suffix) for spec in specs]
        if len(set(targets)) < len(targets):
            raise ValueError(f"get_or_create_many was given the same {kind} artefact twice; pass each once.")
        there = [t.exists() and self.verify(t) for t in targets]
        if all(there):
            for target in targets:
                log.info("cache: reusing %s %s", kind, target)
            return targets
        targets[0].parent.mkdir(parents=True, exist_ok=True)
        self._report_stale(targets[0].parent)
        with ExitStack() as locks:
            for target in sorted(targets):
                lock = locks.enter_context(open(target.with_suffix(".lock"), "w"))
                fcntl.flock(lock, fcntl.LOCK_EX)  # another job building the same artefact: wait for it
                locks.callback(fcntl.flock, lock, fcntl.LOCK_UN)
            missing = []
            for i, target in enumerate(targets):
                if target.exists():
                    if there[i] or self.verify(target):
                        log.info("cache: reusing %s %s%s", kind, target, "" if there[i] else " (built by another job)")
                        continue
                    target.unlink()
                missing.append(i)
            if missing:
                self._build(kind, [specs[i] for i in missing], [targets[i] for i in missing], build, missing)
        return targets

    def _build(
        self,
        kind: str,
        specs: list[dict[str, Any]],
        targets: list[Path],
        build: Callable[[list[int], list[Path]], None],
        missing: list[int],
    ) -> None:
        """Run ``build(missing, tmps)`` and move each temporary file into place at its target, with its sidecar."""
        tmps = [t.with_name(f".{t.name}.{os.getpid()}.tmp") for t in targets]
        try:
            build(missing, tmps)
            failpoint("cache_build")
            for spec, target, tmp in zip(specs, targets, tmps):
                sidecar = {
                    "kind": kind,
                    "cache_version": CACHE_VERSION,
                    "key": target.stem,
                    "spec": spec,
                    "sha256": file_digest(tmp),
                    "bytes": tmp.stat().st_size,
                }
                _write_sidecar(target.with_suffix(".json"), sidecar)
                os.replace(tmp, target)
                stat = target.stat()
                _verified[target] = (stat.st_mtime_ns, stat.st_size)
                log.info("cache: wrote %s %s", kind, target)
        except OSError as err:
            if err.errno in (errno.ENOSPC, errno.EDQUOT) and not isinstance(err, CacheDiskFull):
                raise CacheDiskFull(
                    err.errno,
                    f"cache: no space left on the disk of {self.root} while writing {kind} "
                    f"{', '.join(t.name for t in targets)}; the partial files were removed and the cache is as it "
                    "was. Free space there, or set paths.cache_dir=<a folder with space>",
                ) from err
            raise
        finally:
            for target, tmp in zip(targets, tmps):
                tmp.unlink(missing_ok=True)
                _sidecar_tmp(target.with_suffix(".json")).unlink(missing_ok=True)

    @staticmethod
    def verify(target: Path) -> bool:
        """Whether ``target`` is the file its sidecar describes (size and SHA-256); warns when it is not.

        Checked once per process and file (again if the file changes).
        """
        stat = target.stat()
        if _verified.get(target) == (stat.st_mtime_ns, stat.st_size):
            return True
        side = target.with_suffix(".json")
        try:
            sidecar = json.loads(side.read_text())
        except (OSError, ValueError):
            log.warning(
                "cache: %s has no readable sidecar %s, so it cannot be checked; rebuilding it", target, side.name
            )
            return False
        if sidecar.get("bytes") != stat.st_size or file_digest(target) != sidecar.get("sha256"):
            log.warning(
                "cache: %s is damaged (%d bytes, its sidecar records %s and another checksum: cut short or changed); "
                "it is not loaded, and is rebuilt",
                target,
                stat.st_size,
                sidecar.get("bytes"),
            )
            return False
        _verified[target] = (stat.st_mtime_ns, stat.st_size)
        return True

    def discard(self, target: Path, reason: str) -> None:
        """Delete a cached artefact that cannot be used (``reason`` is logged); the next request rebuilds it."""
        log.warning("cache: %s %s; deleting it so that it is rebuilt", target, reason)
        _verified.pop(target, None)
        target.unlink(missing_ok=True)

    @staticmethod
    def _report_stale(folder: Path) -> None:
        """Log, once per folder and process, the artefacts there that an older cache version wrote."""
        if folder in _reported_stale:
            return
        _reported_stale.add(folder)
        stale = stale_sidecars(folder)
        if stale:
            log.warning(
                "cache: ignoring %d artefact(s) in %s written by another cache version (this is version %d); "
                "they are never read and can be deleted",
                len(stale),
                folder,
                CACHE_VERSION,
            )
