"""Adaptive admission (issue 19 item 3): lambda and kappa from live traffic, never looser."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from ground_testkit import state_of

from ground.adaptive import AdaptiveConfig, LinkObserver
from ground.admission import Admission, EntryRequest
from ground.network import single_link_network
from ground.station import GroundStation
from protocols.control.observed import stretched_period
from protocols.control.safety import safety_constants

LAMBDA_S = 3.0  # the certified lambda these tests give (the decisions follow it)


def observer(link, **kw):  # type: ignore[no-untyped-def]
    c_star = safety_constants(link).c_star
    return LinkObserver(link, c_star=c_star, lambda_s=LAMBDA_S, config=AdaptiveConfig(**kw))


def single(link, vehicle, y_m=0.0, speed_mps=None):  # type: ignore[no-untyped-def]
    v = link.v_hat_mps if speed_mps is None else np.array([speed_mps, 0.0, 0.0])
    return EntryRequest((vehicle,), np.array([[0.0, y_m, 0.0]]), np.array([v]))


def feed(obs, t0, hs, inside, dt=0.1):  # type: ignore[no-untyped-def]
    """Ticks from t0 every dt with H values ``hs`` and ``inside`` vehicles at every tick."""
    for k, h in enumerate(hs):
        obs.observe(t0 + k * dt, h, inside, lambda v: None)
    return t0 + len(hs) * dt


def test_observed_lambda_is_the_decay_after_each_entry(paper_link) -> None:
    obs = observer(paper_link, window_s=100.0, h_floor_fraction=0.01)
    lam_true, h0 = 7.5, 4.0  # H(t) = lam H0 / (t - t0) after lam seconds, as Prop. 1 bounds
    t = np.arange(0.0, 20.0, 0.1)
    hs = np.minimum(h0, lam_true * h0 / np.maximum(t, 1e-9))
    t_end = feed(obs, 1000.0, hs, ["a"])
    e = obs.estimate(t_end)
    assert e.lambda_s == pytest.approx(lam_true, rel=1e-3)
    assert e.lambda_used_s == pytest.approx(lam_true, rel=1e-3)  # above the certified 3 s
    # still below T = 20 s with kappa = 0: Prop. 3 still certifies the link's schedule
    assert e.rate_per_hour == e.certified_rate_per_hour
    # a decay faster than the certificate's never lowers it
    fast = observer(paper_link, window_s=100.0, h_floor_fraction=0.01)
    feed(fast, 1000.0, np.minimum(h0, 1.0 * h0 / np.maximum(t, 1e-9)), ["a"])
    assert fast.estimate(1020.0).lambda_used_s == LAMBDA_S


def test_a_new_entry_closes_the_watch_and_the_window_forgets(paper_link) -> None:
    obs = observer(paper_link, window_s=60.0, h_floor_fraction=0.01)
    t = feed(obs, 0.0, np.full(100, 2.0), ["a"])  # no decay at all for 10 s: lambda = 10 s
    t = feed(obs, t, np.full(50, 2.0), ["a", "b"])  # b enters: a new watch from here
    e = obs.estimate(t)
    assert e.observations == 2  # 9.9 s (10 s of no decay) and 4.9 s, the open one
    assert e.lambda_used_s == pytest.approx(np.percentile([9.9, 4.9], 90), rel=1e-6)
    t = feed(obs, t, np.zeros(10), [])  # empty link: the open watch closes
    later = obs.estimate(t + 61.0)  # both observations left the window: certified again
    assert later.observations == 0 and math.isnan(later.lambda_s)
    assert later.lambda_used_s == LAMBDA_S
    assert later.rate_per_hour == later.certified_rate_per_hour


def test_flown_kappa_against_the_requested_one(paper_link, clock) -> None:
    obs = observer(paper_link)
    v_hat = paper_link.v_hat_mps
    obs.granted(("a", "b"), np.array([[0, -10, 0], [0, 10, 0.0]]), np.array([v_hat, v_hat]))
    flown = {"a": (np.array([1.0, -10, 0]), v_hat + np.array([-2.0, 0, 0])),
             "b": (np.array([1.0, 10, 0]), v_hat + np.array([0, 1.0, 0]))}  # fmt: skip
    obs.observe(clock.t, 2.5, ["a", "b", "rogue"], lambda v: flown.get(v))
    e = obs.estimate(clock.t)
    # kappa per vehicle 1/2 |dv|^2 (no wall energy 10 m from the axis of a 40 m tube):
    # 2.0 and 0.5, requested 0; the rogue was not granted here and is not counted
    assert e.kappa == pytest.approx(np.percentile([2.0, 0.5], 90))
    assert e.kappa_excess == pytest.approx(e.kappa)
    assert e.kappa_used == e.kappa


def test_with_nothing_observed_adaptive_decides_as_fixed(paper_link, clock) -> None:
    c_star = safety_constants(paper_link).c_star
    fixed = Admission(paper_link, c_star=c_star, lambda_s=LAMBDA_S, clock=clock)
    adaptive = Admission(paper_link, c_star=c_star, lambda_s=LAMBDA_S, clock=clock)
    obs = observer(paper_link)
    for i in range(7):
        obs.adapt(adaptive, clock.t)
        r = single(paper_link, f"u{i}", -10.0 + 20.0 * (i % 2), 10.0 + 0.3 * i)
        a, f = adaptive.request(r, 0.5), fixed.request(r, 0.5)
        assert (a.granted, a.slot_unix_s, a.kappa) == (f.granted, f.slot_unix_s, f.kappa)
        clock.t += 3.0


def test_a_larger_lambda_stretches_the_period_instead_of_closing(paper_link, clock) -> None:
    c_star, period = safety_constants(paper_link).c_star, paper_link.entry_period_s
    lam = 2.0 * period  # beyond T: the fixed admission (with this lambda) certifies nothing
    closed = Admission(paper_link, c_star=c_star, lambda_s=lam, clock=clock)
    assert "certifies no entry" in closed.request(single(paper_link, "x"), 0.0).reason
    a = Admission(paper_link, c_star=c_star, lambda_s=LAMBDA_S, clock=clock, max_delay_s=1e4)
    a.adapt(lambda_s=lam, kappa_floor=0.5)
    decisions = [a.request(single(paper_link, f"u{i}", 10.0 * (-1) ** i), 0.0) for i in range(4)]
    assert all(d.granted for d in decisions)
    assert all(d.kappa == pytest.approx(0.5) for d in decisions)  # the observed floor
    # a pair would need a longer period than a single's: each enters alone, the single's
    # stretched period apart (the fixed one would have paired them T apart)
    one, two = (stretched_period(m, 0.5, 0.0, c_star, lam, period) for m in (1, 2))
    assert period < one < two
    slots = [d.slot_unix_s for d in decisions]
    assert np.diff(slots) == pytest.approx(np.full(3, one))
    assert "adaptive: lambda" in decisions[-1].reason


def test_adaptive_grants_no_more_than_fixed_under_steady_demand(paper_link, clock) -> None:
    c_star = safety_constants(paper_link).c_star
    horizon = 400.0
    counts = {}
    for name, raise_to in (("fixed", None), ("adaptive", 18.0)):
        clock.t = 1_800_000_000.0
        a = Admission(paper_link, c_star=c_star, lambda_s=LAMBDA_S, clock=clock)
        slots = []
        for i in range(60):  # a request every 5 s, well above the link's 6 per minute
            if raise_to is not None:
                a.adapt(lambda_s=raise_to, kappa_floor=1.0)
            d = a.request(single(paper_link, f"u{i}", -10.0 + 20.0 * (i % 2)), 0.0)
            if d.granted:
                slots.append(d.slot_unix_s)
            clock.t += 5.0
        counts[name] = sum(1 for t in slots if t < 1_800_000_000.0 + horizon)
    assert 0 < counts["adaptive"] < counts["fixed"]


def test_the_station_reads_its_traffic_and_tightens(paper_link, clock) -> None:
    with pytest.raises(ValueError, match="admission"):
        GroundStation(single_link_network(paper_link), clock=clock, admission="loose")
    st = GroundStation(
        single_link_network(paper_link),
        clock=clock,
        lambda_for=lambda lk: LAMBDA_S,
        admission="adaptive",
        adaptive_config=AdaptiveConfig(window_s=120.0),
    )
    lid = paper_link.link_id
    v_hat = paper_link.v_hat_mps

    def ask(vehicle: str) -> dict:  # type: ignore[type-arg]
        body = {"vehicle": vehicle, "q_m": [[0.0, 0.0, 0.0]], "p_mps": [list(v_hat)]}
        return dict(json.loads(st.on_admission(lid, json.dumps(body).encode())))

    first = ask("a")
    assert first["granted"] and first["kappa"] == pytest.approx(0.0)
    clock.t = first["slot_unix_s"]
    # it flies in 3 m/s slow (a head gust): kappa 4.5 where it asked with 0
    for k in range(30):
        q = np.array([1.0 + 0.7 * k, 0.0, 0.0])
        p = v_hat - np.array([3.0, 0, 0])
        payload = state_of(paper_link, "a", q, p, clock.t, k + 1).encode()
        st.on_state(payload)
        st.tick()
        clock.t += 0.1
    e = st.estimates()[lid]
    assert e.kappa == pytest.approx(4.5, rel=0.02)
    assert e.rate_per_hour < e.certified_rate_per_hour
    second = ask("b")
    assert second["kappa"] == pytest.approx(e.kappa_used)  # its own 0 raised to what flew
