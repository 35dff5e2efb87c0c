"""A background thread that stops the arm when its control loop stops completing periods.

The arm keeps its last twist until told otherwise, so something other than the control loop must
notice when the loop is no longer running: a caller that hangs, a control thread blocked in an
RPC, a crash between two periods. :class:`Watchdog` runs on its own thread with the wall clock:
the loop :meth:`~Watchdog.kick`\\ s it after every completed period; when no kick came for
``timeout_s`` while an episode is active, it calls ``arm.stop()`` (retried at every poll until one
succeeds: a stop that raises is logged, never ends the thread) and marks itself ``tripped``, which
the loop reads before its next period and refuses to go on. What the watchdog cannot catch, a
process that dies, the arm's own connection-inactivity timeout stops (``KortexArm``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)


class Watchdog:
    """Stops ``arm`` when no control period was completed for ``timeout_s`` seconds (see the module doc).

    Args:
        arm: the arm to stop (its ``stop()`` must be callable from another thread).
        timeout_s: how long without a completed period trips it, s.
        poll_s: how often it looks, s; default ``timeout_s / 4``, so it trips at most
            ``timeout_s + poll_s`` after the last period.
        clock: the wall clock it reads (monotonic seconds).
    """

    def __init__(
        self, arm, timeout_s: float, poll_s: float | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if not timeout_s > 0:
            raise ValueError(f"The watchdog's timeout must be positive seconds, got {timeout_s}.")
        self.arm, self.timeout_s = arm, float(timeout_s)
        self.poll_s = float(poll_s) if poll_s is not None else self.timeout_s / 4
        self._clock = clock
        self.tripped = False
        self.reason: str | None = None
        self.stop_failures = 0
        self._last = clock()
        self._active = False
        self._pending_stop = False
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name="kinova-watchdog", daemon=True)
        self._thread.start()

    def kick(self, active: bool = True) -> None:
        """A control period was completed (``active``), or the episode ended (``active=False``)."""
        with self._lock:
            self._last, self._active = self._clock(), active

    def reset(self) -> None:
        """Clear a trip before a new episode (the arm was stopped; the new episode starts from rest)."""
        with self._lock:
            self.tripped, self.reason, self._pending_stop = False, None, False
            self._last = self._clock()

    def _run(self) -> None:
        while not self._closed.wait(self.poll_s):
            try:
                self._check()
            except Exception:  # noqa: BLE001 - the thread must outlive any error of its own
                log.exception("watchdog: error while checking the control loop (the watchdog keeps running)")

    def _check(self) -> None:
        with self._lock:
            idle = self._clock() - self._last
            if self._active and idle > self.timeout_s and not self.tripped:
                self.tripped, self._pending_stop, self._active = True, True, False
                self.reason = f"no control period for {idle:.3f} s (bound {self.timeout_s:.3f} s)"
            pending = self._pending_stop
        if pending:
            try:
                self.arm.stop()
            except Exception:  # noqa: BLE001 - retried at the next poll
                self.stop_failures += 1
                log.exception("watchdog: stopping the arm failed (attempt %d); retrying", self.stop_failures)
                return
            with self._lock:
                self._pending_stop = False
            log.error("watchdog: %s; the arm was stopped", self.reason)

    def close(self) -> None:
        """End the thread (joins it)."""
        self._closed.set()
        self._thread.join(timeout=max(1.0, 4 * self.poll_s))
