"""End to end: the trial loop and the run folder, through the real configs and run.py."""

from __future__ import annotations

import csv
import json
import logging
import subprocess
import sys

import numpy as np
import pytest
from omegaconf import OmegaConf

from tests.conftest import ROOT, TINY, TINY_BASE, compose_config, tiny
from viptl.policy.limits import MotionLimits
from viptl.policy.onset import OnsetEstimate, onset_from_ratio
from viptl.policy.skill import RhythmicSkill
from viptl.run.experiment import run
from viptl.run.folder import read_trials


def test_tiny_run_writes_the_run_folder(tmp_path):
    cfg = compose_config([*TINY, "trials=4", "seed=3"])
    best = run(cfg, output_dir=tmp_path)

    rows = read_trials(tmp_path / "trials.csv")
    assert [r["trial"] for r in rows] == [1, 2, 3, 4]
    assert {"w1_x", "w7_z", "objective", "score", "best_score", "seconds", "propose_seconds"} <= set(rows[0])
    scores = np.array([r["score"] for r in rows])
    assert np.all((scores >= 0) & (scores <= 1))
    # best_* follow the best trial by objective so far.
    objectives = np.array([r["objective"] for r in rows])
    for k, r in enumerate(rows):
        i = int(np.argmax(objectives[: k + 1]))
        assert r["best_trial"] == i + 1 and r["best_score"] == pytest.approx(scores[i], abs=1e-5)
    assert best == pytest.approx(rows[-1]["best_score"], abs=1e-5)

    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["best_trial"] == rows[-1]["best_trial"] and summary["trials"] == 4
    saved = OmegaConf.load(tmp_path / "config.yaml")
    assert saved.seed == 3 and saved.trials == 4

    # The demo's periods were estimated and recorded; the rDMP runs that many periods.
    periodicity = json.loads((tmp_path / "periodicity.json").read_text())
    assert periodicity["estimator"] == "SelfSimilarityPeriodEstimator" and periodicity["n_periods"] == 2
    assert summary["periodicity"] == periodicity and (tmp_path / "demo_period.mp4").stat().st_size > 0
    # The generated demo carries the hand's masks: its period is the one read from the hand, recorded with
    # the estimator's (viptl.periodicity.hand).
    hand = periodicity["hand"]
    assert hand["reason"] == "" and hand["visible"] == 1.0 and hand["estimated_frames"] > 0
    assert periodicity["period_frames"] == hand["period_frames"] != hand["estimated_frames"]
    # The viptl optimizer's first trial was the regressed skill, the second that skill shifted by the
    # first of optimizer.regressed_phases (the tiny run has two warm trials: no imagined one ran).
    state = summary["optimizer_state"]
    assert summary["optimizer"] == "ViPTLOptimizer" and state["warm_start"]["candidates"] == 5
    assert state["regressed_seed"]["train_frames"] > 0
    assert state["regressed_seed"]["phases"] == [0.025] and state["n_warm"] == 2
    with np.load(tmp_path / "imagined_candidates.npz") as saved:
        waypoints, distances = saved["waypoints"], saved["distances"]
    assert waypoints.shape == (5, 7, 3) and np.all(np.diff(distances) >= 0)
    executed = [np.array([[rows[k][f"w{i + 1}_{a}"] for a in "xyz"] for i in range(7)]) for k in range(2)]
    from hydra.utils import instantiate

    from viptl.policy.waypoints import shift_phase

    box = instantiate(OmegaConf.load(tmp_path / "config.yaml").task).waypoint_bounds
    np.testing.assert_allclose(executed[1], box.clip(shift_phase(executed[0], 0.025)), rtol=1e-5, atol=1e-6)
    assert not np.allclose(executed[0], waypoints[0])

    # The saved best policy reproduces the best trial's waypoints.
    skill = RhythmicSkill.load(tmp_path / "best_policy.npz")
    assert skill.n_periods == 2
    best_row = rows[int(summary["best_trial"]) - 1]
    expected = np.array([[best_row[f"w{i + 1}_{a}"] for a in "xyz"] for i in range(7)])
    np.testing.assert_allclose(skill.waypoints, expected, rtol=1e-5, atol=1e-6)


