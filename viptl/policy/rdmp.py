"""Rhythmic dynamic movement primitive (rDMP) for periodic motions.

The model follows Ijspeert et al. (2002, 2013). Written in the phase ``s = t / tau``
(radians; one period is ``2 * pi`` of phase, i.e. ``2 * pi * tau`` seconds), each of the D
output dimensions obeys

    dy/ds = z
    dz/ds = alpha_z * (beta_z * (g - y) - z) + r * f(s)
    dg/ds = alpha_g * (g0(s) - g)

which in time units is the familiar ``tau * dz = alpha_z * (beta_z * (g - y) - z) + f``,
``tau * dy = z``, ``tau * dg = alpha_g * (g0 - g)``. Because the phase dynamics do not involve
``tau``, scaling ``tau`` is an exact time scaling of the whole motion.

The forcing term is a normalised mixture of von Mises basis functions

    f(s) = sum_i psi_i(s) w_i / sum_i psi_i(s),   psi_i(s) = exp(h * (cos(s - c_i) - 1)),

with ``N`` centres ``c_i = 2 * pi * i / N`` and a common width (concentration) ``h``.
Weights come from locally weighted regression on the force a demonstrated period needs.

The goal target ``g0`` can step by ``goal_shift`` at every period boundary (phase ``2 * pi * k``);
the first-order goal filter keeps ``g`` continuous there, so the acceleration (which depends on
``g - y``) is continuous too and only the jerk changes abruptly.

All positions are in the units of the demonstration (metres for end-effector paths), times in
seconds, phases in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize, special

from viptl.core.checks import integer, positive, real

__all__ = [
    "DEFAULT_PARTITION_RIPPLE",
    "MAX_PHASE_STEP",
    "RDMPRollout",
    "RhythmicDMP",
    "default_width",
    "period_for_tau",
    "tau_for_period",
]

TWO_PI = 2.0 * math.pi

#: Relative ripple ``2 I_N(h) / I_0(h)`` of the partition ``sum_i psi_i`` that the default
#: basis width is chosen for (see :func:`default_width`).
DEFAULT_PARTITION_RIPPLE = 1e-3

#: Largest internal integration step in phase (radians). Output samples are spaced ``dt``
#: seconds apart; when ``dt / tau`` exceeds this, every output step is split into equal
#: RK4 sub-steps so accuracy does not depend on the caller's sampling rate. At 0.01 rad the
#: integration error is about 1e-7 of the oscillation amplitude (RK4 is 4th order: 0.02 rad
#: gives about 1.5e-6).
MAX_PHASE_STEP = 0.01

_FORCING_CHUNK = 1 << 15


def tau_for_period(period_s: float) -> float:
    """Time constant for a desired period.

    Args:
        period_s: period of the rhythm in seconds (> 0).

    Returns:
        ``tau = period_s / (2 * pi)`` in seconds per radian of phase.

    Raises:
        ValueError: if ``period_s`` is not a positive finite number.
    """
    period_s = positive("period_s", period_s)
    return period_s / TWO_PI


def period_for_tau(tau: float) -> float:
    """Period of the rhythm, in seconds, for a time constant ``tau`` (seconds per radian).

    Raises:
        ValueError: if ``tau`` is not a positive finite number.
    """
    tau = positive("tau", tau)
    return TWO_PI * tau


def default_width(n_basis: int) -> float:
    """Default von Mises concentration ``h`` for ``n_basis`` evenly spaced centres.

    The sum of N evenly spaced von Mises bumps is a constant plus harmonics of order N:
    ``sum_i psi_i(s) = N e^-h (I_0(h) + 2 I_N(h) cos(N s) + ...)``, so the normalised mixture
    ``sum_i psi_i w_i / sum_i psi_i`` carries a ripple at N cycles per period whose relative
    size is ``2 I_N(h) / I_0(h) ~= 2 exp(-N**2 / (2 h))`` (modified Bessel functions). The
    default solves ``2 I_N(h) / I_0(h) = DEFAULT_PARTITION_RIPPLE`` (1e-3) for ``h``, which is
    close to ``N**2 / (2 ln 2000) ~= N**2 / 15.2`` (h ~= 40.4, about 1.6 N, for N = 25;
    163.7 for N = 50).

    Why it matters: the forcing term is dominated by the spring term ``alpha_z beta_z (y - g)``
    (about 156 times the excursion), while the acceleration is what is left after that term
    cancels, so a small relative ripple in ``f`` shows up magnified in ``ddy``. For N = 25 the
    often-quoted ``h = 2.5 N`` (ripple ratio 1.3e-2) makes the acceleration ripple reach about
    70 % of the peak acceleration of a one-harmonic motion; at 1e-3 it is about 8 %. The price
    of these wider bases is more smoothing of the force by the zeroth-order locally weighted
    regression, which attenuates higher harmonics: with N = 25 the position error is about
    1.2 % of the peak-to-peak extent on a 1st-harmonic motion and 4-5 % on 2nd/3rd-harmonic
    content (3 % and 70 % ripple with h = 2.5 N); with N = 50, 0.3 % and 1.2 %. Use more bases
    (or pass ``width``) when tighter reproduction is needed.

    Args:
        n_basis: number of basis functions N (>= 2).

    Returns:
        The concentration ``h`` (dimensionless, > 0).
    """
    n_basis = integer("n_basis", n_basis, 2)
    log_target = math.log(DEFAULT_PARTITION_RIPPLE / 2.0)
    guess = n_basis**2 / (2.0 * math.log(2.0 / DEFAULT_PARTITION_RIPPLE))

    def log_ratio_error(h: float) -> float:
        # ive is exponentially scaled (same factor for both orders), so the ratio is stable.
        return math.log(special.ive(n_basis, h)) - math.log(special.ive(0, h)) - log_target

    # The ratio increases monotonically with h; bracket the root around the Gaussian estimate.
    low, high = guess / 2.0, guess * 2.0
    while log_ratio_error(low) > 0.0:
        low /= 2.0
    while log_ratio_error(high) < 0.0:
        high *= 2.0
    return float(optimize.brentq(log_ratio_error, low, high, xtol=1e-12, rtol=1e-12))


@dataclass(frozen=True)
class RDMPRollout:
    """A rollout of a :class:`RhythmicDMP`.

    Attributes:
        t: (T,) sample times in seconds, ``t[j] = j * dt``.
        y: (T, D) positions.
        dy: (T, D) velocities, position units per second.
        ddy: (T, D) accelerations, position units per second squared.
        goal: (T, D) the filtered goal ``g`` (centre of the oscillation), position units.
    """

    t: np.ndarray
    y: np.ndarray
    dy: np.ndarray
    ddy: np.ndarray
    goal: np.ndarray


class RhythmicDMP:
    """D-dimensional rhythmic DMP with von Mises basis functions.

    Args:
        n_basis: number N of basis functions, centred evenly on ``[0, 2 pi)``.
        width: von Mises concentration ``h`` shared by all bases (dimensionless, > 0).
            ``None`` selects :func:`default_width` (about ``N**2 / 15.2``, 40.4 for N = 25),
            which keeps the basis ripple in the acceleration small.
        alpha_z: spring-damper gain of the transformation system (1/rad). The default 25 is the
            value of Ijspeert et al.; it sets how fast deviations from the limit cycle decay
            (as ``exp(-alpha_z / 2 * s)`` when critically damped).
        beta_z: stiffness ratio; ``None`` gives ``alpha_z / 4`` (critical damping).
        alpha_g: rate of the first-order goal filter (1/rad). The default 2 lets a goal step
            settle to ``exp(-2 * 2 pi) ~= 3.5e-6`` of its size within one period, while keeping
            the acceleration continuous at the step.

    Attributes:
        centres: (N,) basis centres in radians.
        goal: (D,) centre of the demonstrated period (its mean), set by :meth:`fit`.
        weights: (N, D) forcing weights, set by :meth:`fit`.
        y0: (D,) position at phase 0 relative to ``goal`` on the limit cycle of the fitted
            system, set by :meth:`fit`.
        z0: (D,) scaled velocity ``tau * dy/dt`` (position units per radian) at phase 0 on the
            same limit cycle, set by :meth:`fit`.
        tau: time constant (seconds per radian) the demonstration was given with; the default
            for :meth:`rollout`.

    Raises:
        ValueError: on a non-integer or too small ``n_basis`` or a non-positive gain/width.
    """

    def __init__(
        self,
        n_basis: int = 25,
        width: float | None = None,
        alpha_z: float = 25.0,
        beta_z: float | None = None,
        alpha_g: float = 2.0,
    ) -> None:
        self.n_basis = integer("n_basis", n_basis, 2)
        self.width = default_width(self.n_basis) if width is None else positive("width", width)
        self.alpha_z = positive("alpha_z", alpha_z)
        self.beta_z = self.alpha_z / 4.0 if beta_z is None else positive("beta_z", beta_z)
        self.alpha_g = positive("alpha_g", alpha_g)
        self.centres = TWO_PI * np.arange(self.n_basis) / self.n_basis
        self.goal: np.ndarray | None = None
        self.weights: np.ndarray | None = None
        self.y0: np.ndarray | None = None
        self.z0: np.ndarray | None = None
        self.tau: float | None = None

    # ------------------------------------------------------------------ properties

    @property
    def is_fitted(self) -> bool:
        """Whether :meth:`fit` (or :meth:`from_dict` with fitted parameters) has run."""
        return self.weights is not None

    @property
    def n_dims(self) -> int:
        """Number D of output dimensions of the fitted primitive."""
        self._require_fitted()
        return int(self.weights.shape[1])

    @property
    def period(self) -> float:
        """Period in seconds of the fitted demonstration, ``2 * pi * tau``."""
        self._require_fitted()
        return period_for_tau(self.tau)

    # ------------------------------------------------------------------ basis / forcing

    def basis(self, phase: np.ndarray | float) -> np.ndarray:
        """Unnormalised von Mises activations.

        Args:
            phase: (M,) phases in radians (any real value; the basis is 2 pi-periodic).

        Returns:
            (M, N) activations ``exp(h * (cos(phase - c_i) - 1))`` in ``(0, 1]``.
        """
        phase = np.atleast_1d(np.asarray(phase, dtype=float)).ravel()
        return np.exp(self.width * (np.cos(phase[:, None] - self.centres[None, :]) - 1.0))

    def forcing(self, phase: np.ndarray | float, amplitude: float = 1.0) -> np.ndarray:
        """Forcing term ``r * sum_i psi_i w_i / sum_i psi_i`` of the fitted primitive.

        Args:
            phase: (M,) phases in radians.
            amplitude: amplitude scale ``r``.

        Returns:
            (M, D) forcing in position units per radian squared.
        """
        self._require_fitted()
        phase = np.atleast_1d(np.asarray(phase, dtype=float)).ravel()
        out = np.empty((phase.size, self.weights.shape[1]))
        for start in range(0, phase.size, _FORCING_CHUNK):
            part = phase[start : start + _FORCING_CHUNK]
            # The exponent is shifted per sample before exponentiating: the normalisation
            # cancels the shift, and even very narrow bases cannot underflow to 0 / 0.
            log_psi = self.width * np.cos(part[:, None] - self.centres[None, :])
            log_psi -= log_psi.max(axis=1, keepdims=True)
            psi = np.exp(log_psi)
            out[start : start + _FORCING_CHUNK] = (psi @ self.weights) / psi.sum(axis=1, keepdims=True)
        return amplitude * out

    # ------------------------------------------------------------------ fitting

    def fit(self, y: np.ndarray, tau: float) -> RhythmicDMP:
        """Fit the primitive to one period of a periodic demonstration.

        Derivatives are taken spectrally (the samples are one exact period), the goal is the
        period's mean, and each weight is the locally weighted average of the target force
        ``f_t = tau**2 * ddy - alpha_z * (beta_z * (g - y) - tau * dy)`` (amplitude ``r = 1``):
        ``w_i = sum_t psi_i(t) f_t / sum_t psi_i(t)``.

        The stored initial state ``(y0, z0)`` is the phase-0 state of the periodic solution of
        the *fitted* system (computed spectrally from the fitted forcing term), so a rollout
        starts exactly on its limit cycle without a transient.

        Args:
            y: (P, D) one period, sample k taken at phase ``2 * pi * k / P`` (k = 0..P-1; the
                sample at phase 2 pi is not repeated). P must be at least ``2 * n_basis``.
            tau: time constant in seconds per radian (period / (2 pi)) of the demonstration.

        Returns:
            ``self``, fitted.

        Raises:
            ValueError: if ``y`` is not 2-D, has too few samples, or is not finite, or if
                ``tau`` is not positive and finite.
        """
        y = np.asarray(y, dtype=float)
        if y.ndim != 2:
            raise ValueError(
                f"y must be a (P, D) array of one period of samples, got shape {y.shape}; "
                "use y.reshape(-1, 1) for a single dimension"
            )
        n_samples, n_dims = y.shape
        min_samples = max(2 * self.n_basis, 8)
        if n_samples < min_samples:
            raise ValueError(
                f"y has {n_samples} samples per period but at least {min_samples} "
                f"(2 * n_basis, n_basis = {self.n_basis}) are needed so every basis function sees data"
            )
        if n_dims < 1:
            raise ValueError(f"y must have at least one dimension (column), got shape {y.shape}")
        if not np.all(np.isfinite(y)):
            raise ValueError("y contains NaN or infinite values")
        tau = positive("tau", tau)

        phase = TWO_PI * np.arange(n_samples) / n_samples
        dy, ddy = _spectral_derivatives(y)  # per radian, per radian squared
        goal = y.mean(axis=0)
        # In phase units tau*dy/dt = dy/ds and tau**2*ddy/dt**2 = d2y/ds2, so the target does
        # not depend on tau.
        f_target = ddy - self.alpha_z * (self.beta_z * (goal - y) - dy)

        psi = self.basis(phase)  # (P, N)
        psi_sum = psi.sum(axis=0)
        if not np.all(psi_sum > 0.0) or not np.all(np.isfinite(psi_sum)):
            raise ValueError(
                f"width {self.width:g} is too narrow for {n_samples} samples per period: some "
                "basis functions have no support on the samples"
            )
        weights = (psi.T @ f_target) / psi_sum[:, None]

        self.goal = goal
        self.weights = weights
        self.tau = tau
        self.y0, self.z0 = self._limit_cycle_start()
        return self

    def _limit_cycle_start(self) -> tuple[np.ndarray, np.ndarray]:
        """Phase-0 state of the periodic solution about the goal (amplitude 1, fixed goal).

        The deviation ``e = y - g`` solves ``e'' + alpha_z e' + alpha_z beta_z e = f(s)``, whose
        periodic solution has Fourier coefficients ``E_k = F_k / (alpha_z beta_z - k^2 + i alpha_z k)``.

        Returns:
            ``(e(0), e'(0))``, each (D,).
        """
        # The forcing is a smooth mixture of von Mises bumps whose Fourier coefficients decay
        # like exp(-k^2 / (2 h)); 64 * sqrt(h) samples resolve it far below round-off.
        n_grid = 1 << max(10, math.ceil(math.log2(64.0 * math.sqrt(self.width))))
        phase = TWO_PI * np.arange(n_grid) / n_grid
        f_hat = np.fft.rfft(self.forcing(phase), axis=0)
        k = np.arange(f_hat.shape[0], dtype=float)[:, None]
        e_hat = f_hat / (self.alpha_z * self.beta_z - k**2 + 1j * self.alpha_z * k)
        e = np.fft.irfft(e_hat, n=n_grid, axis=0)
        de_hat = 1j * k * e_hat
        de_hat[-1] = 0.0  # Nyquist term of an odd derivative of a real signal
        de = np.fft.irfft(de_hat, n=n_grid, axis=0)
        return e[0].copy(), de[0].copy()

    # ------------------------------------------------------------------ rollout

    def rollout(
        self,
        n_periods: int,
        dt: float,
        tau: float | None = None,
        amplitude: float = 1.0,
        goal: np.ndarray | None = None,
        goal_shift: np.ndarray | None = None,
        first_shift_period: int = 1,
    ) -> RDMPRollout:
        """Integrate the primitive for ``n_periods`` periods.

        The state starts at ``y = goal + amplitude * y0``, ``z = amplitude * z0``, i.e. on the
        limit cycle, scaled about the goal. The goal target starts at ``goal`` and steps by
        ``goal_shift`` each time the phase passes ``2 * pi * k``, k = first_shift_period..n_periods-1;
        the filtered goal ``g`` follows it with rate ``alpha_g`` (evaluated in closed form). With no
        goal shift the excursion ``y - goal`` is exactly proportional to ``amplitude``.

        Integration is classical RK4 in phase, with ``ceil((dt / tau) / MAX_PHASE_STEP)``
        equal sub-steps per output sample; velocity and acceleration are evaluated from the
        state and the dynamics (not by differencing).

        Args:
            n_periods: number of periods to generate (>= 1).
            dt: output sampling interval in seconds (> 0).
            tau: time constant in seconds per radian (period / (2 pi)); ``None`` uses the
                demonstration's.
            amplitude: amplitude scale ``r`` (>= 0) of the oscillation about the goal.
            goal: (D,) initial goal (centre); ``None`` uses the fitted one.
            goal_shift: (D,) goal step per period boundary; ``None`` means no shift.
            first_shift_period: index of the first period whose start steps the goal target:
                1 (default) steps between periods only (n_periods - 1 steps); 0 also steps at
                t = 0, so the goal has moved by about n_periods shifts at the end.

        Returns:
            An :class:`RDMPRollout` with ``T = round(n_periods * 2 pi tau / dt) + 1`` samples at
            ``t = j * dt``, covering ``[0, n_periods * 2 pi tau]`` to within ``dt / 2``.

        Raises:
            ValueError: if the primitive is not fitted or an argument is invalid.
        """
        self._require_fitted()
        n_periods = integer("n_periods", n_periods, 1)
        dt = positive("dt", dt)
        tau = self.tau if tau is None else positive("tau", tau)
        amplitude = real("amplitude", amplitude)
        if amplitude < 0.0:
            raise ValueError(f"amplitude must be >= 0, got {amplitude}")
        n_dims = self.n_dims
        goal0 = self.goal.copy() if goal is None else _vector(goal, n_dims, "goal")
        shift = np.zeros(n_dims) if goal_shift is None else _vector(goal_shift, n_dims, "goal_shift")
        if first_shift_period not in (0, 1):
            raise ValueError(f"first_shift_period must be 0 or 1, got {first_shift_period}")

        total_time = n_periods * TWO_PI * tau
        n_out = int(round(total_time / dt)) + 1
        if n_out < 2:
            raise ValueError(
                f"dt = {dt:g} s is longer than the rollout ({total_time:g} s); nothing would be sampled after t = 0"
            )
        phase_step_out = dt / tau
        n_sub = max(1, math.ceil(phase_step_out / MAX_PHASE_STEP - 1e-9))
        h = phase_step_out / n_sub
        n_steps = (n_out - 1) * n_sub

        ab = self.alpha_z * self.beta_z
        s_nodes = h * np.arange(n_steps + 1)
        s_mid = s_nodes[:-1] + 0.5 * h
        # z-equation input u(s) = alpha_z * beta_z * g(s) + r * f(s), shape (M, D).
        g_nodes = self._filtered_goal(s_nodes, goal0, shift, n_periods, first_shift_period)
        u_nodes = ab * g_nodes + self.forcing(s_nodes, amplitude)
        u_mid = ab * self._filtered_goal(s_mid, goal0, shift, n_periods, first_shift_period) + self.forcing(
            s_mid, amplitude
        )

        # For the linear system x' = A x + [0, u]^T, one RK4 step is exactly
        # x+ = M x + (h/6) (C0 e2 u(s) + Ch e2 u(s + h/2) + C1 e2 u(s + h)).
        a_mat = np.array([[0.0, 1.0], [-ab, -self.alpha_z]])
        ha = h * a_mat
        ha2 = ha @ ha
        ha3 = ha2 @ ha
        eye = np.eye(2)
        m_mat = eye + ha + ha2 / 2.0 + ha3 / 6.0 + ha2 @ ha2 / 24.0
        c0 = (eye + ha + ha2 / 2.0 + ha3 / 4.0)[:, 1]
        ch = (4.0 * eye + 2.0 * ha + ha2 / 2.0)[:, 1]
        c1 = eye[:, 1]
        drive = (h / 6.0) * (
            c0[None, :, None] * u_nodes[:-1, None, :]
            + ch[None, :, None] * u_mid[:, None, :]
            + c1[None, :, None] * u_nodes[1:, None, :]
        )  # (n_steps, 2, D)

        states = np.empty((n_out, 2, n_dims))
        x = np.stack([goal0 + amplitude * self.y0, amplitude * self.z0])
        states[0] = x
        for j in range(1, n_out):
            for n in range((j - 1) * n_sub, j * n_sub):
                x = m_mat @ x + drive[n]
            states[j] = x

        y = states[:, 0, :]
        z = states[:, 1, :]
        u_out = u_nodes[::n_sub]
        g_out = g_nodes[::n_sub]
        dy = z / tau
        ddy = (u_out - ab * y - self.alpha_z * z) / tau**2
        t = dt * np.arange(n_out)
        return RDMPRollout(t=t, y=y.copy(), dy=dy, ddy=ddy, goal=g_out.copy())

    def _filtered_goal(
        self, phase: np.ndarray, goal0: np.ndarray, shift: np.ndarray, n_periods: int, first: int = 1
    ) -> np.ndarray:
        """Closed-form goal filter output for a target stepping at ``2 pi k``, k = first..n_periods-1.

        With ``K`` steps passed and ``sigma`` the phase since the last one,
        ``g = g0 + shift * (K - exp(-alpha_g sigma) (1 - q^K) / (1 - q))``, ``q = exp(-2 pi alpha_g)``.

        Args:
            phase: (M,) phases in radians, >= 0.
            goal0: (D,) initial goal.
            shift: (D,) step per period boundary.
            n_periods: number of periods of the rollout.
            first: the period index of the first step (0 or 1).

        Returns:
            (M, D) filtered goal.
        """
        n_steps = np.clip(np.floor(phase / TWO_PI) - first + 1, 0, n_periods - first)
        since = phase - TWO_PI * (first + n_steps - 1)
        q = math.exp(-TWO_PI * self.alpha_g)
        passed = n_steps - np.exp(-self.alpha_g * since) * (1.0 - q**n_steps) / (1.0 - q)
        return goal0[None, :] + passed[:, None] * shift[None, :]

    # ------------------------------------------------------------------ persistence

    def to_dict(self) -> dict[str, Any]:
        """Parameters as plain Python floats/ints and numpy arrays.

        Returns:
            A dict with ``n_basis``, ``width``, ``alpha_z``, ``beta_z``, ``alpha_g`` and, once
            fitted, ``tau`` (float), ``goal`` (D,), ``weights`` (N, D), ``y0`` (D,), ``z0`` (D,).
        """
        params: dict[str, Any] = {
            "n_basis": self.n_basis,
            "width": self.width,
            "alpha_z": self.alpha_z,
            "beta_z": self.beta_z,
            "alpha_g": self.alpha_g,
        }
        if self.is_fitted:
            params.update(
                tau=float(self.tau),
                goal=self.goal.copy(),
                weights=self.weights.copy(),
                y0=self.y0.copy(),
                z0=self.z0.copy(),
            )
        return params

    @classmethod
    def from_dict(cls, params: dict[str, Any]) -> RhythmicDMP:
        """Rebuild a primitive from :meth:`to_dict` output.

        Args:
            params: mapping as produced by :meth:`to_dict` (numpy 0-d arrays are accepted for
                the scalars).

        Returns:
            The primitive, fitted if ``params`` holds fitted parameters.

        Raises:
            ValueError: on missing keys or inconsistent shapes.
        """
        required = ("n_basis", "width", "alpha_z", "beta_z", "alpha_g")
        missing = [key for key in required if key not in params]
        if missing:
            raise ValueError(f"RhythmicDMP parameters lack {missing}")
        dmp = cls(
            n_basis=integer("n_basis", params["n_basis"]),
            width=float(params["width"]),
            alpha_z=float(params["alpha_z"]),
            beta_z=float(params["beta_z"]),
            alpha_g=float(params["alpha_g"]),
        )
        fitted_keys = ("tau", "goal", "weights", "y0", "z0")
        present = [key for key in fitted_keys if key in params]
        if not present:
            return dmp
        if len(present) != len(fitted_keys):
            raise ValueError(f"fitted RhythmicDMP parameters need all of {fitted_keys}, got {present}")
        weights = np.array(params["weights"], dtype=float)
        if weights.ndim != 2 or weights.shape[0] != dmp.n_basis:
            raise ValueError(f"weights must have shape ({dmp.n_basis}, D), got {weights.shape}")
        n_dims = weights.shape[1]
        dmp.weights = weights
        dmp.goal = _vector(params["goal"], n_dims, "goal")
        dmp.y0 = _vector(params["y0"], n_dims, "y0")
        dmp.z0 = _vector(params["z0"], n_dims, "z0")
        dmp.tau = positive("tau", params["tau"])
        if not np.all(np.isfinite(weights)):
            raise ValueError("weights contain NaN or infinite values")
        return dmp

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise ValueError("RhythmicDMP is not fitted; call fit() first")

    def __repr__(self) -> str:
        state = f"D={self.weights.shape[1]}, tau={self.tau:g}" if self.is_fitted else "unfitted"
        return (
            f"RhythmicDMP(n_basis={self.n_basis}, width={self.width:g}, alpha_z={self.alpha_z:g}, "
            f"beta_z={self.beta_z:g}, alpha_g={self.alpha_g:g}, {state})"
        )


# ---------------------------------------------------------------------- helpers


def _spectral_derivatives(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and second phase derivatives of one exact period sampled uniformly.

    Args:
        y: (P, D) samples at phases ``2 pi k / P``.

    Returns:
        ``(dy/ds, d2y/ds2)``, each (P, D), per radian and per radian squared.
    """
    n = y.shape[0]
    y_hat = np.fft.rfft(y, axis=0)
    k = np.arange(y_hat.shape[0], dtype=float)[:, None]
    d1_hat = 1j * k * y_hat
    if n % 2 == 0:
        d1_hat[-1] = 0.0  # the Nyquist mode's odd derivative vanishes on the samples
    d1 = np.fft.irfft(d1_hat, n=n, axis=0)
    d2 = np.fft.irfft(-(k**2) * y_hat, n=n, axis=0)
    return d1, d2


def _vector(value: Any, n_dims: int, name: str) -> np.ndarray:
    out = np.array(value, dtype=float)
    if out.shape != (n_dims,):
        raise ValueError(f"{name} must have shape ({n_dims},), got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return out
