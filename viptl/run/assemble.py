"""Build a run's components from its config: the one place where the config becomes objects.

:func:`assemble` reads the demo, counts its periods, builds the backend, the policy, the
objective and the method (``optimizer=``) in a fixed order, writes what the run folder records
about them (``demo.mp4``, ``periodicity.json``, ``demo_period.mp4``, ``onset.json``, ``demo_start.json``, the
method's own artefacts), and returns them as :class:`Components`. Artefacts (play data, the
keypoint model) are built only when a component asks for them (:mod:`viptl.artifacts`).
"""

from __future__ import annotations

import inspect
import logging
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig

from viptl.artifacts.chain import Artifacts, KeypointModelSource
from viptl.core.types import Video
from viptl.data.demo import Demo
from viptl.data.play import play_summary
from viptl.data.video import write_video
from viptl.methods.closed_loop import ClosedLoopController
from viptl.periodicity.base import PeriodEstimate, single_period_clip
from viptl.periodicity.fixed import FixedPeriods
from viptl.periodicity.hand import HandPeriod, refine_with_hand
from viptl.policy.demo_start import read_demo_start, rest_keypoints
from viptl.policy.limits import MotionLimits
from viptl.policy.onset import estimate_onset
from viptl.recording.base import RunStart
from viptl.run.folder import RunFolder
from viptl.run.inputs import MethodInputs
from viptl.run.warm_start import WarmStartSource
from viptl.score import Evaluator
from viptl.tasks.base import Task

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Components:
    """Everything a run's trials use, built from the config by :func:`assemble`.

    Attributes:
        task: the task (scene, bounds, effect, hidden exemplary motion).
        artifacts: the run's artefact chain (demo, play data, keypoint model).
        demo: the human demonstration.
        periods: the demo's period estimate; n_rep = ``periods.n_periods``.
        periodicity: what ``periodicity.json`` records about it.
        backend: where trials are executed (a context manager).
        policy: waypoints -> skill (the rhythmic DMP unrolled n_rep periods).
        bounds: (2, 3 L) the waypoint search box, metres.
        objective: what the method maximises.
        method: the optimizer (ask/tell) or the closed-loop controller ``optimizer=`` names.
        evaluate: the hidden score of an execution against the demo's exemplary trajectory.
        keypoints: the keypoint model source (loads the model on first use).
        reads_play: whether the method reads the play data (so the recording shows it).
    """

    task: Task
    artifacts: Artifacts
    demo: Demo
    periods: PeriodEstimate
    periodicity: dict
    backend: Any
    policy: Any
    bounds: np.ndarray
    objective: Any
    method: Any
    evaluate: Evaluator
    keypoints: KeypointModelSource
    reads_play: bool

    @property
    def closed_loop(self) -> bool:
        """Whether the method drives the backend step by step instead of proposing skills."""
        return isinstance(self.method, ClosedLoopController)


