"""Monitor (issue 5 item 3): C1-C3, rogue, stale and malfunction alerts from synthetic states."""

from __future__ import annotations

import numpy as np
import pytest
from ground_testkit import link_from, paper_doc, state_of
from numpy.testing import assert_allclose

from ground.monitor import Monitor, MonitorConfig
from protocols.control.energy import hamiltonian
from protocols.control.sim import step


def feed(mon, link, clock, vehicles, seq=0, **kw):  # type: ignore[no-untyped-def]
    """Ingest one state per (id, q, p) and tick; returns the new alerts."""
    for vid, q, p in vehicles:
        mon.ingest(state_of(link, vid, q, p, clock.t, seq, **kw), clock.t)
    return mon.tick(clock.t)


def kinds(alerts):  # type: ignore[no-untyped-def]
    return sorted((a.kind, a.vehicle) for a in alerts)


def authorised(link, clock, ids):  # type: ignore[no-untyped-def]
    mon = Monitor({link.link_id: link})
    for vid in ids:
        mon.authorise(vid, link.link_id, clock.t)
    return mon


def test_metrics_match_the_states(paper_link, clock) -> None:
    mon = authorised(paper_link, clock, ["a", "b", "c"])
    q = np.array([[100.0, 0.0, 0.0], [100.0, 12.0, 5.0], [300.0, -15.0, 0.0]])
    p = np.array([[10.0, 0.0, 0.0], [11.0, 1.0, 0.0], [9.0, 0.0, -0.5]])
    alerts = feed(mon, paper_link, clock, zip("abc", q, p, strict=True))
    assert alerts == []
    m = mon.metrics(paper_link.link_id)
    assert m.vehicles == ("a", "b", "c")
    assert_allclose(m.min_separation_m, np.linalg.norm(q[1] - q[0]), atol=1e-3)
    assert_allclose(
        [m.min_speed_mps, m.max_speed_mps],
        [np.linalg.norm(p, axis=1).min(), np.linalg.norm(p, axis=1).max()],
        atol=1e-3,
    )
    assert_allclose(m.min_wall_distance_m, 40.0 - 15.0, atol=1e-3)
    assert_allclose(m.hamiltonian, hamiltonian(q, p, paper_link), rtol=1e-3)


def test_separation_alert_once_per_episode_for_both(paper_link, clock) -> None:
    mon = authorised(paper_link, clock, ["a", "b"])
    v = paper_link.v_hat_mps
    close = [("a", [100.0, 0.0, 0.0], v), ("b", [100.0, 1.0, 0.0], v)]
    first = feed(mon, paper_link, clock, close)
    assert kinds(first) == [("separation", "a"), ("separation", "b")]
    assert {a.other for a in first} == {"a", "b"}
    assert_allclose([a.value for a in first], [1.0, 1.0], atol=1e-3)
    clock.t += 0.1
    assert feed(mon, paper_link, clock, close, seq=1) == []  # same episode
    clock.t += 0.1
    apart = [("a", [100.0, 0.0, 0.0], v), ("b", [100.0, 15.0, 0.0], v)]
    assert feed(mon, paper_link, clock, apart, seq=2) == []
    clock.t += mon.config.clear_after_s + 0.5
    assert feed(mon, paper_link, clock, apart, seq=3) == []
    assert kinds(feed(mon, paper_link, clock, close, seq=4)) == [
        ("separation", "a"),
        ("separation", "b"),
    ]


@pytest.mark.parametrize("speed_mps", [3.0, 30.0])
def test_speed_outside_bounds(paper_link, clock, speed_mps: float) -> None:
    mon = authorised(paper_link, clock, ["a"])
    alerts = feed(mon, paper_link, clock, [("a", [100.0, 0.0, 0.0], [speed_mps, 0.0, 0.0])])
    assert kinds(alerts) == [("speed", "a")]
    assert_allclose(alerts[0].value, speed_mps, atol=1e-3)


def test_boundary_inside_margin_and_through_a_wall(clock) -> None:
    link = link_from(paper_doc(), d_b_min_m=2.0)
    mon = authorised(link, clock, ["a", "b"])
    v = link.v_hat_mps
    alerts = feed(mon, link, clock, [("a", [100.0, 39.0, 0.0], v), ("b", [300.0, 0.0, 41.0], v)])
    assert kinds(alerts) == [("boundary", "a"), ("boundary", "b")]
    assert_allclose(sorted(a.value for a in alerts), [-1.0, 1.0], atol=1e-3)


