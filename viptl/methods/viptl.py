"""``optimizer=viptl``: trust-region BO seeded by imagined trajectories, modelling the objective's features (the default).

The imagined warm start of the paper (:mod:`viptl.methods.imagined`: robot play stitched into
single demo periods whose keypoints look like the demo's, ranked by keypoint distance) gives a
ranked list of candidate waypoint vectors. :class:`ViPTLOptimizer` searches around them with
:class:`~viptl.search.seeded_turbo.SeededTuRBO` (TuRBO-1's trust region, seeded by the
candidates):

1. Trials 1 .. ``n_warm``: with ``regressed_seed`` (default), first the skill Direct Imitation
   would execute (:class:`~viptl.methods.direct.DirectImitation`: a network from a frame's
   keypoints to the end effector's position, trained on the same robot play, applied to every
   frame of the demo, and the policy's own motion fitted to its predictions: ``regressed_from``,
   default "cycles"; "clip" reads V_H* alone, the earlier default), then that
   skill shifted in phase by each of ``regressed_phases`` (default +-0.025, +-0.05 periods),
   then the best imagined candidates, in rank order, for the remaining warm trials (without
   ``regressed_seed``: the ``n_warm`` best candidates). All read only the play and the demo;
   the first trust region is centred on whichever of them scored best.
2. Then a trust region: a box in the unit cube of the search bounds, of side ``length`` scaled
   per coordinate by the model's ARD lengthscales (geometric mean 1), centred on the best
   observation of the current restart; the first one has side ``length_init`` around the best
   warm trial. A coordinate whose lengthscale exceeds ``freeze_lengthscale`` (default 1: the
   model sees next to no effect of it across its whole range) has no extent and keeps the
   centre's value: the rope's heights, which its top-down camera does not see, stay the warm
   start's instead of drifting where the objective cannot tell.
3. The model (``model="composite"``, default): the objective is an L1 distance between the
   execution's features and the demo's (the N_s x K keypoint coordinates; the oracle's path), so
   a GP with one shared RBF-ARD + linear kernel models all m features
   (:class:`~viptl.search.composite.CompositeGP`), and the proposal (``acquisition="mean"``,
   default) maximises the objective composed of the predicted features inside the region. One
   trial thus informs the model with m numbers instead of one, and the step is a model-based
   trust-region step. ``model="scalar"`` is a GP on the objective value with Thompson sampling
   (``acquisition="thompson"``, TuRBO's rule) or UCB.
4. The side doubles (up to ``length_max``) after ``success_tolerance`` consecutive improvements
   of the restart's best (by more than 1e-3 of its magnitude) and halves after
   ``failure_tolerance`` consecutive non-improvements. Below ``length_min`` the region restarts,
   with side ``length_init``, around the next-best distinct candidate (evaluated candidates by
   their observed value first, then the others by rank; distinct = outside the initial box of
   every finished restart); that costs one trial if the candidate was not run yet.

Parameters and units (defaults): ``n_warm`` = 10 trials; ``length_init`` = 0.4,
``length_min`` = 0.05, ``length_max`` = 0.8, fractions of each coordinate's range (unit cube);
``success_tolerance`` = 2 and ``failure_tolerance`` = 4 trials; ``n_candidates`` =
min(100 d, 5000) points (the starts of the mean's optimisation are the best of them);
``n_pool_candidates`` = 0 points, ``candidate_scale`` = 0.05 (unit cube).

Measured with ``benchmarks/compare_optimizers.py`` (50 trials; 5 runs per task: seeds 0-2 and
demo seeds 1, 2; ``policy.workspace=clip``; best score by objective at trial 50, mean +- std;
``benchmarks/results/``):

- keypoint objective, 2026-12-20 (sixth session), the regressed skill fitted over every cycle of
  the demo (``regressed_from="cycles"``): wiping 0.933 +- 0.005, rope 0.607 +- 0.020 (5/5 wound),
  stirring 0.884 +- 0.027 (at trial 10: 0.935, 0.600, 0.897).
- keypoint objective, 2026-12-20 (a fresh machine's cache), with the regressed skill's phase
  shifts, from V_H* alone: wiping 0.938 +- 0.006, rope 0.362 +- 0.112 (5/5 wound), stirring 0.882 +- 0.036 (at
  trial 10: 0.833, 0.323, 0.672; without the shifts 0.833, 0.192, 0.628).
- keypoint objective, 2026-12-17, with the onset read from the demo, V_H* closed by its next frame
  and the objective aligned by phase: wiping 0.889 +- 0.027, rope 0.232 +- 0.173, stirring 0.873
  +- 0.028 (at trial 10: 0.818, 0.195, 0.573). Before those three: 0.869, 0.329, 0.658; without
  the regressed first trial and with the clip at any phase: 0.745, 0.158, 0.650.
- oracle objective, 2026-12-17, before the closed clip: wiping 0.988 +- 0.013, rope 0.924 +-
  0.026, stirring 0.970 +- 0.005 with the demo's onset (0.874 without). The previous default (a
  scalar GP with Thompson sampling, with ``workspace=scale``) reached 0.756 on wiping and 0.491
  on stirring.

The paper's search (GP-UCB over pools,
``beta`` = 0.1) is ``optimizer=viptl_paper`` (:mod:`viptl.methods.viptl_paper`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from viptl.objectives.base import CompositeForm
from viptl.core.checks import integer, real
from viptl.methods.direct import DirectImitation
from viptl.methods.imagined import ImaginedCandidates, ImaginedTrajectories, candidate_points
from viptl.methods.warm_start import WarmStartData
from viptl.search.seeded_turbo import SeededTuRBO
from viptl.policy.rhythmic import shift_phase

__all__ = ["ViPTLOptimizer"]


def phase_variant(point: np.ndarray, delta: float, bounds: np.ndarray, n_extra: int = 0) -> np.ndarray:
    """``point`` (3 L + e,) with its waypoints moved ``delta`` periods along their motion
    (:func:`~viptl.policy.rhythmic.shift_phase`), projected onto ``bounds`` (2, 3 L + e); the ``e =
    n_extra`` trailing parameters (the onset when searched) are kept."""
    n_way = len(point) - int(n_extra)
    waypoints = shift_phase(point[:n_way].reshape(-1, 3), delta).reshape(-1)
    return np.clip(np.concatenate([waypoints, point[n_way:]]), bounds[0], bounds[1])


def _with_steps(imagined: ImaginedTrajectories, steps: int) -> ImaginedTrajectories:
    """A copy of ``imagined`` at a fixed T_s of ``steps`` play frames."""
    other = copy.copy(imagined)
    other.segment_steps = int(steps)
    return other


class ViPTLOptimizer(SeededTuRBO):
    """Trust-region BO over the waypoints, seeded by the imagined candidates (see the module doc).

    Args:
        bounds: (2, 3 L + e) bounds of the flattened waypoints ``[x1, y1, z1, x2, ...]``, metres,
            then of the ``e`` parameters the policy searches besides them (``candidate_suffix``).
        seed: non-negative seed (also seeds the imagined trajectories' segment draws).
        warm_start: the run's robot play and demo clip (:class:`WarmStartData`), a callable
            returning it (called once, here), or ready :class:`ImaginedCandidates`. Built by
            :func:`viptl.run.experiment.run`.
        imagined: how the imagined trajectories are made and scored (default: T_s derived from
            the demo's period).
        n_warm: first trials taken from the best candidates, 1 <= n_warm <= ``imagined.n_top``.
        n_pool_candidates: Gaussian samples around the candidates among the Thompson candidates.
        candidate_scale: their std, fraction of each bound's width (> 0).
        objective_form: the objective's :class:`CompositeForm` (given by the experiment), which
            ``model="composite"`` composes the modelled features with.
        candidate_suffix: (e,) values given to every candidate for the parameters after the
            waypoints (the policy's onset when it is searched; given by the experiment).
        model: "composite" (a GP on the objective's features) or "scalar" (a GP on its value).
        acquisition: "mean" (composite: the composed mean's maximiser), "thompson" or "ucb".
        regressed_seed: make the first warm trial the keypoint -> position network's skill (needs
            the play data: ``warm_start`` must not be ready candidates).
        regressor_steps: the network's Adam steps (as ``optimizer=direct``'s ``steps``).
        regressed_from: where the regressed skill's waypoints come from (``optimizer=direct``'s
            ``waypoints_from``): "cycles" (default), a least-squares fit of the waypoints' motion to
            the network's predictions at every repeating frame of the demo, at its first counted
            cycle; "clip", the predictions at V_H*'s frames (the earlier default, with
            ``regressed_align=true``).
        regressed_align: with ``regressed_from=clip``, place the regressed skill at the demo's first
            cycle (``optimizer=direct``'s ``align_first_cycle``) when V_H* is a later one. Measured
            (keypoint objective, 5 runs per task, trials 10 / 50): wiping 0.696 / 0.871 -> 0.797 /
            0.869, the rope 0.025 / 0.139 -> 0.236 / 0.329, stirring 0.274 / 0.671 -> 0.197 / 0.658.
        extra_segment_steps: further T_s values (play frames per segment; 10 is the paper's, which
            squeezes 9 s of play into one period) whose imagined candidates alternate with those at
            ``imagined.segment_steps`` in the warm trials and the restarts (default []: one time
            scale). Measured with [10] (keypoint objective, 5 runs per task, score at 50): wiping
            0.891 against 0.871, stirring 0.674 against 0.671, the rope 0.085 against 0.139.
        regressed_phases: with ``regressed_seed``, phase shifts (periods, 0 < |d| < 0.5) of the
            regressed skill tried as the next warm trials, in order, before the imagined candidates
            (:func:`phase_variant`): the imitation's likeliest error is its timing (measured on
            stirring's regressed skills: +0.025 to +0.05 of a period scored 0.06-0.10 higher, and the
            keypoint objective ranked the shifts as the score did). [] tries none; with fewer than
            ``1 + len(regressed_phases)`` warm trials, the first ``n_warm - 1`` of them.
        freeze_lengthscale: with the composite model, coordinates whose fitted lengthscale (unit
            cube) exceeds this keep the centre's value in the trust region (:class:`SeededTuRBO`;
            None: TuRBO's rule, every coordinate spans its side). Default 1: under a top-down
            camera the rope's heights fit lengthscales of 1.3-7 (the plane's 0.2-0.9), so the
            ARD-shaped region was widest along them and the steps drifted in height where the
            objective cannot tell.
            Measured (keypoint objective, 5 runs per task, trials 10 / 25 / 50): the rope 0.812 /
            0.811 / 0.810 -> 0.812 / 0.837 / 0.839, wiping 0.935 / 0.917 / 0.933 -> 0.935 / 0.936 /
            0.948, stirring 0.897 / 0.888 / 0.884 -> 0.897 / 0.898 / 0.885.
        **search: the trust region's settings, as for :class:`SeededTuRBO` (``length_init``,
            ``length_min``, ``length_max``, ``success_tolerance``, ``failure_tolerance``,
            ``n_candidates``, ``beta``, ``refit_every``).

    Attributes:
        candidates: the :class:`ImaginedCandidates` (best first).
    """

    #: The config option that builds this class (for messages).
    option = "viptl"

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        warm_start: WarmStartData | ImaginedCandidates | Callable[[], WarmStartData] | None = None,
        imagined: ImaginedTrajectories | None = None,
        n_warm: int = 10,
        n_pool_candidates: int = 0,
        candidate_scale: float = 0.05,
        objective_form: CompositeForm | None = None,
        candidate_suffix: np.ndarray | None = None,
        model: str = "composite",
        acquisition: str = "mean",
        regressed_seed: bool = True,
        regressor_steps: int = 3000,
        regressed_from: str = "cycles",
        regressed_align: bool = False,
        extra_segment_steps: Sequence[int] = (),
        regressed_phases: Sequence[float] = (0.025, -0.025, 0.05, -0.05),
        freeze_lengthscale: float | None = 1.0,
        **search: Any,
    ) -> None:
        imagined = imagined or ImaginedTrajectories()
        if integer("n_warm", n_warm, 1) > imagined.n_top:
            raise ValueError(f"n_warm ({n_warm}) cannot exceed the imagined candidates' n_top ({imagined.n_top}).")
        phases = [float(d) for d in regressed_phases]
        if not all(np.isfinite(d) and 0.0 < abs(d) < 0.5 for d in phases):  # before the warm start's work
            raise ValueError(f"optimizer.regressed_phases must be phase shifts in periods, 0 < |d| < 0.5, got {phases}.")
        if freeze_lengthscale is not None:  # before the warm start's work
            freeze_lengthscale = real("optimizer.freeze_lengthscale", freeze_lengthscale, 0.0, strict=True)
        if regressed_from not in DirectImitation.SOURCES:
            raise ValueError(f"optimizer.regressed_from must be one of {list(DirectImitation.SOURCES)}, got {regressed_from!r}.")
        if regressed_align and regressed_from != "clip":
            raise ValueError(
                "optimizer.regressed_align moves the clip's waypoints (regressed_from=clip); regressed_from=cycles already fits "
                "them at the demo's first counted cycle: set optimizer.regressed_align=false, or regressed_from=clip."
            )
        if callable(warm_start):
            warm_start = warm_start()
        self.regressed: dict | None = None
        self.candidates, seeds = candidate_points(bounds, warm_start, imagined, seed, self.option, candidate_suffix)
        for wanted, setting, off in ((regressed_seed, "regressed_seed=true", "regressed_seed=false"),
                                     (len(extra_segment_steps) > 0, "extra_segment_steps", "extra_segment_steps=[]")):
            if wanted and not isinstance(warm_start, WarmStartData):
                raise ValueError(
                    f"optimizer.{setting} needs the robot play (WarmStartData), not {type(warm_start).__name__}; "
                    f"set optimizer.{off} to start from ready candidates."
                )
        # Further time scales: their candidates alternate with the first scale's, best first.
        self.extra_candidates: list[ImaginedCandidates] = []
        ranked = [seeds]
        for steps in extra_segment_steps:
            steps = integer("extra_segment_steps", steps, 2)
            if steps in [c.segment_steps for c in (self.candidates, *self.extra_candidates)]:
                continue
            candidates, points = candidate_points(bounds, warm_start, _with_steps(imagined, steps), seed, self.option, candidate_suffix)
            self.extra_candidates.append(candidates)
            ranked.append(points)
        self._scale_of_seed = np.concatenate([np.full(len(r), i) for i, r in enumerate(ranked)])
        order = np.argsort(np.concatenate([np.arange(len(r)) for r in ranked]), kind="stable")
        seeds, self._scale_of_seed = np.concatenate(ranked)[order], self._scale_of_seed[order]
        if regressed_seed:
            direct = DirectImitation(bounds, seed, warm_start=warm_start, candidate_suffix=candidate_suffix, steps=regressor_steps,
                                     align_first_cycle=regressed_align, waypoints_from=regressed_from)
            regressed = direct.predict_point()
            phases = phases[: max(0, n_warm - 1)]  # as many as the warm trials after the regressed one allow
            n_extra = 0 if candidate_suffix is None else np.asarray(candidate_suffix).size
            variants = [phase_variant(regressed, d, bounds, n_extra) for d in phases]
            seeds = np.concatenate([np.stack([regressed, *variants]), seeds])
            self._scale_of_seed = np.concatenate([np.full(1 + len(variants), -1), self._scale_of_seed])
            self.regressed = {**direct.describe(), "phases": phases}
        super().__init__(
            bounds=bounds, seed=seed, seeds=seeds, n_warm=n_warm, n_seed_samples=n_pool_candidates,
            seed_scale=candidate_scale, objective_form=objective_form, model=model, acquisition=acquisition,
            freeze_lengthscale=freeze_lengthscale, **search,
        )

    def warm_trials_per_scale(self) -> list[int]:
        """How many of the ``n_warm`` warm trials each time scale's candidates ran (first scale first)."""
        warm = self._scale_of_seed[: self.n_warm]
        return [int((warm == i).sum()) for i in range(1 + len(self.extra_candidates))]

    def save_artifacts(self, folder: Path) -> list[Path]:
        """``imagined_candidates.npz``, and ``imagined_candidates_ts<T_s>.npz`` per further time scale (see
        :meth:`ImaginedCandidates.save`; ``n_warm`` there counts the warm trials that ran its candidates)."""
        counts = self.warm_trials_per_scale()
        paths = [self.candidates.save(Path(folder) / "imagined_candidates.npz", counts[0])]
        for candidates, count in zip(self.extra_candidates, counts[1:]):
            paths.append(candidates.save(Path(folder) / f"imagined_candidates_ts{candidates.segment_steps}.npz", count))
        return paths

    def describe(self) -> dict:
        """The warm start's figures (T_s used included) and the trust region's state, for the run's summary."""
        regressed = {} if self.regressed is None else {"regressed_seed": self.regressed}
        extra = {"warm_start_extra": [c.summary() for c in self.extra_candidates]} if self.extra_candidates else {}
        return {
            "warm_start": self.candidates.summary(), **extra, **regressed, "n_warm": self.n_warm,
            "warm_trials_per_scale": self.warm_trials_per_scale(), **super().describe(),
        }
