"""``optimizer=cmaes`` and ``optimizer=lognei``: strong generic searches started from viptl's own warm start.

Both run viptl's warm trials first, the very points ``optimizer=viptl`` runs in its first ``n_warm``
trials (:class:`~viptl.methods.viptl.ViPTLWarmStart`, built by the same code from the same keys and
seed: Direct Imitation's skill fitted over every cycle of the demo, that skill shifted in phase by
each of ``regressed_phases``, then the best imagined candidates in rank order), so a comparison
with viptl isolates what each does after its warm start:

* ``cmaes`` (:class:`WarmStartedCMAES`, on :class:`~viptl.search.cmaes.CMAES`): CMA-ES, the
  classical search of DMP policy search (Stulp & Sigaud 2013), its mean starting at the best warm
  trial, step size ``sigma0`` = 0.1 of each coordinate's range, population cma's default for the
  dimension (13 at L = 7 waypoints). ``sigma0`` = 0.1 makes its first samples about as far from
  the best warm trial as viptl's first trust region reaches (side ``length_init`` = 0.4: +- 2
  sigma0), local as a search from a good warm start should be, and large enough for the step-size
  adaptation to grow it if the warm start is far from the optimum. The imagined candidates beyond
  the warm trials are not used: CMA-ES keeps one Gaussian, with no place for a pool of guesses.
* ``lognei`` (:class:`WarmStartedLogNEI`, on :class:`~viptl.search.lognei.LogNEI`): Bayesian
  optimisation with BoTorch's defaults, a ``SingleTaskGP`` with its dimension-scaled priors and
  ``qLogNoisyExpectedImprovement`` maximised by ``optimize_acqf``. Its GP is fitted to the warm
  trials' observations (and every later one), and every candidate not evaluated yet joins the raw
  samples among which the acquisition's restarts are chosen, as viptl's unevaluated candidates join
  its trust region's candidates. Named after its acquisition: every GP search here is built on
  BoTorch; what sets this one apart is BoTorch's default model and qLogNEI instead of the paper's
  GP-UCB (``optimizer=bo``).

Neither reads anything but the play and the demo (never the hidden exemplary trajectory); both
proposals depend only on the seed and what they were told, so a resume replays them exactly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from viptl.methods.imagined import ImaginedCandidates, ImaginedTrajectories
from viptl.methods.viptl import N_WARM, REGRESSED_PHASES, REGRESSOR_STEPS, ViPTLWarmStart
from viptl.methods.warm_start import WarmStartData
from viptl.search.cmaes import CMAES
from viptl.search.lognei import LogNEI

__all__ = ["WarmStartedCMAES", "WarmStartedLogNEI"]


def _build_warm_start(
    option: str, bounds, seed, warm_start, imagined, n_warm, regressed_seed, steps, phases
) -> ViPTLWarmStart:
    """viptl's warm start for ``option`` (``imagined`` None: viptl's default imagined trajectories)."""
    return ViPTLWarmStart.build(
        bounds, seed, warm_start, imagined or ImaginedTrajectories(), n_warm, regressed_seed, steps, phases, option
    )


class _RecordsWarmStart:
    """What a search started from viptl's warm start (``self.warm``) writes and reports as viptl does."""

    warm: ViPTLWarmStart

    def save_artifacts(self, folder: Path) -> list[Path]:
        """``imagined_candidates.npz`` (:meth:`ViPTLWarmStart.save`)."""
        return [self.warm.save(folder)]

    def describe(self) -> dict:
        """The warm start's figures and the search's own state, for the run's summary."""
        return {**self.warm.describe(), **super().describe()}