def assemble(cfg: DictConfig, task: Task, folder: RunFolder, play_workers: int | None) -> Components:
    """Build the run's components from ``cfg`` and write what the run folder records about them.

    Args:
        cfg: the composed config.
        task: ``cfg.task`` instantiated.
        folder: the run folder.
        play_workers: processes that share the episodes of missing play data (None: one per core).
    """
    estimator = instantiate(cfg.periodicity)
    artifacts = Artifacts.from_config(cfg, task, play_workers=play_workers)
    demo = artifacts.demo()
    write_video(folder.root / "demo.mp4", demo.video)
    log.info(
        "demo: %s, %d frames at %.1f fps (%.1f s)", demo.source, len(demo.video), demo.video.fps, demo.video.duration_s
    )
    periods, hand = demo_periods(estimator, demo)
    periodicity = periodicity_record(periods, demo, type(estimator).__name__, hand)
    folder.write_json("periodicity.json", periodicity)
    clip = single_period_clip(len(demo.video), periods)
    write_video(folder.root / "demo_period.mp4", Video(frames=demo.video.frames[clip], fps=demo.video.fps))
    log.info(
        "periodicity (%s): n_rep=%d periods of %.2f frames (%.2f s), confidence %.2f; "
        "single-period clip = frames %d-%d",
        periodicity["estimator"],
        periods.n_periods,
        periods.period_frames,
        periodicity["period_s"],
        periods.confidence,
        clip.start,
        clip.stop - 1,
    )
    warn_of_alternatives(periods)
    n_rep = periods.n_periods
    backend = trial_backend(cfg, task)
    low, high = backend.box if backend.box is not None else (task.workspace.low, task.workspace.high)
    limits = MotionLimits(backend.max_speed, low, high, start=task.home)
    keypoints = KeypointModelSource(artifacts)  # trained or loaded only when a component asks for it
    policy_factory = instantiate(cfg.policy)
    demo_tracks = DemoTracks(keypoints, demo)
    settings = {"onset": demo_onset(policy_factory, periods, demo_tracks, folder)}
    if policy_factory.keywords.get("approach") is None:  # how this task's skills start, unless policy.approach says
        settings["approach"] = demo_approach(policy_factory, task, artifacts, periods, keypoints, demo_tracks, folder)
    policy = policy_factory(
        n_waypoints=task.n_waypoints,
        n_periods=n_rep,
        period_s=task.period_s,
        limits=limits,
        **{k: v for k, v in settings.items() if v is not None},
    )
    bounds = np.array(task.parameter_bounds, dtype=float)  # (2, 3 L): the policy's parameters are the waypoints
    objective = make_objective(cfg, task, demo, keypoints, periods)
    factory = instantiate(cfg.optimizer)
    inputs = MethodInputs(
        bounds=bounds,
        seed=int(cfg.seed),
        warm_start=WarmStartSource(artifacts, demo, periods, keypoints, onset=policy.onset),
        objective_form=objective.form,
        keypoints=keypoints,
        duration_s=n_rep * task.period_s,  # a closed-loop episode lasts as long as a policy's execution
        limits=limits,
    )
    given = inputs.for_factory(factory)
    method = factory(**given)
    method.save_artifacts(folder.root)
    log.info(
        "task=%s (L=%d, %d periods of %.2f s, %d parameters) backend=%s objective=%s optimizer=%s seed=%d trials=%d",
        task.name,
        task.n_waypoints,
        n_rep,
        task.period_s,
        0 if isinstance(method, ClosedLoopController) else bounds.shape[1],
        cfg.backend._target_.rsplit(".", 1)[-1],
        type(objective).__name__,
        type(method).__name__,
        cfg.seed,
        cfg.trials,
    )
    evaluate = Evaluator.for_demo(task, demo, policy.dt)
    if not evaluate.available:
        log.info(
            "the demo (%s) has no exemplary trajectory: executions are not scored (score cells stay empty)", demo.source
        )
    return Components(
        task=task,
        artifacts=artifacts,
        demo=demo,
        periods=periods,
        periodicity=periodicity,
        backend=backend,
        policy=policy,
        bounds=bounds,
        objective=objective,
        method=method,
        evaluate=evaluate,
        keypoints=keypoints,
        reads_play="warm_start" in given,
    )


def trial_backend(cfg: DictConfig, task: Task):
    """The backend the trials run on: ``cfg.backend`` for ``task``, drawing no agent masks where it can skip them
    (nothing a trial computes reads them; the demo and the play, which the keypoint model trains on, keep them)."""
    factory = instantiate(cfg.backend)
    if "masks" in inspect.signature(get_class(cfg.backend._target_)).parameters:
        return factory(task=task, masks=False)
    return factory(task=task)


def is_closed_loop(cfg: DictConfig) -> bool:
    """Whether ``optimizer=`` names a closed-loop controller (:mod:`viptl.methods.closed_loop`) rather than a search."""
    return issubclass(get_class(cfg.optimizer._target_), ClosedLoopController)


def make_objective(cfg: DictConfig, task: Task, demo: Demo, keypoints: KeypointModelSource, periods: PeriodEstimate):
    """The run's objective: ``cfg.objective`` given the task, the demo, the keypoint model and the demo's periods.

    Every objective gets n_rep; one that aligns by phase (``objective=keypoint``) also the demo's
    period in frames.
    """
    factory = instantiate(cfg.objective)
    accepts = inspect.signature(factory).parameters
    extra = {"period_frames": periods.period_frames} if "period_frames" in accepts else {}
    return factory(task=task, demo=demo, keypoints=keypoints, n_rep=periods.n_periods, **extra)