def test_rogue_without_grant_or_before_slot(paper_link, clock) -> None:
    mon = Monitor({paper_link.link_id: paper_link})
    mon.authorise("early", paper_link.link_id, clock.t + 60.0)
    mon.authorise("ok", paper_link.link_id, clock.t)
    mon.authorise("late", paper_link.link_id, clock.t - 60.0)
    v = paper_link.v_hat_mps
    alerts = feed(
        mon,
        paper_link,
        clock,
        [
            ("rogue", [10.0, 0.0, 0.0], v),
            ("early", [10.0, 20.0, 0.0], v),
            ("ok", [10.0, -20.0, 0.0], v),
            ("late", [10.0, 0.0, 20.0], v),
            ("outside", [-50.0, 0.0, 0.0], v),
        ],
    )
    assert kinds(alerts) == [("rogue", "early"), ("rogue", "late"), ("rogue", "rogue")]
    reasons = {a.vehicle: a.reason for a in alerts}
    assert "before its slot" in reasons["early"] and "expired" in reasons["late"]
    # once inside on time, a vehicle stays authorised however long it takes to fly the link
    later = []
    for k in range(1, 3 * int(mon.config.late_entry_tolerance_s)):
        clock.t += 1.0
        later += feed(mon, paper_link, clock, [("ok", [10.0 + 10.0 * k, -20.0, 0.0], v)], seq=k)
    assert [a for a in later if a.vehicle == "ok"] == []


def test_handover_to_a_next_link_is_not_rogue(demo_network, clock) -> None:
    f1, t1 = demo_network.links["F1"], demo_network.links["T1"]
    mon = Monitor(demo_network.links)
    mon.authorise("a", "F1", clock.t)
    assert feed(mon, f1, clock, [("a", [600.0, 0.0, 0.0], f1.v_hat_mps)]) == []
    clock.t += 1.0
    from protocols.document.frames import link_to_link

    q_t1 = link_to_link(np.array([[100.0, 0.0, 0.0]]), t1, t1)[0]
    assert feed(mon, t1, clock, [("a", q_t1, t1.v_hat_mps)], seq=1) == []
    assert mon.snapshot().vehicles[0].link == "T1"
    # another vehicle appearing in T1 without having been in F1 is a rogue
    assert kinds(
        feed(mon, t1, clock, [("b", q_t1 + np.array([0.0, 20.0, 0.0]), t1.v_hat_mps)])
    ) == [("rogue", "b")]


def test_stale_after_silence_but_not_after_exit(paper_link, clock) -> None:
    cfg = MonitorConfig()
    mon = Monitor({paper_link.link_id: paper_link}, cfg)
    mon.authorise("a", paper_link.link_id, clock.t)
    v = paper_link.v_hat_mps
    feed(mon, paper_link, clock, [("a", [10.0, 0.0, 0.0], v)])
    mon.ingest(
        state_of(
            paper_link, "done", [1200.0, 0.0, 0.0], v, clock.t, 0, executor_state="EXITED", claim=""
        ),
        clock.t,
    )
    clock.t += 0.8 * cfg.stale_after_s
    assert mon.tick(clock.t) == []
    clock.t += 0.4 * cfg.stale_after_s
    alerts = mon.tick(clock.t)
    assert kinds(alerts) == [("stale", "a")]
    assert alerts[0].value > cfg.stale_after_s
    clock.t += 0.1
    assert mon.tick(clock.t) == []  # one per episode


def _simulate(link, q, p, n_steps, dt_s, *, faulty=None):  # type: ignore[no-untyped-def]
    """Positions and velocities every dt_s; the ``faulty`` vehicle keeps its velocity."""
    out = [(q.copy(), p.copy())]
    for _ in range(n_steps):
        q2, p2 = step(q, p, link, dt_s)
        if faulty is not None:
            q2[faulty] = q[faulty] + dt_s * p[faulty]
            p2[faulty] = p[faulty]
        q, p = q2, p2
        out.append((q.copy(), p.copy()))
    return out


def _run_track(link, clock, track, ids, mon):  # type: ignore[no-untyped-def]
    alerts = []
    t0 = clock.t
    for k, (q, p) in enumerate(track):
        clock.t = t0 + 0.1 * k
        alerts += feed(mon, link, clock, zip(ids, q, p, strict=True), seq=k)
    return alerts


