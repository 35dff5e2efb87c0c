"""Where a trial's time goes: a warm run of ``python run.py`` with timers around each part of a trial.

    python -m benchmarks.trial_profile                          # wiping, rope, stirring: 50 trials each
    python -m benchmarks.trial_profile --tasks rope --trials 20 logger=none

Figures: ``benchmarks/results/trial_profile.md``.

Each task's run is ``run.py``'s own (the config composed from ``conf/`` as ``run.py`` composes it,
overrides applied, into a scratch run folder; the cache is the config's, so a filled cache makes
this the warm run), with timers around the functions a trial calls. Each part's time is its own,
less the parts it calls (the objective's time excludes the keypoint inference it asks for):

* **simulation**: MuJoCo's physics steps (``Physics.step``);
* **rendering**: the time the trial spends on its frames: handing each frame's state to the
  frame thread that draws it beside the physics (``FrameThread.draw``, which waits when the
  thread is behind) and waiting for the last frames when the episode ends (``EpisodeLog.rollout``),
  or drawing them itself (``render_frame``, a closed loop's frames);
* **drawn beside** (not a part of the trial's time): the frame thread's own drawing time
  (``FrameDrawer.draw`` on that thread), which overlaps the simulation;
* **keypoint inference**: the keypoint model on the execution's frames (``KeypointDetector``);
* **objective**: the rest of the objective (alignment, distances);
* **proposal** and **tell**: the search's ``ask`` (the acquisition) and ``tell`` (its model update);
* **policy**: waypoints to a skill and its trajectory (``skill_from_params``, ``trajectory``);
* **score and effect**: the hidden score and the task's effect (``Evaluator``, ``task.effect``);
* **recording**: the Rerun recorder's trial (``logger=rerun``, the default);
* **run folder**: ``trials.csv``, ``features.jsonl``, ``best_policy.npz``;
* **rest**: the trial's wall time less all of the above (the control loop, the episode's
  bookkeeping, logging).

Prints per task the median and mean trial, the share of each part, and the wall time of the whole
warm run (assembly included) and of its trials. Targets (issue: speed): a trial <= 1 s median on
wiping and <= 1.5 s on the rope and stirring; the warm 50-trial run on wiping <= 60 s.
"""

from __future__ import annotations

import contextlib
import functools
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import compose

PARTS = (
    "simulation",
    "rendering",
    "keypoint inference",
    "objective",
    "proposal",
    "tell",
    "policy",
    "score and effect",
    "recording",
    "run folder",
)


