"""Direct Imitation: map the demo's keypoints straight to robot positions (a baseline of the paper).

A :class:`~viptl.perception.regressor.KeypointRegressor` is trained on robot play to
map a frame's keypoints to the end effector's position at that frame. Applied to the keypoints
of the demo's single-period clip V_H* and the frame that closes its cycle
(:attr:`~viptl.methods.warm_start.WarmStartData.cycle_keypoints`: phase 0 to 1) it predicts
where the robot's end effector would be in each of those P + 1 frames; the predictions at
progress fractions ``(i - 1) / (L - 1)``, i = 1..L, of the period become the rDMP's waypoints
``v_1 .. v_L`` (the same convention as the imagined candidates, :mod:`viptl.methods.imagined`),
clipped to the waypoint bounds, and the rDMP is fitted to them as for every other method.

``waypoints_from="cycles"`` reads every cycle of the demo instead of V_H* alone: the network's
predictions for all the demo's repeating frames, each at its phase from the period estimate, are
fitted by least squares with the motion the policy executes
(:func:`~viptl.policy.waypoints.fit_waypoints`: the periodic spline through the drift-free
waypoints, a drift per period, and the ease-in over the onset read from the demo,
:attr:`~viptl.methods.warm_start.DemoCycles.onset`), so the waypoints are those of the first
counted cycle. The clip's waypoints rest on one period's frames: one frame's prediction error at
V_H*'s ends becomes a drift per period, V_H*'s whole-frame start puts the skill up to half a frame
late, and V_H* may be a later cycle (on the rope, wound on the spool, one its keypoints see worst);
the fit over every cycle has none of these. ``optimizer=viptl``'s first warm trial is this fit.

It does not learn between trials (the paper's variant is a fixed network): every ``ask`` returns
the same point, so a run executes that one skill ``trials`` times and the report's curves are
flat at its score (repeating it keeps the run folder and the report the same shape as every other
method's; in simulation, which is deterministic, the skill is simulated once and its rollout reused,
:mod:`viptl.run.executions`). Observations are stored (``tell``) but never used.

``data_scale`` = n trains on n stretches of robot play of the configured length (the paper's
"2x" is ``data_scale=2``): the configured play, and play generated with ``play.seed + 1``,
... (see :class:`viptl.run.warm_start.WarmStartSource`). The keypoint model stays the one trained on
the configured play. ``validation_fraction`` of the play's episodes (the last ones) are held out
of training to measure the network's error on play it has not seen (``describe()``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np

from viptl.methods.warm_start import WarmStartData
from viptl.objectives.keypoint import interpolate_frames
from viptl.perception.regressor import KeypointRegressor
from viptl.policy.waypoints import fit_waypoints
from viptl.search.base import Optimizer

log = logging.getLogger(__name__)

__all__ = ["DirectImitation", "waypoints_from_prediction"]


def waypoints_from_prediction(positions: np.ndarray, n_waypoints: int) -> np.ndarray:
    """(L, 3) waypoints: the predicted positions (P, 3) at progress fractions (i - 1) / (L - 1) of the frames,
    first to last, linearly interpolated between the two nearest frames."""
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) < 1:
        raise ValueError(f"Predicted positions must be (P >= 1, 3), got {positions.shape}.")
    if n_waypoints < 2:
        raise ValueError(f"n_waypoints must be >= 2, got {n_waypoints}.")
    return interpolate_frames(positions, np.linspace(0.0, len(positions) - 1, n_waypoints))


class DirectImitation(Optimizer):
    """Executes the waypoints a keypoint -> position network predicts from the demo's clip; no search.

    Args:
        bounds: (2, 3 L) bounds of the flattened waypoints ``[x1, y1, z1, x2, ...]``, metres (L >= 3).
        seed: seeds the network's initial weights and minibatches.
        warm_start: the run's :class:`~viptl.run.warm_start.WarmStartSource` (called with the number of
            play sets), or :class:`~viptl.methods.warm_start.WarmStartData` (tests).
        data_scale: stretches of robot play to train on (1: the configured play; 2: the paper's 2x).
        hidden: width of the network's hidden layers.
        layers: number of hidden layers.
        steps: Adam steps.
        learning_rate: Adam's step size.
        batch_size: frames per minibatch.
        weight_decay: Adam's L2 penalty.
        validation_fraction: fraction of the play's episodes held out to measure the error (0: none).
        regressor_cache: ``(settings, play_sets, fit) -> state`` returning the fitted network's state
            (:meth:`KeypointRegressor.state` and its errors), as the run's
            :meth:`~viptl.run.warm_start.WarmStartSource.fitted_regressor` does: fitted once per play,
            keypoint model and settings, then read from the artefact cache. None: ``warm_start``'s own
            ``fitted_regressor`` when it has one, else the network is fitted here.
        waypoints_from: "clip" (the paper's: the predictions at V_H*'s frames, sampled at the L
            progress fractions) or "cycles" (the policy's motion fitted by least squares to the
            predictions over every cycle of the demo, at the first counted one; see the module doc).
    """

    #: The values ``waypoints_from`` takes.
    SOURCES = ("clip", "cycles")

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        warm_start: Callable[..., WarmStartData] | WarmStartData | None = None,
        data_scale: int = 1,
        hidden: int = 128,
        layers: int = 2,
        steps: int = 3000,
        learning_rate: float = 1e-3,
        batch_size: int = 256,
        weight_decay: float = 0.0,
        validation_fraction: float = 0.1,
        waypoints_from: str = "clip",
        regressor_cache: Callable[[dict, int, Callable[[], dict]], dict] | None = None,
    ) -> None:
        super().__init__(bounds=bounds, seed=seed)
        if warm_start is None:
            raise ValueError(
                "optimizer=direct needs the robot play and the demo (viptl.run.experiment.run passes them)."
            )
        if int(data_scale) != data_scale or data_scale < 1:
            raise ValueError(
                f"optimizer.data_scale must be an integer >= 1 (stretches of robot play), got {data_scale}."
            )
        if steps < 1:
            raise ValueError(f"optimizer.steps must be >= 1, got {steps}.")
        if not 0.0 <= validation_fraction < 1.0:
            raise ValueError(f"optimizer.validation_fraction must lie in [0, 1), got {validation_fraction}.")
        if waypoints_from not in self.SOURCES:
            raise ValueError(f"optimizer.waypoints_from must be one of {list(self.SOURCES)}, got {waypoints_from!r}.")
        if self.dim < 9 or self.dim % 3:
            raise ValueError(f"optimizer=direct expects bounds of 3 L (L >= 3) waypoint coordinates, got {self.dim}.")
        self.n_waypoints = self.dim // 3
        self._warm_start = warm_start
        self.data_scale = int(data_scale)
        self.network = dict(
            hidden=int(hidden),
            layers=int(layers),
            learning_rate=float(learning_rate),
            batch_size=int(batch_size),
            weight_decay=float(weight_decay),
        )
        self.steps = int(steps)
        self.validation_fraction = float(validation_fraction)
        self.waypoints_from = str(waypoints_from)
        self._regressor_cache = regressor_cache or getattr(warm_start, "fitted_regressor", None)
        self._point: np.ndarray | None = None
        self._report: dict = {}

    def _data(self) -> WarmStartData:
        if isinstance(self._warm_start, WarmStartData):
            if self.data_scale != 1:
                raise ValueError("optimizer.data_scale > 1 needs a play source, not ready WarmStartData.")
            return self._warm_start
        return self._warm_start(self.data_scale)

    def predict_point(self) -> np.ndarray:
        """Train the network and return the point (3 L,) it predicts (computed once)."""
        if self._point is not None:
            return self._point
        started = time.perf_counter()
        data = self._data()
        episodes = np.unique(data.episode)
        n_val = int(np.floor(self.validation_fraction * len(episodes)))
        held_out = (
            np.isin(data.episode, episodes[len(episodes) - n_val :]) if n_val else np.zeros(len(data.episode), bool)
        )
        regressor, train_rmse, val_rmse, trained = self._regressor(data, held_out)
        lo, hi = self.bounds.reshape(2, self.n_waypoints, 3)
        fit = {}
        if self.waypoints_from == "cycles":
            cycles = data.demo_cycles
            if cycles is None:
                raise ValueError(
                    "optimizer.waypoints_from=cycles needs the whole demo's keypoints (WarmStartData.demo_cycles); "
                    "set optimizer.waypoints_from=clip to read V_H* alone."
                )
            frames = cycles.repeating_frames()
            waypoints, fit_rmse = fit_waypoints(
                regressor.predict(cycles.keypoints[frames]),
                cycles.phases()[frames],
                self.n_waypoints,
                onset=cycles.onset,
            )
            fit = {"fit_frames": int(len(frames)), "fit_onset_periods": cycles.onset, "fit_rmse_m": fit_rmse}
        else:
            predicted = regressor.predict(data.cycle_keypoints)  # V_H* and its closing frame: phase 0 to 1
            waypoints = waypoints_from_prediction(predicted, self.n_waypoints)
        self._point = np.clip(waypoints, lo, hi).reshape(-1)
        self._report = {
            "data_scale": self.data_scale,
            "play_frames": int(len(data.episode)),
            "train_frames": int((~held_out).sum()),
            "train_rmse_m": train_rmse,
            "validation_frames": int(held_out.sum()),
            "validation_rmse_m": val_rmse,
            "clip_frames": int(len(data.clip_keypoints)),
            "closing_frame": data.closing_keypoints is not None,
            "waypoints_from": self.waypoints_from,
            **fit,
            "trained_now": trained,
            "seconds": time.perf_counter() - started,
        }
        log.info(
            "direct imitation: %s on %d frames of robot play (%dx), %.1f s; "
            "RMSE %.1f mm (train), %s (held-out episodes)",
            "network trained" if trained else "network read from the cache, trained",
            self._report["train_frames"],
            self.data_scale,
            self._report["seconds"],
            train_rmse * 1000,
            "n/a" if val_rmse is None else f"{val_rmse * 1000:.1f} mm",
        )
        return self._point

    def _regressor(
        self, data: WarmStartData, held_out: np.ndarray
    ) -> tuple[KeypointRegressor, float, float | None, bool]:
        """The network fitted on the play frames not ``held_out``, its RMSE (m) on them and on the held-out ones,
        and whether it was trained now (False: read from the regressor cache)."""
        n_keypoints = data.play_keypoints.shape[1]
        trained = []

        def fit() -> dict:
            trained.append(True)
            regressor = KeypointRegressor(n_keypoints, seed=self.seed, **self.network)
            train = regressor.fit(data.play_keypoints[~held_out], data.ee_positions[~held_out], self.steps)
            val = regressor.rmse(data.play_keypoints[held_out], data.ee_positions[held_out]) if held_out.any() else None
            return {**regressor.state(), "train_rmse_m": train, "validation_rmse_m": val}

        settings = {
            **self.network,
            "n_keypoints": int(n_keypoints),
            "steps": self.steps,
            "seed": self.seed,
            "validation_fraction": self.validation_fraction,
        }
        state = fit() if self._regressor_cache is None else self._regressor_cache(settings, self.data_scale, fit)
        regressor = KeypointRegressor.from_state(state)
        return regressor, float(state["train_rmse_m"]), state["validation_rmse_m"], bool(trained)

    def ask(self) -> np.ndarray:
        """The predicted skill's parameters, the same at every trial."""
        return self.predict_point().copy()

    def describe(self) -> dict:
        return dict(self._report)
