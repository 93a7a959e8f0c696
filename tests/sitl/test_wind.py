"""sitl.wind: seeded 1-cosine gusts as a pure function of time, and the core stepping in them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sitl.config import SitlConfig, VehicleSpec
from sitl.core import Sitl
from sitl.firmware.autopilot import AutopilotConfig
from sitl.firmware.flavours import FLAVOURS
from sitl.mavlink_io import Geodesy
from sitl.wind import GustConfig, Gusts, parse_gusts


def test_the_same_seed_gives_the_same_wind_in_any_order() -> None:
    cfg = GustConfig(4.0, 10.0, 200.0, ramp_s=40.0, seed=7)
    a, b = Gusts(cfg), Gusts(cfg)
    t = np.linspace(0.0, 250.0, 501)
    forward = np.array([a.at(float(x)) for x in t])
    backward = np.array([b.at(float(x)) for x in t[::-1]])[::-1]
    assert np.array_equal(forward, backward)
    other = np.array(
        [Gusts(GustConfig(4.0, 10.0, 200.0, ramp_s=40.0, seed=8)).at(float(x)) for x in t]
    )
    assert not np.array_equal(forward, other)
    assert np.all(forward[:, 2] == 0.0)  # horizontal gusts


def test_gusts_blow_inside_the_window_and_ramp_in_and_out() -> None:
    cfg = GustConfig(4.0, 50.0, 250.0, ramp_s=50.0, mean_gap_s=4.0, seed=1)
    g = Gusts(cfg)
    t = np.arange(0.0, 300.0, 0.25)
    speed = g.speed_series(t)
    late = cfg.end_s + cfg.length_s[1]
    assert np.all(speed[(t < cfg.start_s) | (t > late)] == 0.0)
    assert speed[(t > 100) & (t < 200)].max() > 2.0  # full strength in the middle
    # each gust's peak is at most the envelope at its onset times peak_mps
    peaks = np.linalg.norm(g.vectors_mps, axis=1)
    assert np.all(peaks <= cfg.peak_mps * g.envelope(g.onsets_s) + 1e-12)
    assert_allclose(g.envelope(np.array([50.0, 75.0, 150.0, 225.0, 250.0])), [0, 0.5, 1, 0.5, 0])


def test_one_gust_has_the_1_minus_cosine_shape() -> None:
    g = Gusts(GustConfig(3.0, 0.0, 1e3, mean_gap_s=1e6, seed=2))  # (almost surely) no gust
    assert g.onsets_s.size == 0 and not g.at(10.0).any()
    g = Gusts(GustConfig(3.0, 0.0, 3000.0, mean_gap_s=60.0, seed=3))
    ends = g.onsets_s + g.lengths_s
    alone = [k for k in range(1, g.onsets_s.size - 1)
             if ends[k - 1] < g.onsets_s[k] and ends[k] < g.onsets_s[k + 1]]  # fmt: skip
    assert alone  # the premise of the shape check below
    k = alone[0]
    t0, length, vec = float(g.onsets_s[k]), float(g.lengths_s[k]), g.vectors_mps[k]
    assert_allclose(g.at(t0 + 0.5 * length), vec)
    assert_allclose(g.at(t0 + 0.25 * length), 0.5 * vec)
    assert not g.at(t0 - 1e-6).any()


@pytest.mark.parametrize(
    ("text", "message"),
    [("fast", "expected"), ("0", "peak"), ("30", "peak"), ("3@100-50", "window")],
)
def test_parse_gusts_names_the_problem(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_gusts(text, duration_s=600.0, seed=0)


def test_parse_gusts_reads_peak_and_window() -> None:
    cfg = parse_gusts("4@60-300", duration_s=600.0, seed=5)
    assert (cfg.peak_mps, cfg.start_s, cfg.end_s, cfg.ramp_s, cfg.seed) == (4, 60, 300, 60, 5)
    assert parse_gusts("2.5", duration_s=600.0, seed=0).end_s == 600.0


def test_the_core_flies_its_vehicles_in_the_gusts() -> None:
    gusts = Gusts(GustConfig(5.0, 0.0, 60.0, mean_gap_s=3.0, seed=4))
    spec = VehicleSpec(FLAVOURS["arduplane"], 1, (0.0, 0.0, 100.0), (12.0, 0.0, 0.0),
                       heading_deg=90.0, on_ground=False)  # fmt: skip
    config = SitlConfig(Geodesy(40.4, -86.9, 180.0), (spec,), start_unix_s=1.7e9,
                        autopilot=AutopilotConfig(prearm_delay_s=0.0), wind=gusts)  # fmt: skip
    sitl = Sitl(config)
    seen = 0
    for _ in range(400):
        t = sitl.time_s
        sitl.tick()
        assert_allclose(sitl.swarm.wind_enu_mps, gusts.at(t))
        seen += bool(sitl.swarm.wind_enu_mps.any())
        # ground velocity = air velocity + the wind of this step
        sw = sitl.swarm
        v, th = float(sw.airspeed_mps[0]), float(sw.theta_enu_rad[0])
        air = np.array([v * math.cos(th), v * math.sin(th)])
        assert_allclose(sw.vel_enu_mps[0, :2], air + sw.wind_enu_mps[:2], atol=1e-9)
    assert seen > 50