def test_a_run_with_candidates_is_the_run_of_the_seed_it_keeps(tmp_path):
    """perception.candidates=2: the run records the choice and runs exactly as perception.seed=<chosen> does."""
    common = [*tiny("viptl"), "trials=1", "play.episode_s=0.5"]  # four play episodes: one can be held out
    cfg = compose_config([*common, "perception.candidates=2"], cache_dir=tmp_path / "cache")
    run(cfg, output_dir=tmp_path / "chosen")
    summary = json.loads((tmp_path / "chosen" / "summary.json").read_text())
    selection = summary["keypoint_selection"]
    assert selection["seeds"] == [0, 1] and len(selection["rmse_m"]) == 2
    assert selection["chosen_seed"] == int(np.argmin(selection["rmse_m"]))
    assert len(list((tmp_path / "cache" / "keypoints").glob("*.pt"))) == 2
    single = compose_config([*common, f"perception.seed={selection['chosen_seed']}"], cache_dir=tmp_path / "cache")
    run(single, output_dir=tmp_path / "single")
    assert len(list((tmp_path / "cache" / "keypoints").glob("*.pt"))) == 2  # the chosen model, reused
    alone = json.loads((tmp_path / "single" / "summary.json").read_text())
    assert alone["keypoint_selection"] is None and alone["keypoint_model"] == summary["keypoint_model"]
    assert [r["objective"] for r in read_trials(tmp_path / "chosen" / "trials.csv")] == [
        r["objective"] for r in read_trials(tmp_path / "single" / "trials.csv")
    ]


@pytest.mark.parametrize(
    ("alignment", "optimizer"), [("period", "random"), ("progress", "random"), ("progress", "viptl")]
)
def test_keypoint_objective_is_minus_the_keypoint_distance_to_the_demo(alignment, optimizer, tmp_path):
    """The default objective trains (or loads) the keypoint model and logs -D for every trial."""
    from viptl.artifacts.chain import Artifacts
    from viptl.objectives.keypoint import keypoint_distance

    cfg = compose_config(
        [*tiny(optimizer), "trials=2", "seed=1", f"objective.alignment={alignment}"], cache_dir=tmp_path / "cache"
    )
    assert cfg.objective._target_.endswith("KeypointObjective")
    run(cfg, output_dir=tmp_path / "run")
    rows = read_trials(tmp_path / "run" / "trials.csv")
    assert all(r["objective"] <= 0 for r in rows)
    models = list((tmp_path / "cache" / "keypoints").glob("*.pt"))
    assert len(models) == 1
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["keypoint_model"] == str(models[0])

    # Recompute trial 1 independently: replay its waypoints and compare keypoints with the demo's.
    from hydra.utils import instantiate

    task = instantiate(cfg.task)
    n_rep = json.loads((tmp_path / "run" / "periodicity.json").read_text())["n_periods"]
    x = np.array([rows[0][f"w{i + 1}_{a}"] for i in range(task.n_waypoints) for a in "xyz"])
    detector = Artifacts.from_config(cfg, task).keypoint_model()
    with instantiate(cfg.backend)(task=task) as backend:
        # The run's policy respects the backend's speed bound and the workspace (policy.feasible).
        limits = MotionLimits(backend.max_speed, task.workspace.low, task.workspace.high)
        policy = instantiate(cfg.policy)(
            n_waypoints=task.n_waypoints, n_periods=n_rep, period_s=task.period_s, limits=limits
        )
        onset = json.loads((tmp_path / "run" / "onset.json").read_text())["onset_used_periods"]
        rollout = backend.execute(policy.fit(policy.waypoints_from_params(x), onset=onset).trajectory())
    demo = Artifacts.from_config(cfg, task).demo()
    demo_kp, robot_kp = detector(demo.video.frames), detector(rollout.frames)
    if alignment == "progress":
        expected = -keypoint_distance(demo_kp, robot_kp, 10 * n_rep)
    else:  # equal phases over the periods the demo video shows, each video read at its own period
        period_frames = json.loads((tmp_path / "run" / "periodicity.json").read_text())["period_frames"]
        phases = np.linspace(0, min(n_rep, (len(demo_kp) - 1) / period_frames), 10 * n_rep)

        def at(track, x, xs):  # (N, K, 2): each coordinate interpolated at x along xs
            return np.array(
                [[np.interp(x, xs, track[:, k, c]) for c in range(2)] for k in range(track.shape[1])]
            ).transpose(2, 0, 1)

        demo_samples = at(demo_kp, phases * period_frames, np.arange(len(demo_kp)))
        robot_samples = at(robot_kp, phases * task.period_s, rollout.frame_times)
        expected = -np.abs(demo_samples - robot_samples).sum(axis=-1).mean()
    assert rows[0]["objective"] == pytest.approx(expected, abs=1e-4)


