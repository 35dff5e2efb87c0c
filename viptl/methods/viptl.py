"""``optimizer=viptl``: trust-region BO seeded by imagined trajectories, modelling the objective's features
(the default).

The imagined warm start of the paper (:mod:`viptl.methods.imagined`: robot play stitched into
single demo periods whose keypoints look like the demo's, ranked by keypoint distance) gives a
ranked list of candidate waypoint vectors. :class:`ViPTLOptimizer` searches around them with
:class:`~viptl.search.seeded_turbo.SeededTuRBO` (TuRBO-1's trust region, seeded by the
candidates):

1. Warm trials 1 .. ``n_warm``: with ``regressed_seed``, first the skill Direct Imitation would
   execute with ``waypoints_from="cycles"`` (:class:`~viptl.methods.direct.DirectImitation`: a
   network from a frame's keypoints to the end effector's position, trained on the same robot
   play, applied to every frame of the demo, and the policy's motion fitted to its predictions),
   then that skill shifted in phase by each of ``regressed_phases`` (periods), then the best
   imagined candidates in rank order (without ``regressed_seed``: the ``n_warm`` best
   candidates). All read only the play and the demo; the first trust region is centred on
   whichever of them scored best.
2. Then a trust region: a box in the unit cube of the search bounds, of side ``length`` scaled
   per coordinate by the model's ARD lengthscales (geometric mean 1), centred on the best
   observation of the current restart; the first one has side ``length_init`` around the best
   warm trial. A coordinate whose lengthscale exceeds ``freeze_lengthscale`` (the model sees next
   to no effect of it across its whole range) has no extent and keeps the centre's value, so a
   coordinate the camera does not see (the rope's heights, seen from above) stays the warm
   start's instead of drifting where the objective cannot tell.
3. The model: the objective is an L1 distance between the execution's features and the demo's
   (the N_s x K keypoint coordinates; the oracle's path), so a GP with one shared RBF-ARD +
   linear kernel models all m features (:class:`~viptl.search.composite.CompositeGP`), and the
   proposal is the maximiser, inside the region, of the objective composed of the predicted
   features (SeededTuRBO's ``model="composite"``, ``acquisition="mean"``). One trial informs
   the model with m numbers instead of one. An objective that gives no
   :class:`~viptl.objectives.base.CompositeForm` (``objective_form=None``) is modelled by a
   scalar GP on its value instead, with a warning, and the proposal is its largest posterior mean.
4. The side doubles (up to ``length_max``) after ``success_tolerance`` consecutive improvements
   of the restart's best (by more than 1e-3 of its magnitude) and halves after
   ``failure_tolerance`` consecutive non-improvements. Below ``length_min`` the region restarts,
   with side ``length_init``, around the next-best distinct candidate (evaluated candidates by
   their observed value first, then the others by rank; distinct = outside the initial box of
   every finished restart); that costs one trial if the candidate was not run yet.

Parameters and units (defaults): ``n_warm`` = 10 trials; ``regressed_phases`` = +-0.025,
+-0.05 periods; ``freeze_lengthscale`` = 1 (unit cube); ``length_init`` = 0.4,
``length_min`` = 0.05, ``length_max`` = 0.8, fractions of each coordinate's range (unit cube);
``success_tolerance`` = 2 and ``failure_tolerance`` = 4 trials; ``n_candidates`` =
min(100 d, 5000) points (the starts of the mean's optimisation are the best of them);
``n_pool_candidates`` = 0 points, ``candidate_scale`` = 0.05 (unit cube). The defaults were
chosen with ``benchmarks/compare_optimizers.py`` (``benchmarks/results/compare_optimizers_keypoint.md``).

The paper's search (GP-UCB over pools, ``beta`` = 0.1) is ``optimizer=viptl_paper``
(:mod:`viptl.methods.viptl_paper`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from viptl.core.checks import integer, real
from viptl.methods.direct import DirectImitation
from viptl.methods.imagined import ImaginedCandidates, ImaginedTrajectories, imagine_for_bounds
from viptl.methods.warm_start import WarmStartData
from viptl.objectives.base import CompositeForm
from viptl.policy.waypoints import shift_phase
from viptl.search.seeded_turbo import SeededTuRBO

__all__ = ["ViPTLOptimizer", "ViPTLWarmStart", "phase_variant"]


def phase_variant(point: np.ndarray, delta: float, bounds: np.ndarray) -> np.ndarray:
    """``point`` (3 L,) with its waypoints moved ``delta`` periods along their motion
    (:func:`~viptl.policy.waypoints.shift_phase`), projected onto ``bounds`` (2, 3 L)."""
    return np.clip(shift_phase(point.reshape(-1, 3), delta).reshape(-1), bounds[0], bounds[1])


#: viptl's warm-start defaults, shared by the options that start from the same warm trials
#: (``optimizer=cmaes``, ``lognei``: :mod:`viptl.methods.warm_started`): warm trials, the regression
#: network's Adam steps, and the regressed skill's phase shifts (periods).
N_WARM = 10
REGRESSOR_STEPS = 3000
REGRESSED_PHASES = (0.025, -0.025, 0.05, -0.05)


@dataclass(frozen=True)
class ViPTLWarmStart:
    """viptl's warm start: the warm trials it runs first, in order, and the imagined candidates.

    Built by :meth:`build` (the one place that makes it); ``optimizer=viptl`` seeds its trust region
    with :attr:`points`, and the comparison searches (:mod:`viptl.methods.warm_started`) run the same
    :attr:`warm_trials` first.

    Attributes:
        points: (C', 3 L) metres: the regressed skill and its phase variants (``n_regressed`` rows; none
            without ``regressed_seed``), then every imagined candidate in rank order. The first
            ``n_warm`` rows are the warm trials.
        n_warm: warm trials, 1 <= n_warm <= ``imagined.n_top``.
        n_regressed: rows of :attr:`points` that are the regressed skill and its phase variants.
        candidates: the :class:`ImaginedCandidates` (best first).
        regressed: the regressed skill's figures (:meth:`DirectImitation.describe` and the phases
            tried), or None without ``regressed_seed``.
    """

    points: np.ndarray
    n_warm: int
    n_regressed: int
    candidates: ImaginedCandidates
    regressed: dict | None

    @property
    def warm_trials(self) -> np.ndarray:
        """(n_warm, 3 L) metres: the first trials, in the order they run."""
        return self.points[: self.n_warm].copy()

    @property
    def n_imagined_warm(self) -> int:
        """Warm trials that run imagined candidates (the others run the regressed skill and its shifts)."""
        return self.n_warm - min(self.n_regressed, self.n_warm)

    @staticmethod
    def check(n_warm: int, imagined: ImaginedTrajectories, regressed_phases: Sequence[float]) -> list[float]:
        """Checks the warm start's settings before any of its work; returns the phases as floats.

        Raises:
            ValueError: ``n_warm`` below 1 or above ``imagined.n_top``, or a phase shift not in
                0 < |d| < 0.5 periods.
        """
        if integer("n_warm", n_warm, 1) > imagined.n_top:
            raise ValueError(f"n_warm ({n_warm}) cannot exceed the imagined candidates' n_top ({imagined.n_top}).")
        phases = [float(d) for d in regressed_phases]
        if not all(np.isfinite(d) and 0.0 < abs(d) < 0.5 for d in phases):
            raise ValueError(
                f"optimizer.regressed_phases must be phase shifts in periods, 0 < |d| < 0.5, got {phases}."
            )
        return phases

    @classmethod
    def build(
        cls,
        bounds: np.ndarray,
        seed: int,
        warm_start: WarmStartData | ImaginedCandidates | Callable[[], WarmStartData] | None,
        imagined: ImaginedTrajectories,
        n_warm: int,
        regressed_seed: bool,
        regressor_steps: int,
        regressed_phases: Sequence[float],
        option: str,
    ) -> ViPTLWarmStart:
        """Imagines the candidates and, with ``regressed_seed``, regresses the first trial (see the module doc).

        Args:
            bounds: (2, 3 L) bounds of the flattened waypoints, metres.
            seed: seeds the imagined trajectories' segment draws and the regression network.
            warm_start: the run's :class:`WarmStartData`, a callable returning it (called once, here),
                or ready :class:`ImaginedCandidates` (only without ``regressed_seed``).
            imagined: how the imagined trajectories are made and scored.
            n_warm, regressed_seed, regressor_steps, regressed_phases: as for :class:`ViPTLOptimizer`.
            option: the config option building it, for messages.

        Raises:
            ValueError: on invalid settings (:meth:`check`), a missing warm start, or ``regressed_seed``
                with ready candidates.
        """
        phases = cls.check(n_warm, imagined, regressed_phases)
        regressor_cache = getattr(warm_start, "fitted_regressor", None)  # the run's source caches the network
        if callable(warm_start):
            warm_start = warm_start()
        candidates = imagine_for_bounds(bounds, warm_start, imagined, seed, option)
        points = candidates.points
        if regressed_seed and not isinstance(warm_start, WarmStartData):
            raise ValueError(
                f"optimizer.regressed_seed=true needs the robot play (WarmStartData), not {type(warm_start).__name__}; "
                "set optimizer.regressed_seed=false to start from ready candidates."
            )
        if not regressed_seed:
            return cls(points=points, n_warm=n_warm, n_regressed=0, candidates=candidates, regressed=None)
        direct = DirectImitation(
            bounds,
            seed,
            warm_start=warm_start,
            steps=regressor_steps,
            waypoints_from="cycles",
            regressor_cache=regressor_cache,
        )
        regressed = direct.predict_point()
        phases = phases[: max(0, n_warm - 1)]  # as many as the warm trials after the regressed one allow
        variants = [phase_variant(regressed, d, bounds) for d in phases]
        return cls(
            points=np.concatenate([np.stack([regressed, *variants]), points]),
            n_warm=n_warm,
            n_regressed=1 + len(variants),
            candidates=candidates,
            regressed={**direct.describe(), "phases": phases},
        )

    def save(self, folder: Path) -> Path:
        """``imagined_candidates.npz`` in ``folder`` (see :meth:`ImaginedCandidates.save`; ``n_warm`` there counts
        the warm trials that ran imagined candidates)."""
        return self.candidates.save(Path(folder) / "imagined_candidates.npz", self.n_imagined_warm)

    def describe(self) -> dict:
        """The warm start's figures (T_s used included), the regressed skill's and ``n_warm``, for the run's
        summary."""
        regressed = {} if self.regressed is None else {"regressed_seed": self.regressed}
        return {"warm_start": self.candidates.summary(), **regressed, "n_warm": self.n_warm}


class ViPTLOptimizer(SeededTuRBO):
    """Trust-region BO over the waypoints, seeded by the imagined candidates (see the module doc).

    Args:
        bounds: (2, 3 L) bounds of the flattened waypoints ``[x1, y1, z1, x2, ...]``, metres.
        seed: non-negative seed (also seeds the imagined trajectories' segment draws and the
            regression network).
        warm_start: the run's robot play and demo clip (:class:`WarmStartData`), a callable
            returning it (called once, here), or ready :class:`ImaginedCandidates`. Built by
            :func:`viptl.run.experiment.run`.
        imagined: how the imagined trajectories are made and scored (default: T_s derived from
            the demo's period).
        n_warm: first trials taken from the regressed skill and the best candidates,
            1 <= n_warm <= ``imagined.n_top``.
        n_pool_candidates: Gaussian samples around the candidates among the region's candidates.
        candidate_scale: their std, fraction of each bound's width (> 0).
        objective_form: the objective's :class:`CompositeForm` (given by the experiment), which the
            modelled features are composed with; None: a scalar GP on the value (with a warning).
        regressed_seed: make the first warm trial the keypoint -> position network's skill (needs
            the play data: ``warm_start`` must not be ready candidates).
        regressor_steps: the network's Adam steps (as ``optimizer=direct``'s ``steps``).
        regressed_phases: with ``regressed_seed``, phase shifts (periods, 0 < |d| < 0.5) of the
            regressed skill tried as the next warm trials, in order, before the imagined candidates
            (:func:`phase_variant`): the imitation's likeliest error is its timing. [] tries none;
            with fewer than ``1 + len(regressed_phases)`` warm trials, the first ``n_warm - 1``.
        freeze_lengthscale: coordinates whose fitted lengthscale (unit cube) exceeds this keep the
            centre's value in the trust region (:class:`SeededTuRBO`); None: TuRBO's region, every
            coordinate spans its side.
        **search: the trust region's settings, as for :class:`SeededTuRBO` (``length_init``,
            ``length_min``, ``length_max``, ``success_tolerance``, ``failure_tolerance``,
            ``n_candidates``, ``refit_every``).

    Attributes:
        candidates: the :class:`ImaginedCandidates` (best first).
        regressed: the regressed skill's figures (:meth:`DirectImitation.describe` and the phases
            tried), or None without ``regressed_seed``.
    """

    #: The config option that builds this class (for messages).
    option = "viptl"

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        warm_start: WarmStartData | ImaginedCandidates | Callable[[], WarmStartData] | None = None,
        imagined: ImaginedTrajectories | None = None,
        n_warm: int = N_WARM,
        n_pool_candidates: int = 0,
        candidate_scale: float = 0.05,
        objective_form: CompositeForm | None = None,
        regressed_seed: bool = True,
        regressor_steps: int = REGRESSOR_STEPS,
        regressed_phases: Sequence[float] = REGRESSED_PHASES,
        freeze_lengthscale: float | None = 1.0,
        **search: Any,
    ) -> None:
        imagined = imagined or ImaginedTrajectories()
        ViPTLWarmStart.check(n_warm, imagined, regressed_phases)  # before the warm start's work
        if freeze_lengthscale is not None:  # before the warm start's work
            freeze_lengthscale = real("optimizer.freeze_lengthscale", freeze_lengthscale, 0.0, strict=True)
        self.warm = ViPTLWarmStart.build(
            bounds, seed, warm_start, imagined, n_warm, regressed_seed, regressor_steps, regressed_phases, self.option
        )
        self.candidates = self.warm.candidates
        self.regressed = self.warm.regressed
        #: Warm trials that ran imagined candidates (the others ran the regressed skill and its shifts).
        self.n_imagined_warm = self.warm.n_imagined_warm
        super().__init__(
            bounds=bounds,
            seed=seed,
            seeds=self.warm.points,
            n_warm=n_warm,
            n_seed_samples=n_pool_candidates,
            seed_scale=candidate_scale,
            objective_form=objective_form,
            model="composite",
            acquisition="mean",
            freeze_lengthscale=freeze_lengthscale,
            **search,
        )

    def save_artifacts(self, folder: Path) -> list[Path]:
        """``imagined_candidates.npz`` (:meth:`ViPTLWarmStart.save`)."""
        return [self.warm.save(folder)]

    def describe(self) -> dict:
        """The warm start's figures (T_s used included) and the trust region's state, for the run's summary."""
        return {**self.warm.describe(), **super().describe()}
