"""One control period, and the thread that runs them at the arm's rate.

A period of ``dt`` seconds: the wanted twist (the reference's velocity plus a proportional
correction of the tracking error) passes the safety layer (:mod:`viptl.backends.kinova.safety`),
is sent, the loop waits for the period's end and reads the feedback. :class:`Controller` does one
period and checks its timing and its feedback: a period that starts more than ``max_lateness_s``
late, feedback whose sequence has not advanced for ``feedback_timeout_s`` (a frozen connection),
feedback that is not finite, or a tripped watchdog stops the arm and raises
:class:`WatchdogError`; so does any exception inside a period.

On a real arm the periods run on their own thread (:class:`ControlThread`), so that nothing the
caller does between two steps (a camera read, a keypoint detection, MBIL's MPC) delays a twist:
the caller posts the next target, and a period without a new target holds the last one (zero
feed-forward). On a simulated clock (the dry run, the tests) the periods run on the caller's
thread, one per step, which keeps a dry run deterministic.

Units: metres, m/s, seconds of the arm's clock; positions in the base frame.
"""

from __future__ import annotations

import logging
import threading

import numpy as np

from viptl.backends.kinova.arm import Arm, ToolPose
from viptl.backends.kinova.safety import SafetyFilter, SafetyLimits

log = logging.getLogger(__name__)


class WatchdogError(RuntimeError):
    """The control loop lost its timing or its feedback; the arm was stopped."""


def _stop(arm: Arm) -> None:
    """Stop the arm; a stop that raises is logged (the caller is already handling an error)."""
    try:
        arm.stop()
    except Exception:  # noqa: BLE001
        log.exception("stopping the arm failed: it may still be moving (use the emergency stop)")


class Controller:
    """Runs one control period on ``arm`` (see the module docstring).

    Args:
        arm: the arm (base frame).
        dt: the control period, s.
        feedback_timeout_s: feedback that has not advanced for longer than this stops the arm, s.
        max_lateness_s: a period that starts later than this after its time stops the arm, s.
        watchdog: the background watchdog to kick after every period (None on a simulated clock).
    """

    def __init__(
        self, arm: Arm, limits: SafetyLimits, dt: float, feedback_timeout_s: float, max_lateness_s: float, watchdog=None
    ) -> None:
        self.arm, self.dt = arm, float(dt)
        # The commands sent stay in flight for ``reaction_s``: one filter remembers them across motions.
        self.filter = SafetyFilter(limits, self.dt)
        self.feedback_timeout_s, self.max_lateness_s = float(feedback_timeout_s), float(max_lateness_s)
        self.watchdog = watchdog
        self._fresh_at: float | None = None
        self.max_late_s = 0.0  # the latest any period started, s (for the record)

    def stop(self) -> None:
        """Stop the arm (a stop that raises is logged); the next command starts from rest."""
        _stop(self.arm)
        self.filter.stopped()

    def read(self, previous: ToolPose | None) -> ToolPose:
        """The feedback; stops the arm and raises when it is not finite or has not advanced for too long."""
        pose = self.arm.read_pose()
        now = self.arm.now()
        if not np.all(np.isfinite(pose.position)):
            self.stop()
            raise WatchdogError(f"The arm's pose feedback is not finite ({pose.position}); the arm was stopped.")
        if previous is None or _advanced(pose, previous) or self._fresh_at is None:
            self._fresh_at = now if pose.sequence is not None else pose.stamp
        if now - self._fresh_at > self.feedback_timeout_s:
            self.stop()
            sample = pose.sequence if pose.sequence is not None else pose.stamp
            raise WatchdogError(
                f"The arm's pose feedback did not advance for {now - self._fresh_at:.3f} s (bound "
                f"{self.feedback_timeout_s:.3f} s; last sample {sample}); the arm was stopped. "
                "Check the connection to the arm."
            )
        return pose

    def period(
        self, wanted: np.ndarray, pose: ToolPose, deadline: float, limits: SafetyLimits
    ) -> tuple[np.ndarray, ToolPose]:
        """Send one safe command toward ``wanted`` (m/s) under ``limits``, wait for ``deadline``, read the feedback.

        Returns (the command sent (3,) m/s, the new pose). Stops the arm and raises on lost timing
        or feedback, and on any exception.
        """
        late = self.arm.now() - (deadline - self.dt)
        self.max_late_s = max(self.max_late_s, late)
        if late > self.max_lateness_s:
            self.stop()
            raise WatchdogError(
                f"A control period started {1000 * late:.0f} ms late (bound {1000 * self.max_lateness_s:.0f} ms); "
                "the arm was stopped."
            )
        if self.watchdog is not None and self.watchdog.tripped:
            self.stop()
            raise WatchdogError(f"The watchdog stopped the arm: {self.watchdog.reason}.")
        try:
            self.filter.limits = limits  # the same box and model; a motion may cap the speed lower
            command = self.filter(wanted, pose.position, age_s=self.arm.now() - pose.stamp)
            self.arm.send_twist(command)
            self.arm.wait_until(deadline)
            pose = self.read(pose)
        except BaseException:
            self.stop()
            raise
        if self.watchdog is not None:
            self.watchdog.kick()
        return command, pose


