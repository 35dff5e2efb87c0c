"""The real-browser check of a recording: what the Rerun web viewer shows in headless Chromium.

The browser tests run where Chromium and Playwright are installed (``.ci/run`` installs both) and skip
cleanly elsewhere. Each opens a recording in the viewer (about half a minute under SwiftShader).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb

from tests.conftest import TINY, compose_config
from viptl.cli.snapshot import (
    ERROR_BOX_RGB,
    browser_processes,
    descendants,
    error_box_pixels,
    main,
    recording_files,
    snapshot,
)
from viptl.recording.layout import APPLICATION_ID
from viptl.run.experiment import run

needs_browser = pytest.mark.skipif(
    shutil.which("chromium") is None or importlib.util.find_spec("playwright") is None,
    reason="needs Debian's chromium (apt-get install chromium) and playwright (pip install -e '.[snapshot]')",
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("snapshot")
    run(compose_config([*TINY, "trials=3", "seed=2"]), output_dir=folder / "run")
    return folder / "run"


def test_the_recordings_of_a_folder_are_its_segments_in_order(tmp_path):
    (tmp_path / "recording.rrd").write_bytes(b"")
    (tmp_path / "recording.2.rrd").write_bytes(b"")
    (tmp_path / "other.rrd").write_bytes(b"")
    assert recording_files([tmp_path]) == [tmp_path / "recording.rrd", tmp_path / "recording.2.rrd"]
    assert recording_files([tmp_path / "other.rrd"]) == [tmp_path / "other.rrd"]
    with pytest.raises(FileNotFoundError, match="holds no recording.rrd"):
        recording_files([tmp_path / "other.rrd", tmp_path.parent])
    with pytest.raises(FileNotFoundError, match="neither a run folder nor an .rrd file"):
        recording_files([tmp_path / "missing.rrd"])


def test_the_error_box_is_counted_by_its_colour(tmp_path):
    image = np.full((100, 200, 3), 255, np.uint8)
    image[10:30, 20:70] = ERROR_BOX_RGB  # 1,000 px of an error box ...
    image[50:60, 100:110] = (ERROR_BOX_RGB[0] - 2, ERROR_BOX_RGB[1] + 3, ERROR_BOX_RGB[2])  # ... 100 px within 3 levels
    image[70:80, 100:110] = (ERROR_BOX_RGB[0] - 5, *ERROR_BOX_RGB[1:])  # 100 px of another pink
    path = tmp_path / "shot.png"
    cv2.imwrite(str(path), image[..., ::-1])
    assert error_box_pixels(path) == 1100


@needs_browser
def test_a_runs_recording_shows_every_view_without_an_error(recorded, tmp_path):
    png = tmp_path / "snapshot.png"
    result = snapshot(recording_files([recorded]), png, size=(1280, 800))
    assert result.console_errors == []
    assert not result.view_errors, f"{result.error_box_pixels} px of an error box on {png}"
    image = cv2.imread(str(png))
    assert image.shape == (800, 1280, 3)
    # The viewer drew the layout, not a blank page: the frames and the plots give it many colours.
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 500
    # The server is gone, the process it started for the viewer included.
    assert not _processes_naming(str(recorded))


def _processes_naming(text: str) -> list[str]:
    """Command lines of the live processes that contain ``text``."""
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            line = cmdline.read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in line:
            found.append(line)
    return found


@needs_browser
def test_a_view_that_cannot_show_its_contents_is_caught(tmp_path):
    """Two text documents under one text view (the layout's old play data view): the viewer shows an error there."""
    path = tmp_path / "bad.rrd"
    stream = rr.RecordingStream(APPLICATION_ID)
    stream.save(path, default_blueprint=rrb.Blueprint(rrb.TextDocumentView(origin="play", name="play data")))
    stream.log("play/robot", rr.TextDocument("robot"), static=True)
    stream.log("play/human", rr.TextDocument("human"), static=True)
    stream.flush()
    stream.disconnect()
    assert main([str(path), "--out", str(tmp_path / "bad.png"), "--width", "800", "--height", "500"]) == 1
    assert error_box_pixels(tmp_path / "bad.png") > 400


def test_the_descendants_of_a_process_are_its_children_and_theirs():
    shell = subprocess.Popen(["sh", "-c", "sleep 30 & wait"])
    try:
        deadline = time.monotonic() + 10
        while len(descendants(shell.pid)) < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        (sleeper,) = descendants(shell.pid)
        mine = descendants(os.getpid())
        assert shell.pid in mine and sleeper in mine
        assert mine.index(shell.pid) < mine.index(sleeper)  # children before grandchildren
    finally:
        shell.kill()
        shell.wait()


@needs_browser
def test_a_page_that_never_yields_is_killed_at_the_deadline(tmp_path, monkeypatch):
    """The viewer's main thread held for good (an endless script): the check gives up, it does not wait forever."""
    import viptl.cli.snapshot as module

    path = tmp_path / "tiny.rrd"
    stream = rr.RecordingStream(APPLICATION_ID)
    stream.save(path)
    stream.log("play", rr.TextDocument("robot"), static=True)
    stream.flush()
    stream.disconnect()
    monkeypatch.setattr(
        module, "_screenshot", lambda devtools: devtools.send("Runtime.evaluate", {"expression": "for (;;) {}"})
    )
    started = time.monotonic()
    with pytest.raises(TimeoutError, match="no screenshot within 6 s"):
        snapshot([path], tmp_path / "hung.png", size=(400, 300), settle_s=1.0, timeout_s=1.0, hang_grace_s=5.0)
    assert time.monotonic() - started < 60
    assert not browser_processes(os.getpid())
    assert not _processes_naming(str(path))
