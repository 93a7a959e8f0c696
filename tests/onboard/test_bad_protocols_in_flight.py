"""Every document of tests/data/bad-protocols/ offered to a FLYING executor (issue 6 check).

One emulated ArduCopter flies the paper's link under the corpus's signed base document (L1
v5, signed by the TEST-ONLY trusted key, the executor trusting tests/data/keys/trust). Each
bad file's bytes then arrive the way a Zenoh sample does (``offer_from_bytes``, then the
executor's step): every one must be refused with its specific reason (the substring
``expected.json`` names), raise a protocol alert, and leave the vehicle flying v5 in
FOLLOWING. The lockstep harness runs on the SITL's clock, started so that the bad documents
arrive at the corpus's reference time (within a few seconds): their validity windows apply.
"""

from __future__ import annotations

import json
from dataclasses import replace

import lockstep_kit
import numpy as np
import pytest
from lockstep_kit import Lockstep

from onboard.protocol_cache import offer_from_bytes
from onboard.state import Phase
from protocols.control.potentials import wall_distances_m
from protocols.wire.keys import TrustStore
from protocols.wire.signing import envelope_verifier
from tests.kit.bad_protocols import BAD, CASES, DATA, DEFAULTS, good_envelope

# A case checked at another receiver clock than the corpus's reference time cannot be replayed
# in this flight (whose clock is the reference time): the verifier test covers it.
IN_FLIGHT = sorted(k for k, v in CASES.items() if "now_unix_s" not in v)
KEY = "skylane/purdue-demo/link/L1/protocol"
# The flown document itself, again: a Zenoh get reply and a put both deliver it, so a flying
# executor takes it as a no-op (no alert), which still keeps v5. The verifier refuses it as a
# replay (tests/protocols/test_bad_protocols.py).
SAME_AS_FLOWN = {"replay-equal-version.json"}
WARM_UP_S = 15.0


@pytest.fixture(scope="module")
def flying(request: pytest.FixtureRequest) -> Lockstep:
    mp = pytest.MonkeyPatch()
    request.addfinalizer(mp.undo)
    # the documents are offered right after the warm-up, at about the corpus's reference time
    mp.setattr(lockstep_kit, "T0", DEFAULTS["now_unix_s"] - WARM_UP_S)
    good = good_envelope()
    payload = json.loads(good)["payload"]
    world = Lockstep([payload], "arducopter", [((50.0, 5.0, 3.0), 9.0)], ("L1",))
    verify = envelope_verifier(TrustStore(DATA / DEFAULTS["trust"]))
    runner = world.runners[0]
    runner.config = replace(runner.config, verify=verify)
    runner.pending_offers = [offer_from_bytes(world.now(), KEY, good)]
    world.run(WARM_UP_S, record=False)
    assert runner.state.phase == Phase.FOLLOWING, runner.state.failsafe_reason
    assert runner.state.cache.version("L1") == 5
    return world


def test_the_signed_base_document_is_flown(flying: Lockstep) -> None:
    # the positive control: the same path accepts the corpus's good document
    runner = flying.runners[0]
    assert runner.state.link_id == "L1" and runner.state.cache.version("L1") == 5


@pytest.mark.timeout(120)
def test_a_flying_executor_refuses_every_bad_document_and_keeps_v5(flying: Lockstep) -> None:
    runner = flying.runners[0]
    link = flying.links["L1"]
    missed = []
    # all offers arrive within ~4 s of the reference time (the skew case needs < 8 s)
    assert abs(flying.now() - DEFAULTS["now_unix_s"]) < 5.0
    for name in IN_FLIGHT:
        case = CASES[name]
        runner.pending_offers = [offer_from_bytes(flying.now(), KEY, (BAD / name).read_bytes())]
        flying.run(lockstep_kit.STEP_S, record=False)  # one step: the offer is in it
        alerts = [a for a in runner.last_out.alerts if a.kind == "protocol"]
        if name in SAME_AS_FLOWN:
            if alerts:
                missed.append(f"{name}: the flown document again raised {alerts}")
        elif not alerts or case["reason"] not in alerts[0].reason:
            missed.append(f"{name}: {[a.reason for a in alerts]}")
        assert runner.state.cache.version("L1") == 5, name
        assert runner.state.phase == Phase.FOLLOWING, (name, runner.state.failsafe_reason)
    assert not missed, "\n".join(missed)
    # still flying the same link safely afterwards
    rows = flying.run(5.0)
    q, _ = flying.in_link(rows, link)
    assert wall_distances_m(q[:, 0], link).min() >= link.d_b_min_m
    assert np.isfinite(q).all()
    assert len(IN_FLIGHT) >= 30
