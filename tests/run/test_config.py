"""Config composition: every option of every group composes and builds; bad input fails early."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate
from omegaconf import OmegaConf
from omegaconf.errors import ConfigAttributeError, ValidationError

from tests.conftest import CONF, ROOT, compose_config

GROUPS = ["task", "backend", "policy", "objective", "optimizer", "demo", "play", "perception", "periodicity", "logger"]


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def test_every_group_has_options_and_a_schema():
    from viptl.run.config import SCHEMAS

    for group in GROUPS:
        assert _options(group), group
        # An option is its schema's YAML, or a variant that starts from another option (direct_2x: direct).
        variants = {o for o in _options(group) if o not in SCHEMAS[group]}
        for variant in variants:
            defaults = OmegaConf.load(CONF / group / f"{variant}.yaml").defaults
            assert any(d in SCHEMAS[group] for d in defaults), f"{group}={variant} has no schema and extends no option"
        assert set(_options(group)) - variants == set(SCHEMAS[group]), f"{group}: YAML options and schemas differ"


def _random_demo():
    import numpy as np

    from viptl.core.types import Video
    from viptl.data.demo import Demo

    frames = np.random.default_rng(0).integers(0, 256, (12, 32, 32, 3), dtype=np.uint8)
    # As a generated demo (its exemplary trajectory known), so the oracle objective can be built too.
    return Demo(video=Video(frames=frames, fps=10.0), source="test", true_periods=2, speed=1.0, phase_s=0.1)


def _untrained_detector():
    from viptl.perception.detector import KeypointDetector
    from viptl.perception.transporter import Transporter

    return KeypointDetector(Transporter(n_keypoints=3), image_size=32)


def _warm_start(task):
    """Random robot play, demo clip and whole demo (three periods), shaped like the run's, for the viptl optimizer."""
    import numpy as np

    from viptl.methods.warm_start import DemoCycles, WarmStartData

    rng = np.random.default_rng(0)
    n = 400
    ee = task.play_region.low + np.cumsum(rng.normal(0, 0.002, (n, 3)), axis=0) % (
        task.play_region.high - task.play_region.low
    )
    return WarmStartData(
        ee_positions=ee,
        episode=np.repeat(np.arange(4), n // 4),
        play_keypoints=rng.random((n, 3, 2)),
        clip_keypoints=rng.random((20, 3, 2)),
        demo_cycles=DemoCycles(rng.random((60, 3, 2)), period_frames=20.0),
    )


def _option_overrides(group: str, option: str, tmp_path) -> list[str]:
    """What an option needs beyond its defaults: RepNet its weights, fixed its count."""
    if (group, option) == ("periodicity", "repnet"):
        from viptl.periodicity.repnet import RepNet, save_repnet

        save_repnet(
            RepNet(num_frames=16, image_size=32, channels=(8,), embedding_dim=16, d_model=16, n_layers=1, max_period=8),
            tmp_path / "repnet.pt",
        )
        return [f"periodicity.weights_path={tmp_path / 'repnet.pt'}", "periodicity.num_frames=16"]
    if (group, option) == ("periodicity", "fixed"):
        return ["periodicity.n_periods=3"]
    if (group, option) == ("backend", "kinova"):
        return ["backend.arm=sim"]  # the dry run: the real arm needs kortex_api and a robot
    if (group, option) == ("objective", "twentybn"):
        from tests.objectives.test_twentybn import save_tiny_model

        return [f"objective.model_dir={save_tiny_model(tmp_path / 'videomae')}"]
    if (group, option) == ("optimizer", "viptl"):
        return ["optimizer.imagined.d_seg_fraction=3", "optimizer.imagined.n_imagined=200"]
    if (group, option) in (("optimizer", "cmaes"), ("optimizer", "lognei")):  # viptl's warm start, a short regression
        return [
            "optimizer.imagined.d_seg_fraction=3",
            "optimizer.imagined.n_imagined=200",
            "optimizer.regressor_steps=50",
        ]
    return []


def _build_method(cfg, task):
    """The optimizer group's method, given the run-time inputs it names (:class:`MethodInputs`, as the run does)."""
    from viptl.policy.limits import MotionLimits
    from viptl.run.inputs import MethodInputs

    factory = instantiate(cfg.optimizer)
    inputs = MethodInputs(
        bounds=task.parameter_bounds,
        seed=0,
        warm_start=lambda: _warm_start(task),
        objective_form=None,
        keypoints=_untrained_detector(),
        duration_s=task.n_periods * task.period_s,
        limits=MotionLimits(0.5, task.workspace.low, task.workspace.high),
    )
    return factory(**inputs.for_factory(factory))


def test_every_method_asks_only_for_declared_run_time_inputs():
    """A method's constructor arguments are config keys, run-time inputs (MethodInputs) or Python-only arrays."""
    import inspect

    from hydra.utils import get_class

    from viptl.run.config import SCHEMAS
    from viptl.run.inputs import NAMES

    for option, schema in SCHEMAS["optimizer"].items():
        target = get_class(schema._target_)
        params = set(inspect.signature(target).parameters) - {"self", "search"}
        keys = {f.name for f in dataclasses.fields(schema)} - {"_target_", "_partial_"}
        unknown = params - keys - set(NAMES) - {"anchors", "initial_points", "demo_keypoints", "regressor_cache"}
        assert not unknown, f"optimizer={option} takes {sorted(unknown)}: neither keys nor declared run-time inputs"


@pytest.mark.parametrize("group,option", [(g, o) for g in GROUPS for o in _options(g)])
def test_every_option_composes_and_builds(group, option, tmp_path):

    cfg = compose_config([f"{group}={option}", *_option_overrides(group, option, tmp_path)])
    assert OmegaConf.is_missing(cfg, "task") is False
    task = instantiate(cfg.task)
    built = {
        "task": lambda: task,
        "backend": lambda: instantiate(cfg.backend)(task=task),
        "policy": lambda: instantiate(cfg.policy)(
            n_waypoints=task.n_waypoints, n_periods=task.n_periods, period_s=task.period_s
        ),
        "objective": lambda: instantiate(cfg.objective)(
            task=task, demo=_random_demo(), keypoints=_untrained_detector()
        ),
        "optimizer": lambda: _build_method(cfg, task),
        "demo": lambda: instantiate(cfg.demo),
        "play": lambda: instantiate(cfg.play),
        "perception": lambda: instantiate(cfg.perception),
        "periodicity": lambda: instantiate(cfg.periodicity),
        "logger": lambda: instantiate(cfg.logger)(folder=tmp_path),
    }[group]()
    assert type(built).__module__.startswith("viptl.")
    if hasattr(built, "close"):
        built.close()


@pytest.mark.parametrize(
    "override,error",
    [
        ("foo=1", ConfigCompositionException),
        ("trials=abc", ConfigCompositionException),
        ("optimizer.n_inital=3", ConfigCompositionException),
        ("optimizer.candidate_scale=high", ConfigCompositionException),
        ("task.n_waypoints=7.5", ConfigCompositionException),
        ("task=nonexistent", ConfigCompositionException),
    ],
)
def test_bad_overrides_fail_at_composition(override, error):
    with pytest.raises(error):
        compose_config([override])


@pytest.mark.parametrize("task,approach", [("wiping", 0.0), ("rope", 0.25), ("stirring", 0.0), ("sweeping", 0.0)])
def test_the_policy_starts_skills_as_the_task_says_unless_overridden(task, approach):
    """policy.approach is null by default, for the run to pass task.approach (the rope's held end is dragged by an
    unrecorded move); a number overrides it."""
    cfg = compose_config([f"task={task}"])
    assert instantiate(cfg.task).approach == approach
    assert cfg.policy.approach is None
    assert instantiate(cfg.policy)(n_waypoints=5, n_periods=2, period_s=2.0, approach=approach).approach == approach
    assert compose_config([f"task={task}", "policy.approach=0.1"]).policy.approach == 0.1


def test_a_negative_task_approach_is_refused_by_name():
    with pytest.raises(Exception, match=r"task.approach must be a number of periods >= 0, got -1"):
        instantiate(compose_config(["task=rope", "task.approach=-1"]).task)


def test_typed_fields_reject_wrong_types_after_composition():
    cfg = compose_config([])
    with pytest.raises(ValidationError):
        cfg.trials = "many"
    with pytest.raises(ConfigAttributeError):
        cfg.optimizer.not_a_key = 1


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "run.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    "args,message",
    [(["optimizer=bo", "foo=1"], "Key 'foo' not in"), (["trials=abc"], "could not be converted to Integer")],
)
def test_run_py_fails_at_start_up_with_a_clear_message(args, message, tmp_path):
    result = _run(*args, f"hydra.run.dir={tmp_path}/run")
    assert result.returncode != 0
    assert message in result.stderr + result.stdout
    assert not (tmp_path / "run" / "trials.csv").exists()  # nothing was simulated


