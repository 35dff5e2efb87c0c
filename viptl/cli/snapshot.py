"""What a person sees of a recording: the Rerun web viewer in headless Chromium, as a PNG, with its errors.

    python -m viptl.cli.snapshot outputs/runs/<run>                  # writes <run>/snapshot.png
    python -m viptl.cli.snapshot outputs/multirun/<sweep>/*/recording*.rrd --out sweep.png

Serves the recording (every segment of a run folder, or the ``.rrd`` files given) with
``rerun --serve-web`` on free local ports, opens the web viewer in headless Chromium (Debian's
``chromium``; WebGL through SwiftShader), waits until the view stops changing, and writes a
screenshot. Requests to anything but the local servers (the viewer's fonts, update check,
telemetry, example list) are answered empty, so the check runs offline and reads only the
recording. Prints the viewer's console errors and the views that show an error (the viewer draws
a view's error as a box of a colour nothing else in the layout uses: ``ERROR_BOX_RGB``), and exits
with status 1 when there is either, 2 when the browser or the viewer cannot be started or the
page hangs (no screenshot a minute past ``--timeout``: the browser is killed, nothing waits forever).

Needs the ``snapshot`` extra (``pip install -e ".[snapshot]"``: Playwright's Python package,
which drives the system Chromium; no browser is downloaded) and ``apt-get install chromium``.
"""

from __future__ import annotations

import argparse
import base64
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from viptl.recording.layout import FIRST_SEGMENT, existing_segments

ERROR_BOX_RGB = (253, 230, 238)
"""The fill of the box in which the Rerun viewer (0.41, light theme) shows a view's error."""
ERROR_BOX_MIN_PIXELS = 400
"""Pixels of ``ERROR_BOX_RGB`` (within 3 grey levels per channel) that make an error box (one is ~15,000 at 1600 px)."""
CHROMIUM_ARGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox")


@dataclass
class Snapshot:
    """What :func:`snapshot` saw.

    Attributes:
        png: the screenshot's path.
        console_errors: the viewer's console errors and uncaught page errors, in order.
        error_box_pixels: pixels of the screenshot in the colour of a view's error box.
        seconds: from opening the page to the screenshot.
    """

    png: Path
    console_errors: list[str] = field(default_factory=list)
    error_box_pixels: int = 0
    seconds: float = 0.0

    @property
    def view_errors(self) -> bool:
        """Whether a view shows an error (its error box is on the screenshot)."""
        return self.error_box_pixels >= ERROR_BOX_MIN_PIXELS

    @property
    def ok(self) -> bool:
        return not self.console_errors and not self.view_errors


def recording_files(paths: list[Path]) -> list[Path]:
    """The ``.rrd`` files to serve: every segment of each run folder given, and each file given."""
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            segments = [p for _, p in existing_segments(path / FIRST_SEGMENT)]
            if not segments:
                raise FileNotFoundError(f"{path} holds no {FIRST_SEGMENT}: run with logger=rerun (the default).")
            files += segments
        elif path.suffix == ".rrd" and path.is_file():
            files.append(path)
        else:
            raise FileNotFoundError(f"{path} is neither a run folder nor an .rrd file.")
    return files


def error_box_pixels(png: Path) -> int:
    """Pixels of ``png`` within 3 grey levels (per channel) of :data:`ERROR_BOX_RGB`."""
    import cv2

    image = cv2.imread(str(png))
    if image is None:
        raise ValueError(f"{png} is not an image.")
    rgb = image[..., ::-1].astype(int)
    return int(np.all(np.abs(rgb - np.array(ERROR_BOX_RGB)) <= 3, axis=-1).sum())