def test_a_given_period_count_drives_the_policy(tmp_path):
    selfsim_settings = [o for o in tiny("random") if not o.startswith("periodicity.")]
    cfg = compose_config(
        [*selfsim_settings, "trials=1", "objective=trajectory", "periodicity=fixed", "periodicity.n_periods=3"],
        cache_dir=tmp_path / "cache",
    )
    run(cfg, output_dir=tmp_path / "run")
    assert RhythmicSkill.load(tmp_path / "run" / "best_policy.npz").n_periods == 3
    assert json.loads((tmp_path / "run" / "periodicity.json").read_text())["n_periods"] == 3


def test_a_given_period_is_used_as_given(tmp_path):
    """periodicity=fixed with period_frames: the demo is aligned at exactly that period (not refined by the hand)."""
    selfsim_settings = [o for o in tiny("random") if not o.startswith("periodicity.")]
    overrides = ["periodicity=fixed", "periodicity.n_periods=2", "periodicity.period_frames=4.5"]
    cfg = compose_config([*selfsim_settings, "trials=1", *overrides], cache_dir=tmp_path / "cache")
    run(cfg, output_dir=tmp_path / "run")
    record = json.loads((tmp_path / "run" / "periodicity.json").read_text())
    assert (record["period_frames"], record["n_periods"], record["hand"]) == (4.5, 2, None)


def test_an_approach_makes_the_kept_skill_start_where_the_robot_stands(tmp_path):
    """policy.approach: the experiment gives the policy the task's home, and the kept skill starts there at rest."""
    from hydra.utils import instantiate

    cfg = compose_config(
        [*tiny("random"), "trials=1", "objective=trajectory", "policy.onset_from_demo=false", "policy.approach=0.25"],
        cache_dir=tmp_path / "cache",
    )
    run(cfg, output_dir=tmp_path / "run")
    skill = RhythmicSkill.load(tmp_path / "run" / "best_policy.npz")
    home = instantiate(cfg.task).home
    assert skill.approach >= 0.25
    np.testing.assert_allclose(skill.start, home)
    positions = skill.trajectory().positions
    np.testing.assert_allclose(positions[0], home, atol=1e-12)
    np.testing.assert_allclose(positions[1], home, atol=1e-5)  # at rest: a cubic start, 1e-2 s in
    assert OmegaConf.load(tmp_path / "run" / "config.yaml").policy.approach == 0.25


