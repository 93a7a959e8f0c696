"""Validation of link and network documents: every rule has a bad file that names its field."""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

import protocols
from protocols import Link, ProtocolRejected, link_to_document, parse_link

ROOT = Path(__file__).resolve().parents[2]
BAD = ROOT / "tests" / "data" / "bad-links"
EXAMPLES = ROOT / "examples"

# file -> (field named, distinctive part of the reason); network-*.json go to load_network.
CASES: dict[str, tuple[str, str]] = {
    # the file as a whole
    "bad-json-truncated.json": ("", "line 18 column 2"),
    "not-utf8.json": ("", "not UTF-8"),
    "duplicate-key.json": ("", "'eps' appears twice"),
    "not-an-object.json": ("", "expected a JSON object"),
    # structure
    "missing-field-K.json": ("K_per_s", "missing"),
    "unknown-field.json": ("speed_mps", "unknown field"),
    "number-as-string.json": ("v_max_mps", "must be a number, got a string"),
    "bool-as-number.json": ("eps", "must be a number, got a boolean"),
    "nan-value.json": ("d_hat_m", "finite number, got NaN"),
    "infinity-value.json": ("v_max_mps", "finite number, got Infinity"),
    "version-negative.json": ("version", "must be >= 0"),
    "version-not-integer.json": ("version", "must be an integer"),
    "origin-lat-out-of-range.json": ("origin.lat_deg", "must be <= 90"),
    "origin-lon-out-of-range.json": ("origin.lon_deg", "must be >= -180"),
    "origin-alt-out-of-range.json": ("origin.alt_m", "must be <= 100000"),
    "axes-unknown.json": ("axes", 'must be "ENU" or {"yaw_deg"'),
    "axes-yaw-not-number.json": ("axes.yaw_deg", "must be a number"),
    "schema-unknown.json": ("schema", "expected skylane.link/1, got 'skylane.link/2'"),
    "bad-link-name.json": ("link", "not a valid name"),
    "walls-row-not-3.json": ("walls.A[1]", "must have 3 entries"),
    "walls-b-length-mismatch.json": ("walls.b_m", "has 3 entries but walls.A has 4 rows"),
    "walls-zero-row.json": ("walls.A[2]", "zero vector"),
    "entrance-no-rows.json": ("entrance.A", "at least one row"),
    "v-hat-two-components.json": ("v_hat_mps", "must have 3 entries"),
    "entries-per-period-not-integer.json": ("entries_per_period", "must be an integer"),
    "v-min-negative.json": ("v_min_mps", "must be >= 0"),
    "next-not-list.json": ("next", "must be a list"),
    # semantics of one link
    "v-min-not-below-v-max.json": ("v_min_mps", "must be below v_max_mps"),
    "v-hat-speed-above-v-max.json": ("v_hat_mps", "outside (v_min, v_max)"),
    "v-hat-speed-below-v-min.json": ("v_hat_mps", "outside (v_min, v_max)"),
    "v-hat-not-parallel-to-walls.json": ("v_hat_mps", "not parallel to wall 2"),
    "empty-tube-paper-printed-b.json": ("walls.b_m", "empty tube"),
    "empty-tube-entrance-after-exit.json": ("exit.b_m", "empty tube"),
    "tube-unbounded.json": ("walls", "unbounded along"),
    "empty-set-A-d-hat-b-too-large.json": ("d_hat_b_m", "𝒜 is empty"),
    "entrance-does-not-cut-tube.json": (
        "entrance",
        "row 1 (plane (0, 1, 0) . q = 50) does not cut",
    ),
    "faces-against-v-hat.json": ("entrance", "does not point into the link"),
    "d-min-not-below-d-hat.json": ("d_min_m", "must be below d_hat_m"),
    "d-min-zero.json": ("d_min_m", "must be > 0"),
    "d-hat-b-zero.json": ("d_hat_b_m", "must be > 0"),
    "d-b-min-not-below-d-hat-b.json": ("d_b_min_m", "must be below d_hat_b_m"),
    "eps-zero.json": ("eps", "must be > 0"),
    "K-negative.json": ("K_per_s", "must be > 0"),
    "T-zero.json": ("entry_period_s", "must be > 0"),
    "M-zero.json": ("entries_per_period", "must be at least 1"),
    "valid-until-not-after-from.json": ("valid_until_unix_s", "must be after valid_from"),
    "several-structural-problems.json": ("colour", "unknown field"),
    "several-semantic-problems.json": ("eps", "must be > 0"),
    # networks
    "network-unknown-next.json": ("links[0].next[0]", "unknown link 'L9'"),
    "network-junction-empty.json": ("links[0].next[0]", "do not overlap"),
    "network-junction-apart.json": ("links[0].next[0]", "junction L1 -> L2"),
    "network-duplicate-link-id.json": ("links[1].link", "duplicate link id 'L1'"),
    "network-name-mismatch.json": ("links[1].network", "but the network file is 'purdue-demo'"),
    "network-next-self.json": ("links[0].next[0]", "cannot follow itself"),
    "network-next-twice.json": ("links[0].next[1]", "listed twice"),
    "network-link-problem-prefixed.json": ("links[1].eps", "must be > 0"),
    "network-no-links.json": ("links", "must not be empty"),
    "network-link-wrong-schema.json": ("links[0].schema", "expected skylane.link/1"),
}


