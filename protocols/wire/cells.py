"""The neighbourhood grid: which cell and tile of one global lat/lon grid a state is keyed under.

A vehicle's state is published under ``skylane/<net>/state/<tile>/<cell>/<vehicle>``
(:mod:`protocols.wire.topics`), where the cell says where the vehicle is. The grid is fixed
and global, so every party computes a key from latitude and longitude alone (no anchor, no
network document):

- a *cell* is ``(i, j) = (floor(lat / CELL_DEG), floor(lon / CELL_DEG))``, ``CELL_DEG`` =
  1/2048 degree (about 54 m north-south, 42 m east-west at 40 deg N);
- a *tile* is 16 x 16 cells, ``(i // 16, j // 16)`` (``TILE_DEG`` = 1/128 degree).

Longitudes are taken in [-180, 180), so a disc across the antimeridian gets the cells of both
sides. Both sizes are powers of two, so ``lat / CELL_DEG`` is exact in floating point and a
point on a cell's edge is in one cell for every party.

:func:`cells_within` and :func:`tiles_within` are conservative: they return every cell (tile)
that a point at a *3-D distance* (the straight ECEF chord, so also any path length) of at most
``radius_m`` from the given point can be in, whatever the two altitudes (down to
:data:`LOWEST_ALT_M` below the ellipsoid). The bound: along any path of length ``d`` the
geodetic latitude moves at most ``d / (M + h)`` and the longitude at most
``d / ((N + h) cos(lat))`` (the ellipsoid's metric), with M the meridian and N the prime
vertical radius of curvature. Both are replaced by the smallest radius of curvature of
WGS-84 (M at the equator) less :data:`LOWEST_ALT_M`, and cos(lat) by its value at the highest
|lat| the disc reaches; in those constant scales the reachable set lies in an ellipse of
radius ``d``, and a cell is returned when it meets that ellipse. Near the poles a lat/lon
grid degenerates, so discs reaching beyond :data:`MAX_ABS_LAT_DEG` are refused (UTM does not
fly there).

Pure: no I/O, no clock (mypy --strict).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import NamedTuple

import numpy as np

from protocols.document.frames import LinkFrame
from protocols.document.geometry import tube_halfspaces
from protocols.document.link import Link
from protocols.document.lp import linprog
from protocols.wire.topics import cell_state_key, cell_states_selector

#: a cell's side, degrees of latitude and of longitude (a power of two: exact arithmetic)
CELL_DEG = 1.0 / 2048.0
#: cells per tile side
TILE_CELLS = 16
#: a tile's side, degrees
TILE_DEG = CELL_DEG * TILE_CELLS
#: discs reaching beyond this |latitude| are refused (the grid's cells shrink to nothing)
MAX_ABS_LAT_DEG = 85.0
#: the largest radius asked for (a larger one is a caller's bug: 10 km is ~130 000 cells)
MAX_RADIUS_M = 10_000.0
#: the lowest altitude above the WGS-84 ellipsoid the bounds hold for (the Dead Sea's shore
#: is ~430 m below sea level, the geoid at most ~106 m below the ellipsoid)
LOWEST_ALT_M = -1000.0
#: an executor's r* before it holds a protocol, m (above the r* of every link flown here)
DEFAULT_R_STAR_M = 50.0
#: its neighbourhood radius R = r* + this, m: both ends' publication period (0.1 s) and the
#: declaration's round trip, at the relative speed 2 v_max of two vehicles closing
NEIGHBOURHOOD_MARGIN_M = 30.0
#: a cell is undeclared only beyond R + this, m (a vehicle on a cell edge does not flap)
HYSTERESIS_M = 20.0

_WGS84_A_M = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)
#: the smallest radius of curvature of WGS-84: the meridian radius at the equator, a (1 - e^2)
_MIN_CURVATURE_RADIUS_M = _WGS84_A_M * (1.0 - _WGS84_E2)
#: what the bounds divide by: that radius at the lowest altitude
_SCALE_RADIUS_M = _MIN_CURVATURE_RADIUS_M + LOWEST_ALT_M
#: cells around the globe east-west (longitude wraps at +-180 deg)
_CELLS_AROUND = 360 * 2048
_TILES_AROUND = _CELLS_AROUND // TILE_CELLS


class Cell(NamedTuple):
    """One cell of the grid: ``i`` counts latitude steps, ``j`` longitude steps (may be < 0)."""

    i: int
    j: int


Tile = tuple[int, int]


def _check_point(lat_deg: float, lon_deg: float) -> None:
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        raise ValueError(f"position is not finite: lat {lat_deg}, lon {lon_deg}")
    if abs(lat_deg) > 90.0:
        raise ValueError(f"latitude {lat_deg} deg is outside [-90, 90]")


def _wrapped_lon(lon_deg: float) -> float:
    """``lon_deg`` in [-180, 180)."""
    if -180.0 <= lon_deg < 180.0:
        return lon_deg
    return (lon_deg + 180.0) % 360.0 - 180.0


def cell_of(lat_deg: float, lon_deg: float) -> Cell:
    """The cell that holds (``lat_deg``, ``lon_deg``), degrees WGS-84.

    Raises
    ------
    ValueError
        If a coordinate is not finite or |lat| > 90 deg.
    """
    _check_point(lat_deg, lon_deg)
    i = math.floor(lat_deg / CELL_DEG)
    return Cell(min(i, 90 * 2048 - 1), math.floor(_wrapped_lon(lon_deg) / CELL_DEG))


def tile_of(cell: Cell) -> Tile:
    """The tile (I, J) that holds ``cell``: floor division by :data:`TILE_CELLS`."""
    return (cell[0] // TILE_CELLS, cell[1] // TILE_CELLS)


def cell_chunk(cell: Cell) -> str:
    """The key chunk of ``cell``: ``"<i>_<j>"`` (negative numbers keep their ``-``)."""
    return f"{cell[0]}_{cell[1]}"


def tile_chunk(tile: Tile) -> str:
    """The key chunk of ``tile``: ``"<I>_<J>"``."""
    return f"{tile[0]}_{tile[1]}"


def _reach_deg(lat_deg: float, radius_m: float) -> tuple[float, float]:
    """(dlat, dlon) in degrees: the semi-axes of the ellipse that holds every point within
    ``radius_m`` of a point at ``lat_deg`` (module docstring). Refuses discs near the poles."""
    if not math.isfinite(radius_m) or radius_m < 0.0:
        raise ValueError(f"radius {radius_m} m is not a finite distance >= 0")
    if radius_m > MAX_RADIUS_M:
        raise ValueError(f"radius {radius_m:g} m is above the grid's limit of {MAX_RADIUS_M:g} m")
    dlat = math.degrees(radius_m / _SCALE_RADIUS_M)
    highest = abs(lat_deg) + dlat
    if highest > MAX_ABS_LAT_DEG:
        raise ValueError(
            f"latitude {lat_deg:g} deg: a disc of {radius_m:g} m reaches |lat| {highest:.4f} deg,"
            f" beyond the neighbourhood grid's {MAX_ABS_LAT_DEG:g} deg (no cells near the poles)"
        )
    dlon = math.degrees(radius_m / (_SCALE_RADIUS_M * math.cos(math.radians(highest))))
    return dlat, dlon


def _units_within(
    lat_deg: float, lon_deg: float, radius_m: float, unit_deg: float, around: int
) -> frozenset[tuple[int, int]]:
    """Every (i, j) square of side ``unit_deg`` meeting the reach ellipse (j wrapped)."""
    _check_point(lat_deg, lon_deg)
    dlat, dlon = _reach_deg(lat_deg, radius_m)
    lon = _wrapped_lon(lon_deg)
    i_lo, i_hi = math.floor((lat_deg - dlat) / unit_deg), math.floor((lat_deg + dlat) / unit_deg)
    j_lo, j_hi = math.floor((lon - dlon) / unit_deg), math.floor((lon + dlon) / unit_deg)
    half = around // 2
    out: set[tuple[int, int]] = set()
    for i in range(i_lo, i_hi + 1):
        # the square's nearest latitude to the centre, as a fraction of the ellipse's axis
        near_lat = min(max(lat_deg, i * unit_deg), (i + 1) * unit_deg)
        ui = (near_lat - lat_deg) / dlat if dlat > 0.0 else 0.0
        rest = 1.0 - ui * ui
        if rest < 0.0:
            continue
        for j in range(j_lo, j_hi + 1):
            near_lon = min(max(lon, j * unit_deg), (j + 1) * unit_deg)
            uj = (near_lon - lon) / dlon if dlon > 0.0 else 0.0
            if uj * uj <= rest:
                out.add((i, (j + half) % around - half))
    return frozenset(out)


def cells_within(lat_deg: float, lon_deg: float, radius_m: float) -> frozenset[Cell]:
    """Every cell a point within ``radius_m`` (3-D chord, m) of (lat, lon) can be in.

    Conservative (module docstring): holds for any two altitudes above
    :data:`LOWEST_ALT_M`. Always holds ``cell_of(lat_deg, lon_deg)``.

    Raises
    ------
    ValueError
        If the disc reaches beyond |lat| :data:`MAX_ABS_LAT_DEG`, the radius is negative, not
        finite or above :data:`MAX_RADIUS_M`, or the point is not a position.
    """
    units = _units_within(lat_deg, lon_deg, radius_m, CELL_DEG, _CELLS_AROUND)
    return frozenset(Cell(i, j) for i, j in units)


def tiles_within(lat_deg: float, lon_deg: float, radius_m: float) -> frozenset[Tile]:
    """Every tile a point within ``radius_m`` (3-D chord, m) of (lat, lon) can be in
    (as :func:`cells_within`, on the tile grid)."""
    return _units_within(lat_deg, lon_deg, radius_m, TILE_DEG, _TILES_AROUND)


def _tube_extent_m(link: Link) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi), shape (3,): the tube's bounding box in the link frame (six LPs)."""
    A, b = tube_halfspaces(link)
    lo, hi = np.empty(3), np.empty(3)
    for axis in range(3):
        for sign, out in ((1.0, lo), (-1.0, hi)):
            c = np.zeros(3)
            c[axis] = sign
            res = linprog(c, A_ub=A, b_ub=b, bounds=(None, None), method="highs")
            if res.status != 0:
                what = "empty" if res.status == 2 else "unbounded"
                raise ValueError(f"link {link.link_id}: its tube is {what}, no tiles cover it")
            out[axis] = float(res.x[axis])
    return lo, hi