@pytest.mark.parametrize("at_rest, used", [(True, 0.25), (False, 0.0), (None, 0.25)])
def test_the_task_approach_is_kept_only_for_a_demo_that_starts_at_rest(
    at_rest, used, tmp_path, monkeypatch, one_torch_thread
):
    """policy.approach_from_demo (default): a demonstrator who started mid-cycle gets skills without an approach."""
    import viptl.run.assemble as assemble
    from viptl.policy.demo_start import DemoStart

    seen = {}

    def reading(tracks, rest, periods):
        seen["shapes"] = tracks.shape, rest.shape
        return DemoStart(at_rest=at_rest, distance=0.5, excursion=None if at_rest is None else 1.0)

    monkeypatch.setattr(assemble, "read_demo_start", reading)
    run(compose_config([*tiny("random"), "trials=1", "task.approach=0.25"]), output_dir=tmp_path)
    record = json.loads((tmp_path / "demo_start.json").read_text())
    assert record["starts_at_rest"] is at_rest and record["approach_used_periods"] == used
    assert record["task_approach_periods"] == 0.25
    (frames, keypoints, _), rest = seen["shapes"]  # every demo frame's keypoints against the resting scene's
    assert rest == (keypoints, 2) and frames > 1
    skill = RhythmicSkill.load(tmp_path / "best_policy.npz")
    assert skill.approach == 0.0 if used == 0 else skill.approach >= used


def test_the_approach_is_read_only_where_the_task_has_one_and_the_policy_asks(tmp_path, one_torch_thread):
    run(compose_config([*tiny("random"), "trials=1"]), output_dir=tmp_path / "none")  # wiping: task.approach 0
    assert not (tmp_path / "none" / "demo_start.json").exists()
    run(
        compose_config([*tiny("random"), "trials=1", "task.approach=0.25", "policy.approach_from_demo=false"]),
        output_dir=tmp_path / "off",
    )
    assert not (tmp_path / "off" / "demo_start.json").exists()
    assert RhythmicSkill.load(tmp_path / "off" / "best_policy.npz").approach >= 0.25
    # The reading itself, on the tiny model: its distance and excursion decide, as read_demo_start says.
    run(compose_config([*tiny("random"), "trials=1", "task.approach=0.25"]), output_dir=tmp_path / "read")
    record = json.loads((tmp_path / "read" / "demo_start.json").read_text())
    if record["motion_excursion"] is not None and record["motion_excursion"] > 1e-9:
        assert record["starts_at_rest"] == (record["first_frame_distance"] < record["motion_excursion"])
    assert record["approach_used_periods"] == (0.0 if record["starts_at_rest"] is False else 0.25)


def test_a_count_in_doubt_is_recorded_and_warned_about(tmp_path, monkeypatch, caplog):
    """periodicity.json lists the estimator's alternatives with their support; the log names the fixed override."""
    import dataclasses
    import logging

    from viptl.periodicity.base import PeriodAlternative
    from viptl.periodicity.selfsim import SelfSimilarityPeriodEstimator

    estimate_frames = SelfSimilarityPeriodEstimator.estimate_frames
    doubt = PeriodAlternative(period_frames=2.5, n_periods=4, periods_exact=4.1, support=0.7)
    monkeypatch.setattr(
        SelfSimilarityPeriodEstimator,
        "estimate_frames",
        lambda self, frames: dataclasses.replace(estimate_frames(self, frames), alternatives=(doubt,)),
    )
    with caplog.at_level(logging.WARNING, logger="viptl.run.assemble"):
        run(
            compose_config([*tiny("random"), "trials=1", "objective=trajectory", "policy.onset_from_demo=false"]),
            output_dir=tmp_path,
        )
    record = json.loads((tmp_path / "periodicity.json").read_text())
    assert record["alternatives"] == [{"n_periods": 4, "period_frames": 2.5, "periods_exact": 4.1, "support": 0.7}]
    assert -1.0 <= record["support"] <= 1.0 and record["n_periods"] == 2
    assert "periodicity=fixed periodicity.n_periods=4" in caplog.text


def test_trajectory_objective_trains_no_keypoint_model_unless_the_policy_reads_the_onset(tmp_path, caplog):
    cfg = compose_config(
        [*tiny("random"), "trials=1", "objective=trajectory", "policy.onset_from_demo=false"],
        cache_dir=tmp_path / "cache",
    )
    run(cfg, output_dir=tmp_path / "run")
    assert not (tmp_path / "cache" / "keypoints").exists()
    # The default policy reads its onset from the demo's keypoint tracks: the model is trained for it, and the log
    # says so, with the setting that runs without it.
    with caplog.at_level(logging.INFO, logger="viptl.artifacts.chain"):
        run(
            compose_config([*tiny("random"), "trials=1", "objective=trajectory"], cache_dir=tmp_path / "cache"),
            output_dir=tmp_path / "default",
        )
    assert (tmp_path / "cache" / "keypoints").exists() and (tmp_path / "default" / "onset.json").is_file()
    assert "trained now for the policy's onset read from the demo (policy.onset_from_demo=false" in caplog.text