def _load(path: Path) -> Any:
    loader = protocols.load_network if path.name.startswith("network-") else protocols.load_link
    return loader(path)


def _reject(fn: Callable[..., Any], *args: Any) -> ProtocolRejected:
    with pytest.raises(ProtocolRejected) as info:
        fn(*args)
    return info.value


def _rejected(path: Path) -> ProtocolRejected:
    return _reject(_load, path)


def test_every_bad_file_has_a_case() -> None:
    assert sorted(p.name for p in BAD.glob("*.json")) == sorted(CASES)


@pytest.mark.parametrize(("name", "field", "reason"), [(k, *v) for k, v in CASES.items()])
def test_bad_file_names_field_and_reason(name: str, field: str, reason: str) -> None:
    exc = _rejected(BAD / name)
    assert exc.source == str(BAD / name)
    matching = [p for p in exc.problems if p.field == field and reason in p.reason]
    assert matching, f"no problem ({field!r}, ...{reason!r}...) in {exc.problems}"
    assert all(line.startswith(f"{BAD / name}: ") for line in exc.lines())


def test_several_structural_problems_are_all_reported() -> None:
    fields = {p.field for p in _rejected(BAD / "several-structural-problems.json").problems}
    assert fields == {"K_per_s", "eps", "colour", "walls.b_m"}


def test_several_semantic_problems_are_all_reported() -> None:
    fields = {p.field for p in _rejected(BAD / "several-semantic-problems.json").problems}
    assert fields == {"eps", "K_per_s", "entries_per_period", "v_min_mps", "d_min_m"}


def test_faces_against_v_hat_names_both_faces() -> None:
    problems = _rejected(BAD / "faces-against-v-hat.json").problems
    assert {p.field for p in problems} == {"entrance", "exit"}
    assert any("does not point out of the link" in p.reason for p in problems)


def test_non_parallel_v_hat_names_every_offending_wall() -> None:
    problems = _rejected(BAD / "v-hat-not-parallel-to-walls.json").problems
    assert sorted(p.reason.split("(")[0] for p in problems) == [
        "is not parallel to wall 2 ",
        "is not parallel to wall 3 ",
    ]


def test_missing_file_is_a_problem_not_a_traceback(tmp_path: Path) -> None:
    with pytest.raises(ProtocolRejected) as info:
        protocols.load_link(tmp_path / "nope.json")
    assert [(p.field, p.reason) for p in info.value.problems] == [("", "no such file")]
    with pytest.raises(ProtocolRejected, match="is a directory"):
        protocols.load_network(tmp_path)


def _paper_doc() -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((EXAMPLES / "paper-link.json").read_text())
    return doc


def test_oversized_link_file_is_refused_with_its_size(tmp_path: Path) -> None:
    path = tmp_path / "big.json"
    text = json.dumps(_paper_doc(), indent=2) + " " * (64 * 1024)
    path.write_text(text)
    exc = _reject(protocols.load_link, path)
    assert exc.problems[0].reason == f"document is {len(text)} bytes; the limit is 65536 bytes"


def test_oversized_link_inside_a_network_is_refused() -> None:
    doc = _paper_doc()
    doc["walls"] = {"A": [[0, 1, 0]] * 6000, "b_m": [40] * 6000}
    network = {"schema": "skylane.network/1", "network": "purdue-demo", "links": [doc]}
    exc = _reject(protocols.parse_network, network)
    assert any(p.field == "links[0]" and "the limit is 65536" in p.reason for p in exc.problems)


@pytest.mark.parametrize(
    ("loader", "path", "expected"),
    [
        ("load_link", EXAMPLES / "network-demo.json", "expected skylane.link/1"),
        ("load_network", EXAMPLES / "paper-link.json", "expected skylane.network/1"),
    ],
)
def test_the_wrong_kind_of_file_says_which_schema(loader: str, path: Path, expected: str) -> None:
    exc = _reject(getattr(protocols, loader), path)
    assert [p.field for p in exc.problems] == ["schema"]
    assert exc.problems[0].reason.startswith(expected)


