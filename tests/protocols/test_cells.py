"""protocols.wire.cells: the neighbourhood grid covers every neighbour, and refuses the poles."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest

from protocols import load_network
from protocols.document.frames import LinkFrame
from protocols.wire import cells, topics
from protocols.wire.cells import Cell

NETWORK = "examples/network-demo.json"


def _neighbours(
    rng: np.random.Generator, lat: float, lon: float, radius_m: float, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points at 3-D distances <= ``radius_m`` from (lat, lon, h0), at random altitudes
    (h0 and h0 + dz both in [-900, 3000] m), half of them on the sphere |d| = radius_m."""
    h0 = rng.uniform(-900.0, 3000.0)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    d[:, 2] = np.abs(d[:, 2]) * np.where(h0 > 1000.0, -1.0, 1.0)
    scale = np.where(np.arange(n) % 2 == 0, 1.0, rng.uniform(0.0, 1.0, n) ** (1 / 3))
    d *= radius_m * scale[:, None] * (1.0 - 1e-12)
    la, lo, _ = pymap3d.enu2geodetic(d[:, 0], d[:, 1], d[:, 2], lat, lon, h0)
    return np.asarray(la), np.asarray(lo)


def _centres(rng: np.random.Generator, n: int) -> list[tuple[float, float]]:
    """Random points at latitudes from -84 to 84 deg, a third of them within 1e-9 deg of a
    cell edge, a third on a tile corner, the rest anywhere."""
    out = []
    for k in range(n):
        lat = rng.uniform(-84.0, 84.0)
        lon = rng.uniform(-179.0, 179.0)
        if k % 3 == 1:
            lat = round(lat / cells.CELL_DEG) * cells.CELL_DEG + rng.choice([-1e-9, 0.0, 1e-9])
            lon = round(lon / cells.CELL_DEG) * cells.CELL_DEG + rng.choice([-1e-9, 0.0, 1e-9])
        elif k % 3 == 2:
            lat = round(lat / cells.TILE_DEG) * cells.TILE_DEG
            lon = round(lon / cells.TILE_DEG) * cells.TILE_DEG
        out.append((lat, lon))
    return out


@pytest.mark.parametrize("radius_m", [0.5, 12.0, 40.5, 130.0, 900.0])
def test_every_neighbour_within_the_radius_is_in_a_returned_cell(radius_m: float) -> None:
    rng = np.random.default_rng(int(radius_m * 10))
    for lat, lon in _centres(rng, 150 if radius_m < 500.0 else 30):
        got = cells.cells_within(lat, lon, radius_m)
        tiles = cells.tiles_within(lat, lon, radius_m)
        assert cells.cell_of(lat, lon) in got
        la, lo = _neighbours(rng, lat, lon, radius_m, 40)
        for a, b in zip(la.tolist(), lo.tolist(), strict=True):
            cell = cells.cell_of(a, b)
            assert cell in got, (lat, lon, a, b, radius_m)
            assert cells.tile_of(cell) in tiles, (lat, lon, a, b, radius_m)


@pytest.mark.parametrize("lat", [0.0, 40.4, -62.0, 84.0])
def test_the_cells_are_few_the_ellipse_not_its_box(lat: float) -> None:
    # conservative, but not wildly: about the disc's area in cells plus one ring
    radius_m = 40.5
    cell_ns_m = math.radians(cells.CELL_DEG) * 6.36e6
    cell_ew_m = cell_ns_m * math.cos(math.radians(lat))
    got = cells.cells_within(lat + 1e-5, 1e-5, radius_m)
    ring = (2 * radius_m / cell_ns_m + 2) * (2 * radius_m / cell_ew_m + 2)
    assert len(got) <= ring
    box = cells.cells_within(lat + 1e-5, 1e-5, 400.0)
    rows = {c.i for c in box}
    cols = {c.j for c in box}
    assert len(box) < 0.9 * len(rows) * len(cols)  # corners trimmed


