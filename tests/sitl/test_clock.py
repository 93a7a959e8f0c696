"""Clocks: lockstep advances only on demand; real time runs at the speed-up; step counting."""

from __future__ import annotations

import pytest
from numpy.testing import assert_allclose

from sitl.clock import FixedStepper, LockstepClock, RealtimeClock


class FakeWall:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_lockstep_clock_moves_only_when_advanced_and_notifies() -> None:
    clock = LockstepClock(start_s=5.0)
    seen: list[float] = []
    remove = clock.add_listener(seen.append)
    assert clock.now_s() == 5.0
    assert clock.advance(0.5) == 5.5
    clock.advance_to(7.0)
    clock.advance_to(6.0)  # never backwards
    assert clock.now_s() == 7.0
    assert seen == [5.5, 7.0, 7.0]
    remove()
    clock.advance(1.0)
    assert seen == [5.5, 7.0, 7.0]
    with pytest.raises(ValueError):
        clock.advance(-0.1)


def test_realtime_clock_runs_at_speedup_without_jumps() -> None:
    wall = FakeWall()
    clock = RealtimeClock(speedup=10.0, start_s=1.0, monotonic=wall)
    assert clock.now_s() == 1.0
    wall.t += 0.5
    assert_allclose(clock.now_s(), 6.0)
    assert_allclose(clock.wall_delay_s(8.0), 0.2)
    assert clock.wall_delay_s(2.0) == 0.0
    clock.set_speedup(2.0)
    assert_allclose(clock.now_s(), 6.0)  # continuous
    wall.t += 1.0
    assert_allclose(clock.now_s(), 8.0)
    assert clock.speedup == 2.0
    with pytest.raises(ValueError):
        RealtimeClock(speedup=0.0)


def test_fixed_stepper_counts_whole_steps_from_float_time() -> None:
    clock = LockstepClock()
    stepper = FixedStepper(0.02)
    total = 0
    for _ in range(10):
        clock.advance(0.1)
        n = stepper.due(clock.now_s())
        stepper.advance(n)
        total += n
    assert total == 50 and stepper.ticks == 50  # although 10 x 0.1 != 1.0 in floating point
    assert_allclose(stepper.time_s, 1.0)
    assert stepper.due(1.01) == 0 and stepper.due(1.02) == 1
    assert stepper.due(0.5) == 0
    with pytest.raises(ValueError):
        FixedStepper(0.0)
