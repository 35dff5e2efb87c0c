"""MBIL, model-based imitation learning (a baseline of the paper): keypoint dynamics + single-step MPC.

**Model.** A :class:`~viptl.methods.keypoint_dynamics.KeypointDynamics` network predicts the
next frame's keypoints from the current keypoints, the end-effector position and the action
(the end effector's displacement until the next frame, metres). It is trained on the robot's
play (consecutive play frames, never across an episode reset: ``fit_steps`` Adam steps) before
the first trial, and after every trial it is updated with the transitions that trial observed
(``update_steps`` steps; each minibatch draws ``new_fraction`` of its samples from the trials'
transitions, the rest from play, so a few seconds of trial data are not drowned by ten minutes of
play).

**Control.** The model's time step is one play frame (``1 / play fps``), so MPC decides once per
camera frame: at decision j of an episode of J = duration x fps decisions it reads the frame's
keypoints, samples ``n_candidates`` random displacements within the speed bound's reach over one
frame (``max_speed / fps``, kept inside the workspace; the zero action is always a candidate),
predicts the keypoints each one leads to and executes the one whose prediction is closest (mean
L1) to the demo frame at the same fraction of progress, ``(j + 1) / J`` of the demo (the whole
demo, all its periods, aligned like the keypoint objective aligns videos). The chosen
displacement is streamed to the backend as ``fps``-th of a second of control steps toward the
target position, linearly interpolated. The random candidates come from a generator seeded by
``(seed, trial)``, so trial k is the same after a resume.

**Start.** An episode starts where the robot's play looked most like the demo's first frame:
the play frame whose keypoints are nearest (mean L1) to the demo's first frame, at its
end-effector position (clipped to the workspace). The model only knows the play, so that is its
best guess of where the demonstrated motion begins.

What a trial records for the update (``Episode.data``): the keypoints and end-effector positions
at every decision frame (``keypoints`` (J + 1, K, 2), ``ee`` (J + 1, 3)); the actions are their
executed displacements (which the speed bound and the workspace may have shortened).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np

from viptl.backends.base import Backend
from viptl.methods.closed_loop import ClosedLoopController, Episode
from viptl.methods.keypoint_dynamics import KeypointDynamics, Transitions, mpc_choose, sample_actions
from viptl.methods.warm_start import WarmStartData
from viptl.objectives.keypoint import progress_indices
from viptl.policy.limits import MotionLimits

log = logging.getLogger(__name__)

__all__ = ["MBILController"]


class MBILController(ClosedLoopController):
    """Single-step MPC on a learned keypoint dynamics model, updated after every trial.

    Args:
        seed: seeds the model's weights and minibatches and the MPC's candidates.
        warm_start: the run's :class:`~viptl.run.warm_start.WarmStartSource` (robot play, its keypoints
            and the demo's keypoints), or ready :class:`~viptl.methods.warm_start.WarmStartData`
            plus ``demo_keypoints`` (tests).
        keypoints: the keypoint model's source (``get()`` -> detector), for the live frames.
        duration_s: seconds an episode lasts (the experiment passes n_rep x the policy's period).
        limits: the backend's speed bound and the workspace box.
        demo_keypoints: (F_H, K, 2) keypoints of the whole demo; None reads them from ``warm_start``.
        n_candidates: random actions the MPC compares per decision (the paper's 5,000).
        data_scale: stretches of robot play the model is trained on (1: the configured play).
        hidden: width of the dynamics network's hidden layers.
        layers: number of hidden layers.
        learning_rate: Adam's step size.
        batch_size: transitions per minibatch.
        fit_steps: Adam steps on the play data before the first trial.
        update_steps: Adam steps of the update after every trial.
        new_fraction: share of each update minibatch drawn from the trials' transitions.
        reach: the candidates' radius as a fraction of ``max_speed / fps`` (how far the end effector
            can move in one frame).
    """

    def __init__(
        self,
        seed: int,
        warm_start: Callable[..., WarmStartData] | WarmStartData | None = None,
        keypoints=None,
        duration_s: float | None = None,
        limits: MotionLimits | None = None,
        demo_keypoints: np.ndarray | None = None,
        n_candidates: int = 5000,
        data_scale: int = 1,
        hidden: int = 128,
        layers: int = 2,
        learning_rate: float = 1e-3,
        batch_size: int = 256,
        fit_steps: int = 3000,
        update_steps: int = 300,
        new_fraction: float = 0.5,
        reach: float = 1.0,
    ) -> None:
        if warm_start is None or keypoints is None or duration_s is None or limits is None:
            raise ValueError(
                "optimizer=mbil needs the robot play, the keypoint model, the episode duration and the motion "
                "limits (viptl.run.experiment.run passes them)."
            )
        if n_candidates < 1 or fit_steps < 1 or update_steps < 0:
            raise ValueError(
                f"Need optimizer.n_candidates >= 1, fit_steps >= 1, update_steps >= 0; got {n_candidates}, "
                f"{fit_steps}, {update_steps}."
            )
        if int(data_scale) != data_scale or data_scale < 1:
            raise ValueError(
                f"optimizer.data_scale must be an integer >= 1 (stretches of robot play), got {data_scale}."
            )
        if not 0.0 <= new_fraction <= 1.0 or not reach > 0:
            raise ValueError(
                f"Need 0 <= optimizer.new_fraction <= 1 and optimizer.reach > 0; got {new_fraction}, {reach}."
            )
        if not duration_s > 0:
            raise ValueError(f"duration_s must be positive, got {duration_s}.")
        self.seed = int(seed)
        self._warm_start = warm_start
        self._keypoints = keypoints
        self.duration_s = float(duration_s)
        self.limits = limits
        self._demo_keypoints = demo_keypoints
        self.n_candidates = int(n_candidates)
        self.data_scale = int(data_scale)
        self.network = dict(
            hidden=int(hidden), layers=int(layers), learning_rate=float(learning_rate), batch_size=int(batch_size)
        )
        self.fit_steps, self.update_steps = int(fit_steps), int(update_steps)
        self.new_fraction, self.reach = float(new_fraction), float(reach)
        self.model: KeypointDynamics | None = None
        self._play: Transitions | None = None
        self._trials: list[Transitions] = []
        self._report: dict = {"trial_error": []}
        self._start: np.ndarray | None = None

    # --------------------------------------------------------------------------- learning
    def _prepare(self) -> None:
        """Train the dynamics model on play and find the start (once, before the first trial or update)."""
        if self.model is not None:
            return
        started = time.perf_counter()
        if isinstance(self._warm_start, WarmStartData):
            data, demo = self._warm_start, self._demo_keypoints
            if demo is None:
                raise ValueError("MBILController with ready WarmStartData needs demo_keypoints.")
        else:
            data = self._warm_start(self.data_scale)
            demo = self._demo_keypoints if self._demo_keypoints is not None else self._warm_start.demo_keypoints()
        self._demo_keypoints = np.asarray(demo, dtype=float)
        self._play = Transitions.from_sequence(data.play_keypoints, data.ee_positions, data.episode)
        self.model = KeypointDynamics(data.play_keypoints.shape[1], seed=self.seed, **self.network)
        loss = self.model.fit(self._play, self.fit_steps)
        nearest = int(np.argmin(np.abs(data.play_keypoints - self._demo_keypoints[0]).sum(-1).mean(-1)))
        self._start = np.clip(data.ee_positions[nearest], self.limits.low, self.limits.high)
        self._report.update(
            play_transitions=len(self._play),
            fit_loss=loss,
            play_error=self.model.error(self._play),
            start=self._start.tolist(),
            seconds=time.perf_counter() - started,
            data_scale=self.data_scale,
        )
        log.info(
            "mbil: dynamics model trained on %d play transitions in %.1f s (mean |error| %.4f of the image); "
            "start at %s m",
            len(self._play),
            self._report["seconds"],
            self._report["play_error"],
            np.round(self._start, 3).tolist(),
        )

    def update(self, data: dict[str, np.ndarray], trial: int) -> None:
        self._prepare()
        new = Transitions.from_sequence(data["keypoints"], data["ee"])
        if len(new) == 0:
            return
        self._trials.append(new)
        trials = Transitions.concatenate(self._trials)
        before = self.model.error(new)
        if self.update_steps:
            self.model.update(self._play, trials, self.update_steps, new_fraction=self.new_fraction)
        self._report["trial_error"].append({"trial": int(trial), "before": before, "after": self.model.error(new)})

    # --------------------------------------------------------------------------- control
    def run_episode(self, backend: Backend, trial: int) -> Episode:
        self._prepare()
        detector = self._keypoints.get() if hasattr(self._keypoints, "get") else self._keypoints
        frame_dt = 1.0 / backend.fps
        substeps = frame_dt / backend.control_dt
        if abs(substeps - round(substeps)) > 1e-6:
            raise ValueError(
                f"MBIL decides once per camera frame: 1 / fps ({frame_dt} s) must be a multiple of control_dt "
                f"({backend.control_dt} s)."
            )
        substeps = int(round(substeps))
        n_decisions = max(1, int(round(self.duration_s * backend.fps)))
        targets = self._demo_keypoints[progress_indices(len(self._demo_keypoints), n_decisions + 1)]
        rng = np.random.default_rng([self.seed, int(trial)])
        max_step = self.reach * backend.max_speed * frame_dt
        observation = backend.begin_episode(self._start)
        seen_kp, seen_ee, mpc_seconds = [], [], []
        for j in range(n_decisions):
            if observation.frame is None:
                raise RuntimeError("MBIL needs a camera frame at every decision: set backend.render=true.")
            kp = detector(observation.frame[None])[0]
            ee = observation.ee_position
            seen_kp.append(kp)
            seen_ee.append(ee)
            t0 = time.perf_counter()
            actions = sample_actions(rng, self.n_candidates, max_step, ee, self.limits.low, self.limits.high)
            index, _, _ = mpc_choose(self.model, kp, ee, targets[j + 1], actions)
            mpc_seconds.append(time.perf_counter() - t0)
            goal = ee + actions[index]
            for i in range(1, substeps + 1):
                observation = backend.step(ee + (goal - ee) * (i / substeps))
        if observation.frame is not None:
            seen_kp.append(detector(observation.frame[None])[0])
            seen_ee.append(observation.ee_position)
        rollout = backend.end_episode()
        self._report["mpc_ms_median"] = 1000 * float(np.median(mpc_seconds))
        return Episode(rollout=rollout, data={"keypoints": np.stack(seen_kp), "ee": np.stack(seen_ee)})

    def describe(self) -> dict:
        return {k: (list(v) if isinstance(v, list) else v) for k, v in self._report.items()}
