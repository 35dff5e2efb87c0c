"""The learning core of the MBIL baseline (model-based imitation learning): keypoint dynamics and single-step MPC.

A :class:`KeypointDynamics` is an MLP that predicts where the K scene keypoints will be one
control step later, from where they are now, where the end effector is and how far it moves:

    kp_{t+1} = kp_t + f([kp_t flattened, ee_t, action_t])

It is fitted on play :class:`Transitions` (:meth:`KeypointDynamics.fit`) and refined after each
trial on that trial's own transitions (:meth:`KeypointDynamics.update`, which draws a fixed
fraction of every minibatch from the new data so that a short trial is not drowned by the play
data). :func:`mpc_choose` is the single-step model-predictive control: among candidate end-effector
displacements (:func:`sample_actions`) it takes the one whose predicted next keypoints are
closest to the demo's next keypoints.

Everything is numpy in and out (float64), torch inside, on the CPU. Units: keypoints are
fractions of the image (x, y in [0, 1]); end-effector positions and displacements are metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn

from viptl.core.mlp import seeded_mlp

FORMAT_VERSION = 1  # of the file KeypointDynamics.save writes
_STD_FLOOR = 1e-6  # a feature whose standard deviation is below this is only centred (its scale is 1)
_EVAL_CHUNK = 65536  # rows per forward pass when evaluating a whole data set


def _array(name: str, value, ndim: int) -> np.ndarray:
    """``value`` as a read-only float64 copy with ``ndim`` dimensions, finite, or a ValueError naming ``name``."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a numeric array ({e}).") from e
    if a.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {a.shape}.")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf).")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Transitions:
    """N transitions of a keypoint dynamics: keypoints (N, K, 2) in [0, 1] (fractions of the image), ee (N, 3)
    end-effector positions in metres, actions (N, 3) end-effector displacement in metres over one step,
    next_keypoints (N, K, 2).

    The arrays are stored as read-only float64 copies. Construction checks the shapes (one N and
    one K >= 1 throughout; N = 0 is allowed) and that every value is finite, and raises a
    ValueError saying what is wrong. The [0, 1] range of the keypoints is not enforced.
    """

    keypoints: np.ndarray
    ee: np.ndarray
    actions: np.ndarray
    next_keypoints: np.ndarray

    def __post_init__(self) -> None:
        kp = _array("keypoints", self.keypoints, 3)
        ee = _array("ee", self.ee, 2)
        actions = _array("actions", self.actions, 2)
        nxt = _array("next_keypoints", self.next_keypoints, 3)
        n = len(kp)
        if kp.shape[2] != 2 or kp.shape[1] < 1:
            raise ValueError(f"keypoints must have shape (N, K, 2) with K >= 1, got {kp.shape}.")
        if nxt.shape != kp.shape:
            raise ValueError(f"next_keypoints must have the shape of keypoints {kp.shape}, got {nxt.shape}.")
        if ee.shape != (n, 3):
            raise ValueError(f"ee must have shape ({n}, 3), got {ee.shape}.")
        if actions.shape != (n, 3):
            raise ValueError(f"actions must have shape ({n}, 3), got {actions.shape}.")
        for name, value in (("keypoints", kp), ("ee", ee), ("actions", actions), ("next_keypoints", nxt)):
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.keypoints)

    @property
    def n_keypoints(self) -> int:
        """K."""
        return self.keypoints.shape[1]

    @classmethod
    def from_sequence(cls, keypoints: np.ndarray, ee: np.ndarray, episode: np.ndarray | None = None) -> "Transitions":
        """Consecutive frames t -> t+1 of one or several episodes (never across an episode change);
        action_t = ee_{t+1} - ee_t.

        Args:
            keypoints: (T, K, 2) keypoints of T frames.
            ee: (T, 3) end-effector positions at those frames, metres.
            episode: (T,) episode id of each frame (None: one episode). A transition t -> t+1 is
                kept where ``episode[t] == episode[t + 1]``; the ids need not be sorted.

        Returns:
            The T - 1 - (number of episode changes) transitions, in frame order.
        """
        kp = _array("keypoints", keypoints, 3)
        ee = _array("ee", ee, 2)
        t = len(kp)
        if kp.shape[1:] == () or kp.shape[2] != 2:
            raise ValueError(f"keypoints must have shape (T, K, 2), got {kp.shape}.")
        if ee.shape != (t, 3):
            raise ValueError(f"ee must have shape ({t}, 3) to match keypoints, got {ee.shape}.")
        keep = np.ones(max(t - 1, 0), bool)
        if episode is not None:
            episode = np.asarray(episode)
            if episode.shape != (t,):
                raise ValueError(f"episode must have shape ({t},) to match keypoints, got {episode.shape}.")
            keep = episode[1:] == episode[:-1]
        i = np.flatnonzero(keep)
        return cls(keypoints=kp[i], ee=ee[i], actions=ee[i + 1] - ee[i], next_keypoints=kp[i + 1])

    @classmethod
    def concatenate(cls, parts: Sequence["Transitions"]) -> "Transitions":
        """The transitions of ``parts`` one after the other (at least one part; one K throughout)."""
        parts = list(parts)
        if not parts:
            raise ValueError("concatenate needs at least one Transitions.")
        ks = {p.n_keypoints for p in parts}
        if len(ks) != 1:
            raise ValueError(f"Transitions with different keypoint counts cannot be concatenated: {sorted(ks)}.")
        return cls(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in ("keypoints", "ee", "actions", "next_keypoints"))
        )


