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


def test_neighbourhood_and_shard_keys() -> None:
    # issue 16: states keyed by where the vehicle is (protocols/wire/cells.py), shards' tokens
    assert (
        topics.cell_state_key("n", "5_-7", "80_-112", "uav1") == "skylane/n/state/5_-7/80_-112/uav1"
    )
    assert topics.cell_states_selector("n", "5_-7", "80_-112") == "skylane/n/state/5_-7/80_-112/*"
    assert topics.tile_states_selector("n", "5_-7") == "skylane/n/state/5_-7/*/*"
    assert topics.cell_states_all_selector("n") == "skylane/n/state/*/*/*"
    assert topics.ground_link_key("n", "L1") == "skylane/n/ground/link/L1"
    assert topics.ground_links_selector("n") == "skylane/n/ground/link/*"
    assert topics.ground_stats_key("n", "east") == "skylane/n/ground/stats/east"
    assert topics.GROUND_ALIVE.key("n") == "skylane/n/ground/alive"  # kept for one release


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
