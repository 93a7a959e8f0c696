"""protocols.wire.state: the skylane.state/1 encoding round-trips and refuses malformed input."""

from __future__ import annotations

import contextlib
import json
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocols.errors import ProtocolRejected
from protocols.wire.state import SCHEMA, VehicleState, decode

STATE = VehicleState(
    vehicle="uav1",
    network="purdue-demo",
    link="L1",
    state="FOLLOWING",
    mode="GUIDED",
    t_unix_s=1765600000.25,
    lat_deg=40.4237,
    lon_deg=-86.9212,
    alt_m=230.0,
    vel_ned_mps=(0.0, 10.0, -0.5),
    q_link_m=(120.5, -3.2, 0.4),
    p_link_mps=(10.0, 0.0, 0.5),
    seq=1200,
)


def test_round_trip_is_exact_and_compact() -> None:
    data = STATE.encode()
    assert decode(data) == STATE
    assert b" " not in data and b"\n" not in data
    assert json.loads(data)["schema"] == SCHEMA


def test_without_link_the_link_frame_fields_are_absent() -> None:
    s = replace(STATE, link="", state="WAITING", q_link_m=None, p_link_mps=None)
    doc = json.loads(s.encode())
    assert "q_link_m" not in doc and "p_link_mps" not in doc
    assert decode(s.encode()) == s


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(
    lat=st.floats(-90, 90),
    lon=st.floats(-180, 180),
    alt=finite,
    vel=st.tuples(finite, finite, finite),
    seq=st.integers(0, 2**63 - 1),
)
def test_round_trip_property(lat: float, lon: float, alt: float, vel, seq: int) -> None:  # type: ignore[no-untyped-def]
    s = replace(STATE, lat_deg=lat, lon_deg=lon, alt_m=alt, vel_ned_mps=vel, seq=seq)
    assert decode(s.encode()) == s


def _mutated(**changes: object) -> bytes:
    doc = json.loads(STATE.encode())
    for k, v in changes.items():
        if v is KeyError:
            del doc[k]
        else:
            doc[k] = v
    return json.dumps(doc).encode()


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (b"", "JSON"),
        (b"\xff\xfe", "UTF-8"),
        (b"[1,2,3]", "object"),
        (b'{"schema": "skylane.state/1", "lat_deg": NaN}', "finite"),
        (b"x" * 5000, "bytes"),
        (_mutated(schema="skylane.state/2"), "schema"),
        (_mutated(seq=KeyError), "missing"),
        (_mutated(colour="red"), "unknown"),
        (_mutated(lat_deg=91.0), "lat_deg"),
        (_mutated(lon_deg="east"), "lon_deg"),
        (_mutated(vel_ned_mps=[1, 2]), "vel_ned_mps"),
        (_mutated(q_link_m=[1, None, 2]), "q_link_m[1]"),
        (_mutated(q_link_m=KeyError), "q_link_m"),
        (_mutated(state="FLYING"), "state"),
        (_mutated(vehicle="a/b"), "vehicle"),
        (_mutated(seq=-1), "seq"),
        (_mutated(seq=True), "seq"),
        (_mutated(t_unix_s=1e400), "finite"),
    ],
)
def test_malformed_input_is_rejected_with_a_reason(data: bytes, needle: str) -> None:
    with pytest.raises(ProtocolRejected) as info:
        decode(data)
    assert needle in str(info.value)


@given(st.binary(max_size=300))
def test_garbage_raises_only_protocol_rejected(data: bytes) -> None:
    with contextlib.suppress(ProtocolRejected):
        decode(data)


@given(
    st.recursive(
        st.none() | st.booleans() | st.floats() | st.text(),
        lambda c: st.lists(c) | st.dictionaries(st.text(), c),
    )
)
def test_any_json_raises_only_protocol_rejected(value: object) -> None:
    doc = {"schema": SCHEMA, "vehicle": value, "lat_deg": value, "vel_ned_mps": value}
    with contextlib.suppress(ProtocolRejected):
        decode(json.dumps(doc))
