"""The seeded fault model: statistics within binomial bounds, determinism, delivery times,
reordering, validation."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from protocols.wire.faults import FaultConfig, FaultConfigError, FaultModel, total

N = 20_000
PERIOD_S = 0.02


def _run(
    cfg: FaultConfig, n: int = N, stream: tuple[int, ...] = ()
) -> tuple[FaultModel[int], list[tuple[float, int]]]:
    model: FaultModel[int] = FaultModel(cfg, stream)
    out: list[tuple[float, int]] = []
    for k in range(n):
        out += model.admit(k * PERIOD_S, k)
    out += model.release(math.inf)
    return model, out


def _within_binomial(count: int, n: int, p: float, sigmas: float = 5.0) -> bool:
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1 - p))


@pytest.mark.parametrize("loss", [0.05, 0.2, 0.5])
def test_loss_fraction_within_binomial_bounds(loss: float) -> None:
    model, out = _run(FaultConfig(loss=loss, seed=3))
    c = model.counters
    assert c.admitted == N
    assert _within_binomial(c.dropped, N, loss)
    assert len(out) == N - c.dropped == c.delivered
    assert len({k for _, k in out}) == len(out)  # nothing duplicated


def test_duplicates_within_bounds_and_delivered_twice() -> None:
    model, out = _run(FaultConfig(duplicate=0.1, jitter_ms=10.0, seed=5))
    c = model.counters
    assert _within_binomial(c.duplicated, N, 0.1)
    ids, counts = np.unique([k for _, k in out], return_counts=True)
    assert len(ids) == N
    assert int(np.sum(counts == 2)) == c.duplicated
    assert counts.max() == 2


def test_delay_and_jitter_bounds_and_mean() -> None:
    delay_ms, jitter_ms = 30.0, 50.0
    model: FaultModel[int] = FaultModel(FaultConfig(delay_ms=delay_ms, jitter_ms=jitter_ms))
    delays = []
    for k in range(N):
        t = k * PERIOD_S
        for at, _ in model.admit(t, k):
            delays.append(at - t)
    d = np.array(delays)
    assert d.min() >= delay_ms * 1e-3 - 1e-12
    assert d.max() <= (delay_ms + jitter_ms) * 1e-3 + 1e-12
    # uniform extra delay: mean J/2, standard deviation J/sqrt(12), mean's error sd/sqrt(N)
    sd = jitter_ms * 1e-3 / math.sqrt(12)
    assert abs(d.mean() - (delay_ms + jitter_ms / 2) * 1e-3) < 5 * sd / math.sqrt(N)
    np.testing.assert_allclose(model.counters.delay_sum_s / model.counters.delivered, d.mean())


def test_jitter_reorders_only_packets_closer_than_the_jitter() -> None:
    # 20 ms apart under 50 ms of jitter: often swapped; 60 ms apart: never
    for period_s, swapped in ((0.02, True), (0.06, False)):
        model: FaultModel[int] = FaultModel(FaultConfig(jitter_ms=50.0, seed=1))
        out = []
        for k in range(2000):
            out += model.admit(k * period_s, k)
        order = [k for _, k in sorted(out)]
        inversions = sum(1 for a, b in itertools.pairwise(order) if b < a)
        assert (inversions > 0) is swapped


def test_reorder_holds_a_packet_past_the_next() -> None:
    model, out = _run(FaultConfig(reorder=0.1, seed=9))
    c = model.counters
    assert _within_binomial(c.reordered, N, 0.1)
    order = [k for _, k in sorted(out, key=lambda d: d[0])]
    assert sorted(order) == list(range(N))  # every packet delivered once
    late = [b for a, b in itertools.pairwise(order) if b < a]
    # every held packet comes right after (at least) its successor
    assert len(late) >= 0.9 * c.reordered
    # a held packet with no successor comes out after hold_max_ms at the latest
    m: FaultModel[str] = FaultModel(FaultConfig(reorder=1.0, hold_max_ms=100.0))
    assert m.admit(1.0, "a") == []
    assert m.holding
    assert m.release(1.05) == []
    ((at, packet),) = m.release(1.1)
    assert packet == "a" and at == pytest.approx(1.1)
    assert not m.holding


def test_delivery_never_before_arrival() -> None:
    cfg = FaultConfig(loss=0.1, delay_ms=5, jitter_ms=40, duplicate=0.2, reorder=0.2, seed=2)
    model: FaultModel[tuple[int, float]] = FaultModel(cfg)
    for k in range(5000):
        t = k * PERIOD_S
        for at, (j, t_in) in model.admit(t, (k, t)):
            assert at >= t_in
            assert at >= t or j < k  # only an earlier, held packet may be released now
    for at, (_, t_in) in model.release(math.inf):
        assert at >= t_in


def test_deterministic_for_a_seed_and_independent_streams() -> None:
    cfg = FaultConfig(loss=0.2, jitter_ms=50, duplicate=0.05, reorder=0.05, seed=11)
    _, a = _run(cfg, 3000)
    _, b = _run(cfg, 3000)
    assert a == b
    _, c = _run(cfg, 3000, stream=(1, 0))
    _, d = _run(FaultConfig(loss=0.2, jitter_ms=50, duplicate=0.05, reorder=0.05, seed=12), 3000)
    assert a != c and a != d


def test_perfect_link_changes_nothing() -> None:
    cfg = FaultConfig()
    assert not cfg.active
    assert cfg.describe() == "none"
    _model, out = _run(cfg, 100)
    assert out == [(k * PERIOD_S, k) for k in range(100)]


def test_counters_document_and_total() -> None:
    m1, _ = _run(FaultConfig(loss=0.2, seed=1), 1000)
    m2, _ = _run(FaultConfig(loss=0.2, seed=2), 1000)
    t = total([m1.counters, m2.counters])
    assert t.admitted == 2000
    assert t.dropped == m1.counters.dropped + m2.counters.dropped
    doc = t.to_document()
    assert doc["loss_fraction"] == pytest.approx(t.dropped / 2000, abs=1e-5)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"loss": 1.5}, "loss must be a probability"),
        ({"loss": -0.1}, "loss must be a probability"),
        ({"duplicate": float("nan")}, "duplicate must be a probability"),
        ({"reorder": 2}, "reorder must be a probability"),
        ({"jitter_ms": -1.0}, "jitter_ms must be a finite number >= 0"),
        ({"delay_ms": float("inf")}, "delay_ms must be a finite number >= 0"),
        ({"hold_max_ms": 0.0}, "hold_max_ms must be > 0"),
        ({"seed": -1}, "seed must be an integer >= 0"),
    ],
)
def test_validation_errors_are_clear(kwargs: dict[str, float], words: str) -> None:
    with pytest.raises(FaultConfigError, match=words):
        FaultConfig(**kwargs)  # type: ignore[arg-type]


def test_validation_lists_every_problem() -> None:
    with pytest.raises(FaultConfigError) as err:
        FaultConfig(loss=2.0, jitter_ms=-5.0)
    assert "loss" in str(err.value) and "jitter_ms" in str(err.value)