def find_chromium(path: str | None = None) -> str:
    """The Chromium executable: ``path``, else ``chromium`` or ``chromium-browser`` on the PATH."""
    found = path or shutil.which("chromium") or shutil.which("chromium-browser")
    if not found or not Path(found).exists():
        raise FileNotFoundError(
            "No Chromium found: install Debian's (apt-get install chromium) or pass --chromium /path/to/chromium."
        )
    return found


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_for_http(url: str, process: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"rerun --serve-web exited with status {process.returncode} before serving {url}.")
        try:
            with urllib.request.urlopen(url, timeout=1):
                return
        except OSError:
            time.sleep(0.2)
    raise TimeoutError(f"The Rerun web viewer did not answer at {url} within {timeout_s:g} s.")


def snapshot(
    files: list[Path],
    png: Path,
    size: tuple[int, int] = (1600, 1000),
    settle_s: float = 4.0,
    timeout_s: float = 120.0,
    chromium: str | None = None,
    hang_grace_s: float = 60.0,
) -> Snapshot:
    """Serve ``files``, open them in headless Chromium and write what it shows to ``png``.

    Args:
        files: the ``.rrd`` files (:func:`recording_files`).
        png: where the screenshot goes.
        size: the browser window, (width, height) px.
        settle_s: the view counts as loaded once two screenshots this far apart are the same.
        timeout_s: the screenshot is taken after this long even if the view keeps changing.
        chromium: the Chromium executable (:func:`find_chromium`).
        hang_grace_s: a browser that has not given its last screenshot ``hang_grace_s`` after
            ``timeout_s`` hangs (a page that never yields its main thread): its processes are
            killed and :class:`TimeoutError` raised, so that the check never waits forever.
    """
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    executable = find_chromium(chromium)
    web, grpc = _free_port(), _free_port()
    command = [_rerun(), "--serve-web", "--web-viewer-port", str(web), "--port", str(grpc), *map(str, files)]
    # Its own process group: ``rerun`` runs the viewer's server as a child process, which must go with it.
    server = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    result = Snapshot(png=png)
    hung = threading.Event()
    try:
        _wait_for_http(f"http://127.0.0.1:{web}/", server, 30.0)
        source = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        url = f"http://127.0.0.1:{web}/?url={source}"
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=executable, args=list(CHROMIUM_ARGS))
            try:
                page = browser.new_page(viewport={"width": size[0], "height": size[1]})
                page.route(lambda u: urllib.parse.urlsplit(u).hostname != "127.0.0.1", _answer_empty)
                page.on("console", lambda m: result.console_errors.append(m.text) if m.type == "error" else None)
                page.on("pageerror", lambda e: result.console_errors.append(f"uncaught: {e}"))
                started = time.monotonic()
                deadline = threading.Timer(timeout_s + hang_grace_s, _kill_browsers, args=(os.getpid(), hung))
                deadline.daemon = True
                deadline.start()
                try:
                    page.goto(url)
                    devtools = page.context.new_cdp_session(page)
                    previous = None
                    while True:
                        page.wait_for_timeout(settle_s * 1000)
                        shot = _screenshot(devtools)
                        if shot == previous or time.monotonic() - started > timeout_s:
                            break
                        previous = shot
                except PlaywrightError as error:
                    if hung.is_set():
                        raise TimeoutError(
                            f"The browser gave no screenshot within {timeout_s + hang_grace_s:g} s (the page hangs); "
                            "its processes were killed."
                        ) from error
                    raise
                finally:
                    deadline.cancel()
                png.parent.mkdir(parents=True, exist_ok=True)
                png.write_bytes(shot)
                result.seconds = time.monotonic() - started
            finally:
                try:
                    browser.close()
                except PlaywrightError:  # killed as hung: nothing left to close
                    if not hung.is_set():
                        raise
    finally:
        _stop(server)
    result.error_box_pixels = error_box_pixels(png)
    return result


def _screenshot(devtools) -> bytes:
    """The page as PNG bytes, through the DevTools protocol.

    Not ``page.screenshot``: that first waits for ``document.fonts.ready`` on the page's main thread,
    which the viewer's render loop can hold for longer than Playwright's 30 s on a busy machine; the
    compositor's frame comes without it.
    """
    return base64.b64decode(devtools.send("Page.captureScreenshot", {"format": "png"})["data"])


