"""The ArduPlane course target lies turn_rate / 0.30 ahead: the law's turn is realised.

The real ArduPlane turns toward a GUIDED_CHANGE_HEADING course at about 0.30/s x the course
error (docs/real-autopilots.md; the SITL's fitted ARDUPLANE_RESPONSE). A target one second
ahead under the law's turn rate realised about 30 % of the lateral acceleration the law asked
for: in a 30-minute lossy demo a fixed-wing engaged 33 deg off the link's axis crossed the
tube and came within 2 m of the far wall, and the monitor called it a malfunction (its
velocity changed by 0.8 m/s over 2.8 s where the law gave 2.4 m/s, issue 18).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_closed_loop import fly

from onboard.config import ARDUPLANE_COURSE_LEAD_S
from protocols import parse_link
from sitl.core import ARDUPLANE_RESPONSE
from sitl.models import FixedWingParams

FITTED = FixedWingParams(**ARDUPLANE_RESPONSE)  # type: ignore[arg-type]
START_S, SPAN_S = 1.0, 4.5  # after the bank lag, while the wall pushes (y > 20 m)


def _lateral_share(link, course_lead_s: float | None) -> float:  # type: ignore[no-untyped-def]
    """Realised lateral velocity change over the law's (the wall's push back from y = 32 m)."""
    run = fly(link, (50.0, 32.0, 0.0), 10.0, START_S + SPAN_S, fw=FITTED,
              course_lead_s=course_lead_s)  # fmt: skip
    i0, i1 = int(START_S / 0.1), int((START_S + SPAN_S) / 0.1) - 1
    asked = float(np.sum(run["u"][i0:i1, 1]) * 0.1)
    realised = float(run["p"][i1, 1] - run["p"][i0, 1])
    assert asked < -1.0  # the wall asks for a real push toward the axis
    return realised / asked


@pytest.mark.timeout(60)
def test_the_fitted_arduplane_realises_the_laws_turn(make_doc) -> None:  # type: ignore[no-untyped-def]
    link = parse_link(make_doc())
    assert _lateral_share(link, ARDUPLANE_COURSE_LEAD_S) >= 0.85


@pytest.mark.timeout(60)
def test_a_course_one_second_ahead_realises_a_fraction(make_doc) -> None:  # type: ignore[no-untyped-def]
    """The cause, kept so that the test above can fail."""
    link = parse_link(make_doc())
    assert _lateral_share(link, None) <= 0.5
