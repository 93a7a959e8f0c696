"""What the monitor is configured with and what it shows: thresholds, per-link metrics, views."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..alerts import Alert
from ..malfunction import MalfunctionCriterion


@dataclass(frozen=True)
class MonitorConfig:
    """Thresholds of the monitor (seconds of ground time unless said otherwise)."""

    stale_after_s: float = 0.5
    forget_after_s: float = 60.0
    early_entry_tolerance_s: float = 5.0
    late_entry_tolerance_s: float = 15.0  # a grant not used by slot + this has expired
    handover_grace_s: float = 5.0
    clear_after_s: float = 2.0
    #: the malfunction test's thresholds (vehicle time); its max_gap_s follows stale_after_s
    malfunction: MalfunctionCriterion = field(default_factory=MalfunctionCriterion)


@dataclass(frozen=True)
class LinkMetrics:
    """Live figures of one link (NaN where no vehicle, or fewer than two, is inside)."""

    link: str
    version: int
    vehicles: tuple[str, ...]
    min_separation_m: float
    min_speed_mps: float
    max_speed_mps: float
    min_wall_distance_m: float
    hamiltonian: float
    d_min_m: float
    v_min_mps: float
    v_max_mps: float


@dataclass(frozen=True)
class VehicleView:
    vehicle: str
    link: str  # the link it is inside (as the monitor sees it), "" if none
    claimed_link: str
    executor_state: str
    speed_mps: float
    age_s: float
    stale: bool
    authorised: bool


@dataclass(frozen=True)
class Snapshot:
    t_unix_s: float
    links: tuple[LinkMetrics, ...]
    vehicles: tuple[VehicleView, ...]
    recent_alerts: tuple[Alert, ...]