def descendants(pid: int) -> list[int]:
    """Process ids of every live descendant of ``pid`` (from ``/proc``: Linux), children before grandchildren."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parent = int(stat.read_text().rsplit(")", 1)[1].split()[1])  # the name, in (), may hold spaces
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(parent, []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(0), []):
            found.append(child)
            todo.append(child)
    return found


def browser_processes(pid: int) -> list[int]:
    """Process ids of the Chromium processes below ``pid`` (their command name holds "chrom")."""
    found = []
    for child in descendants(pid):
        try:
            if "chrom" in Path(f"/proc/{child}/comm").read_text():
                found.append(child)
        except OSError:  # gone meanwhile
            continue
    return found


def _kill_browsers(pid: int, hung: threading.Event) -> None:
    """Kill the Chromium processes below ``pid`` (a hung page): Playwright's pending call then fails."""
    hung.set()
    for child in browser_processes(pid):
        try:
            os.kill(child, signal.SIGKILL)
        except ProcessLookupError:
            continue


def _stop(server: subprocess.Popen) -> None:
    """End the server and every process it started (its process group): SIGTERM, then SIGKILL after 10 s."""
    for sig, wait_s in ((signal.SIGTERM, 10), (signal.SIGKILL, 5)):
        try:
            os.killpg(server.pid, sig)
        except ProcessLookupError:
            break
        try:
            server.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            continue
        try:  # the group may outlive its leader a moment
            os.killpg(server.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)


def _rerun() -> str:
    """The ``rerun`` command of this environment (installed with rerun-sdk beside this Python)."""
    beside = Path(sys.executable).with_name("rerun")
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if not found:
        raise FileNotFoundError("The rerun command was not found: pip install rerun-sdk (viptl's dependency).")
    return found


def _answer_empty(route) -> None:
    """Answer a request to the internet with an empty document of the kind asked for (JSON, CSS or nothing)."""
    path = urllib.parse.urlsplit(route.request.url).path
    if path.endswith(".json") or "api." in route.request.url:
        route.fulfill(status=200, content_type="application/json", body="[]" if "manifest" in path else "{}")
    elif "css" in path:
        route.fulfill(status=200, content_type="text/css", body="")
    else:
        route.fulfill(status=204, body="")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m viptl.cli.snapshot", description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="+", type=Path, help="a run folder, or .rrd files (a sweep's, together)")
    parser.add_argument("--out", type=Path, default=None, help="the PNG (default: <run folder>/snapshot.png)")
    parser.add_argument("--width", type=int, default=1600)
    parser.add_argument("--height", type=int, default=1000)
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds at most before the screenshot")
    parser.add_argument("--chromium", default=None, help="the Chromium executable (default: chromium on the PATH)")
    args = parser.parse_args(argv)
    try:
        files = recording_files(args.paths)
        first = args.paths[0]
        out = args.out or (first / "snapshot.png" if first.is_dir() else first.with_name("snapshot.png"))
        result = snapshot(files, out, (args.width, args.height), timeout_s=args.timeout, chromium=args.chromium)
    except (FileNotFoundError, RuntimeError, TimeoutError, ImportError) as error:
        hint = " (pip install -e '.[snapshot]')" if isinstance(error, ImportError) else ""
        print(f"snapshot: {error}{hint}", file=sys.stderr)
        return 2
    print(f"{result.png}: {len(files)} recording file(s), {result.seconds:.0f} s to load")
    for message in result.console_errors:
        print(f"console error: {message.splitlines()[0][:300]}")
    if result.view_errors:
        print(f"a view shows an error ({result.error_box_pixels} px of its error box): see {result.png}")
    print("ok" if result.ok else "NOT OK")
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
