"""Typed schemas behind every Hydra config group, made from the constructors they build.

A component's constructor is the one declaration of its parameters: its signature (names, type
hints, defaults) becomes the schema here through hydra-zen's ``builds(...,
populate_full_signature=True)``, stored in Hydra's ConfigStore as ``schema/<group>/<option>``.
Each YAML option in ``conf/<group>/`` extends its schema and sets only what that option does
differently, so a misspelt key (``optimizer.n_inital=3``) or a wrong type (``trials=abc``)
fails when Hydra composes the config, before anything is simulated. Arguments that the
run passes at run time (the task, the search bounds, the seed, the demo, ...; a method's are
declared in :class:`viptl.run.inputs.MethodInputs`) are left out of the schemas; the
``_partial_`` factories receive them from :mod:`viptl.run.assemble`.
What each key means is documented in the constructor's docstring (``Args:``).
"""

from __future__ import annotations

import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Optional, Union, get_args, get_origin

from hydra.core.config_store import ConfigStore
from hydra_zen import BuildsFn
from omegaconf import MISSING, OmegaConf

from viptl.backends.kinova import KinovaBackend
from viptl.backends.mujoco import MujocoBackend
from viptl.data.demo import DemoSource
from viptl.data.play import RandomPlay
from viptl.data.recorded_play import RecordedPlay
from viptl.methods.direct import DirectImitation
from viptl.methods.imagined import ImaginedTrajectories
from viptl.methods.mbil import MBILController
from viptl.methods.viptl import ViPTLOptimizer
from viptl.methods.viptl_paper import ViPTLPaperOptimizer
from viptl.methods.warm_started import WarmStartedCMAES, WarmStartedLogNEI
from viptl.objectives.keypoint import KeypointObjective
from viptl.objectives.trajectory import TrajectoryObjective
from viptl.objectives.twentybn import VideoClassifierObjective
from viptl.perception.training import TransporterTraining
from viptl.periodicity.fixed import FixedPeriods
from viptl.periodicity.repnet import RepNetPeriodEstimator
from viptl.periodicity.selfsim import SelfSimilarityPeriodEstimator
from viptl.policy.rhythmic import RhythmicPolicy
from viptl.recording.base import NullRecorder
from viptl.recording.rerun_recorder import RerunRecorder
from viptl.run.inputs import NAMES as METHOD_INPUTS
from viptl.run.resume import hydra_output_subdir, hydra_run_dir
from viptl.search.bo import BayesianOptimizer
from viptl.search.random_search import RandomSearch
from viptl.search.seeded_turbo import SeededTuRBO
from viptl.search.turbo import TuRBO
from viptl.tasks.rope import RopeTask
from viptl.tasks.stirring import StirringTask
from viptl.tasks.sweeping import SweepingTask
from viptl.tasks.wiping import WipingTask


class _Builds(BuildsFn):
    """hydra-zen's ``builds`` that also reads the annotations this code base writes.

    ``X | None`` becomes ``Optional[X]``, ``Sequence[T]`` ``list[T]`` and a ``Literal`` of
    strings ``str`` (the component checks the value), so that those fields keep a type
    that OmegaConf enforces instead of falling back to ``Any``.
    """

    @classmethod
    def _sanitized_type(
        cls, type_: Any, *, primitive_only: bool = False, wrap_optional: bool = False, nested: bool = False
    ) -> Any:
        origin = get_origin(type_)
        if isinstance(type_, types.UnionType):
            type_ = Union[get_args(type_)]
        elif origin in (Sequence, typing.Sequence):
            args = get_args(type_)
            type_ = list[args[0]] if args else list
        elif origin is Literal and all(isinstance(v, str) for v in get_args(type_)):
            type_ = str
        return super()._sanitized_type(type_, primitive_only=primitive_only, wrap_optional=wrap_optional, nested=nested)


def _schema(
    target: type,
    *,
    partial: bool = False,
    runtime: tuple[str, ...] = (),
    bases: tuple[type, ...] = (),
    convert: str | None = None,
    **overrides: Any,
) -> type:
    """The structured config of ``target``'s constructor: every argument but the ``runtime`` ones.

    Args:
        partial: build a ``functools.partial`` (``_partial_: true``) that the run calls
            with the run-time arguments.
        runtime: arguments the run passes when it calls the factory (not config keys).
        bases: schemas whose fields this one inherits (arguments a constructor forwards with
            ``**kwargs``).
        convert: Hydra's ``_convert_`` ("all": lists and dicts reach the constructor as plain
            Python containers).
        overrides: nested component schemas as defaults of arguments that take a component.
    """
    return _Builds.builds(
        target,
        populate_full_signature=True,
        zen_partial=partial or None,
        zen_exclude=runtime,
        hydra_convert=convert,
        builds_bases=bases,
        zen_dataclass={"cls_name": f"{target.__name__}Config"},
        **overrides,
    )


# A method's run-time inputs (viptl.run.inputs.MethodInputs), and the arguments that only Python callers
# give (arrays from tests and subclasses; viptl's warm start handing Direct Imitation its regressor cache):
# never config keys.
_OPTIMIZER_RUNTIME = (*METHOD_INPUTS, "anchors", "initial_points", "demo_keypoints", "regressor_cache")
_OBJECTIVE_RUNTIME = ("task", "demo", "keypoints", "n_rep")
_RECORDER_RUNTIME = ("folder", "resumed", "recording_id")

