import multiprocessing as mp
import time

import pytest

from viptl.artifacts.store import ArtifactCache, cache_key


def test_key_depends_on_kind_and_spec_only():
    assert cache_key("play", {"a": 1, "b": [1, 2]}) == cache_key("play", {"b": [1, 2], "a": 1})
    assert cache_key("play", {"a": 1}) != cache_key("play", {"a": 2})
    assert cache_key("play", {"a": 1}) != cache_key("demo", {"a": 1})


def test_built_once_then_reused(tmp_path):
    cache = ArtifactCache(tmp_path)
    calls = []

    def build(path):
        calls.append(path)
        path.write_text("artefact")

    first = cache.get_or_create("play", {"x": 1}, build, suffix=".txt")
    second = cache.get_or_create("play", {"x": 1}, build, suffix=".txt")
    assert first == second and first.read_text() == "artefact" and len(calls) == 1
    assert (first.with_suffix(".json")).exists()  # the spec is recorded beside it
    cache.get_or_create("play", {"x": 2}, build, suffix=".txt")
    assert len(calls) == 2


def test_failed_build_leaves_nothing_behind(tmp_path):
    cache = ArtifactCache(tmp_path)

    def build(path):
        path.write_text("half")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        cache.get_or_create("play", {"x": 1}, build, suffix=".txt")
    assert not cache.path("play", {"x": 1}, ".txt").exists()
    assert not list((tmp_path / "play").glob(".*.tmp"))


def _job(root, counter):
    def build(path):
        with open(counter, "a") as f:
            f.write("built\n")
        time.sleep(0.5)
        path.write_text("artefact")

    return str(ArtifactCache(root).get_or_create("play", {"x": 1}, build, suffix=".txt"))


def test_two_concurrent_jobs_build_once(tmp_path):
    counter = tmp_path / "counter"
    with mp.get_context("spawn").Pool(2) as pool:
        paths = pool.starmap(_job, [(str(tmp_path / "cache"), str(counter))] * 2)
    assert paths[0] == paths[1]
    assert counter.read_text().count("built") == 1


def test_artefacts_built_together_build_only_the_missing_ones_in_one_call(tmp_path):
    cache = ArtifactCache(tmp_path)
    calls = []

    def build(missing, tmps):
        calls.append(list(missing))
        for i, tmp in zip(missing, tmps):
            tmp.write_text(f"artefact {i}")

    single = cache.get_or_create("play", {"x": 1}, lambda tmp: tmp.write_text("artefact 1"), suffix=".txt")
    paths = cache.get_or_create_many("play", [{"x": 0}, {"x": 1}, {"x": 2}], build, suffix=".txt")
    assert calls == [[0, 2]]  # one call, for the two that were not there
    assert paths[1] == single and [p.read_text() for p in paths] == ["artefact 0", "artefact 1", "artefact 2"]
    assert all(p.with_suffix(".json").exists() for p in paths)
    assert cache.get_or_create_many("play", [{"x": 2}, {"x": 0}], build, suffix=".txt") == [paths[2], paths[0]]
    assert len(calls) == 1  # all there: build is not called
    with pytest.raises(ValueError, match="twice"):
        cache.get_or_create_many("play", [{"x": 3}, {"x": 3}], build, suffix=".txt")


def test_artefacts_built_together_leave_nothing_behind_when_the_build_fails(tmp_path):
    cache = ArtifactCache(tmp_path)

    def build(missing, tmps):
        tmps[0].write_text("whole")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        cache.get_or_create_many("play", [{"x": 0}, {"x": 1}], build, suffix=".txt")
    assert not list((tmp_path / "play").glob("*.txt")) and not list((tmp_path / "play").glob(".*.tmp"))


def _job_many(root, counter, order):
    def build(missing, tmps):
        with open(counter, "a") as f:
            f.write(f"built {len(missing)}\n")
        time.sleep(0.5)
        for tmp in tmps:
            tmp.write_text("artefact")

    specs = [{"x": 1}, {"x": 2}][::order]
    return [str(p) for p in ArtifactCache(root).get_or_create_many("play", specs, build, suffix=".txt")]


def test_two_concurrent_jobs_building_the_same_artefacts_together_build_them_once(tmp_path):
    """The second job, asking for the same two artefacts in the other order, waits for the first's and reuses them."""
    counter = tmp_path / "counter"
    with mp.get_context("spawn").Pool(2) as pool:
        paths = pool.starmap(
            _job_many, [(str(tmp_path / "cache"), str(counter), 1), (str(tmp_path / "cache"), str(counter), -1)]
        )
    assert paths[0] == paths[1][::-1]
    assert counter.read_text() == "built 2\n"