def test_malfunction_flags_only_the_vehicle_that_ignores_the_law(paper_link, clock) -> None:
    rng = np.random.default_rng(3)
    n = 4
    q0 = np.column_stack([rng.uniform(50, 150, n), rng.uniform(-15, 15, n), rng.uniform(-5, 5, n)])
    q0[:, 0] += 40.0 * np.arange(n)  # spread out along x: separations above d_min
    p0 = paper_link.v_hat_mps + rng.uniform(-3, 3, (n, 3)) * [1, 0.5, 0.2]
    p0[0] = [15.0, 0.0, 0.0]  # the faulty one starts 5 m/s fast and never corrects
    ids = [f"v{i}" for i in range(n)]
    seconds = 15
    track = _simulate(paper_link, q0, p0, 10 * seconds, 0.1, faulty=0)
    mon = authorised(paper_link, clock, ids)
    alerts = _run_track(paper_link, clock, track, ids, mon)
    bad = [a for a in alerts if a.kind == "malfunction"]
    assert [a.vehicle for a in bad] == ["v0"]
    cfg = mon.config
    assert (
        bad[0].t_unix_s - (clock.t - seconds)
        <= cfg.malfunction.window_s + cfg.malfunction.hold_s + 1.0
    )


def test_compliant_track_from_the_simulator_raises_nothing(paper_link, clock) -> None:
    rng = np.random.default_rng(7)
    n = 6
    q0 = np.column_stack([60.0 * np.arange(n) + 50, rng.uniform(-15, 15, n), rng.uniform(-8, 8, n)])
    p0 = paper_link.v_hat_mps + rng.uniform(-3, 3, (n, 3))
    ids = [f"v{i}" for i in range(n)]
    track = _simulate(paper_link, q0, p0, 200, 0.1)
    mon = authorised(paper_link, clock, ids)
    assert _run_track(paper_link, clock, track, ids, mon) == []


def test_a_lagging_but_compliant_autopilot_is_not_a_malfunction(paper_link, clock) -> None:
    """The law followed through a 2 s first-order lag (a slow airspeed loop), with noise."""
    from protocols.control.apf import acceleration

    rng = np.random.default_rng(11)
    n, dt_s, tau_s = 5, 0.02, 2.0
    q = np.column_stack([60.0 * np.arange(n) + 50, rng.uniform(-15, 15, n), rng.uniform(-8, 8, n)])
    p = paper_link.v_hat_mps + rng.uniform(-3, 3, (n, 3))
    a = np.zeros((n, 3))
    ids = [f"v{i}" for i in range(n)]
    mon = authorised(paper_link, clock, ids)
    alerts = []
    t0 = clock.t
    for k in range(int(40 / dt_s)):
        a += (acceleration(q, p, paper_link) - a) * dt_s / tau_s
        p = p + dt_s * a
        q = q + dt_s * p
        if k % 5 == 0:
            clock.t = t0 + k * dt_s
            noisy = p + rng.normal(0.0, 0.1, p.shape)
            alerts += feed(mon, paper_link, clock, zip(ids, q, noisy, strict=True), seq=k)
    assert [x for x in alerts if x.kind == "malfunction"] == []


def _lossy_feed(link, clock, ids, track, rng, *, loss=0.2, max_delay_s=0.1, period_s=0.1):  # type: ignore[no-untyped-def]
    """A monitor fed as over a bad link: each state (stamped with its own time) is lost
    with probability ``loss`` or arrives up to ``max_delay_s`` late; ticks every 0.1 s."""
    mon = authorised(link, clock, ids)
    t0 = clock.t
    inbox: list[tuple[float, int, str, object]] = []
    alerts = []
    for k, (t_s, q, p) in enumerate(track):
        for i, vid in enumerate(ids):
            if rng.random() >= loss:
                inbox.append((t_s + rng.uniform(0.0, max_delay_s), k, vid, (q[i], p[i], t_s)))
        now = t_s
        inbox.sort(key=lambda x: x[0])
        while inbox and inbox[0][0] <= now:
            _, seq, vid, (qi, pi, ti) = inbox.pop(0)
            mon.ingest(state_of(link, vid, qi, pi, t0 + ti, seq), t0 + now)
        clock.t = t0 + now
        alerts += mon.tick(clock.t)
    return [a for a in alerts if a.kind == "malfunction"]