class WarmStartedCMAES(_RecordsWarmStart, CMAES):
    """CMA-ES whose first trials are viptl's warm trials and whose mean starts at the best of them.

    Args:
        bounds: (2, 3 L) bounds of the flattened waypoints ``[x1, y1, z1, x2, ...]``, metres.
        seed: non-negative seed (of the samples, and, as for viptl, of the imagined trajectories'
            segment draws and the regression network).
        warm_start: the run's robot play and demo clip (:class:`WarmStartData`), a callable
            returning it (called once, here), or ready :class:`ImaginedCandidates` (only with
            ``regressed_seed=false``). Built by :func:`viptl.run.experiment.run`.
        imagined: how the imagined trajectories are made and scored (default: T_s derived from the
            demo's period, as for ``optimizer=viptl``).
        n_warm: first trials taken from viptl's warm start, 1 <= n_warm <= ``imagined.n_top``.
        regressed_seed, regressor_steps, regressed_phases: the regressed first trial and its phase
            variants, as for :class:`~viptl.methods.viptl.ViPTLOptimizer` (same defaults).
        sigma0: CMA-ES's initial step size, a fraction of each coordinate's range (unit cube), 0 < sigma0 <= 1/3.
        popsize: samples per generation, >= 2; None: cma's default 4 + floor(3 ln 3 L).

    Attributes:
        warm: the :class:`ViPTLWarmStart` (its warm trials, the imagined candidates).
    """

    #: The config option that builds this class (for messages).
    option = "cmaes"

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        warm_start: WarmStartData | ImaginedCandidates | Callable[[], WarmStartData] | None = None,
        imagined: ImaginedTrajectories | None = None,
        n_warm: int = N_WARM,
        regressed_seed: bool = True,
        regressor_steps: int = REGRESSOR_STEPS,
        regressed_phases: Sequence[float] = REGRESSED_PHASES,
        sigma0: float = 0.1,
        popsize: int | None = None,
    ) -> None:
        CMAES(
            bounds, seed, sigma0=sigma0, popsize=popsize
        )  # checks the search's arguments before the warm start's work
        self.warm = _build_warm_start(
            self.option, bounds, seed, warm_start, imagined, n_warm, regressed_seed, regressor_steps, regressed_phases
        )
        super().__init__(bounds, seed, initial_points=self.warm.warm_trials, sigma0=sigma0, popsize=popsize)


class WarmStartedLogNEI(_RecordsWarmStart, LogNEI):
    """BoTorch's default GP and qLogNEI, after viptl's warm trials, with viptl's candidates among the
    acquisition's raw samples.

    Args:
        bounds: (2, 3 L) bounds of the flattened waypoints ``[x1, y1, z1, x2, ...]``, metres.
        seed: non-negative seed (of the model's fits and the acquisition's samples, and, as for viptl,
            of the imagined trajectories' segment draws and the regression network).
        warm_start: the run's robot play and demo clip (:class:`WarmStartData`), a callable
            returning it (called once, here), or ready :class:`ImaginedCandidates` (only with
            ``regressed_seed=false``). Built by :func:`viptl.run.experiment.run`.
        imagined: how the imagined trajectories are made and scored (default: T_s derived from the
            demo's period, as for ``optimizer=viptl``).
        n_warm: first trials taken from viptl's warm start, 1 <= n_warm <= ``imagined.n_top``.
        regressed_seed, regressor_steps, regressed_phases: the regressed first trial and its phase
            variants, as for :class:`~viptl.methods.viptl.ViPTLOptimizer` (same defaults).
        num_restarts, raw_samples, mc_samples, fit_maxiter: as for :class:`~viptl.search.lognei.LogNEI`.

    Attributes:
        warm: the :class:`ViPTLWarmStart` (its warm trials, the imagined candidates).
    """

    #: The config option that builds this class (for messages).
    option = "lognei"

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        warm_start: WarmStartData | ImaginedCandidates | Callable[[], WarmStartData] | None = None,
        imagined: ImaginedTrajectories | None = None,
        n_warm: int = N_WARM,
        regressed_seed: bool = True,
        regressor_steps: int = REGRESSOR_STEPS,
        regressed_phases: Sequence[float] = REGRESSED_PHASES,
        num_restarts: int = 10,
        raw_samples: int = 512,
        mc_samples: int = 512,
        fit_maxiter: int | None = None,
    ) -> None:
        search = {
            "num_restarts": num_restarts,
            "raw_samples": raw_samples,
            "mc_samples": mc_samples,
            "fit_maxiter": fit_maxiter,
        }
        LogNEI(bounds, seed, **search)  # checks the search's arguments before the warm start's work
        self.warm = _build_warm_start(
            self.option, bounds, seed, warm_start, imagined, n_warm, regressed_seed, regressor_steps, regressed_phases
        )
        super().__init__(
            bounds,
            seed,
            n_initial=self.warm.n_warm,
            initial_points=self.warm.warm_trials,
            start_points=self.warm.points,
            **search,
        )
