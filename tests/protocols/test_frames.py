"""Link frames: geodesy round trips, known offsets, vectors, headings, frame to frame."""

from __future__ import annotations

import dataclasses

import numpy as np
import pymap3d
import pymap3d.vincenty
import pytest
from numpy.testing import assert_allclose

from protocols import Link, Origin
from protocols.document.frames import (
    LinkFrame,
    geodetic_to_link,
    heading_deg_from_theta,
    link_to_geodetic,
    link_to_link,
    link_to_link_affine,
    link_to_link_vectors,
    link_to_ned_vectors,
    ned_to_link_vectors,
    theta_from_heading_deg,
)

YAWS = [0.0, 37.5, 90.0, 180.0, 271.0]


def _with(link: Link, yaw_deg: float, origin: Origin | None = None) -> Link:
    return dataclasses.replace(link, yaw_deg=yaw_deg, origin=origin or link.origin)


def _points(n: int, scale_m: float, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale_m, scale_m, size=(n, 3))


@pytest.mark.parametrize("yaw_deg", YAWS)
@pytest.mark.parametrize("scale_m", [1.0, 2000.0, 50_000.0])
def test_link_geodetic_link_round_trip(paper_link: Link, yaw_deg: float, scale_m: float) -> None:
    link = _with(paper_link, yaw_deg)
    q = _points(200, scale_m)
    back = geodetic_to_link(*link_to_geodetic(q, link), link)
    assert back.shape == (200, 3)
    assert_allclose(back, q, rtol=0, atol=1e-6)


@pytest.mark.parametrize("yaw_deg", YAWS)
def test_geodetic_link_geodetic_round_trip(paper_link: Link, yaw_deg: float) -> None:
    link = _with(paper_link, yaw_deg)
    rng = np.random.default_rng(2)
    lat = link.origin.lat_deg + rng.uniform(-0.02, 0.02, 100)
    lon = link.origin.lon_deg + rng.uniform(-0.02, 0.02, 100)
    alt = link.origin.alt_m + rng.uniform(-50, 300, 100)
    lat2, lon2, alt2 = link_to_geodetic(geodetic_to_link(lat, lon, alt, link), link)
    # compare as distances in the origin's ENU frame, in metres
    o = link.origin
    a = np.column_stack(pymap3d.geodetic2enu(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_m))
    b = np.column_stack(pymap3d.geodetic2enu(lat2, lon2, alt2, o.lat_deg, o.lon_deg, o.alt_m))
    assert_allclose(b, a, rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    ("yaw_deg", "east_m", "north_m"),
    [(0.0, 0.0, 1000.0), (90.0, 1000.0, 0.0), (180.0, 0.0, -1000.0), (270.0, -1000.0, 0.0)],
)
def test_a_point_1000_m_along_the_link(
    paper_link: Link, yaw_deg: float, east_m: float, north_m: float
) -> None:
    link = _with(paper_link, yaw_deg)
    lat, lon, alt = link_to_geodetic([1000.0, 0.0, 0.0], link)
    o = link.origin
    enu = pymap3d.geodetic2enu(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_m)
    assert_allclose(np.ravel(enu), [east_m, north_m, 0.0], atol=1e-6)
    # and on the ellipsoid: 1000 m seen from the centre of the Earth, scaled down from the
    # origin's height to the surface (R ~ 6370 km within 0.3 % here: error < 0.1 mm)
    dist_m, _ = pymap3d.vincenty.vdist(o.lat_deg, o.lon_deg, lat[0], lon[0])
    radius_m = 6.37e6
    assert_allclose(dist_m, 1000.0 * radius_m / (radius_m + o.alt_m), atol=1e-3)
    assert_allclose(alt[0] - o.alt_m, 1000.0**2 / (2 * 6.37e6), rtol=0.01)


def test_yaw_zero_north_and_left_is_west(paper_link: Link) -> None:
    link = _with(paper_link, 0.0)
    lat, lon, _ = link_to_geodetic([[1000.0, 0.0, 0.0], [0.0, 1000.0, 0.0]], link)
    assert lat[0] > link.origin.lat_deg and abs(lon[0] - link.origin.lon_deg) < 1e-12
    assert lon[1] < link.origin.lon_deg and abs(lat[1] - link.origin.lat_deg) < 1e-4


