"""Admission (issue 5 item 2): M per T, Prop. 3 denials, delays from the live H."""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from ground.admission import Admission, EntryRequest, parse_request
from protocols import ProtocolRejected
from protocols.control.entry import group_kappa_gamma, m_max
from protocols.control.safety import safety_constants

LAMBDA_S = 5.0  # a given λ: the decisions are checked against it, whatever its value


def adm(link, clock, **kw):  # type: ignore[no-untyped-def]
    c_star = safety_constants(link).c_star
    return Admission(link, c_star=c_star, lambda_s=LAMBDA_S, clock=clock, **kw)


def req(link, vehicle, y_m=0.0, speed_mps=None):  # type: ignore[no-untyped-def]
    v = link.v_hat_mps if speed_mps is None else np.array([speed_mps, 0.0, 0.0])
    return EntryRequest((vehicle,), np.array([[0.0, y_m, 0.0]]), np.array([v]))


def test_at_most_m_per_t_and_later_requests_are_delayed(paper_link, clock) -> None:
    a = adm(paper_link, clock)
    m, period = paper_link.entries_per_period, paper_link.entry_period_s
    n = 3 * m + 1
    # entry points 20 m apart across the tube: no pair potential, no boundary potential
    decisions = [a.request(req(paper_link, f"u{i}", -10.0 + 20.0 * (i % m)), 0.0) for i in range(n)]
    assert all(d.granted for d in decisions)
    slots = np.array([d.slot_unix_s for d in decisions])
    assert_allclose(slots, clock.t + (np.arange(n) // m) * period)
    for s in slots:
        assert np.sum((slots >= s) & (slots < s + period)) <= m
    assert all("delayed" in d.reason for d in decisions[m:])
    assert "delayed" not in decisions[0].reason


def test_window_is_respected_across_time(paper_link, clock) -> None:
    a = adm(paper_link, clock)
    period = paper_link.entry_period_s
    first = a.request(req(paper_link, "a", -10.0), 0.0)
    clock.t += 0.25 * period  # a request a little later cannot start a new event yet
    late = a.request(req(paper_link, "b", 10.0), 0.0)
    assert late.granted and late.slot_unix_s == pytest.approx(first.slot_unix_s + period)


def test_prop3_denies_a_vehicle_entering_far_from_v_hat(paper_link, clock) -> None:
    a = adm(paper_link, clock)
    fast = req(paper_link, "fast", speed_mps=paper_link.speed_hat_mps + 5.0)
    d = a.request(fast, 0.0)
    kappa, gamma = group_kappa_gamma(fast.q_m, fast.p_mps, paper_link)
    c_star = safety_constants(paper_link).c_star
    assert kappa > c_star * (1 - LAMBDA_S / paper_link.entry_period_s)  # the premise
    assert not d.granted
    assert "Prop. 3" in d.reason
    assert_allclose(d.entry_energy, kappa + 0.0 * gamma)
    assert a.slots() == []


def test_prop3_denies_a_group_too_close_together(paper_link, clock) -> None:
    a = adm(paper_link, clock)
    group = EntryRequest(
        ("a", "b"),
        np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0]]),
        np.tile(paper_link.v_hat_mps, (2, 1)),
    )
    kappa, gamma = group_kappa_gamma(group.q_m, group.p_mps, paper_link)
    d = a.request(group, 0.0)
    assert not d.granted and "Prop. 3" in d.reason
    assert_allclose(d.entry_energy, 2 * kappa + 2 * gamma)
    c_star = safety_constants(paper_link).c_star
    assert m_max(kappa, gamma, c_star, LAMBDA_S, paper_link.entry_period_s) < 2


