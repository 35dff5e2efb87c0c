"""The background watchdog: it stops the arm when periods stop, and survives its own errors."""

from __future__ import annotations

import threading
import time

from viptl.backends.kinova.watchdog import Watchdog


class _Arm:
    """Records when stop() was called; the first ``failures`` stops raise."""

    def __init__(self, failures: int = 0) -> None:
        self.failures, self.stops, self.lock = failures, [], threading.Lock()

    def stop(self) -> None:
        with self.lock:
            if self.failures:
                self.failures -= 1
                raise ConnectionError("stop failed")
            self.stops.append(time.monotonic())


def _wait_for(condition, timeout: float = 2.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.002)
    return False


def test_kicked_in_time_it_never_stops_the_arm():
    arm = _Arm()
    dog = Watchdog(arm, timeout_s=0.05)
    try:
        for _ in range(20):
            dog.kick()
            time.sleep(0.01)
        assert not arm.stops and not dog.tripped
    finally:
        dog.close()


def test_when_the_periods_stop_it_stops_the_arm_within_its_timeout_and_a_poll():
    arm = _Arm()
    dog = Watchdog(arm, timeout_s=0.0375, poll_s=0.005)  # one and a half periods of 25 ms
    try:
        dog.kick()
        last = time.monotonic()
        assert _wait_for(lambda: arm.stops)
        assert arm.stops[0] - last < 0.0375 + 0.005 + 0.03  # + scheduling slack of a loaded machine
        assert dog.tripped and "no control period" in dog.reason
        dog.reset()
        assert not dog.tripped
    finally:
        dog.close()


def test_an_ended_episode_is_not_watched():
    arm = _Arm()
    dog = Watchdog(arm, timeout_s=0.02, poll_s=0.005)
    try:
        dog.kick(active=False)
        time.sleep(0.1)
        assert not arm.stops and not dog.tripped
    finally:
        dog.close()


def test_a_stop_that_raises_is_retried_and_the_thread_survives():
    arm = _Arm(failures=2)
    dog = Watchdog(arm, timeout_s=0.02, poll_s=0.005)
    try:
        dog.kick()
        assert _wait_for(lambda: arm.stops)
        assert dog.stop_failures == 2 and dog._thread.is_alive()
    finally:
        dog.close()
    assert not dog._thread.is_alive()