def test_same_seed_same_trials(tmp_path):
    cfg = compose_config([*tiny("random"), "trials=2", "seed=5"])
    run(cfg, output_dir=tmp_path / "a")
    run(cfg, output_dir=tmp_path / "b")
    a = read_trials(tmp_path / "a" / "trials.csv")
    b = read_trials(tmp_path / "b" / "trials.csv")
    assert [r["w1_x"] for r in a] == [r["w1_x"] for r in b]
    assert [r["score"] for r in a] == [r["score"] for r in b]


@pytest.mark.slow
def test_run_py_sweep_makes_one_folder_per_seed(tmp_path):
    cmd = [
        sys.executable,
        "run.py",
        "-m",
        "seed=0,1,2",
        "trials=1",
        *TINY,
        f"hydra.sweep.dir={tmp_path}",
        f"paths.cache_dir={tmp_path}/cache",
    ]
    result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    folders = sorted(p for p in tmp_path.iterdir() if p.is_dir() and (p / "trials.csv").exists())
    # The demo is generated once and shared by the three jobs through the cache.
    assert len(list((tmp_path / "cache" / "demo").glob("*.npz"))) == 1
    assert [f.name for f in folders] == ["0_wiping_viptl_seed0", "1_wiping_viptl_seed1", "2_wiping_viptl_seed2"]
    for f in folders:
        with open(f / "trials.csv") as fh:
            assert len(list(csv.reader(fh))) == 2  # header + one trial
        assert (f / "best_policy.npz").exists() and (f / "config.yaml").exists() and (f / "demo.mp4").exists()
    assert "done: best score" in result.stderr + result.stdout


OPTIMIZER_CLASSES = {
    "viptl": "ViPTLOptimizer",
    "viptl_paper": "ViPTLPaperOptimizer",
    "bo": "BayesianOptimizer",
    "turbo": "TuRBO",
    "random": "RandomSearch",
    "cmaes": "WarmStartedCMAES",
    "lognei": "WarmStartedLogNEI",
}


@pytest.mark.parametrize("objective", ["keypoint", "trajectory"])
@pytest.mark.parametrize("task", ["wiping", "rope", "stirring"])
@pytest.mark.parametrize("optimizer", list(OPTIMIZER_CLASSES))
def test_every_optimizer_runs_with_every_objective_and_task(optimizer, task, objective, tmp_path, one_torch_thread):
    """Three trials, the third one past the initial design (model-based for viptl, bo, turbo and lognei; a
    CMA-ES sample for cmaes)."""
    extra = ["optimizer.n_initial=2"] if optimizer in ("bo", "turbo", "viptl_paper") else []  # viptl: tiny n_warm=2
    cfg = compose_config([*tiny(optimizer), f"task={task}", f"objective={objective}", "trials=3", *extra])
    run(cfg, output_dir=tmp_path)
    rows = read_trials(tmp_path / "trials.csv")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(rows) == 3 and summary["optimizer"] == OPTIMIZER_CLASSES[optimizer] and summary["task"] == task
    objectives = np.array([r["objective"] for r in rows])
    scores = np.array([r["score"] for r in rows])
    if objective == "trajectory":  # the oracle is the unclipped score: clipping it gives the score column
        np.testing.assert_allclose(scores, np.clip(objectives, 0, 1), atol=1e-5)
    else:
        assert np.all(objectives <= 0) and np.all((scores >= 0) & (scores <= 1))
    # Three distinct proposals: nothing is evaluated twice.
    params = np.array([[r[k] for k in r if k.startswith("w")] for r in rows])
    assert len({tuple(p) for p in params}) == 3