def test_two_close_singles_go_to_different_events(paper_link, clock) -> None:
    a = adm(paper_link, clock)
    d1 = a.request(req(paper_link, "a", 0.0), 0.0)
    d2 = a.request(req(paper_link, "b", 2.0), 0.0)  # would not pass Prop. 3 together
    assert d1.granted and d2.granted
    assert d2.slot_unix_s == pytest.approx(d1.slot_unix_s + paper_link.entry_period_s)


def test_high_live_h_delays_until_prop1_allows(paper_link, clock) -> None:
    a = adm(paper_link, clock)
    c_star = safety_constants(paper_link).c_star
    r = req(paper_link, "a", 0.0, speed_mps=paper_link.speed_hat_mps + 1.0)
    kappa, _ = group_kappa_gamma(r.q_m, r.p_mps, paper_link)
    h_live = 1.5 * c_star
    d = a.request(r, h_live)
    assert d.granted
    # H(t) <= λ H(now) / (t - now): the first t with that + κ <= c*
    assert_allclose(d.slot_unix_s, clock.t + LAMBDA_S * h_live / (c_star - kappa))
    assert "predicted H" in d.reason


def test_no_slot_within_the_horizon_is_a_denial(paper_link, clock) -> None:
    a = adm(paper_link, clock, max_delay_s=paper_link.entry_period_s)
    c_star = safety_constants(paper_link).c_star
    d = a.request(req(paper_link, "a"), 100.0 * c_star)
    assert not d.granted and "ask again later" in d.reason


def test_a_retried_request_gets_the_same_slot(paper_link, clock) -> None:
    a = adm(paper_link, clock)
    d1 = a.request(req(paper_link, "a"), 0.0)
    clock.t += 1.0
    assert a.request(req(paper_link, "a"), 0.0) == d1
    assert len(a.slots()) == 1


def test_reply_document_has_the_contract_keys(paper_link, clock) -> None:
    d = adm(paper_link, clock).request(req(paper_link, "a"), 0.0)
    doc = json.loads(d.to_json())
    assert doc["granted"] is True and doc["slot_unix_s"] == d.slot_unix_s
    assert isinstance(doc["reason"], str) and doc["reason"]


def test_parse_request_uses_known_state_and_names_problems(paper_link) -> None:
    q, p = np.array([-5.0, 1.0, 0.0]), np.array([9.0, 0.0, 0.0])
    r = parse_request(b'{"vehicle": "a"}', paper_link, lambda v: (q, p) if v == "a" else None)
    assert r.vehicles == ("a",)
    assert_allclose(r.q_m, [q])
    with pytest.raises(ProtocolRejected) as err:
        parse_request(b'{"vehicle": "a", "group": ["b"]}', paper_link, lambda v: None)
    assert len(err.value.problems) == 2
    with pytest.raises(ProtocolRejected):
        parse_request(
            b'{"vehicle": "a", "q_m": [[0, 0]], "p_mps": [[1, 0, 0]]}', paper_link, lambda v: None
        )
    with pytest.raises(ProtocolRejected):
        parse_request(b"not json", paper_link, lambda v: None)


def test_station_answers_unknown_links_and_bad_requests(demo_network) -> None:
    from ground.station import GroundStation

    st = GroundStation(
        demo_network, clock=lambda: 1e9, lambda_for=lambda _: 2.0, c_star_for=lambda _: 8.0
    )
    unknown = json.loads(st.on_admission("NOPE", b'{"vehicle": "a"}'))
    assert unknown["granted"] is False and "unknown link" in unknown["reason"]
    bad = json.loads(st.on_admission("F1", b'{"vehicle": "a"}'))  # no state known for it
    assert bad["granted"] is False and "no state known" in bad["reason"]
    good = json.loads(
        st.on_admission(
            "F1",
            json.dumps(
                {
                    "vehicle": "a",
                    "q_m": [[0, 0, 0]],
                    "p_mps": [demo_network.links["F1"].v_hat_mps.tolist()],
                }
            ).encode(),
        )
    )
    assert good["granted"] is True and good["slot_unix_s"] == 1e9
