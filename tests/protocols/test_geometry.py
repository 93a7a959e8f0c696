"""Tube, set 𝒜 and junction geometry: membership, emptiness, inscribed radii (closed forms)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from protocols import Faces, Link, Origin
from protocols.document.frames import link_to_link
from protocols.document.geometry import (
    chebyshev_radius_m,
    in_junction,
    inside_A,
    inside_tube,
    junction_halfspaces,
    junction_is_empty,
    set_A_halfspaces,
    set_A_is_empty,
    tube_halfspaces,
    tube_is_empty,
)
from protocols.document.link import frozen_array


def _faces(A: list[list[float]], b: list[float]) -> Faces:
    return Faces(frozen_array(A), frozen_array(b))


@pytest.mark.parametrize(
    ("q", "in_tube", "in_A"),
    [
        ([0.0, 0.0, 0.0], True, True),
        ([500.0, 20.0, -20.0], True, True),  # corner of 𝒜
        ([500.0, 20.001, 0.0], True, False),
        ([500.0, 40.0, 40.0], True, False),  # corner of the tube
        ([500.0, -40.01, 0.0], False, False),
        ([1000.0, 0.0, 0.0], True, True),  # the exit face belongs to both
        ([1000.01, 0.0, 0.0], False, False),
        ([-0.01, 0.0, 0.0], False, False),
        ([300.0, 0.0, 39.0], True, False),
    ],
)
def test_membership(paper_link: Link, q: list[float], in_tube: bool, in_A: bool) -> None:
    assert inside_tube(np.array([q]), paper_link).tolist() == [in_tube]
    assert inside_A(np.array([q]), paper_link).tolist() == [in_A]


def test_membership_is_vectorised_and_matches_the_box(paper_link: Link) -> None:
    q = np.random.default_rng(0).uniform([-100, -60, -60], [1100, 60, 60], size=(5000, 3))
    box_tube = (q[:, 0] >= 0) & (q[:, 0] <= 1000) & np.all(np.abs(q[:, 1:]) <= 40, axis=1)
    box_A = (q[:, 0] >= 0) & (q[:, 0] <= 1000) & np.all(np.abs(q[:, 1:]) <= 20, axis=1)
    assert_array_equal(inside_tube(q, paper_link), box_tube)
    assert_array_equal(inside_A(q, paper_link), box_A)
    assert 0 < box_A.sum() < box_tube.sum() < len(q)


def test_set_A_is_the_tube_moved_in_by_d_hat_b(paper_link: Link) -> None:
    A, b = set_A_halfspaces(paper_link)
    At, bt = tube_halfspaces(paper_link)
    assert_array_equal(A, At)
    assert_array_equal(b, [20, 20, 20, 20, 0, 1000])
    assert_array_equal(bt, [40, 40, 40, 40, 0, 1000])


@pytest.mark.parametrize(
    ("walls_b", "d_hat_b", "tube_radius", "A_radius"),
    [
        ([40, 40, 40, 40], 20.0, 40.0, 20.0),
        ([40, 40, 10, 30], 5.0, 20.0, 15.0),  # 80 wide, 40 high: the height limits the ball
        ([30, 50, 40, 40], 39.0, 40.0, 1.0),
        ([40, 40, 40, 40], 40.0, 40.0, 0.0),  # 𝒜 is a segment: no room
    ],
)
def test_inscribed_radius_closed_form(
    paper_link: Link, walls_b: list[float], d_hat_b: float, tube_radius: float, A_radius: float
) -> None:
    link = dataclasses.replace(
        paper_link, walls=_faces(paper_link.walls.A.tolist(), walls_b), d_hat_b_m=d_hat_b
    )
    assert_allclose(chebyshev_radius_m(*tube_halfspaces(link)), tube_radius, atol=1e-9)
    assert_allclose(chebyshev_radius_m(*set_A_halfspaces(link)), A_radius, atol=1e-9)
    assert tube_is_empty(link) is False
    assert set_A_is_empty(link) is (A_radius == 0.0)


def test_scaled_rows_give_the_same_sets(paper_link: Link) -> None:
    scaled = dataclasses.replace(
        paper_link,
        walls=_faces((paper_link.walls.A * [[2], [3], [0.5], [7]]).tolist(),
                     (paper_link.walls.b_m * [2, 3, 0.5, 7]).tolist()),
    )  # fmt: skip
    q = np.random.default_rng(1).uniform(-50, 1050, size=(2000, 3))
    assert_array_equal(inside_A(q, scaled), inside_A(q, paper_link))
    assert_allclose(chebyshev_radius_m(*set_A_halfspaces(scaled)), 20.0, atol=1e-9)


@pytest.mark.parametrize(
    "walls_b",
    [[40, -40, 40, -40], [40, -41, 40, 40], [-1, 0, 40, 40]],  # printed b; y <= 40 & y >= 41; ...
)
def test_empty_tubes(paper_link: Link, walls_b: list[float]) -> None:
    link = dataclasses.replace(paper_link, walls=_faces(paper_link.walls.A.tolist(), walls_b))
    assert tube_is_empty(link) and set_A_is_empty(link)
    q = np.random.default_rng(2).uniform(-100, 1100, size=(1000, 3))
    assert not inside_A(q, link).any()


def test_the_plane_section_radius_of_a_face(paper_link: Link) -> None:
    A, b = tube_halfspaces(paper_link)
    # entrance plane x = 0 cuts an 80 m x 80 m square: inscribed circle of radius 40
    others = [0, 1, 2, 3, 5]
    assert_allclose(chebyshev_radius_m(A[others], b[others], A[[4]], b[[4]]), 40.0, atol=1e-9)
    # the plane y = 50 misses the tube
    radius = chebyshev_radius_m(A, b, np.array([[0.0, 1.0, 0.0]]), np.array([50.0]))
    assert radius == float("-inf")


def _downstream(link: Link, entrance_x_m: float, origin: Origin, yaw_deg: float) -> Link:
    """A link continuing ``link`` along its x-axis from ``entrance_x_m`` (in ``link``'s frame),
    described in a frame with the given origin and yaw."""
    frame = dataclasses.replace(link, origin=origin, yaw_deg=yaw_deg)
    # Express "x >= entrance_x_m, x <= 3000, |y| <= 40, |z| <= 40 in link's frame" in frame's.
    # rot[i] is link's axis i in frame's coordinates, so q_link = rot @ q_frame + t
    origin_image = link_to_link(np.zeros((1, 3)), link, frame)
    rot = (link_to_link(1000.0 * np.eye(3), link, frame) - origin_image) / 1000.0
    t = link_to_link(np.zeros((1, 3)), frame, link)[0]
    A_link = np.vstack([link.walls.A, link.entrance.A, link.exit.A])
    b_link = np.array([40, 40, 40, 40, -entrance_x_m, 3000.0])
    # A_link q_link <= b_link   <=>   (A_link rot) q_frame <= b_link - A_link t
    A = A_link @ rot
    b = b_link - A_link @ t
    return dataclasses.replace(
        frame,
        link_id="L2",
        walls=_faces(A[:4].tolist(), b[:4].tolist()),
        entrance=_faces(A[[4]].tolist(), b[[4]].tolist()),
        exit=_faces(A[[5]].tolist(), b[[5]].tolist()),
        v_hat_mps=frozen_array(rot[0] * 10.0),
    )


FRAMES = [
    (Origin(40.4237, -86.9212, 200.0), 90.0),  # the same frame
    (Origin(40.4337, -86.9012, 250.0), 33.0),  # another origin and yaw
]


@pytest.mark.parametrize(("origin", "yaw_deg"), FRAMES)
@pytest.mark.parametrize(
    ("entrance_x_m", "radius_m"),
    [(960.0, 20.0), (980.0, 10.0), (999.0, 0.5), (1000.0, 0.0), (1010.0, float("-inf"))],
)
def test_junction_radius_is_half_the_overlap(
    paper_link: Link, origin: Origin, yaw_deg: float, entrance_x_m: float, radius_m: float
) -> None:
    down = _downstream(paper_link, entrance_x_m, origin, yaw_deg)
    r = chebyshev_radius_m(*junction_halfspaces(paper_link, down))
    if np.isfinite(radius_m):
        assert_allclose(r, radius_m, atol=1e-5)  # 1e-5 m: the frames' round off at 2 km
    else:
        assert r < 0
    assert junction_is_empty(paper_link, down) is (radius_m <= 0)


@pytest.mark.parametrize(("origin", "yaw_deg"), FRAMES)
def test_in_junction_matches_the_junction_polytope(
    paper_link: Link, origin: Origin, yaw_deg: float
) -> None:
    down = _downstream(paper_link, 960.0, origin, yaw_deg)
    q = np.random.default_rng(3).uniform([940, -25, -25], [1010, 25, 25], size=(4000, 3))
    A, b = junction_halfspaces(paper_link, down)
    slack = np.min(b - q @ A.T, axis=1)
    clear = np.abs(slack) > 1e-6  # leave out points on the boundary (round off)
    expected = (q[:, 0] >= 960) & (q[:, 0] <= 1000) & np.all(np.abs(q[:, 1:]) <= 20, axis=1)
    got = in_junction(q, paper_link, down)
    assert_array_equal(got[clear], expected[clear])
    assert_array_equal(got[clear], (slack >= 0)[clear])
    assert 100 < expected.sum() < len(q)
