import multiprocessing as mp
import time

import pytest

from viptl.cache import ArtifactCache, cache_key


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