ImaginedTrajectoriesConfig = _schema(ImaginedTrajectories)
# SeededTuRBO's trust-region settings, which ViPTLOptimizer forwards with **search; the
# arguments ViPTLOptimizer sets itself (from its own keys or the warm start) are not keys.
_TrustRegionSettings = _schema(
    SeededTuRBO,
    partial=True,
    runtime=(
        *_OPTIMIZER_RUNTIME,
        "seeds",
        "n_seed_samples",
        "seed_scale",
        "n_warm",
        "model",
        "acquisition",
        "freeze_lengthscale",
    ),
)

SCHEMAS: dict[str, dict[str, type]] = {
    "task": {
        "wiping": _schema(WipingTask, convert="all"),
        "rope": _schema(RopeTask, convert="all"),
        "stirring": _schema(StirringTask, convert="all"),
        "sweeping": _schema(SweepingTask, convert="all"),
    },
    "backend": {
        "mujoco": _schema(MujocoBackend, partial=True, runtime=("task",)),
        "kinova": _schema(KinovaBackend, partial=True, runtime=("task", "_arm", "_frames", "_confirm")),
    },
    "policy": {
        "rdmp": _schema(RhythmicPolicy, partial=True, runtime=("n_waypoints", "n_periods", "period_s", "limits"))
    },
    "objective": {
        "keypoint": _schema(KeypointObjective, partial=True, runtime=(*_OBJECTIVE_RUNTIME, "period_frames")),
        "trajectory": _schema(TrajectoryObjective, partial=True, runtime=_OBJECTIVE_RUNTIME),
        "twentybn": _schema(VideoClassifierObjective, partial=True, runtime=_OBJECTIVE_RUNTIME),
    },
    "optimizer": {
        "viptl": _schema(
            ViPTLOptimizer,
            partial=True,
            runtime=_OPTIMIZER_RUNTIME,
            bases=(_TrustRegionSettings,),
            imagined=ImaginedTrajectoriesConfig,
        ),
        "viptl_paper": _schema(
            ViPTLPaperOptimizer, partial=True, runtime=_OPTIMIZER_RUNTIME, imagined=ImaginedTrajectoriesConfig
        ),
        "bo": _schema(BayesianOptimizer, partial=True, runtime=_OPTIMIZER_RUNTIME),
        "turbo": _schema(TuRBO, partial=True, runtime=_OPTIMIZER_RUNTIME),
        "random": _schema(RandomSearch, partial=True, runtime=_OPTIMIZER_RUNTIME),
        "cmaes": _schema(
            WarmStartedCMAES, partial=True, runtime=_OPTIMIZER_RUNTIME, imagined=ImaginedTrajectoriesConfig
        ),
        "lognei": _schema(
            WarmStartedLogNEI, partial=True, runtime=_OPTIMIZER_RUNTIME, imagined=ImaginedTrajectoriesConfig
        ),
        "direct": _schema(DirectImitation, partial=True, runtime=_OPTIMIZER_RUNTIME),
        "mbil": _schema(MBILController, partial=True, runtime=_OPTIMIZER_RUNTIME),
    },
    "demo": {"human": _schema(DemoSource, convert="all")},
    "play": {"random": _schema(RandomPlay, convert="all"), "recorded": _schema(RecordedPlay, convert="all")},
    "perception": {"transporter": _schema(TransporterTraining, convert="all")},
    "periodicity": {
        "selfsim": _schema(SelfSimilarityPeriodEstimator),
        "repnet": _schema(RepNetPeriodEstimator),
        "fixed": _schema(FixedPeriods),
    },
    "logger": {
        "rerun": _schema(RerunRecorder, partial=True, runtime=_RECORDER_RUNTIME),
        "none": _schema(NullRecorder, partial=True, runtime=_RECORDER_RUNTIME),
    },
}


@dataclass
class PathsConfig:
    # shared artefacts (demos, play data, keypoint models), keyed by their inputs (viptl/artifacts/keys.py)
    cache_dir: str = "outputs/cache"


@dataclass
class ExperimentConfig:
    """The root config. Groups are filled from ``conf/``; ``seed`` and ``trials`` are plain keys."""

    task: Any = MISSING
    backend: Any = MISSING
    policy: Any = MISSING
    objective: Any = MISSING
    optimizer: Any = MISSING
    demo: Any = MISSING
    play: Any = MISSING
    perception: Any = MISSING
    periodicity: Any = MISSING
    logger: Any = MISSING
    paths: PathsConfig = field(default_factory=PathsConfig)
    seed: int = 0
    trials: int = 50
    threads: Optional[int] = None  # torch CPU threads of the run (GP fits, keypoints); None: torch's default
    workers: Optional[int] = (
        None  # processes generating missing play data at once; None: one per core (1 under a parallel launcher's share)
    )
    resume: Any = (
        None  # continue an interrupted run: a run folder's path, or true (this job's folder if it holds a run; sweeps)
    )
    max_consecutive_failures: int = (
        5  # failed trials in a row that a run tolerates (viptl/run/failures.py); one more stops it
    )


def option_name(group: str, target: str) -> str:
    """The ``conf/<group>/`` option whose class is ``target`` (e.g. optimizer, BayesianOptimizer -> "bo").

    Falls back to the class name when no option of ``group`` builds ``target``.
    """
    for name, schema in SCHEMAS.get(group, {}).items():
        if getattr(schema, "_target_", None) == target:
            return name
    return target.rsplit(".", 1)[-1]


def register_configs() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent)."""
    OmegaConf.register_new_resolver("viptl_run_dir", hydra_run_dir, replace=True)
    OmegaConf.register_new_resolver("viptl_hydra_subdir", hydra_output_subdir, replace=True)
    cs = ConfigStore.instance()
    cs.store(name="experiment_schema", node=ExperimentConfig)
    for group, options in SCHEMAS.items():
        for name, node in options.items():
            cs.store(group=f"schema/{group}", name=name, node=node)