class KeypointDynamics:
    """MLP predicting next keypoints from (keypoints_t flattened, ee_t, action_t); it predicts the change
    kp_{t+1} - kp_t. Inputs and outputs standardised with statistics of the first fit's data (kept fixed afterwards
    so updates are comparable).

    The network, :attr:`net`, is ``layers`` hidden ReLU layers of ``hidden`` units between the
    2K + 6 standardised inputs and the 2K standardised outputs (an ``nn.Sequential`` of
    ``Linear, ReLU, ..., Linear``). Standardisation: per feature, the mean and the population
    standard deviation (ddof = 0) of the first :meth:`fit` (or :meth:`update`) call's data; a
    standard deviation below 1e-6 is replaced by 1 (the feature is only centred).

    Training loss: the mean absolute (L1) error of the standardised change (every output
    coordinate weighs the same after standardisation), the training-side twin of :meth:`error`,
    the L1 error in image fractions. L1 rather than MSE because detected keypoints jitter and now
    and then jump to another part of the scene: a squared loss chases those jumps (on a few percent
    of jumping frames it ends worse than predicting no motion), the absolute loss ignores them.

    Deterministic given ``seed``: the initial weights and the minibatch draws come from the
    model's own ``torch.Generator`` (the global torch and numpy generators are neither used nor
    advanced). Training continues across :meth:`fit` and :meth:`update` calls (same weights,
    same Adam state).

    Args:
        n_keypoints: K.
        hidden: units per hidden layer.
        layers: hidden layers (>= 1).
        learning_rate: Adam's step size.
        batch_size: transitions per minibatch (drawn with replacement).
        weight_decay: Adam's L2 penalty (``torch.optim.Adam(weight_decay=...)``).
        seed: seeds the initial weights and the minibatch draws.
    """

    def __init__(
        self,
        n_keypoints: int,
        hidden: int = 128,
        layers: int = 2,
        learning_rate: float = 1e-3,
        batch_size: int = 256,
        weight_decay: float = 0.0,
        seed: int = 0,
    ) -> None:
        if int(n_keypoints) < 1 or int(hidden) < 1 or int(layers) < 1 or int(batch_size) < 1:
            raise ValueError("n_keypoints, hidden, layers and batch_size must all be >= 1.")
        if not (learning_rate > 0 and math.isfinite(learning_rate)) or not (
            weight_decay >= 0 and math.isfinite(weight_decay)
        ):
            raise ValueError("learning_rate must be > 0 and weight_decay >= 0 (both finite).")
        self.n_keypoints = int(n_keypoints)
        self.hidden = int(hidden)
        self.layers = int(layers)
        self.learning_rate = float(learning_rate)
        self.batch_size = int(batch_size)
        self.weight_decay = float(weight_decay)
        self.seed = int(seed)
        self.n_inputs = 2 * self.n_keypoints + 6
        self.n_outputs = 2 * self.n_keypoints
        self.generator = torch.Generator().manual_seed(self.seed)
        self.net = seeded_mlp([self.n_inputs, *([self.hidden] * self.layers), self.n_outputs], self.generator)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=self.learning_rate, weight_decay=self.weight_decay)
        # Standardisation (float32 tensors), set by the first fit: x_std = (x - in_mean) / in_std,
        # change = out_mean + out_std * net(x_std).
        self.in_mean: torch.Tensor | None = None
        self.in_std: torch.Tensor | None = None
        self.out_mean: torch.Tensor | None = None
        self.out_std: torch.Tensor | None = None
        self._fold_key: tuple | None = None  # what _folded's cache was built from
        self._fold: tuple = ()

    # ---------------------------------------------------------------- data to tensors

    @property
    def fitted(self) -> bool:
        """Whether the standardisation has been set (by a fit, an update or a load)."""
        return self.in_mean is not None

    def _check(self, data: Transitions, name: str = "data") -> None:
        if not isinstance(data, Transitions):
            raise TypeError(f"{name} must be a Transitions, got {type(data).__name__}.")
        if data.n_keypoints != self.n_keypoints:
            raise ValueError(f"{name} has {data.n_keypoints} keypoints; this model has {self.n_keypoints}.")

    def _tensors(self, data: Transitions) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw inputs (N, 2K + 6) and raw targets, the change kp_{t+1} - kp_t (N, 2K), as float64 tensors."""
        n = len(data)
        x = np.concatenate([data.keypoints.reshape(n, -1), data.ee, data.actions], axis=1)
        y = (data.next_keypoints - data.keypoints).reshape(n, -1)
        return torch.from_numpy(x), torch.from_numpy(y)

    def _set_normalisation(self, x: torch.Tensor, y: torch.Tensor) -> None:
        def stats(v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            mean, std = v.mean(0), v.std(0, correction=0)
            std = torch.where(std < _STD_FLOOR, torch.ones_like(std), std)
            return mean.float(), std.float()

        self.in_mean, self.in_std = stats(x)
        self.out_mean, self.out_std = stats(y)
        self._fold_key = None

    def _standardise(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return ((x.float() - self.in_mean) / self.in_std), ((y.float() - self.out_mean) / self.out_std)

    # ---------------------------------------------------------------- training

    def _train(self, sources: list[tuple[torch.Tensor, torch.Tensor, int]], steps: int) -> None:
        """``steps`` Adam steps; each minibatch takes ``count`` rows (with replacement) of each (x, y, count) source."""
        self.net.train()
        loss_fn = nn.L1Loss()
        for _ in range(steps):
            xs, ys = [], []
            for x, y, count in sources:
                if count > 0:
                    i = torch.randint(len(x), (count,), generator=self.generator)
                    xs.append(x[i])
                    ys.append(y[i])
            xb, yb = (torch.cat(xs), torch.cat(ys)) if len(xs) > 1 else (xs[0], ys[0])
            self.optimizer.zero_grad(set_to_none=True)
            loss = loss_fn(self.net(xb), yb)
            loss.backward()
            self.optimizer.step()
        self.net.eval()

    def _loss(self, x: torch.Tensor, y: torch.Tensor) -> float:
        """Mean training loss (L1 of the standardised change) of the current weights over all of (x, y)."""
        total = 0.0
        with torch.inference_mode():
            for s in range(0, len(x), _EVAL_CHUNK):
                total += float((self.net(x[s : s + _EVAL_CHUNK]) - y[s : s + _EVAL_CHUNK]).abs().sum())
        return total / (len(x) * self.n_outputs)

    @staticmethod
    def _steps(steps: int) -> int:
        if isinstance(steps, bool) or int(steps) != steps or steps < 0:
            raise ValueError(f"steps must be a whole number >= 0, got {steps!r}.")
        return int(steps)

    def fit(self, data: Transitions, steps: int) -> float:
        """Adam for `steps` minibatch steps on data; returns the final mean training loss (L1 on standardised
        outputs). First call sets normalisation. Deterministic given seed (own torch.Generator; no global RNG use).

        Training continues from the current weights (a second call trains further). The returned
        loss is that of the final weights over the whole of ``data`` (not a minibatch), the mean
        absolute error of the standardised change kp_{t+1} - kp_t. ``steps=0`` only sets the
        standardisation (if not set) and returns the loss.
        """
        self._check(data)
        steps = self._steps(steps)
        if len(data) == 0:
            raise ValueError("fit needs at least one transition.")
        x, y = self._tensors(data)
        if not self.fitted:
            self._set_normalisation(x, y)
        xs, ys = self._standardise(x, y)
        self._train([(xs, ys, self.batch_size)], steps)
        return self._loss(xs, ys)

    def update(self, data: Transitions, new: Transitions, steps: int, new_fraction: float = 0.5) -> float:
        """Per-trial update: continue training on data ∪ new, minibatches drawing `new_fraction` of each batch from
        `new` (so a small trial is not drowned by the play data).

        Each minibatch has ``round(new_fraction * batch_size)`` rows from ``new`` and the rest from
        ``data`` (both drawn with replacement). The standardisation is kept (if the model was never
        fitted, it is set from data ∪ new). Returns the final weights' training loss on that mixture:
        ``(1 - new_fraction) * loss(data) + new_fraction * loss(new)``.
        """
        self._check(data, "data")
        self._check(new, "new")
        steps = self._steps(steps)
        if not (0.0 <= new_fraction <= 1.0):
            raise ValueError(f"new_fraction must lie in [0, 1], got {new_fraction}.")
        n_new = int(round(new_fraction * self.batch_size))
        n_old = self.batch_size - n_new
        if n_new > 0 and len(new) == 0:
            raise ValueError("update draws from `new`, which has no transitions (or pass new_fraction=0).")
        if n_old > 0 and len(data) == 0:
            raise ValueError("update draws from `data`, which has no transitions (or pass new_fraction=1).")
        x_old, y_old = self._tensors(data)
        x_new, y_new = self._tensors(new)
        if not self.fitted:
            self._set_normalisation(torch.cat([x_old, x_new]), torch.cat([y_old, y_new]))
        x_old, y_old = self._standardise(x_old, y_old)
        x_new, y_new = self._standardise(x_new, y_new)
        self._train([(x_old, y_old, n_old), (x_new, y_new, n_new)], steps)
        loss = 0.0
        if new_fraction < 1.0 and len(data):
            loss += (1.0 - new_fraction) * self._loss(x_old, y_old)
        if new_fraction > 0.0 and len(new):
            loss += new_fraction * self._loss(x_new, y_new)
        return loss

    # ---------------------------------------------------------------- prediction

    def _require_fitted(self) -> None:
        if not self.fitted:
            raise RuntimeError("The keypoint dynamics has not been fitted (call fit, or load a saved model).")

    def _folded(
        self,
    ) -> tuple[torch.Tensor, torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]], torch.Tensor, torch.Tensor]:
        """The network with the standardisation folded in, as transposed float32 weights:
        (W1ᵀ, b1, [(Wᵀ, b)...], Wlᵀ, bl).

        ``relu(x @ W1ᵀ + b1)`` on raw inputs x equals the first layer on standardised inputs, and
        ``h @ Wlᵀ + bl`` is the raw change kp_{t+1} - kp_t. Cached, and rebuilt whenever a
        parameter or the standardisation changed (training, loading, or editing ``net`` in place
        all bump the tensors' version counters).
        """
        self._require_fitted()
        params = list(self.net.parameters())
        norm = (self.in_mean, self.in_std, self.out_mean, self.out_std)
        key = tuple((id(t), t._version) for t in (*params, *norm))
        if self._fold_key != key:
            linears = [m for m in self.net if isinstance(m, nn.Linear)]
            with torch.no_grad():
                w1, b1 = linears[0].weight.float(), linears[0].bias.float()
                w1s = w1 / self.in_std
                first = (w1s.t().contiguous(), b1 - w1s @ self.in_mean)
                middle = [(m.weight.float().t().contiguous(), m.bias.float().clone()) for m in linears[1:-1]]
                wl, bl = linears[-1].weight.float(), linears[-1].bias.float()
                last = ((wl * self.out_std[:, None]).t().contiguous(), bl * self.out_std + self.out_mean)
            self._fold = (first[0], first[1], middle, last[0], last[1])
            self._fold_key = key
        return self._fold

    @staticmethod
    def _forward(
        x: torch.Tensor,
        w_first_t: torch.Tensor,
        b_first: torch.Tensor,
        middle: list[tuple[torch.Tensor, torch.Tensor]],
        w_last_t: torch.Tensor,
        b_last: torch.Tensor,
    ) -> torch.Tensor:
        """One pass of the folded network: a matrix product per layer, ReLUs in place (no autograd, no extra
        buffers)."""
        h = torch.addmm(b_first, x, w_first_t).relu_()
        for w_t, b in middle:
            h = torch.addmm(b, h, w_t).relu_()
        return torch.addmm(b_last, h, w_last_t)

    def predictor(self, keypoints: np.ndarray, ee: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """A function ``actions (M, 3) -> (M, K, 2)`` predicted next keypoints from the fixed ``keypoints`` (K, 2)
        and ``ee`` (3,).

        The constant state part of the input is folded into the first layer's bias here, once,
        so that each call's first layer is a product with the 3 action columns only (float32,
        ``torch.inference_mode``). It keeps the weights it was made with: make a new one after
        training or loading. Same values as :meth:`predict` up to float32 round-off.
        """
        kp = _array("keypoints", keypoints, 2)
        if kp.shape != (self.n_keypoints, 2):
            raise ValueError(f"keypoints must have shape ({self.n_keypoints}, 2), got {kp.shape}.")
        ee = _array("ee", ee, 1)
        if ee.shape != (3,):
            raise ValueError(f"ee must have shape (3,), got {ee.shape}.")
        w_first_t, b_first, middle, w_last_t, b_last = self._folded()
        n_state = 2 * self.n_keypoints + 3
        with torch.inference_mode():
            state = torch.from_numpy(np.concatenate([kp.reshape(-1), ee])).float()
            b_state = b_first + state @ w_first_t[:n_state]
            w_act_t = w_first_t[n_state:].contiguous()  # (3, H)
            b_out = b_last + state[: self.n_outputs]  # the prediction is kp + change
        k = self.n_keypoints

        def predict_actions(actions: np.ndarray) -> np.ndarray:
            a = np.ascontiguousarray(actions, dtype=np.float32)
            if a.ndim != 2 or a.shape[1] != 3:
                raise ValueError(f"actions must have shape (M, 3), got {a.shape}.")
            if not np.all(np.isfinite(a)):
                raise ValueError("actions contains non-finite values (NaN or inf).")
            with torch.inference_mode():
                out = self._forward(torch.from_numpy(a), w_act_t, b_state, middle, w_last_t, b_out)
            return out.numpy().astype(np.float64).reshape(len(a), k, 2)

        return predict_actions

    def predict(self, keypoints: np.ndarray, ee: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(N, K, 2) predicted next keypoints; keypoints (N, K, 2) or (K, 2) broadcast, ee (N,3) or (3,) broadcast,
        actions (N, 3).

        One batched float32 forward pass under ``torch.inference_mode``, of the network with the
        standardisation folded into its first and last layers (see :meth:`_folded`); returns float64.
        """
        k = self.n_keypoints
        a = np.asarray(actions, dtype=np.float32)
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"actions must have shape (N, 3), got {a.shape}.")
        if not np.all(np.isfinite(a)):
            raise ValueError("actions contains non-finite values (NaN or inf).")
        n = len(a)
        kp = np.asarray(keypoints, dtype=np.float32)
        if kp.shape == (k, 2):
            kp = np.broadcast_to(kp.reshape(1, 2 * k), (n, 2 * k))
        elif kp.shape == (n, k, 2):
            kp = kp.reshape(n, 2 * k)
        else:
            raise ValueError(f"keypoints must have shape ({n}, {k}, 2) or ({k}, 2), got {kp.shape}.")
        e = np.asarray(ee, dtype=np.float32)
        if e.shape == (3,):
            e = np.broadcast_to(e, (n, 3))
        elif e.shape != (n, 3):
            raise ValueError(f"ee must have shape ({n}, 3) or (3,), got {e.shape}.")
        folded = self._folded()
        x = np.concatenate([kp, e, a], axis=1)
        with torch.inference_mode():
            xt = torch.from_numpy(x)
            out = self._forward(xt, *folded).add_(xt[:, : 2 * k])
        return out.numpy().astype(np.float64).reshape(n, k, 2)

    def error(self, data: Transitions) -> float:
        """mean L1 |predicted - true| per coordinate, image-fraction units."""
        self._check(data)
        if len(data) == 0:
            raise ValueError("error needs at least one transition.")
        total = 0.0
        for s in range(0, len(data), _EVAL_CHUNK):
            sl = slice(s, s + _EVAL_CHUNK)
            pred = self.predict(data.keypoints[sl], data.ee[sl], data.actions[sl])
            total += float(np.abs(pred - data.next_keypoints[sl]).sum())
        return total / data.next_keypoints.size

    # ---------------------------------------------------------------- persistence

    def save(self, path: str | Path) -> None:
        """Write settings, weights, standardisation, Adam state and generator state to ``path`` (a torch file).

        Loadable with ``torch.load(path, weights_only=True)``; a model :meth:`load` ed from it
        predicts the same and trains on exactly as this one would.
        """
        self._require_fitted()
        payload = {
            "format": FORMAT_VERSION,
            "settings": {
                "n_keypoints": self.n_keypoints,
                "hidden": self.hidden,
                "layers": self.layers,
                "learning_rate": self.learning_rate,
                "batch_size": self.batch_size,
                "weight_decay": self.weight_decay,
                "seed": self.seed,
            },
            "state_dict": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
            "normalisation": {
                "in_mean": self.in_mean,
                "in_std": self.in_std,
                "out_mean": self.out_mean,
                "out_std": self.out_std,
            },
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
        }
        with open(path, "wb") as f:
            torch.save(payload, f)

    @classmethod
    def load(cls, path: str | Path) -> "KeypointDynamics":
        """Read a model written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"No keypoint dynamics model at {path}.")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # a truncated or foreign file
            raise ValueError(f"{path} is not a viptl keypoint dynamics model ({e}).") from e
        if not isinstance(payload, dict) or payload.get("format") != FORMAT_VERSION:
            raise ValueError(f"{path} is not a viptl keypoint dynamics model of format {FORMAT_VERSION}.")
        model = cls(**payload["settings"])
        model.net.load_state_dict(payload["state_dict"])
        norm = payload["normalisation"]
        model.in_mean, model.in_std = norm["in_mean"].float(), norm["in_std"].float()
        model.out_mean, model.out_std = norm["out_mean"].float(), norm["out_std"].float()
        model._fold_key = None
        model.optimizer.load_state_dict(payload["optimizer"])
        model.generator.set_state(payload["generator"])
        return model


def sample_actions(
    rng: np.random.Generator, n: int, max_step: float, ee: np.ndarray, low: np.ndarray, high: np.ndarray
) -> np.ndarray:
    """(n, 3) random displacements, uniform in the ball of radius max_step (metres), such that ee + action stays
    inside [low, high] (clip the resulting target and return target - ee). Include the zero action as candidate 0.

    A ball rather than a box: the step bound is then the same in every direction, as a speed
    limit is. Candidates 1..n-1 are drawn uniformly in the ball (Gaussian direction, radius
    ``max_step * U^(1/3)``), then each target ``ee + action`` is clipped to the box, which only
    shortens the components, so every norm stays <= ``max_step``. Should ``ee`` lie outside
    the box on some axis, that axis is clipped to ``[min(low, ee), max(high, ee)]``: a candidate
    may stay but never moves further out (and the zero action remains zero).
    """
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"n must be a whole number >= 1, got {n!r}.")
    if not (math.isfinite(max_step) and max_step >= 0):
        raise ValueError(f"max_step must be finite and >= 0, got {max_step}.")
    ee, low, high = (_array(name, v, 1) for name, v in (("ee", ee), ("low", low), ("high", high)))
    if ee.shape != (3,) or low.shape != (3,) or high.shape != (3,):
        raise ValueError("ee, low and high must each have shape (3,).")
    if np.any(low > high):
        raise ValueError(f"low {low.tolist()} must be <= high {high.tolist()}.")
    n = int(n)
    direction = rng.standard_normal((n - 1, 3))
    norms = np.sqrt(np.einsum("ij,ij->i", direction, direction))[:, None]
    direction /= np.where(norms > 0, norms, 1.0)
    radius = max_step * np.cbrt(rng.random((n - 1, 1)))
    target = np.clip(ee + radius * direction, np.minimum(low, ee), np.maximum(high, ee))
    return np.concatenate([np.zeros((1, 3)), target - ee])


def mpc_choose(
    model: KeypointDynamics, keypoints: np.ndarray, ee: np.ndarray, target_keypoints: np.ndarray, actions: np.ndarray
) -> tuple[int, np.ndarray, float]:
    """Single-step MPC: predict next keypoints for every candidate action, return (index of the action whose
    prediction is closest to target in mean L1, its predicted keypoints (K,2), that distance).

    Args:
        model: the dynamics (its :meth:`~KeypointDynamics.predict` is called once, on all candidates).
        keypoints: (K, 2) current keypoints.
        ee: (3,) current end-effector position, metres.
        target_keypoints: (K, 2) where the keypoints should be after the step.
        actions: (M, 3) candidate displacements, M >= 1 (e.g. from :func:`sample_actions`).

    Returns:
        ``(i, predicted (K, 2), distance)`` with distance the mean over the 2K coordinates of
        ``|predicted - target|`` (image fractions). Ties go to the lowest index (so the zero
        action of :func:`sample_actions` wins a tie).
    """
    k = model.n_keypoints
    target = _array("target_keypoints", target_keypoints, 2)
    if target.shape != (k, 2):
        raise ValueError(f"target_keypoints must have shape ({k}, 2), got {target.shape}.")
    actions = np.asarray(actions)
    if actions.ndim != 2 or actions.shape[1] != 3 or len(actions) == 0:
        raise ValueError(f"actions must have shape (M, 3) with M >= 1, got {actions.shape}.")
    kp = _array("keypoints", keypoints, 2)
    if kp.shape != (k, 2):
        raise ValueError(f"keypoints must have shape ({k}, 2), got {kp.shape}.")
    predicted = model.predict(kp, ee, actions)
    distance = np.abs(predicted - target).mean(axis=(1, 2))
    i = int(np.argmin(distance))
    return i, predicted[i], float(distance[i])