def test_keys_and_chunks() -> None:
    cell = cells.cell_of(40.4237, -86.9212)
    assert cell == Cell(math.floor(40.4237 * 2048), math.floor(-86.9212 * 2048))
    assert cells.tile_of(cell) == (cell.i // 16, cell.j // 16)
    assert cells.cell_chunk(Cell(-3, 17)) == "-3_17"
    assert cells.tile_chunk((-1, 1)) == "-1_1"
    assert cells.tile_of(Cell(-1, 15)) == (-1, 0)
    key = cells.state_key_at("n", "uav1", 40.4237, -86.9212)
    tile = cells.tile_chunk(cells.tile_of(cell))
    assert key == f"skylane/n/state/{tile}/{cells.cell_chunk(cell)}/uav1"
    assert cells.cell_selector("n", cell) == f"skylane/n/state/{tile}/{cells.cell_chunk(cell)}/*"
    assert topics.tile_states_selector("n", tile) == f"skylane/n/state/{tile}/*/*"
    # a cell edge is in one cell for every party: 1/2048 is exact in binary
    assert cells.cell_of(5.0 / 2048, 0.0) == Cell(5, 0)
    assert cells.cell_of(-5.0 / 2048, -1e-300) == Cell(-5, -1)


def test_the_antimeridian_wraps() -> None:
    assert cells.cell_of(0.0, 180.0) == cells.cell_of(0.0, -180.0)
    got = cells.cells_within(0.0001, 179.99999, 50.0)
    la, lo = _neighbours(np.random.default_rng(3), 0.0001, 179.99999, 50.0, 200)
    assert {cells.cell_of(a, b) for a, b in zip(la.tolist(), lo.tolist(), strict=True)} <= got
    assert {c.j for c in got} >= {-180 * 2048, 180 * 2048 - 1}


@pytest.mark.parametrize(
    ("lat", "radius_m", "words"),
    [
        (85.5, 10.0, "beyond the neighbourhood grid's 85 deg"),
        (-84.9999, 100.0, "beyond the neighbourhood grid's 85 deg"),
        (40.0, -1.0, "not a finite distance"),
        (40.0, math.nan, "not a finite distance"),
        (40.0, 1e6, "above the grid's limit"),
        (91.0, 10.0, "outside [-90, 90]"),
        (math.inf, 10.0, "not finite"),
    ],
)
def test_bad_input_is_refused_with_a_reason(lat: float, radius_m: float, words: str) -> None:
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        cells.cells_within(lat, 0.0, radius_m)
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        cells.tiles_within(lat, 0.0, radius_m)


def test_tiles_covering_a_link_hold_every_point_near_its_tube() -> None:
    network = load_network(NETWORK)
    rng = np.random.default_rng(7)
    margin_m = 60.0
    for link in network.links.values():
        tiles = cells.tiles_covering_link(link, margin_m)
        length = float(link.exit.b_m[0])
        frame = LinkFrame.of(link)
        # the demo's tubes are boxes: walls +-y, +-z, entrance x = 0, exit x = length
        np.testing.assert_array_equal(np.abs(link.walls.A).sum(axis=0), [0.0, 2.0, 2.0])
        lo = np.array([0.0, -link.walls.b_m[1], -link.walls.b_m[3]])
        hi = np.array([length, link.walls.b_m[0], link.walls.b_m[2]])
        q = rng.uniform(lo - margin_m, hi + margin_m, size=(1500, 3))
        inside = np.clip(q, lo, hi)
        near = np.linalg.norm(q - inside, axis=1) <= margin_m
        la, lo, _ = frame.to_geodetic(q[near])
        got = {cells.tile_of(cells.cell_of(a, b)) for a, b in zip(la, lo, strict=True)}
        assert got <= tiles, link.link_id
        assert len(tiles) <= 2 * len(got) + 4  # and not far more than needed
