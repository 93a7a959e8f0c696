"""The link model the math works on: a frozen dataclass of numpy arrays in SI units.

A link is the paper's tuple L = (Omega, v_hat, d_hat, d_min, d_b_min, d_hat_b) plus its
control-protocol gains and entry schedule. Positions are in the link frame: metres, ENU-like,
x along the link, z up, origin at ``origin`` and x-axis at ``yaw_deg`` from north.
Construct links with :func:`protocols.load_link` / :func:`protocols.parse_link`, which validate;
the constructor here only freezes arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def frozen_array(values: Any, shape: tuple[int, ...] | None = None) -> FloatArray:
    """Return a read-only float64 copy of ``values`` (optionally checked against ``shape``)."""
    arr = np.array(values, dtype=np.float64)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"expected shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of a link frame (WGS-84)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class Faces:
    """Half-spaces ``A q <= b`` (rows of A need not be unit length)."""

    A: FloatArray  # (k, 3)
    b_m: FloatArray  # (k,)

    @property
    def norms(self) -> FloatArray:
        """Row norms |A_n|, shape (k,)."""
        norms: FloatArray = np.linalg.norm(self.A, axis=1)
        return norms


@dataclass(frozen=True)
class Link:
    """One link and its control protocol, validated and frozen.

    Attributes carry their units in their names. ``walls`` are the tube's sides (the APF
    boundary potential acts on them); ``entrance`` and ``exit`` close the tube and carry no
    potential. ``yaw_deg`` is the angle of the link x-axis clockwise from true north (90 for
    the ``"ENU"`` axes: x east, y north).
    """

    network: str
    link_id: str
    version: int
    valid_from_unix_s: float
    valid_until_unix_s: float
    origin: Origin
    yaw_deg: float
    walls: Faces
    entrance: Faces
    exit: Faces
    v_hat_mps: FloatArray  # (3,)
    v_max_mps: float
    v_min_mps: float
    d_min_m: float
    d_hat_m: float
    d_b_min_m: float
    d_hat_b_m: float
    K_per_s: float
    eps: float
    entry_period_s: float
    entries_per_period: int
    next_links: tuple[str, ...] = ()
    document: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def wall_unit_normals(self) -> FloatArray:
        """Outward unit normals A_n / |A_n| of the walls, shape (m, 3)."""
        return self.walls.A / self.walls.norms[:, None]

    @property
    def wall_offsets_m(self) -> FloatArray:
        """b_n / |A_n|: distance of each wall plane from the origin along its unit normal."""
        return self.walls.b_m / self.walls.norms

    @property
    def speed_hat_mps(self) -> float:
        """|v_hat| in m/s."""
        return float(np.linalg.norm(self.v_hat_mps))

    @property
    def r_star_m(self) -> float:
        """Euclidean distance at which ||q||_sigma = d_hat: sqrt(((1 + eps d_hat)^2 - 1)/eps)."""
        return float(np.sqrt(((1.0 + self.eps * self.d_hat_m) ** 2 - 1.0) / self.eps))


@dataclass(frozen=True)
class Network:
    """A named set of links keyed by id, with the junctions given by each link's ``next``."""

    name: str
    links: dict[str, Link]
    document: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def junctions(self) -> list[tuple[str, str]]:
        """(upstream, downstream) link id pairs, in file order."""
        return [(lid, nxt) for lid, link in self.links.items() for nxt in link.next_links]