def test_help_lists_groups_and_options():
    result = _run("--help")
    assert result.returncode == 0
    for group in GROUPS:
        assert f"{group}: {', '.join(_options(group))}" in result.stdout


def _recipe(*overrides: str):
    from hydra import compose, initialize_config_dir

    from viptl.run.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides), return_hydra_config=True)


def test_paper_sim_is_the_papers_tasks_and_methods_over_three_seeds_in_parallel():
    """experiment=paper_sim: the paper's 3 tasks x its 8 methods x 3 seeds, 50 trials, keypoint objective, joblib."""
    cfg = _recipe("experiment=paper_sim")
    params = {k: str(v).split(",") for k, v in cfg.hydra.sweeper.params.items()}
    assert params["task"] == ["wiping", "rope", "stirring"]
    assert params["optimizer"] == ["viptl", "viptl_paper", "bo", "turbo", "random", "direct", "direct_2x", "mbil"]
    assert params["seed"] == ["0", "1", "2"]
    assert cfg.trials == 50 and cfg.threads is None and cfg.objective._target_.endswith("KeypointObjective")
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher")
    # The command line still chooses another launcher.
    assert _recipe("experiment=paper_sim", "hydra/launcher=slurm").hydra.launcher._target_.endswith("SlurmLauncher")
    # Without a recipe nothing is swept and the defaults stay.
    assert compose_config([]).threads is None


@pytest.mark.parametrize("recipe", _options("experiment"))
def test_every_recipe_sweeps_over_options_that_exist(recipe):
    cfg = _recipe(f"experiment={recipe}")
    for key, values in cfg.hydra.sweeper.params.items():
        if key in GROUPS:
            assert set(str(values).split(",")) <= set(_options(key)), f"{recipe}: {key}={values}"
    assert cfg.trials >= 1


def test_the_oracle_recipe_uses_the_trajectory_objective():
    cfg = _recipe("experiment=oracle_sim")
    assert cfg.objective._target_.endswith("TrajectoryObjective")
    assert str(cfg.hydra.sweeper.params.optimizer).split(",") == ["viptl", "bo"]