def _advanced(pose: ToolPose, previous: ToolPose) -> bool:
    """Whether ``pose`` is a new measurement: its sequence advanced (or, without one, its stamp)."""
    if pose.sequence is not None and previous.sequence is not None:
        return pose.sequence != previous.sequence
    return pose.stamp > previous.stamp


class ControlThread:
    """Control periods at the arm's rate on their own thread, toward the targets the caller posts.

    Args:
        controller: runs each period.
        limits: the safety limits of the episode.
        feedback_gain: the proportional gain on the tracking error, 1/s.
        pose: the feedback at the episode's t = 0.
        target: the position held at t = 0 (the episode's start), metres.
        t0: the arm-clock time of t = 0; period k ends at ``t0 + k dt``.
    """

    def __init__(
        self,
        controller: Controller,
        limits: SafetyLimits,
        feedback_gain: float,
        pose: ToolPose,
        target: np.ndarray,
        t0: float,
    ) -> None:
        self.controller, self.limits, self.gain = controller, limits, float(feedback_gain)
        self.pose, self.t0 = pose, float(t0)
        self.command = np.zeros(3)
        self.held = 0  # periods without a new target (the caller was late)
        self._target = np.asarray(target, dtype=float)  # the last target applied
        self._posted: np.ndarray | None = None
        self._period = 0  # periods completed
        self._applied_at: int | None = None  # the period that applied the last posted target
        self._error: BaseException | None = None
        self._done = False
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="kinova-control", daemon=True)
        self._thread.start()

    def post(self, target: np.ndarray) -> ToolPose:
        """Make ``target`` (3,) m the next period's target; wait until that period ended; the pose then.

        Raises:
            WatchdogError (or the error that stopped the thread): the arm was stopped.
        """
        with self._cv:
            self._raise_if_failed()
            self._posted, self._applied_at = np.asarray(target, dtype=float), None
            while self._applied_at is None or self._period < self._applied_at:
                self._raise_if_failed()
                self._cv.wait(timeout=self.controller.dt)
            return self.pose

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise self._error
        if self._done:
            raise WatchdogError("The control thread has ended; the arm was stopped.")

    def _run(self) -> None:
        try:
            while True:
                with self._cv:
                    if self._done:
                        return
                    posted, self._posted = self._posted, None
                    k = self._period + 1
                previous_target = self._target
                target = previous_target if posted is None else posted
                if posted is None:
                    self.held += 1
                wanted = (target - previous_target) / self.controller.dt + self.gain * (
                    previous_target - self.pose.position
                )
                deadline = self.t0 + k * self.controller.dt
                command, pose = self.controller.period(wanted, self.pose, deadline, self.limits)
                with self._cv:
                    self.command, self.pose, self._target, self._period = command, pose, target, k
                    if posted is not None:
                        self._applied_at = k
                    self._cv.notify_all()
        except BaseException as err:  # noqa: BLE001 - handed to the caller's thread
            self.controller.stop()
            with self._cv:
                self._error = err
                self._cv.notify_all()

    def stop(self) -> None:
        """End the periods (joins the thread) and stop the arm."""
        with self._cv:
            self._done = True
            self._cv.notify_all()
        self._thread.join(timeout=max(1.0, 10 * self.controller.dt))
        self.controller.stop()
