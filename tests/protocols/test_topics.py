"""protocols.wire.topics: one spelling of every Zenoh key, and Zenoh's errors on one line."""

from __future__ import annotations

from protocols.wire import topics
from protocols.wire.zenoh_config import zenoh_reason


def test_keys_follow_design_md_section_4() -> None:
    assert topics.protocol_key("n", "L1") == "skylane/n/link/L1/protocol"
    assert topics.route_key("n", "uav1") == "skylane/n/route/uav1"
    assert topics.state_key("n", "uav1") == "skylane/n/vehicle/uav1/state"
    assert topics.states_selector("n") == "skylane/n/vehicle/*/state"
    assert topics.admission_key("n", "L1") == "skylane/n/admission/L1"
    assert topics.alert_key("n", "separation", "uav1") == "skylane/n/alert/separation/uav1"
    assert topics.alive_key("n", "uav1") == "skylane/n/alive/uav1"


def test_zenoh_reason_drops_rust_locations_and_keeps_the_message() -> None:
    rust = (
        "Unable to connect to any of [Single(tcp/127.0.0.1:49031)]!  at "
        "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/"
        "orchestrator.rs:447."
    )
    assert zenoh_reason(rust) == "Unable to connect to any of [Single(tcp/127.0.0.1:49031)]!"
    quoted = 'Error { msg: "unknown key \\"modes\\"", line: 3, column: 4 }'
    assert zenoh_reason(quoted) == 'unknown key "modes" (line 3, column 4)'
    pest = " --> 2:1\n  |\n2 | x\n  | ^---\n  |\n  = expected identifier or string"
    assert zenoh_reason(pest) == "line 2, column 1: expected identifier or string"
