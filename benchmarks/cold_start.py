"""The README's main command, cold (an empty cache) and warm (everything cached), stage by stage.

    python benchmarks/cold_start.py                 # python run.py on the defaults: cold, then warm
    python benchmarks/cold_start.py --compare       # also the old path: play generated one embodiment after the other
    python benchmarks/cold_start.py trials=10       # overrides go to run.py

Each variant runs ``python run.py`` as a user types it, with a fresh ``paths.cache_dir`` and run
folder in a temporary directory, and reads the stages from its log: play generation, keypoint
training, everything before the first trial (demo, periods, the imagined warm start, play
keypoints), the trials, and the process's wall time (imports included, install excluded). Then
it runs the same command again on the filled cache (warm). Targets (issue 15, 2 cores): cold
<= 6 min, warm <= 2 min. Rows are appended to ``--out`` as they finish.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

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
    first_trial = next((_stamp(l) for l in lines if " - trial 1/" in l), None)
    done = next((_stamp(l) for l in lines if " - done: " in l), None)
    out["before_trials_s"] = None if first_trial is None else first_trial - started
    out["trials_s"] = None if first_trial is None or done is None else done - first_trial
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--compare", action="store_true", help="also run the old path (workers=1: play one embodiment after the other)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "cold_start.md")
    parser.add_argument("overrides", nargs="*", help="config overrides for run.py")
    args = parser.parse_args()
    variants = {"parallel play (default)": []}
    if args.compare:
        variants["old path: workers=1"] = ["workers=1"]
    header = ("| variant | run | wall, s | play, s | training, s | start to trial 1, s | trials, s | target |\n"
              "|---|---|---|---|---|---|---|---|\n")
    new_file = not args.out.exists()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "a") as f:
        if new_file:
            f.write("# Cold and warm start of `python run.py` (benchmarks/cold_start.py)\n")
        f.write(f"\n{datetime.now():%Y-%m-%d %H:%M}, {os.cpu_count()} cores, overrides {args.overrides or 'none'}\n\n{header}")
    print(header, end="")
    for name, extra in variants.items():
        with tempfile.TemporaryDirectory(prefix="viptl-cold-") as tmp:
            for run, target in (("cold", 360), ("warm", 120)):
                m = measure(Path(tmp) / "cache", Path(tmp) / run, [*args.overrides, *extra])
                fmt = lambda v: "—" if v is None else f"{v:.0f}"  # noqa: E731
                row = (f"| {name} | {run} | {m['wall_s']:.0f} | {fmt(m['play_s'])} | {fmt(m['training_s'])} | "
                       f"{fmt(m['before_trials_s'])} | {fmt(m['trials_s'])} | ≤ {target} ({'met' if m['wall_s'] <= target else 'missed'}) |\n")
                print(row, end="", flush=True)
                with open(args.out, "a") as f:
                    f.write(row)


if __name__ == "__main__":
    main()