@pytest.mark.slow
def test_the_rope_turbo_sweep_of_the_issue_runs_as_written(tmp_path):
    """``python run.py task=rope optimizer=turbo -m seed=0,1,2`` (with tiny budgets appended)."""
    cmd = [
        sys.executable,
        "run.py",
        "task=rope",
        "optimizer=turbo",
        "-m",
        "seed=0,1,2",
        "trials=2",
        *TINY_BASE,
        f"hydra.sweep.dir={tmp_path}",
        f"paths.cache_dir={tmp_path}/cache",
    ]
    result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    folders = sorted(p.name for p in tmp_path.iterdir() if (p / "summary.json").exists())
    assert folders == ["0_rope_turbo_seed0", "1_rope_turbo_seed1", "2_rope_turbo_seed2"]
    for name in folders:
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["optimizer"] == "TuRBO" and summary["task"] == "rope" and summary["trials"] == 2
        # The rope's skills start at home (task.approach, the default of policy.approach) when the demo starts at
        # rest; the run says which it read (the tiny keypoint model's reading may go either way).
        start = json.loads((tmp_path / name / "demo_start.json").read_text())
        approach = RhythmicSkill.load(tmp_path / name / "best_policy.npz").approach
        assert start["task_approach_periods"] == 0.25
        assert approach >= 0.25 if start["approach_used_periods"] == 0.25 else approach == 0.0


@pytest.mark.parametrize("objective", ["keypoint", "trajectory"])
def test_viptl_models_the_features_of_an_l1_objective_end_to_end(objective, tmp_path, one_torch_thread):
    """Both L1 objectives have a composite form: viptl's trust region runs past its warm trials on it."""
    cfg = compose_config([*tiny("viptl"), f"objective={objective}", "trials=4", "policy.onset_from_demo=false"])
    run(cfg, output_dir=tmp_path)
    rows = read_trials(tmp_path / "trials.csv")
    header = (tmp_path / "trials.csv").read_text().splitlines()[0].split(",")
    assert header[header.index("objective") - 1] == "w7_z"  # the waypoints are the only searched parameters
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["optimizer_state"]["model"] == "composite" and summary["optimizer_state"]["restarts"] >= 0


def test_a_run_on_a_filled_cache_reads_no_play_frames(tmp_path, monkeypatch, one_torch_thread):
    """Once its artefacts are cached, viptl's run (warm start, first-trial regressor, the recording's play summary)
    reads the play's tracks only: a second run with frame loading disabled gives the same trials."""
    cfg = compose_config([*tiny("viptl"), "trials=3", "logger=rerun"], cache_dir=tmp_path / "cache")
    run(cfg, output_dir=tmp_path / "first")

    def no_frames(path):
        raise AssertionError(f"the run decompressed the play's frames ({path})")

    monkeypatch.setattr("viptl.data.play.PlayData.load", no_frames)
    run(cfg, output_dir=tmp_path / "second")
    first, second = read_trials(tmp_path / "first" / "trials.csv"), read_trials(tmp_path / "second" / "trials.csv")
    assert [r["w1_x"] for r in first] == [r["w1_x"] for r in second]
    assert [r["score"] for r in first] == [r["score"] for r in second]
    assert (tmp_path / "second" / "recording.rrd").stat().st_size > 0