def _pairs_following_the_law(link, rng, seconds, *, tau_s=1.0, faulty=None):  # type: ignore[no-untyped-def]
    """Pairs of vehicles 7-9 m apart (inside r*: they push each other), the law followed
    through a first-order lag; the ``faulty`` one holds its velocity. (t, q, p) every 0.1 s."""
    from protocols.control.apf import acceleration

    n, dt_s = 6, 0.02
    lead = np.repeat(60.0 * np.arange(n // 2) + 60.0, 2)
    q = np.column_stack([lead + np.tile([0.0, 4.0], n // 2), np.tile([-3.5, 3.5], n // 2)
                         + rng.uniform(-1, 1, n), rng.uniform(-2, 2, n)])  # fmt: skip
    p = link.v_hat_mps + rng.uniform(-1.5, 1.5, (n, 3)) * [1, 0.5, 0.2]
    a = np.zeros((n, 3))
    out = []
    for k in range(int(seconds / dt_s)):
        a += (acceleration(q, p, link) - a) * dt_s / tau_s
        if faulty is not None:
            a[faulty] = 0.0
        p = p + dt_s * a
        q = q + dt_s * p
        if k % 5 == 0:
            out.append((k * dt_s, q.copy(), p.copy()))
    return [f"v{i}" for i in range(n)], out


def test_lost_and_late_states_of_compliant_aircraft_raise_no_malfunction(paper_link, clock):
    """Issue 18 item 6: with 20 % of the states lost and the rest up to 100 ms late, the
    neighbours' last states are of other times than the vehicle's own; judged as if they
    were simultaneous, the pair forces come out wrong by metres of relative position and a
    compliant vehicle was flagged (4 false alerts in a 30-minute lossy demo)."""
    for seed in range(2):
        rng = np.random.default_rng(seed)
        ids, track = _pairs_following_the_law(paper_link, rng, 25.0)
        assert _lossy_feed(paper_link, clock, ids, track, rng) == [], seed


def test_a_malfunction_is_still_seen_through_lost_and_late_states(paper_link, clock):
    rng = np.random.default_rng(5)
    ids, track = _pairs_following_the_law(paper_link, rng, 25.0, faulty=2)
    bad = _lossy_feed(paper_link, clock, ids, track, rng)
    assert {a.vehicle for a in bad} == {"v2"}


def test_back_in_its_link_after_a_silence_is_not_rogue(paper_link, clock) -> None:
    """An executor that died (its host killed) goes stale; a new one on the same aircraft,
    still inside the link it was admitted to, is not a rogue entry (issue 18 item 4)."""
    mon = authorised(paper_link, clock, ["a"])
    assert kinds(feed(mon, paper_link, clock, [("a", [50.0, 0, 0], [10.0, 0, 0])])) == []
    clock.t += 30.0  # past the grant's late-entry tolerance; no state meanwhile
    assert kinds(mon.tick(clock.t)) == [("stale", "a")]
    back = feed(mon, paper_link, clock, [("a", [350.0, 0, 0], [10.0, 0, 0])], seq=1)
    assert kinds(back) == []
    other = Monitor({paper_link.link_id: paper_link})  # never authorised: still a rogue
    assert kinds(feed(other, paper_link, clock, [("b", [50.0, 0, 0], [10.0, 0, 0])])) == [
        ("rogue", "b")
    ]


def _replay(paper_link, name: str) -> list:  # type: ignore[no-untyped-def]
    """Feed the monitor a recorded lossy trace (the states the demo's ground received, with
    their arrival times: ``skylane demo --loss 0.2 --jitter-ms 50 --seed 1``, the first
    four aircraft's first 32 s); tick every 0.1 s of ground time."""
    import gzip
    import json

    from ground_testkit import ROOT

    from protocols.wire.state import decode

    path = ROOT / "tests" / "data" / f"lossy-states-{name}.jsonl.gz"
    with gzip.open(path, "rt") as f:
        rows = [json.loads(line) for line in f]
    mon = Monitor({paper_link.link_id: paper_link})
    alerts = []
    tick = rows[0]["rx_unix_s"]
    for row in rows:
        while row["rx_unix_s"] >= tick:
            alerts += mon.tick(tick)
            tick += 0.1
        state = decode(json.dumps(row["state"]).encode())
        mon.authorise(state.vehicle, paper_link.link_id, 0.0)
        mon.ingest(state, row["rx_unix_s"])
    return [a for a in alerts if a.kind == "malfunction"]


def test_a_recorded_lossy_trace_of_compliant_aircraft_raises_no_malfunction(paper_link):
    """20 % of the states lost, the rest up to 50 ms late (and the executors' own telemetry
    as lossy): nothing is flagged once the aircraft do fly the law."""
    assert _replay(paper_link, "after-fix") == []


def test_the_recorded_trace_before_the_executor_fix_is_a_true_malfunction(paper_link):
    """The same run before the fix of the fixed-wing speed reference (onboard/executor.py:
    a step on a stalled clock reset it): uav001 entered at 6.2 m/s and was held there while
    the law asked for 10 m/s. The monitor's alert was right: the aircraft did not follow."""
    bad = _replay(paper_link, "before-fix")
    assert {a.vehicle for a in bad} == {"uav001"}