class Timers:
    """Exclusive time per part: a part's time less that of the parts called inside it, while ``active``."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)
        self.active = False
        self._stack: list[list[float]] = []  # [start, time of the parts called inside]
        self.beside = 0.0  # seconds drawn on the frame thread

    def wrap_beside(self, fn):
        """Time ``fn`` when another thread than the main one calls it (the frame thread), into ``beside``."""

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if not self.active or threading.current_thread() is threading.main_thread():
                return fn(*args, **kwargs)
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.beside += time.perf_counter() - start

        return timed

    def wrap(self, part: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if not self.active:
                return fn(*args, **kwargs)
            frame = [time.perf_counter(), 0.0]
            self._stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                self._stack.pop()
                elapsed = time.perf_counter() - frame[0]
                self.totals[part] += elapsed - frame[1]
                if self._stack:
                    self._stack[-1][1] += elapsed

        return timed


def profile(task: str, trials: int, overrides: list[str]) -> dict:
    """Run ``task`` for ``trials`` trials with the timers in place; the totals and each trial's wall time."""
    import viptl.run.experiment as experiment
    import viptl.run.loop as loop
    from viptl.backends.base import EpisodeLog
    from viptl.backends.mujoco.backend import MujocoBackend
    from viptl.backends.mujoco.frames import FrameDrawer, FrameThread
    from viptl.backends.mujoco.physics import Physics
    from viptl.objectives.keypoint import KeypointObjective
    from viptl.objectives.trajectory import TrajectoryObjective
    from viptl.perception.detector import KeypointDetector
    from viptl.policy.rhythmic import RhythmicPolicy
    from viptl.policy.skill import RhythmicSkill
    from viptl.recording.rerun_recorder import RerunRecorder
    from viptl.run.folder import RunFolder
    from viptl.score import Evaluator

    timers = Timers()
    walls: list[float] = []
    patches = [
        (Physics, "step", "simulation"),
        (MujocoBackend, "render_frame", "rendering"),
        (FrameThread, "draw", "rendering"),
        (EpisodeLog, "rollout", "rendering"),
        (KeypointDetector, "__call__", "keypoint inference"),
        (KeypointObjective, "__call__", "objective"),
        (TrajectoryObjective, "__call__", "objective"),
        (RhythmicPolicy, "skill_from_params", "policy"),
        (RhythmicSkill, "trajectory", "policy"),
        (Evaluator, "__call__", "score and effect"),
        (loop, "task_effect", "score and effect"),
        (RerunRecorder, "trial", "recording"),
        (RunFolder, "append", "run folder"),
        (RhythmicSkill, "save", "run folder"),
    ]
    real_strategy_for, real_run_trials = loop.strategy_for, loop.run_trials

    def strategy_for(components, folder):
        strategy = real_strategy_for(components, folder)
        optimizer = getattr(strategy, "optimizer", None)
        if optimizer is not None:  # a skill search: time its ask and tell on the instance
            optimizer.ask = timers.wrap("proposal", optimizer.ask)
            optimizer.tell = timers.wrap("tell", optimizer.tell)
        real_act = strategy.act

        def act(trial):
            walls.append(time.perf_counter())
            return real_act(trial)

        strategy.act = act
        return strategy

    def run_trials(*args, **kwargs):
        timers.active = True
        try:
            return real_run_trials(*args, **kwargs)
        finally:
            timers.active = False
            walls.append(time.perf_counter())

    cfg = compose([f"task={task}", f"trials={trials}", *overrides])
    replacements = [(owner, name, timers.wrap(part, getattr(owner, name))) for owner, name, part in patches]
    replacements += [(experiment, "strategy_for", strategy_for), (experiment, "run_trials", run_trials)]
    replacements += [(FrameDrawer, "draw", timers.wrap_beside(FrameDrawer.draw))]
    with contextlib.ExitStack() as stack:
        for owner, name, replacement in replacements:
            stack.callback(setattr, owner, name, getattr(owner, name))
            setattr(owner, name, replacement)
        folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="trial_profile_")))
        started = time.perf_counter()
        experiment.run(cfg, output_dir=folder / "run")
        run_s = time.perf_counter() - started
    per_trial = np.diff(walls)
    return {
        "totals": dict(timers.totals),
        "beside": timers.beside,
        "walls": per_trial,
        "run_s": run_s,
        "trials_s": float(per_trial.sum()),
    }


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_tasks(default=["wiping", "rope", "stirring"])
    parser.add_argument("--trials", type=int, default=50, help="trials per run")
    args = parser.parse_args()
    results = {task: profile(task, args.trials, args.overrides) for task in args.tasks}
    header = " | ".join(PARTS)
    print(f"\n| task | trials | median trial s | mean trial s | {header} | rest | drawn beside | trials s | run s |")
    print(f"|---|---|---|---|{'---|' * len(PARTS)}---|---|---|---|")
    for task, r in results.items():
        walls, totals = r["walls"], r["totals"]
        n = len(walls)
        mean = float(walls.mean())
        shares = [totals.get(part, 0.0) / n for part in PARTS]
        rest = mean - sum(shares)
        cells = " | ".join(f"{s:.3f} ({100 * s / mean:.0f} %)" for s in shares)
        print(
            f"| {task} | {n} | {np.median(walls):.2f} | {mean:.2f} | {cells} | {rest:.3f} ({100 * rest / mean:.0f} %) "
            f"| {r['beside'] / n:.3f} | {r['trials_s']:.0f} | {r['run_s']:.0f} |"
        )
    print("\nPart columns: seconds per trial (share of the mean trial); drawn beside: the frame thread's seconds per")
    print("trial, overlapping the simulation (not in the trial's time). Targets: median trial <= 1 s on wiping,")
    print("<= 1.5 s on the rope and stirring; the warm 50-trial run on wiping <= 60 s.")


if __name__ == "__main__":
    main()