def test_the_onset_read_from_the_demo_drives_the_policy(tmp_path, one_torch_thread):
    """policy.onset_from_demo (default): onset.json records the demo's cycles and the onset every trial's skill used."""
    cfg = compose_config([*tiny("bo"), "trials=2", "policy.onset=0.4"])
    run(cfg, output_dir=tmp_path)
    record = json.loads((tmp_path / "onset.json").read_text())
    excursions = record["cycle_excursions"]
    assert len(record["cycle_starts"]) == len(excursions) == 2  # the tiny demo's two periods
    if record["onset_periods"] is None:  # the later cycle did not move: policy.onset is kept
        assert record["onset_used_periods"] == 0.4
    else:
        assert record["first_cycle_ratio"] == pytest.approx(excursions[0] / excursions[1])
        read = onset_from_ratio(excursions[0] / excursions[1], 1.0)
        frame = 1.0 / json.loads((tmp_path / "periodicity.json").read_text())["period_frames"]
        # An onset shorter than one demo frame reads 0 (the demo cannot show it).
        assert record["onset_used_periods"] == record["onset_periods"] == pytest.approx(read if read >= frame else 0.0)
    skill = RhythmicSkill.load(tmp_path / "best_policy.npz")
    used = record["onset_used_periods"]
    assert skill.onset == used if used == 0 else used <= skill.onset <= 1.2 * used
    without = tmp_path / "without"
    run(compose_config([*tiny("bo"), "trials=1", "policy.onset_from_demo=false"]), output_dir=without)
    assert not (without / "onset.json").exists() and RhythmicSkill.load(without / "best_policy.npz").onset == 0.0


@pytest.mark.parametrize("estimated, used", [(0.3, 0.3), (None, 0.4)])
def test_the_policy_uses_the_demo_onset_or_keeps_its_own(estimated, used, tmp_path, monkeypatch, one_torch_thread):
    """Whatever the demo's tracks give (the tiny keypoint model barely moves), the run uses it; None keeps
    policy.onset."""
    import viptl.run.assemble as assemble

    monkeypatch.setattr(
        assemble,
        "estimate_onset",
        lambda tracks, periods: OnsetEstimate(onset=estimated, ratio=None, excursions=[0.1], cycle_starts=[0]),
    )
    run(
        compose_config([*tiny("bo"), "trials=2", "policy.onset_from_demo=true", "policy.onset=0.4"]),
        output_dir=tmp_path,
    )
    assert json.loads((tmp_path / "onset.json").read_text())["onset_used_periods"] == used
    # The skill starts from it; an ease-in too fast for the speed bound is lengthened (viptl.policy.limits).
    assert used <= RhythmicSkill.load(tmp_path / "best_policy.npz").onset <= 1.2 * used


def test_the_objectives_are_their_composite_forms(tmp_path):
    """form.value(last_features) is the value each L1 objective returns (what model=composite relies on)."""
    from hydra.utils import instantiate

    from viptl.artifacts.chain import Artifacts, KeypointModelSource

    cfg = compose_config([*tiny("random")], cache_dir=tmp_path / "cache")
    task = instantiate(cfg.task)
    demo = Artifacts.from_config(cfg, task).demo()
    rng = np.random.default_rng(0)
    with instantiate(cfg.backend)(task=task) as backend:
        policy = instantiate(cfg.policy)(n_waypoints=task.n_waypoints, n_periods=2, period_s=task.period_s)
        lo, hi = task.parameter_bounds
        rollouts = [backend.execute(policy.skill_from_params(rng.uniform(lo, hi)).trajectory()) for _ in range(2)]
    for name in ("keypoint", "trajectory"):
        ocfg = compose_config([*tiny("random"), f"objective={name}"], cache_dir=tmp_path / "cache")
        objective = instantiate(ocfg.objective)(
            task=task, demo=demo, keypoints=KeypointModelSource(Artifacts.from_config(ocfg, task)), n_rep=2
        )
        for rollout in rollouts:
            value = objective(rollout)
            assert objective.form.value(objective.last_features) == pytest.approx(value, abs=1e-12)
        assert objective.form.target.shape == objective.last_features.shape


def test_the_trials_run_on_a_backend_that_draws_no_agent_masks():
    """Nothing a trial computes reads the agent masks; the demo and the play (the keypoint model's data) keep them."""
    from hydra.utils import instantiate

    from viptl.run.assemble import trial_backend

    cfg = compose_config(TINY)
    task = instantiate(cfg.task)
    with trial_backend(cfg, task) as backend:
        assert backend.render and not backend.masks
        assert backend.execute(task.exemplary_trajectory(0.01)).agent_masks is None
    with instantiate(cfg.backend)(task=task, embodiment="human") as demo_backend:  # as the demo and the play build it
        assert demo_backend.masks