def test_scalar_geodetic_input_gives_one_row(paper_link: Link) -> None:
    o = paper_link.origin
    assert_allclose(geodetic_to_link(o.lat_deg, o.lon_deg, o.alt_m, paper_link), [[0, 0, 0]])


@pytest.mark.parametrize("yaw_deg", YAWS)
def test_ned_vectors(paper_link: Link, yaw_deg: float) -> None:
    link = _with(paper_link, yaw_deg)
    north = ned_to_link_vectors([[1.0, 0.0, 0.0]], link)[0]
    yaw = np.radians(yaw_deg)
    # north is yaw clockwise of x, i.e. at theta = +yaw counter-clockwise
    assert_allclose(north, [np.cos(yaw), np.sin(yaw), 0.0], atol=1e-15)
    assert_allclose(ned_to_link_vectors([[0.0, 0.0, 2.0]], link), [[0, 0, -2.0]], atol=1e-15)
    v = _points(50, 30.0)
    assert_allclose(link_to_ned_vectors(ned_to_link_vectors(v, link), link), v, atol=1e-12)
    assert_allclose(np.linalg.norm(ned_to_link_vectors(v, link), axis=1), np.linalg.norm(v, axis=1))


def test_ned_vectors_at_the_vehicle_position(paper_link: Link) -> None:
    link = _with(paper_link, 30.0)
    q = np.array([[5000.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    lat, lon, _ = link_to_geodetic(q, link)
    v = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # due north where each vehicle is
    exact = ned_to_link_vectors(v, link, lat_deg=lat, lon_deg=lon)
    approx = ned_to_link_vectors(v, link)
    assert_allclose(exact[1], approx[1], atol=1e-12)  # at the origin both agree
    angle = np.arccos(np.clip(exact[0] @ approx[0], -1, 1))
    assert 1e-4 < angle < 1e-3  # 5 km east-north-east: meridians converge ~ 0.7 mrad
    back = link_to_ned_vectors(exact, link, lat_deg=lat, lon_deg=lon)
    assert_allclose(back, v, atol=1e-12)


@pytest.mark.parametrize("yaw_deg", YAWS)
def test_heading_and_theta(paper_link: Link, yaw_deg: float) -> None:
    link = _with(paper_link, yaw_deg)
    assert heading_deg_from_theta(0.0, link) == yaw_deg % 360
    assert_allclose(heading_deg_from_theta(np.pi / 2, link), (yaw_deg - 90) % 360)
    theta = np.linspace(-np.pi, np.pi, 37, endpoint=False)
    back = theta_from_heading_deg(heading_deg_from_theta(theta, link), link)
    assert_allclose(np.angle(np.exp(1j * (back - theta))), 0.0, atol=1e-12)
    # a velocity flown at that heading has that course angle in the link frame
    heading = np.radians(heading_deg_from_theta(theta, link))
    v_link = ned_to_link_vectors(
        np.column_stack([np.cos(heading), np.sin(heading), 0 * heading]), link
    )
    assert_allclose(
        np.angle(np.exp(1j * (np.arctan2(v_link[:, 1], v_link[:, 0]) - theta))), 0.0, atol=1e-12
    )


def _other(link: Link) -> Link:
    return _with(link, 123.0, Origin(40.4337, -86.9012, 260.0))  # ~1.1 km N, 1.7 km E, 60 m up


def test_link_to_link_is_consistent_with_geodesy(paper_link: Link) -> None:
    other = _other(paper_link)
    q = _points(100, 3000.0)
    direct = link_to_link(q, paper_link, other)
    via_geodetic = geodetic_to_link(*link_to_geodetic(q, paper_link), other)
    assert_allclose(direct, via_geodetic, atol=1e-6)
    assert_allclose(link_to_link(direct, other, paper_link), q, atol=1e-6)
    # the other origin is where it should be
    zero = link_to_link([[0.0, 0.0, 0.0]], other, paper_link)[0]
    o = paper_link.origin
    expected = pymap3d.geodetic2enu(40.4337, -86.9012, 260.0, o.lat_deg, o.lon_deg, o.alt_m)
    assert_allclose(zero, expected, atol=1e-6)  # ENU axes: link x = east


def test_link_to_link_affine_is_exact_and_rigid(paper_link: Link) -> None:
    other = _other(paper_link)
    rot, t = link_to_link_affine(paper_link, other)
    assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
    assert_allclose(np.linalg.det(rot), 1.0, atol=1e-9)
    q = _points(100, 5000.0)
    assert_allclose(q @ rot.T + t, link_to_link(q, paper_link, other), atol=1e-6)
    v = _points(10, 20.0)
    assert_allclose(link_to_link_vectors(v, paper_link, other), v @ rot.T, atol=1e-9)


def test_same_frame_is_the_identity(paper_link: Link) -> None:
    q = _points(5, 100.0)
    same = dataclasses.replace(paper_link, link_id="L2")
    assert_allclose(link_to_link(q, paper_link, same), q, rtol=0, atol=0)
    assert_allclose(link_to_link_vectors(q, paper_link, same), q, rtol=0, atol=0)


def test_bad_shapes_are_refused(paper_link: Link) -> None:
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        link_to_geodetic(np.zeros((4, 2)), paper_link)


@pytest.mark.parametrize("yaw_deg", YAWS)
def test_the_frame_object_agrees_with_pymap3d(paper_link: Link, yaw_deg: float) -> None:
    """LinkFrame (one rotation and offset from ECEF) against pymap3d's ENU, to ~1e-6 m."""
    link = _with(paper_link, yaw_deg)
    frame = LinkFrame.of(link)
    o = link.origin
    rng = np.random.default_rng(3)
    lat = o.lat_deg + rng.uniform(-0.2, 0.2, 300)
    lon = o.lon_deg + rng.uniform(-0.2, 0.2, 300)
    alt = o.alt_m + rng.uniform(-200, 2000, 300)
    enu = np.column_stack(pymap3d.geodetic2enu(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_m))
    yaw = np.radians(yaw_deg)
    x_enu = np.array([np.sin(yaw), np.cos(yaw), 0.0])
    y_enu = np.array([-np.cos(yaw), np.sin(yaw), 0.0])
    expected = np.column_stack([enu @ x_enu, enu @ y_enu, enu[:, 2]])
    assert_allclose(frame.to_link(lat, lon, alt), expected, rtol=0, atol=1e-6)
    points = np.array([frame.point(a, b, c) for a, b, c in zip(lat, lon, alt, strict=True)])
    assert_allclose(points, expected, rtol=0, atol=1e-6)
    lat2, lon2, alt2 = pymap3d.enu2geodetic(
        enu[:, 0], enu[:, 1], enu[:, 2], o.lat_deg, o.lon_deg, o.alt_m
    )
    back = frame.to_geodetic(expected)
    assert_allclose(back[0], lat2, rtol=0, atol=1e-11)  # deg: ~1e-6 m
    assert_allclose(back[1], lon2, rtol=0, atol=1e-11)
    assert_allclose(back[2], alt2, rtol=0, atol=1e-6)
    # NED vectors where they are measured: pymap3d's ENU at the point -> ECEF -> ENU at origin
    v = rng.normal(size=(300, 3))
    u, w, z = pymap3d.enu2uvw(v[:, 1], v[:, 0], -v[:, 2], lat, lon)
    e, n, up = pymap3d.uvw2enu(u, w, z, o.lat_deg, o.lon_deg)
    at_origin = np.column_stack([e, n, up])
    expected_v = np.column_stack([at_origin @ x_enu, at_origin @ y_enu, at_origin[:, 2]])
    assert_allclose(frame.ned_to_link(v, lat_deg=lat, lon_deg=lon), expected_v, atol=1e-12)
    assert_allclose(v[7] @ frame.ned_rotation(lat[7], lon[7]), expected_v[7], atol=1e-12)
    assert_allclose(frame.link_to_ned(expected_v, lat_deg=lat, lon_deg=lon), v, atol=1e-12)


def test_the_frame_is_one_per_origin_and_yaw(paper_link: Link) -> None:
    same = dataclasses.replace(paper_link, link_id="L9", version=7)
    assert LinkFrame.of(same) is LinkFrame.of(paper_link)  # memoised on values, not on ids
    assert LinkFrame.of(_with(paper_link, 10.0)) is not LinkFrame.of(paper_link)
    assert not LinkFrame.of(paper_link).link_from_ecef.flags.writeable
