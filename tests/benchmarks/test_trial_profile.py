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


def test_drawing_on_another_thread_is_counted_beside_the_trial_not_in_it(monkeypatch):
    import threading

    clock = iter([0.0, 0.25])  # the other thread's draw starts, ends
    monkeypatch.setattr(trial_profile.time, "perf_counter", lambda: next(clock))
    timers = trial_profile.Timers()
    timers.active = True
    draw = timers.wrap_beside(lambda: "frame")
    assert draw() == "frame"  # on the main thread: not counted, the clock not read
    results = []
    worker = threading.Thread(target=lambda: results.append(draw()))
    worker.start()
    worker.join()
    assert results == ["frame"] and timers.beside == 0.25 and timers.totals == {}
