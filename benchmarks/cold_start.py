"""The README's main command, cold (an empty cache) and warm (everything cached), stage by stage.

    python -m benchmarks.cold_start                 # python run.py on the defaults: cold, then warm
    python -m benchmarks.cold_start --compare       # also with play generated one embodiment after the other
    python -m benchmarks.cold_start trials=10       # overrides go to run.py

Figures: ``benchmarks/results/cold_start.md`` (``--out``: rows are appended as they finish).

Each variant runs ``python run.py`` as a user types it (plus ``perception.device=<--device>``),
with a fresh ``paths.cache_dir`` and run folder in a temporary directory, and reads the stages
from its log: play generation, keypoint training, everything before the first trial (demo,
periods, the imagined warm start, play keypoints), the trials, and the process's wall time
(imports included, install excluded). Then it runs the same command again on the filled cache
(warm). Targets on 2 cores: cold <= 5 min, warm <= 60 s.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import ROOT

STAGES = {
    "play_s": re.compile(r"play: \S+ generated in (\d+) s"),
    "training_s": re.compile(r"keypoint model: trained in (\d+) s"),
}
STAMP = re.compile(r"^\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3})\]")


def _stamp(line: str) -> float | None:
    m = STAMP.match(line)
    return None if m is None else datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()


def measure(cache: Path, folder: Path, overrides: list[str]) -> dict:
    """Run ``python run.py`` once and return its wall seconds and the stages found in its log."""
    cmd = [sys.executable, "run.py", f"paths.cache_dir={cache}", f"hydra.run.dir={folder}", *overrides]
    started = time.time()
    result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env={**os.environ})
    wall = time.time() - started
    if result.returncode != 0:
        raise SystemExit(f"run.py failed ({result.returncode}):\n{result.stderr[-3000:]}")
    log = (folder / "run.log").read_text()
    out = {"wall_s": wall}
    for key, pattern in STAGES.items():
        found = pattern.findall(log)
        out[key] = float(sum(map(float, found))) if found else 0.0
    lines = log.splitlines()
    first_trial = next((_stamp(line) for line in lines if " - trial 1/" in line), None)
    done = next((_stamp(line) for line in lines if " - done: " in line), None)
    out["before_trials_s"] = None if first_trial is None else first_trial - started
    out["trials_s"] = None if first_trial is None or done is None else done - first_trial
    return out


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_argument(
        "--compare", action="store_true", help="also run with workers=1 (play generated one embodiment after the other)"
    )
    parser.add_device()
    parser.add_out(ROOT / "benchmarks" / "results" / "cold_start.md", "markdown file the rows are appended to")
    args = parser.parse_args()
    overrides = [f"perception.device={args.device}", *args.overrides]
    variants = {"parallel play (default)": []}
    if args.compare:
        variants["workers=1"] = ["workers=1"]
    header = (
        "| variant | run | wall, s | play, s | training, s | start to trial 1, s | trials, s | target |\n"
        "|---|---|---|---|---|---|---|---|\n"
    )
    new_file = not args.out.exists()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "a") as f:
        if new_file:
            f.write("# Cold and warm start of `python run.py` (python -m benchmarks.cold_start)\n")
        f.write(f"\n{datetime.now():%Y-%m-%d %H:%M}, {os.cpu_count()} cores, overrides {overrides}\n\n{header}")
    print(header, end="")
    for name, extra in variants.items():
        with tempfile.TemporaryDirectory(prefix="viptl-cold-") as tmp:
            for run, target in (("cold", 300), ("warm", 60)):
                m = measure(Path(tmp) / "cache", Path(tmp) / run, [*overrides, *extra])
                fmt = lambda v: "—" if v is None else f"{v:.0f}"  # noqa: E731
                row = (
                    f"| {name} | {run} | {m['wall_s']:.0f} | {fmt(m['play_s'])} | {fmt(m['training_s'])} | "
                    f"{fmt(m['before_trials_s'])} | {fmt(m['trials_s'])} | "
                    f"≤ {target} ({'met' if m['wall_s'] <= target else 'missed'}) |\n"
                )
                print(row, end="", flush=True)
                with open(args.out, "a") as f:
                    f.write(row)


if __name__ == "__main__":
    main()
