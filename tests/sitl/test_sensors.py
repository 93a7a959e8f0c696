"""Sensors: range, ordering, noise and dropout statistics with a seed; frames; latency; rates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sitl import sensors
from sitl.sensors import LatencyQueue, RateGate, SensorConfig


def line_of_vehicles(n: int, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    pos = np.zeros((n, 3))
    pos[:, 0] = spacing_m * np.arange(n)
    vel = np.tile([10.0, 1.0, -0.5], (n, 1))
    return pos, vel


def test_adsb_reports_every_other_vehicle_within_range_nearest_first() -> None:
    pos, vel = line_of_vehicles(10, 100.0)
    cfg = SensorConfig(range_m=350.0)
    r = sensors.adsb_reports(pos, vel, 4, cfg, np.random.default_rng(0))
    assert r.ids.tolist() == [3, 5, 2, 6, 1, 7]  # ties by index
    assert_allclose(r.distance_m, [100, 100, 200, 200, 300, 300])
    assert_allclose(r.pos_enu_m, pos[r.ids])  # no noise configured
    assert_allclose(r.vel_enu_mps, vel[r.ids])
    capped = sensors.adsb_reports(pos, vel, 4, SensorConfig(range_m=350.0, max_targets=3),
                                  np.random.default_rng(0))  # fmt: skip
    assert capped.ids.tolist() == [3, 5, 2]
    off = sensors.adsb_reports(pos, vel, 4, SensorConfig(enabled=False), np.random.default_rng(0))
    assert off.ids.size == 0 and off.pos_enu_m.shape == (0, 3)


def test_adsb_noise_has_the_configured_spread() -> None:
    rng = np.random.default_rng(42)
    pos = rng.uniform(-100, 100, size=(4001, 3))
    vel = rng.normal(size=(4001, 3))
    cfg = SensorConfig(range_m=1e6, noise_m=2.0, noise_vel_mps=0.3)
    r = sensors.adsb_reports(pos, vel, 0, cfg, rng)
    assert r.ids.size == 4000
    err_p = r.pos_enu_m - pos[r.ids]
    err_v = r.vel_enu_mps - vel[r.ids]
    # 12000 samples each: std within ~3 %, mean within ~4 sigma of 0
    assert_allclose(err_p.std(), 2.0, rtol=0.03)
    assert_allclose(err_v.std(), 0.3, rtol=0.03)
    assert abs(err_p.mean()) < 4 * 2.0 / math.sqrt(err_p.size)


def test_dropout_fraction_matches_dropout_p() -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(-10, 10, size=(2001, 3))
    cfg = SensorConfig(range_m=1e3, dropout_p=0.3)
    kept = sum(sensors.obstacle_relative(pos, 0, cfg, rng).ids.size for _ in range(10))
    n = 10 * 2000
    assert abs(kept / n - 0.7) < 5 * math.sqrt(0.3 * 0.7 / n)


def test_obstacle_relative_positions_range_and_noise() -> None:
    pos = np.array([[0.0, 0.0, 10.0], [3.0, 4.0, 10.0], [0.0, 0.0, 70.0], [-6.0, 0.0, 18.0]])
    cfg = SensorConfig(range_m=10.0)
    d = sensors.obstacle_relative(pos, 0, cfg, np.random.default_rng(0))
    assert d.ids.tolist() == [1, 3]
    assert_allclose(d.rel_enu_m, [[3.0, 4.0, 0.0], [-6.0, 0.0, 8.0]])
    assert_allclose(d.distance_m, [5.0, 10.0])
    rng = np.random.default_rng(9)
    noisy = np.array(
        [sensors.obstacle_relative(pos, 0, SensorConfig(range_m=10.0, noise_m=0.5), rng).rel_enu_m
         for _ in range(3000)]
    )  # fmt: skip
    assert_allclose(noisy.mean(axis=0), [[3.0, 4.0, 0.0], [-6.0, 0.0, 8.0]], atol=0.05)
    assert_allclose(noisy.std(axis=0), 0.5, rtol=0.06)


def test_batch_queries_match_single_receiver_and_share_transmitter_error() -> None:
    rng = np.random.default_rng(5)
    pos = rng.uniform(-300, 300, size=(200, 3))
    vel = rng.normal(size=(200, 3))
    cfg = SensorConfig(range_m=150.0, max_targets=7)
    batch = sensors.adsb_reports_all(pos, vel, cfg, np.random.default_rng(0))
    for i in (0, 17, 199):
        single = sensors.adsb_reports(pos, vel, i, cfg, np.random.default_rng(0))
        assert batch[i].ids.tolist() == single.ids.tolist()
        assert_allclose(batch[i].distance_m, single.distance_m)
    det = sensors.obstacle_relative_all(pos, cfg, np.random.default_rng(0), receivers=[3, 4])
    assert det[1].ids.tolist() == sensors.obstacle_relative(pos, 4, cfg, rng).ids.tolist()
    noisy = sensors.adsb_reports_all(pos, vel, SensorConfig(range_m=1e4, noise_m=1.0),
                                     np.random.default_rng(1), receivers=[0, 1])  # fmt: skip
    a, b = noisy
    j = 5  # heard by both: one broadcast, one error
    assert_allclose(a.pos_enu_m[a.ids == j], b.pos_enu_m[b.ids == j])
    assert not np.allclose(a.pos_enu_m[a.ids == j], pos[j])


def test_enu_to_body_frd() -> None:
    north, east, up = [0.0, 10.0, 0.0], [10.0, 0.0, 0.0], [0.0, 0.0, 10.0]
    facing_north = math.pi / 2
    assert_allclose(sensors.enu_to_body_frd([north, east, up], facing_north),
                    [[10, 0, 0], [0, 10, 0], [0, 0, -10]], atol=1e-12)  # fmt: skip
    assert_allclose(sensors.enu_to_body_frd([north], 0.0), [[0, -10, 0]], atol=1e-12)  # facing east
    assert_allclose(sensors.enu_to_body_frd([up], facing_north, pitch_rad=math.pi / 2),
                    [[10, 0, 0]], atol=1e-12)  # fmt: skip
    # right wing down 90 deg: the right wing points at the ground, the cockpit roof east
    below = [0.0, 0.0, -10.0]
    assert_allclose(sensors.enu_to_body_frd([below, east], facing_north, roll_rad=math.pi / 2),
                    [[0, 10, 0], [0, 0, -10]], atol=1e-12)  # fmt: skip
    assert_allclose(sensors.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])


def test_latency_queue_delivers_after_latency_in_order() -> None:
    q: LatencyQueue[str] = LatencyQueue(0.25)
    q.push(1.0, "a")
    q.push(1.1, "b")
    assert q.pop_ready(1.2) == []
    assert q.pop_ready(1.25) == ["a"]
    assert q.pop_ready(2.0) == ["b"]
    assert len(q) == 0
    with pytest.raises(ValueError):
        LatencyQueue(-1.0)


def test_rate_gate_fires_at_the_rate_and_skips_missed_periods() -> None:
    gate = RateGate(5.0)
    fired = [k for k in range(1000) if gate.due(k * 0.01)]  # 10 s at 100 Hz
    assert len(fired) == 50
    assert_allclose(np.diff(fired), 20)
    late = RateGate(1.0)
    assert late.due(0.0) and late.due(10.5) and not late.due(10.9) and late.due(11.0)


def test_sensor_config_is_validated() -> None:
    for bad in ({"rate_hz": 0.0}, {"range_m": -1.0}, {"dropout_p": 1.5}, {"noise_m": -0.1},
                {"latency_s": float("nan")}, {"max_targets": -1}):  # fmt: skip
        with pytest.raises(ValueError):
            SensorConfig(**bad)  # type: ignore[arg-type]