def test_sidecar_records_kind_version_and_inputs(tmp_path):
    import json

    from viptl.artifacts.store import CACHE_VERSION

    path = ArtifactCache(tmp_path).get_or_create("play", {"x": 1}, lambda p: p.write_text("a"), suffix=".txt")
    sidecar = json.loads(path.with_suffix(".json").read_text())
    # sha256(b"a"), from any SHA-256 table
    digest = "ca978112ca1bbdcafac231b39a23dc4da786eff8147c4e72b9807785afee48bb"
    assert sidecar == {
        "kind": "play",
        "cache_version": CACHE_VERSION,
        "key": path.stem,
        "spec": {"x": 1},
        "sha256": digest,
        "bytes": 1,
    }


@pytest.mark.parametrize("damage", ["truncate", "flip", "replace"])
def test_a_damaged_artefact_is_never_loaded_but_rebuilt_with_a_warning(tmp_path, caplog, damage):
    import logging

    from viptl.artifacts import store as cache_module

    builds = []

    def build(p):
        builds.append(p)
        p.write_bytes(b"0123456789" * 100)

    cache = ArtifactCache(tmp_path)
    path = cache.get_or_create("play", {"x": 1}, build, suffix=".bin")
    data = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(data[:500])
    elif damage == "flip":  # same size, one byte changed
        path.write_bytes(data[:10] + b"X" + data[11:])
    else:  # a file of the same size from elsewhere
        path.write_bytes(b"9" * len(data))
    cache_module._verified.clear()  # a new process
    with caplog.at_level(logging.WARNING, logger="viptl.artifacts.store"):
        again = cache.get_or_create("play", {"x": 1}, build, suffix=".bin")
    assert again == path and len(builds) == 2 and path.read_bytes() == data
    assert "damaged" in caplog.text and "rebuilt" in caplog.text


def test_an_artefact_without_a_sidecar_is_rebuilt(tmp_path, caplog):
    import logging

    from viptl.artifacts import store as cache_module

    cache = ArtifactCache(tmp_path)
    path = cache.get_or_create("play", {"x": 2}, lambda p: p.write_text("old"), suffix=".txt")
    path.with_suffix(".json").unlink()
    cache_module._verified.clear()
    with caplog.at_level(logging.WARNING, logger="viptl.artifacts.store"):
        cache.get_or_create("play", {"x": 2}, lambda p: p.write_text("new"), suffix=".txt")
    assert path.read_text() == "new" and "no readable sidecar" in caplog.text


def test_a_full_disk_is_reported_and_leaves_the_cache_as_it_was(tmp_path):
    import errno

    from viptl.artifacts.store import CacheDiskFull

    cache = ArtifactCache(tmp_path)
    kept = cache.get_or_create("play", {"x": 1}, lambda p: p.write_text("kept"), suffix=".txt")
    before = sorted((q.name, q.read_bytes()) for q in (tmp_path / "play").iterdir() if q.is_file())

    def build(p):
        p.write_text("half of it")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(CacheDiskFull, match="no space left on the disk.*paths.cache_dir"):
        cache.get_or_create("play", {"x": 3}, build, suffix=".txt")
    after = sorted(
        (q.name, q.read_bytes()) for q in (tmp_path / "play").iterdir() if q.is_file() and q.suffix != ".lock"
    )
    assert after == [b for b in before if not b[0].endswith(".lock")] and kept.read_text() == "kept"


def test_artefacts_of_an_older_version_are_reported_and_never_read(tmp_path, caplog):
    import json
    import logging

    from viptl.artifacts.store import stale_sidecars

    folder = tmp_path / "play"
    folder.mkdir()
    (folder / "0123456789abcdef.npz").write_text("old")
    (folder / "0123456789abcdef.json").write_text(json.dumps({"x": 1}))  # a version-1 sidecar: the bare spec
    assert stale_sidecars(folder) == [folder / "0123456789abcdef.json"]
    with caplog.at_level(logging.WARNING, logger="viptl.artifacts.store"):
        path = ArtifactCache(tmp_path).get_or_create("play", {"x": 1}, lambda p: p.write_text("new"), suffix=".npz")
    assert path.read_text() == "new" and path.name != "0123456789abcdef.npz"
    assert "written by another cache version" in caplog.text and "1 artefact(s)" in caplog.text
    assert stale_sidecars(folder) == [folder / "0123456789abcdef.json"]  # the new one is current