class DemoTracks:
    """The demo's keypoint tracks, (F, K, 2), computed once on first use; the first caller says what needs them
    (:meth:`KeypointModelSource.get`'s ``reason``, logged when the model is trained for it)."""

    def __init__(self, keypoints: KeypointModelSource, demo: Demo) -> None:
        self._keypoints, self._demo, self._tracks = keypoints, demo, None

    def __call__(self, reason: str) -> np.ndarray:
        if self._tracks is None:
            self._tracks = self._keypoints.get(reason)(self._demo.video.frames)
        return self._tracks


def demo_onset(policy_factory, periods: PeriodEstimate, demo_tracks: DemoTracks, folder: RunFolder) -> float | None:
    """The policy's onset (periods) read from the demo when ``policy.onset_from_demo``, else None.

    Reads the demo's keypoint tracks (:func:`viptl.policy.onset.estimate_onset`), writes
    ``onset.json`` and logs the estimate. A demo with too few cycles to tell keeps ``policy.onset``.
    """
    arguments = policy_factory.keywords
    if not arguments.get("onset_from_demo", False):
        return None
    configured = float(arguments.get("onset", 0.0))
    reason = (
        "the policy's onset read from the demo (policy.onset_from_demo=false skips that reading; "
        "the objective or the search may still need the model)"
    )
    estimate = estimate_onset(demo_tracks(reason), periods)
    onset = configured if estimate.onset is None else estimate.onset
    folder.write_json("onset.json", {**estimate.record(), "onset_used_periods": onset})
    if estimate.onset is None:
        log.warning(
            "policy.onset_from_demo: the demo has too few moving cycles (%d) to read an onset from; "
            "policy.onset=%g is used",
            len(estimate.cycle_starts),
            configured,
        )
    else:
        log.info(
            "policy onset from the demo: %.3f periods (first cycle's keypoint excursion %.2f of the later cycles')",
            onset,
            estimate.ratio if estimate.ratio is not None else float("nan"),
        )
    return onset


def demo_approach(
    policy_factory,
    task: Task,
    artifacts: Artifacts,
    periods: PeriodEstimate,
    keypoints: KeypointModelSource,
    demo_tracks: DemoTracks,
    folder: RunFolder,
) -> float:
    """The policy's approach (periods): ``task.approach``, or 0 when ``policy.approach_from_demo`` reads
    that the demo does not start at rest.

    Reads the demo's first frame against the robot play's first frames
    (:func:`viptl.policy.demo_start.read_demo_start`) only for a task with an approach, writes
    ``demo_start.json`` and logs the reading. A demo with nothing to compare keeps ``task.approach``.
    """
    if task.approach == 0.0 or not policy_factory.keywords.get("approach_from_demo", False):
        return task.approach
    reason = (
        "the policy's approach read from the demo (policy.approach_from_demo=false skips that reading; "
        "the objective or the search may still need the model)"
    )
    tracks = demo_tracks(reason)
    rest = rest_keypoints(artifacts.play_keypoints(keypoints.get(), "robot"), artifacts.play_episodes("robot"))
    start = read_demo_start(tracks, rest, periods)
    approach = 0.0 if start.at_rest is False else task.approach
    folder.write_json(
        "demo_start.json", {**start.record(), "task_approach_periods": task.approach, "approach_used_periods": approach}
    )
    if start.at_rest is None:
        log.warning(
            "policy.approach_from_demo: the demo has no moving cycle to compare its first frame with; "
            "task.approach=%g is used",
            task.approach,
        )
    else:
        log.info(
            "policy approach from the demo: %g periods (the first frame is %.2f from the scene at rest, the motion's "
            "excursion %.2f: %s)",
            approach,
            start.distance,
            start.excursion,
            "the demo starts at rest" if start.at_rest else "the demonstrator started mid-cycle",
        )
    return approach


