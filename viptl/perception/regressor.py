"""A network from a frame's keypoints to the robot's end-effector position (Direct Imitation's model).

An MLP ``R^(2K) -> R^3`` with ReLU hidden layers. Inputs (the K keypoints' (x, y) image fractions,
flattened) and outputs (metres) are standardised with the training data's mean and standard
deviation, and the mean squared error of the standardised outputs is minimised with Adam on
minibatches. Everything random (initial weights, minibatches) comes from the ``seed``, so a fit
is reproducible on a given machine and thread count.
"""

from __future__ import annotations

import numpy as np
import torch

from viptl.core.mlp import seeded_mlp

__all__ = ["KeypointRegressor"]


class KeypointRegressor:
    """Predicts end-effector positions (N, 3) in metres from keypoints (N, K, 2) in [0, 1].

    Args:
        n_keypoints: K.
        hidden: width of each hidden layer.
        layers: number of hidden layers (>= 1).
        learning_rate: Adam's step size.
        batch_size: frames per minibatch.
        weight_decay: Adam's L2 penalty on the weights.
        seed: seed of the initial weights and of the minibatches.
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
        if n_keypoints < 1 or hidden < 1 or layers < 1 or batch_size < 1:
            raise ValueError(
                f"Need n_keypoints, hidden, layers and batch_size >= 1; "
                f"got {n_keypoints}, {hidden}, {layers}, {batch_size}."
            )
        if not learning_rate > 0 or weight_decay < 0:
            raise ValueError(f"Need learning_rate > 0 and weight_decay >= 0; got {learning_rate}, {weight_decay}.")
        self.n_keypoints, self.hidden, self.layers = int(n_keypoints), int(hidden), int(layers)
        self.learning_rate = float(learning_rate)
        self.batch_size = int(batch_size)
        self.weight_decay = float(weight_decay)
        self._generator = torch.Generator().manual_seed(int(seed))
        self.net = seeded_mlp([2 * self.n_keypoints, *([int(hidden)] * int(layers)), 3], self._generator)
        self._stats: tuple[torch.Tensor, ...] | None = None

    def _inputs(self, keypoints: np.ndarray) -> torch.Tensor:
        keypoints = np.asarray(keypoints, dtype=np.float32)
        if keypoints.ndim != 3 or keypoints.shape[1:] != (self.n_keypoints, 2):
            raise ValueError(f"Keypoints must be (N, {self.n_keypoints}, 2), got {keypoints.shape}.")
        if not np.all(np.isfinite(keypoints)):
            raise ValueError("Keypoints must be finite.")
        return torch.from_numpy(keypoints.reshape(len(keypoints), -1))

    def fit(self, keypoints: np.ndarray, positions: np.ndarray, steps: int) -> float:
        """Train on frames' keypoints (N, K, 2) and end-effector positions (N, 3) m; returns the final RMSE in metres.

        The standardisation is set from these data on the first call and kept afterwards.
        """
        x = self._inputs(keypoints)
        y = torch.from_numpy(np.asarray(positions, dtype=np.float32))
        if y.shape != (len(x), 3) or not torch.isfinite(y).all():
            raise ValueError(f"Positions must be finite (N={len(x)}, 3) metres, got {tuple(y.shape)}.")
        if len(x) < 2 or steps < 1:
            raise ValueError(f"Need at least 2 frames and 1 step to fit, got {len(x)} frames and {steps} steps.")
        if self._stats is None:
            self._stats = (x.mean(0), x.std(0).clamp_min(1e-6), y.mean(0), y.std(0).clamp_min(1e-6))
        x_mean, x_std, y_mean, y_std = self._stats
        xs, ys = (x - x_mean) / x_std, (y - y_mean) / y_std
        optimiser = torch.optim.Adam(self.net.parameters(), lr=self.learning_rate, weight_decay=self.weight_decay)
        self.net.train()
        for _ in range(int(steps)):
            batch = torch.randint(len(xs), (min(self.batch_size, len(xs)),), generator=self._generator)
            loss = torch.mean((self.net(xs[batch]) - ys[batch]) ** 2)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        return self.rmse(keypoints, positions)

    def state(self) -> dict:
        """The fitted network as plain tensors (``torch.save``-able): what :meth:`from_state` restores exactly."""
        if self._stats is None:
            raise RuntimeError("KeypointRegressor.state before fit.")
        shape = {"n_keypoints": self.n_keypoints, "hidden": self.hidden, "layers": self.layers}
        return {**shape, "net": self.net.state_dict(), "stats": list(self._stats)}

    @classmethod
    def from_state(cls, state: dict) -> "KeypointRegressor":
        """The fitted regressor of :meth:`state`; it predicts as the original did, bit for bit."""
        regressor = cls(int(state["n_keypoints"]), hidden=int(state["hidden"]), layers=int(state["layers"]))
        regressor.net.load_state_dict(state["net"])
        regressor._stats = tuple(state["stats"])
        return regressor

    @torch.inference_mode()
    def predict(self, keypoints: np.ndarray) -> np.ndarray:
        """(N, 3) predicted end-effector positions in metres of keypoints (N, K, 2)."""
        if self._stats is None:
            raise RuntimeError("KeypointRegressor.predict before fit.")
        x_mean, x_std, y_mean, y_std = self._stats
        self.net.eval()
        out = self.net((self._inputs(keypoints) - x_mean) / x_std) * y_std + y_mean
        return out.numpy().astype(np.float64)

    def rmse(self, keypoints: np.ndarray, positions: np.ndarray) -> float:
        """Root-mean-square Euclidean error (m) of the predictions of ``keypoints`` against ``positions`` (N, 3)."""
        error = self.predict(keypoints) - np.asarray(positions, dtype=float)
        return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))