def tiles_covering_link(link: Link, margin_m: float, spacing_m: float = 20.0) -> frozenset[Tile]:
    """Every tile a point within ``margin_m`` of ``link``'s tube can be in.

    The tube (walls, entrance and exit: it holds the set A and reaches the entrance and exit
    faces) is bounded by a box in the link frame; the box is sampled on a grid of at most
    ``spacing_m`` per axis (below the cell size), so every point of it is within
    ``spacing_m * sqrt(3) / 2`` of a sample, and the tiles within ``margin_m + spacing_m`` of
    each sample are taken. What a ground shard subscribes to for a link it owns.

    Raises
    ------
    ValueError
        If the tube is unbounded or empty, or a sample's disc is refused (near the poles).
    """
    if not math.isfinite(margin_m) or margin_m < 0.0:
        raise ValueError(f"margin {margin_m} m is not a finite distance >= 0")
    if not (math.isfinite(spacing_m) and spacing_m > 0.0):
        raise ValueError(f"spacing {spacing_m} m is not a finite distance > 0")
    lo, hi = _tube_extent_m(link)
    counts = [max(2, math.ceil((hi[k] - lo[k]) / spacing_m) + 1) for k in range(3)]
    axes = [np.linspace(lo[k], hi[k], counts[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    lat, lon, _ = LinkFrame.of(link).to_geodetic(grid)
    out: set[Tile] = set()
    for la, lo_deg in zip(lat.tolist(), lon.tolist(), strict=True):
        out |= tiles_within(la, lo_deg, margin_m + spacing_m)
    return frozenset(out)


def state_key_at(net: str, vehicle: str, lat_deg: float, lon_deg: float) -> str:
    """The key a state of ``vehicle`` at (lat, lon) is published under:
    ``skylane/<net>/state/<tile>/<cell>/<vehicle>``."""
    cell = cell_of(lat_deg, lon_deg)
    return cell_state_key(net, tile_chunk(tile_of(cell)), cell_chunk(cell), vehicle)


def cell_selector(net: str, cell: Cell) -> str:
    """The selector of every state in ``cell``: ``skylane/<net>/state/<tile>/<cell>/*``."""
    return cell_states_selector(net, tile_chunk(tile_of(cell)), cell_chunk(cell))


def neighbourhood_radius_m(r_stars_m: Iterable[float]) -> float:
    """R, m: the largest r* of the protocols an executor holds (:data:`DEFAULT_R_STAR_M` if
    none) + :data:`NEIGHBOURHOOD_MARGIN_M`, at most the grid's limit less the hysteresis."""
    r_star_m = max(r_stars_m, default=DEFAULT_R_STAR_M)
    return min(r_star_m + NEIGHBOURHOOD_MARGIN_M, MAX_RADIUS_M - HYSTERESIS_M)


def resubscribe(
    held: frozenset[Cell],
    lat_deg: float,
    lon_deg: float,
    radius_m: float,
    hysteresis_m: float = HYSTERESIS_M,
) -> tuple[frozenset[Cell], frozenset[Cell]]:
    """(declare, undeclare): how a subscriber at (lat, lon) holding the cells ``held`` keeps
    every cell within ``radius_m`` subscribed, dropping a cell only when it is beyond
    ``radius_m + hysteresis_m`` (so that a vehicle on a cell's edge does not declare and
    undeclare it at every step). Raises ValueError as :func:`cells_within`."""
    want = cells_within(lat_deg, lon_deg, radius_m)
    keep = cells_within(lat_deg, lon_deg, radius_m + hysteresis_m)
    return want - held, held - keep
