"""ground.monitor.tracks.TrackBank gives MotionTrack's verdicts (ground/malfunction.py), sample
by sample, for many vehicles at once: gaps, samples out of order, link changes, saturated
windows and residuals that cross the limit and the release threshold (the hysteresis)."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from ground.malfunction import MalfunctionCriterion, MotionTrack
from ground.monitor.tracks import TrackBank


def test_the_bank_judges_as_one_track_per_vehicle() -> None:
    rng = np.random.default_rng(4)
    crit = MalfunctionCriterion(max_gap_s=2.0)
    n, steps = 40, 160
    bank = TrackBank(crit, rows=8, samples=4)  # its ring grows on the way
    bank.ensure_rows(n)
    tracks: dict[int, MotionTrack] = {}
    t = np.zeros(n)
    p = rng.normal(0.0, 1.0, (n, 3))
    link = np.zeros(n, dtype=np.intp)
    # how far each vehicle strays from the law: swept through the limit and back
    stray = rng.uniform(0.0, 0.8, n)
    judged = sustained = held = 0
    for k in range(steps):
        rows = np.flatnonzero(rng.random(n) < 0.8)  # some vehicles send nothing this tick
        # mostly 10 Hz; some faster, some lost, a few out of order, now and then a gap
        dt = rng.choice([0.1, 0.05, 0.3, -0.05, 2.5], p=[0.86, 0.05, 0.05, 0.03, 0.01], size=n)
        t_new = t + dt
        link = np.where(rng.random(n) < 0.01, 1 - link, link)  # a few change link
        u = rng.normal(0.0, 0.5, (n, 3))
        u[rng.random(n) < 0.002] *= 10.0  # a saturated window now and then
        phase = 0.5 + 0.5 * np.sin(0.08 * k + np.arange(n))
        p_new = p + dt[:, None] * (u + stray[:, None] * phase[:, None] * [1.0, 0.0, 0.0])
        got = bank.add(rows, link[rows], t_new[rows], p_new[rows], u[rows])
        for slot, i in enumerate(rows):
            tr = tracks.get(i)
            if tr is None or not tr.continues(str(link[i]), float(t_new[i])):
                tr = tracks[i] = MotionTrack(str(link[i]), crit)
            before = tr._alerting
            want = tr.add(float(t_new[i]), p_new[i], u[i])
            assert bool(got.judged[slot]) == (want is not None), (k, i)
            if want is None:
                continue
            judged += 1
            sustained += want.sustained
            # alerting, and between the release threshold and the limit: stays alerting
            held += (
                before and crit.release * want.limit_mps2 < want.residual_mps2 <= want.limit_mps2
            )
            assert bool(got.sustained[slot]) == want.sustained, (k, i)
            assert_allclose(
                [got.residual_mps2[slot], got.limit_mps2[slot], got.span_s[slot],
                 got.dv_mps[slot], got.explained_mps[slot]],
                [want.residual_mps2, want.limit_mps2, want.span_s, want.dv_mps,
                 want.explained_mps],
                rtol=1e-9, atol=1e-12,
            )  # fmt: skip
        taken = np.zeros(n, dtype=bool)
        taken[rows] = True
        forward = taken & (dt > 0)
        t = np.where(forward, t_new, t)
        p = np.where(forward[:, None], p_new, p)
    assert judged > 1000 and sustained > 50 and held > 5  # every branch was exercised
