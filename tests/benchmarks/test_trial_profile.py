"""The trial profile's timers: each part's own time, less the parts it calls, and only while active."""

from __future__ import annotations

import pytest

import benchmarks.trial_profile as trial_profile


def test_a_part_is_charged_its_own_time_less_the_parts_it_calls(monkeypatch):
    clock = iter([0.0, 1.0, 4.0, 10.0])  # outer starts, inner starts, inner ends, outer ends
    monkeypatch.setattr(trial_profile.time, "perf_counter", lambda: next(clock))
    timers = trial_profile.Timers()
    inner = timers.wrap("keypoint inference", lambda: "frames")
    outer = timers.wrap("objective", lambda: inner())
    assert outer() == "frames"  # inactive: nothing is timed, and the clock is not read
    timers.active = True
    assert outer() == "frames"
    assert timers.totals == {"keypoint inference": 3.0, "objective": 7.0}


def test_a_part_that_raises_is_still_charged(monkeypatch):
    clock = iter([0.0, 2.5])
    monkeypatch.setattr(trial_profile.time, "perf_counter", lambda: next(clock))
    timers = trial_profile.Timers()
    timers.active = True

    def fail():
        raise RuntimeError("diverged")

    with pytest.raises(RuntimeError):
        timers.wrap("simulation", fail)()
    assert timers.totals == {"simulation": 2.5}
