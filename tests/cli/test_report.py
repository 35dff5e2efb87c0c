"""The comparison report over run folders, on synthetic runs with hand-computed numbers."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread
from omegaconf import OmegaConf

from tests.conftest import ROOT
from viptl.cli.report import ReportError, RunResult, find_runs, main, summarise, write_report
from viptl.run.folder import RunFolder, TrialRecord

TARGETS = {
    "wiping": "viptl.tasks.wiping.WipingTask",
    "rope": "viptl.tasks.rope.RopeTask",
    "viptl": "viptl.methods.viptl.ViPTLOptimizer",
    "bo": "viptl.search.bo.BayesianOptimizer",
    "turbo": "viptl.search.turbo.TuRBO",
    "keypoint": "viptl.objectives.keypoint.KeypointObjective",
    "trajectory": "viptl.objectives.trajectory.TrajectoryObjective",
}
A_SEEDS = (0, 1, 2)


def a_curve(seed: int, n: int = 12) -> np.ndarray:
    """Group A (wiping/viptl/keypoint): 0.05 k + 0.1 seed at trial k."""
    return 0.05 * np.arange(1, n + 1) + 0.1 * seed


def make_run(
    folder: Path,
    *,
    task="wiping",
    optimizer="viptl",
    objective="keypoint",
    seed=0,
    trials=12,
    best=(),
    seconds=1.0,
    status="complete",
    error=None,
    run_json=True,
    targets=None,
    success=None,
    kept=None,
) -> Path:
    """Write a run folder as viptl.run.experiment.run does: config.yaml, trials.csv, run.json, summary.json.

    ``run_json=False``: a folder without run.json; its summary.json (when complete) names the task by
    its name and the optimizer and objective by their class names, as the run writes them.
    """
    targets = {**TARGETS, **(targets or {})}
    cfg = {
        "task": {"_target_": targets[task], "n_waypoints": 1},
        "optimizer": {"_target_": targets[optimizer], "beta": 0.1},
        "objective": {"_target_": targets[objective]},
        "paths": {"cache_dir": f"/cache/{folder.name}"},
        "seed": seed,
        "trials": trials,
    }
    run = RunFolder(folder, n_params=3)
    OmegaConf.save(OmegaConf.create(cfg), folder / "config.yaml")
    for k, b in enumerate(best, start=1):
        run.append(
            TrialRecord(
                trial=k,
                params=np.zeros(3),
                objective=-1.0,
                score=b,
                distance=None if b is None else 0.1,
                best_trial=k if kept is None else kept[k - 1],
                best_objective=-1.0,
                best_score=None if b is None else float(b),
                seconds=seconds,
                propose_seconds=0.01,
                stable=True,
                success=None if success is None else success[k - 1],
            )
        )
    if run_json:
        run.write_json(
            "run.json",
            {
                "status": status,
                "task": task,
                "optimizer": optimizer,
                "objective": objective,
                "seed": seed,
                "trials": trials,
                "error": error,
                "traceback": "Traceback ...\n" if error else None,
            },
        )
    if status == "complete" and (run_json or len(best) == trials):
        class_name = {
            g: targets[name].rsplit(".", 1)[-1] for g, name in (("optimizer", optimizer), ("objective", objective))
        }
        run.write_summary(
            {
                "task": task,
                **class_name,
                "seed": seed,
                "trials": trials,
                "best_trial": len(best),
                "best_score": None if best[-1] is None else float(best[-1]),
                "seconds": 1.0,
            }
        )
    return folder


@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("multirun")
    for seed in A_SEEDS:  # group A: 3 seeds, 12 trials, seconds 1, 2, 3
        make_run(root / f"{seed}_wiping_viptl_seed{seed}", seed=seed, best=a_curve(seed), seconds=1.0 + seed)
        (root / f"{seed}_wiping_viptl_seed{seed}" / "replay_p6_a1_s1").mkdir()  # no trials.csv: not a run
    # group B (wiping/bo/keypoint): seeds 0 and 1 with 30 trials, seed 1 again with 10 (config differs: trials).
    make_run(root / "b0", optimizer="bo", seed=0, trials=30, best=[0.2] * 30, seconds=0.5)
    make_run(root / "b1", optimizer="bo", seed=1, trials=30, best=[0.4] * 30, seconds=0.5)
    make_run(root / "b1_again", optimizer="bo", seed=1, trials=10, best=[0.9] * 10, seconds=0.5)
    # left out: a failed run, a running one, one marked complete with rows missing, one killed without run.json
    make_run(root / "failed", seed=7, best=[1.0] * 4, status="failed", error="ValueError: trials went wrong")
    make_run(root / "running", seed=8, trials=5, best=[1.0] * 3, status="running")
    make_run(root / "short", seed=9, trials=12, best=[1.0] * 11)
    make_run(
        root / "rope" / "no_run_json_killed",
        task="rope",
        optimizer="turbo",
        seed=5,
        trials=5,
        best=[1.0] * 2,
        run_json=False,
    )
    # second task, folders without run.json: the names summary.json holds, as they are
    make_run(
        root / "rope" / "no_run_json",
        task="rope",
        optimizer="turbo",
        objective="trajectory",
        trials=5,
        best=[0.0, 0.1, 0.1, 0.3, 0.3],
        run_json=False,
    )
    make_run(
        root / "rope" / "no_run_json_custom",
        task="rope",
        optimizer="custom",
        trials=5,
        best=[0.5] * 5,
        run_json=False,
        targets={"custom": "mylab.optim.FancyOptimizer"},
    )
    stale = root / "report" / "old"  # an earlier report folder is never read as runs
    stale.mkdir(parents=True)
    (stale / "trials.csv").write_text("trial,best_score,seconds\n1,1.0,1.0\n")
    return root


@pytest.fixture(scope="module")
def report(runs_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return out, write_report(runs_dir, out)


def by_name(runs: list[RunResult]) -> dict[str, RunResult]:
    return {r.path.name: r for r in runs}


def test_find_runs_reads_status_names_and_trials(runs_dir):
    runs = by_name(find_runs(runs_dir, exclude=runs_dir / "report"))
    assert len(runs) == 12 and "old" not in runs
    assert [r.status for n, r in runs.items() if n.startswith(("0_", "1_", "2_", "b"))] == ["complete"] * 6
    assert runs["failed"].status == "failed" and runs["failed"].error == "ValueError: trials went wrong"
    assert (runs["failed"].trials_done, runs["failed"].trials_planned) == (4, 12)
    assert (runs["running"].status, runs["running"].trials_done, runs["running"].trials_planned) == ("incomplete", 3, 5)
    assert runs["short"].status == "incomplete" and "11 of 12" in runs["short"].error
    killed = runs["no_run_json_killed"]  # no summary.json either: the class names config.yaml's _target_ entries name
    assert (killed.status, killed.task, killed.optimizer, killed.objective) == (
        "incomplete",
        "RopeTask",
        "TuRBO",
        "KeypointObjective",
    )
    plain = runs["no_run_json"]
    assert (plain.status, plain.task, plain.optimizer, plain.objective, plain.seed) == (
        "complete",
        "rope",
        "TuRBO",
        "TrajectoryObjective",
        0,
    )
    assert runs["no_run_json_custom"].optimizer == "FancyOptimizer"
    np.testing.assert_allclose(runs["1_wiping_viptl_seed1"].best_so_far, a_curve(1), atol=1e-6)
    assert runs["b0"].config["optimizer.beta"] == 0.1 and runs["b0"].config["paths.cache_dir"] == "/cache/b0"


def test_summary_means_over_complete_runs_only(runs_dir):
    summary = summarise(find_runs(runs_dir, exclude=runs_dir / "report"), runs_dir)
    groups = {(g.task, g.optimizer, g.objective): g for g in summary.groups}
    assert list(groups) == [
        ("rope", "FancyOptimizer", "KeypointObjective"),
        ("rope", "TuRBO", "TrajectoryObjective"),
        ("wiping", "bo", "keypoint"),
        ("wiping", "viptl", "keypoint"),
    ]
    a = groups["wiping", "viptl", "keypoint"]
    assert a.seeds == [0, 1, 2]  # the failed (7), running (8) and short (9) runs are not averaged
    at10 = np.array([0.5, 0.6, 0.7])  # 0.05 * 10 + 0.1 * seed
    assert a.at(10) == pytest.approx((at10.mean(), np.sqrt(((at10 - 0.6) ** 2).mean())), abs=1e-6)
    assert a.at(10)[1] == pytest.approx(0.1 * np.sqrt(2 / 3), abs=1e-6) and a.at(25) is None
    assert a.final == pytest.approx((0.7, 0.1 * np.sqrt(2 / 3)), abs=1e-6)  # trial 12: 0.6, 0.7, 0.8
    assert a.median_seconds == pytest.approx(2.0)
    b = groups["wiping", "bo", "keypoint"]
    # Trial 10: all three runs (0.2, 0.4, 0.9); trial 25: only the two 30-trial runs.
    assert b.at(10) == pytest.approx((0.5, np.sqrt((0.3**2 + 0.1**2 + 0.4**2) / 3)), abs=1e-6)
    assert b.at(25) == pytest.approx((0.3, 0.1), abs=1e-6) and b.at(50) is None
    assert list(b.count[[0, 9, 10, 29]]) == [3, 3, 2, 2]
    assert {r.path.name for r in summary.excluded} == {"failed", "running", "short", "no_run_json_killed"}


def test_warnings_name_duplicate_seeds_and_config_differences(runs_dir):
    warnings = summarise(find_runs(runs_dir, exclude=runs_dir / "report"), runs_dir).warnings
    assert len(warnings) == 2  # group A differs only in seed and paths: no warning
    assert "wiping/bo/keypoint: seed 1 appears 2 times (b1, b1_again)" in warnings[0]
    assert "wiping/bo/keypoint" in warnings[1] and "differ in trials " in warnings[1]


def test_config_warning_names_at_most_five_keys():
    def result(seed: int, offset: float) -> RunResult:
        config = {"seed": seed, "paths.cache_dir": str(seed), **{f"optimizer.k{i}": i + offset for i in range(7)}}
        return RunResult(
            path=Path(f"r{seed}"),
            task="t",
            optimizer="o",
            objective="j",
            seed=seed,
            status="complete",
            trials_planned=2,
            trials_done=2,
            best_so_far=np.zeros(2),
            seconds=np.ones(2),
            config=config,
        )

    (warning,) = summarise([result(0, 0.0), result(1, 0.5)]).warnings
    assert "differ in optimizer.k0, optimizer.k1, optimizer.k2, optimizer.k3, optimizer.k4 and 2 more" in warning
    assert summarise([result(0, 0.0), result(1, 0.0)]).warnings == []


def test_markdown_lists_the_table_warnings_and_runs_not_included(report):
    out, written = report
    text = written["markdown"].read_text()
    assert written["markdown"] == out / "report.md"
    assert "| wiping | viptl | keypoint | 3 (0, 1, 2) | 0.600 ± 0.082 | — | — | 0.700 ± 0.082 | — | 2.00 |" in text
    assert (
        "| wiping | bo | keypoint | 3 (0, 1, 1) | 0.500 ± 0.294 | 0.300 ± 0.100 | — | 0.500 ± 0.294 | — | 0.50 |"
        in text
    )
    assert "| rope | TuRBO | TrajectoryObjective | 1 (0) | — | — | — | 0.300 ± 0.000 |" in text
    excluded = text.split("## Runs not included", 1)[1]
    assert "| failed | wiping | viptl | keypoint | 7 | failed | 4 / 12 | ValueError: trials went wrong |" in excluded
    assert "| running | wiping | viptl | keypoint | 8 | incomplete | 3 / 5 |" in excluded
    assert "rope/no_run_json_killed | RopeTask | TuRBO | KeypointObjective | 5 | incomplete | 2 / 5 |" in excluded
    assert "seed 1 appears 2 times" in text.split("## Warnings", 1)[1]
    assert "![wiping](wiping.png)" in text


def test_csv_holds_the_numbers(report):
    _, written = report
    with open(written["csv"], newline="") as f:
        rows = {(r["task"], r["optimizer"]): r for r in csv.DictReader(f)}
    a = rows["wiping", "viptl"]
    assert (a["objective"], a["n_runs"], a["seeds"]) == ("keypoint", "3", "0;1;2")
    assert float(a["score_at_10_mean"]) == pytest.approx(0.6, abs=1e-5)
    assert float(a["score_at_10_std"]) == pytest.approx(0.0816497, abs=1e-5)
    assert a["score_at_25_mean"] == a["score_at_50_std"] == ""
    assert float(a["final_mean"]) == pytest.approx(0.7, abs=1e-5) and float(a["median_s_per_trial"]) == 2.0
    assert float(rows["wiping", "bo"]["score_at_25_std"]) == pytest.approx(0.1, abs=1e-5)
    assert list(rows) == [("rope", "FancyOptimizer"), ("rope", "TuRBO"), ("wiping", "bo"), ("wiping", "viptl")]


def test_one_valid_png_per_task(report):
    out, written = report
    assert sorted(p.name for p in out.glob("*.png")) == ["rope.png", "wiping.png"]
    for task in ("rope", "wiping"):
        data = written[task].read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        image = imread(written[task])
        assert image.shape == (504, 768, 4) and image[..., :3].std() > 0.05  # 6.4 x 4.2 in at 120 dpi, not blank


def test_missing_or_empty_folders_are_refused(tmp_path, capsys):
    with pytest.raises(ReportError, match="nope does not exist: give an outputs or multirun folder"):
        find_runs(tmp_path / "nope")
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    with pytest.raises(ReportError, match=r"No run folders below .*empty: a run folder is one holding trials.csv"):
        write_report(tmp_path / "empty")
    assert main([str(tmp_path / "empty")]) == 2
    assert "No run folders below" in capsys.readouterr().err
    assert main([str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "file.txt").write_text("")
    with pytest.raises(ReportError, match="is not a folder"):
        find_runs(tmp_path / "file.txt")


def test_python_m_viptl_report_writes_next_to_the_runs(tmp_path):
    for seed in (0, 1):
        make_run(tmp_path / "runs" / f"seed{seed}", seed=seed, best=a_curve(seed))
    for _ in range(2):  # the second time, the report folder from the first is already there
        result = subprocess.run(
            [sys.executable, "-m", "viptl.cli.report", str(tmp_path / "runs")],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert result.returncode == 0, result.stderr
        assert "| wiping | viptl | keypoint | 2 (0, 1) | 0.550 ± 0.050 |" in result.stdout
    report = tmp_path / "runs" / "report"
    assert f"wrote {report / 'report.md'}" in result.stdout and (report / "wiping.png").is_file()
    assert "None: every run folder is complete and included." in (report / "report.md").read_text()


def test_the_report_imports_no_torch_botorch_or_mujoco():
    """Reading run folders needs none of the heavy libraries: the report starts in a second on a laptop."""
    code = "import viptl.cli.report, sys; assert not {'torch', 'botorch', 'mujoco'} & set(sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


def test_a_running_run_whose_process_is_gone_is_reported_as_killed(tmp_path):
    import socket

    from viptl.cli.report import read_run

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a pid that no longer exists
    folder = make_run(tmp_path / "killed", best=[0.1, 0.2], trials=5, status="running")
    meta = json.loads((folder / "run.json").read_text())
    (folder / "run.json").write_text(json.dumps({**meta, "host": socket.gethostname(), "pid": dead.pid}))
    result = read_run(folder)
    assert result.status == "incomplete" and f"process {dead.pid}" in result.error and "gone" in result.error
    (folder / "run.json").write_text(json.dumps({**meta, "host": socket.gethostname(), "pid": os.getpid()}))
    assert read_run(folder).error == "still running"
    (folder / "run.json").write_text(json.dumps({**meta, "host": "another-node", "pid": dead.pid}))
    assert read_run(folder).error is None  # another machine's process: cannot tell


def test_success_rate_of_the_kept_execution_and_absent_scores(tmp_path):
    # Three runs; the kept execution after the last trial is trial 2 (success), trial 3 (no), trial 1 (success).
    make_run(tmp_path / "s0", seed=0, trials=3, best=[0.1, 0.5, 0.5], success=[False, True, False], kept=[1, 2, 2])
    make_run(tmp_path / "s1", seed=1, trials=3, best=[0.1, 0.2, 0.3], success=[True, True, False], kept=[1, 2, 3])
    make_run(tmp_path / "s2", seed=2, trials=3, best=[0.4, 0.4, 0.4], success=[True, False, True], kept=[1, 1, 1])
    # A demo read from a file: no score at all, but the effect is known.
    make_run(tmp_path / "file", optimizer="bo", trials=2, best=[None, None], success=[False, True], kept=[1, 2])
    summary = summarise(find_runs(tmp_path))
    viptl, bo = (next(g for g in summary.groups if g.optimizer == name) for name in ("viptl", "bo"))
    assert viptl.success == (2, 3) and viptl.success_rate == "2/3"
    assert viptl.final[0] == pytest.approx((0.5 + 0.3 + 0.4) / 3)
    assert bo.success == (1, 1) and np.isnan(bo.final[0]) and np.isnan(bo.mean).all()
    written = write_report(tmp_path)
    text = written["markdown"].read_text()
    assert "| wiping | bo | keypoint | 1 (0) | — | — | — | absent | 1/1 |" in text
    assert "| 2/3 |" in text
    rows = {r["optimizer"]: r for r in csv.DictReader(open(written["csv"]))}
    assert rows["bo"]["final_mean"] == "" and rows["bo"]["success_runs"] == "1"
    assert (rows["viptl"]["success_runs"], rows["viptl"]["success_known"]) == ("2", "3")


def test_interrupted_runs_and_failed_trials_are_named_with_what_to_do(tmp_path):
    make_run(
        tmp_path / "stopped", seed=1, best=[0.5] * 3, status="interrupted", error="KeyboardInterrupt: received SIGTERM"
    )
    folder = make_run(tmp_path / "ok", seed=2, trials=3, best=[0.5] * 3)
    run = RunFolder.reopen(folder, n_params=3)
    rows = (folder / "trials.csv").read_text().splitlines()
    (folder / "trials.csv").write_text("\n".join(rows[:-1]) + "\n")  # the last trial again, as a failure
    run.append(
        TrialRecord(
            trial=3,
            params=np.zeros(3),
            objective=None,
            score=None,
            distance=None,
            best_trial=2,
            best_objective=-1.0,
            best_score=0.5,
            seconds=1.0,
            propose_seconds=0.01,
            stable=False,
            status="error",
            told=-1.0,
            error="ConnectionError: arm not responding",
        )
    )
    summary = summarise(find_runs(tmp_path), root=tmp_path)
    (stopped,) = summary.excluded
    assert (
        stopped.status == "interrupted"
        and stopped.error == f"KeyboardInterrupt: received SIGTERM; continue it with resume={tmp_path / 'stopped'}"
    )
    assert summary.warnings == [
        "wiping/viptl/keypoint: ok has 1 failed trial(s) of 3 (see the status and error columns of its trials.csv)"
    ]


def test_a_method_on_twice_the_play_is_its_own_group_however_it_was_chosen(tmp_path):
    """optimizer=direct optimizer.data_scale=2 and optimizer=direct_2x are one group, direct_2x; direct stays apart."""
    targets = {"direct": "viptl.methods.direct.DirectImitation", "direct_2x": "viptl.methods.direct.DirectImitation"}
    make_run(tmp_path / "d1", optimizer="direct", best=[0.2] * 12, targets=targets)
    for name, option in (("d2_override", "direct"), ("d2_option", "direct_2x")):
        folder = make_run(
            tmp_path / name, optimizer=option, seed=int(name == "d2_option"), best=[0.6] * 12, targets=targets
        )
        cfg = OmegaConf.load(folder / "config.yaml")
        cfg.optimizer.data_scale = 2
        OmegaConf.save(cfg, folder / "config.yaml")
    groups = {g.optimizer: g for g in summarise(find_runs(tmp_path)).groups}
    assert set(groups) == {"direct", "direct_2x"}
    assert len(groups["direct_2x"].runs) == 2 and groups["direct"].final[0] == pytest.approx(0.2)
    assert groups["direct_2x"].final[0] == pytest.approx(0.6)