def test_paper_link_is_table_1(paper_link: Link) -> None:
    link = paper_link
    assert (link.network, link.link_id, link.yaw_deg) == ("purdue-demo", "L1", 90.0)
    assert_array_equal(link.walls.b_m, [40, 40, 40, 40])
    assert_array_equal(link.v_hat_mps, [10, 0, 0])
    got = [link.v_max_mps, link.v_min_mps, link.d_min_m, link.d_hat_m, link.d_b_min_m]
    assert got == [25, 5, 1.5, 10, 0]
    got = [link.d_hat_b_m, link.K_per_s, link.eps, link.entry_period_s]
    assert got == [20, 0.1, 0.9, 20]
    assert link.entries_per_period == 2 and isinstance(link.entries_per_period, int)
    assert isinstance(link.v_max_mps, float)  # an int in JSON is a float in the model
    assert_allclose(link.r_star_m, 10.488, atol=5e-4)
    assert not link.v_hat_mps.flags.writeable and not link.walls.A.flags.writeable


def test_round_trip_through_the_document(paper_link: Link) -> None:
    doc = link_to_document(paper_link)
    assert doc == _paper_doc()
    again = parse_link(doc)
    assert link_to_document(again) == doc
    _assert_same_link(again, paper_link)


def _assert_same_link(a: Link, b: Link) -> None:
    for name in Link.__dataclass_fields__:
        if name == "document":
            continue
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert_array_equal(x, y)
        elif isinstance(x, protocols.Faces):
            assert_array_equal(x.A, y.A)
            assert_array_equal(x.b_m, y.b_m)
        else:
            assert x == y, name


def test_network_demo_round_trips_and_has_the_required_shapes() -> None:
    net = protocols.load_network(EXAMPLES / "network-demo.json")
    assert net.name == "purdue-demo" and len(net.links) >= 4
    for link in net.links.values():
        _assert_same_link(parse_link(link_to_document(link)), link)
        assert_allclose(link.walls.A @ link.v_hat_mps, 0.0, atol=1e-12)
    downstream = [b for _, b in net.junctions]
    assert any(len(link.next_links) >= 2 for link in net.links.values()), "a split"
    assert any(downstream.count(d) >= 2 for d in downstream), "a merge"
    speeds = {lid: link.speed_hat_mps for lid, link in net.links.items()}
    ramps = [
        (a, b, c)
        for a, b in net.junctions
        for b2, c in net.junctions
        if b2 == b and speeds[a] > speeds[b] > speeds[c]
    ]
    assert ramps, "a fast -> ramp -> slow chain"
    direct = [(a, b) for a, b in net.junctions if speeds[a] - speeds[b] >= 4.0]
    assert direct, "a fast -> slow junction without a ramp (link check flags it)"
    assert len({link.origin for link in net.links.values()}) >= 2
    assert len({link.yaw_deg for link in net.links.values()}) >= 2


@pytest.mark.parametrize(("d_hat_b_m", "ok"), [(39.9, True), (40.0, False), (41.0, False)])
def test_set_A_must_have_room(d_hat_b_m: float, ok: bool) -> None:
    doc = _paper_doc()
    doc["d_hat_b_m"] = d_hat_b_m
    if ok:
        assert parse_link(doc).d_hat_b_m == d_hat_b_m
    else:
        exc = _reject(parse_link, doc)
        assert [p.field for p in exc.problems] == ["d_hat_b_m"]


@pytest.mark.parametrize(
    ("yaw_in", "yaw_model"), [(-90, 270.0), (0, 0.0), (360, 0.0), (45.5, 45.5)]
)
def test_yaw_axes_are_normalised(yaw_in: float, yaw_model: float) -> None:
    doc = _paper_doc()
    doc["axes"] = {"yaw_deg": yaw_in}
    assert parse_link(doc).yaw_deg == yaw_model


def test_parse_link_keeps_a_copy_of_its_document() -> None:
    doc = _paper_doc()
    link = parse_link(doc)
    snapshot = copy.deepcopy(doc)
    doc["eps"] = 123.0
    assert link.document == snapshot


def test_load_document_dispatches_on_schema() -> None:
    assert isinstance(protocols.load_document(EXAMPLES / "paper-link.json"), Link)
    assert isinstance(protocols.load_document(EXAMPLES / "network-demo.json"), protocols.Network)


def test_a_network_reports_problems_of_several_links_at_once() -> None:
    net = json.loads((EXAMPLES / "network-demo.json").read_text())
    net["links"][0]["eps"] = -1
    net["links"][2]["v_hat_mps"] = [20, 1, 0]
    net["links"][3]["next"] = ["nowhere"]
    exc = _reject(protocols.parse_network, net, "demo")
    assert {p.field for p in exc.problems} == {
        "links[0].eps",
        "links[2].v_hat_mps",
        "links[3].next[0]",
    }