def demo_periods(estimator, demo: Demo) -> tuple[PeriodEstimate, HandPeriod | None]:
    """The demo's periods: the estimator's count, and its period refined from the demonstrator's hand.

    :func:`viptl.periodicity.hand.refine_with_hand` reads the demo's agent masks; where the hand cannot
    tell (no masks, the hand out of view, no clear period) the estimated period stays, and the log
    says why. A period given by the user (``periodicity=fixed periodicity.period_frames=...``) is kept
    as given (the returned HandPeriod is then None).
    """
    periods = estimator.estimate_frames(demo.video.frames)
    if isinstance(estimator, FixedPeriods) and estimator.period_frames is not None:
        return periods, None
    refined, hand = refine_with_hand(periods, demo.video.agent_masks)
    if hand.period_frames is None:
        log.info("periodicity: the estimated period of %.3f frames kept (%s)", periods.period_frames, hand.reason)
    else:
        log.info(
            "periodicity: the period read from the demonstrator's hand, %.3f frames (estimated %.3f; %.0f %% of the "
            "hand's track periodic)",
            refined.period_frames,
            periods.period_frames,
            100 * hand.explained,
        )
    return refined, hand


def periodicity_record(periods: PeriodEstimate, demo: Demo, estimator: str, hand: HandPeriod | None = None) -> dict:
    """What the run folder records about the demo's periods (the true count only for generated demos)."""
    return {
        "estimator": estimator,
        "n_periods": periods.n_periods,
        "period_frames": periods.period_frames,
        # The period read from the demonstrator's hand (viptl.periodicity.hand), or why the estimate was kept.
        "hand": None if hand is None else asdict(hand),
        "period_s": periods.period_s(demo.video.fps),
        "periods_exact": periods.periods_exact,
        "confidence": periods.confidence,
        "period_start_frame": periods.start_frame,  # the single-period clip (demo_period.mp4) starts here
        "repeating_frames": [
            periods.first_frame,
            len(demo.video) if periods.stop_frame is None else periods.stop_frame,
        ],
        "demo_frames": len(demo.video),
        "support": periods.support,
        # Multiples or divisors of the period whose evidence is close: the count is in doubt.
        "alternatives": [asdict(a) for a in periods.alternatives],
        "true_periods": demo.true_periods,  # ground truth of a generated demo, for the record only
    }


def warn_of_alternatives(periods: PeriodEstimate) -> None:
    """Log a warning naming each count whose evidence comes close to the counted one, and how to pass the right one."""
    for a in periods.alternatives:
        log.warning(
            "periodicity: the demo may show %d periods of %.1f frames (support %.2f) rather than the %d of %.1f frames "
            "counted (support %.2f); if it does, pass periodicity=fixed periodicity.n_periods=%d",
            a.n_periods,
            a.period_frames,
            a.support,
            periods.n_periods,
            periods.period_frames,
            periods.support if periods.support is not None else float("nan"),
            a.n_periods,
        )


def recording_start(components: Components, identity: dict) -> RunStart:
    """What the recorder shows before the first trial (the play data only if the run read it and it is cached)."""
    play, play_ee = {}, None
    if components.keypoints.path is not None or components.reads_play:
        for embodiment in ("robot", "human"):
            data = components.artifacts.cached_play_tracks(embodiment)
            if data is not None:
                play[embodiment] = play_summary(data)
                if data.ee_positions is not None:
                    play_ee = data.ee_positions
    objective = components.objective
    n_samples = objective.n_samples or max(2, 10 * components.periods.n_periods)
    return RunStart(
        info=identity,
        demo=components.demo.video,
        demo_keypoints=objective.demo_keypoints,
        n_samples=n_samples,
        exemplary=components.evaluate.exemplary,
        waypoint_bounds=components.task.parameter_bounds,
        periodicity=components.periodicity,
        play=play,
        play_ee_positions=play_ee,
        demo_sample_frames=getattr(objective, "demo_sample_frames", None),
        robot_sample_times=getattr(objective, "robot_sample_times", None),
        effect_threshold=float(components.task.effect_threshold),
    )
