"""The demo's scenario: what flies where and when, decided once and shared by every process.

The paper's experiment (Section 4): groups of M fixed-wings enter the link every T seconds
at x = 0 and leave at x = 1000. Here every group appears airborne ``approach_m`` upstream of
the entrance, side by side (``lane_m`` apart per member), flying at |v_hat| along the link
(CRUISE, until its executors take over in GUIDED): the group asks for admission first and
appears at its slot minus the time to the entrance, so that it enters at its slot. A vehicle
that has left (``park_after_m`` past the exit) is parked on the ground far away so it no
longer interacts; vehicles not yet due are parked there too.

A :class:`Plan` is plain data (JSON round trip), written by the orchestrator into the run
directory and read by the SITL, ground, executor-host and rogue processes.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from protocols import Link, parse_link
from protocols.document.frames import link_to_geodetic
from protocols.wire.faults import FaultConfig
from protocols.wire.zenoh_config import ZenohSettings

SITL_BELOW_LINK_M = 100.0  # SITL home (its flat ground) this far below the link origin
PARK_SPACING_M = 2500.0  # parked vehicles are further apart than the ADS-B range
PARK_OFFSET_M = 30_000.0
ADSB_RANGE_M = 1000.0
#: how the demo's sessions dial their hub again after it went (a ground or router killed by
#: a chaos step): Zenoh's default backs off to seconds between attempts (seen by hand: 1, 2,
#: then 4 s; 4 wall s are 12 simulated s at the default speed-up); here 0.25 s doubling to at
#: most 1 s. Sessions dial only the hub (no listener, no gossip), so that every message goes
#: through it, as under an ACL.
ZENOH_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
#: a small fixed-wing that can fly the paper's whole speed range [5, 25] m/s near |v_hat| = 10
AIRFRAME_PARAMS = {
    "AIRSPEED_MIN": 6.0,
    "AIRSPEED_CRUISE": 10.0,
    "AIRSPEED_MAX": 25.0,
    "WP_LOITER_RAD": 40.0,
}


@dataclass(frozen=True)
class VehiclePlan:
    vehicle: str
    index: int  # SITL vehicle index (sysid = index + 1)
    group: int  # entry group (-1: the rogue)
    q_spawn_m: tuple[float, float, float]  # link frame, where it appears
    appear_s: float  # simulated time it appears (is unparked) upstream
    start_s: float  # simulated time its executor starts (before it appears)
    host: int  # executor-host process (-1: none)

    @property
    def sysid(self) -> int:
        return self.index + 1


@dataclass(frozen=True)
class RoguePlan:
    """A vehicle flown by a plain script across the link, never admitted."""

    vehicle: str
    index: int
    appear_s: float
    q_spawn_m: tuple[float, float, float]
    course_deg: float  # compass course it holds
    speed_mps: float


@dataclass(frozen=True)
class SwapPlan:
    at_s: float
    v_hat_mps: tuple[float, float, float]


@dataclass(frozen=True)
class Plan:
    mode: str  # "transports" | "fast"
    link_doc: dict[str, Any]
    duration_s: float
    speedup: float
    per_period: int
    period_s: float
    seed: int
    epoch_unix_s: float
    home: tuple[float, float, float]  # lat, lon, alt (m AMSL) of the SITL's ground
    vehicles: tuple[VehiclePlan, ...]
    rogue: RoguePlan | None = None
    swap: SwapPlan | None = None
    hosts: int = 2
    mavlink_base_port: int = 0
    zenoh_port: int = 0
    approach_m: float = 100.0
    park_after_m: float = 10.0
    extra: dict[str, Any] = field(default_factory=dict)
    #: fault injection (protocols.wire.faults.FaultConfig fields) on the MAVLink path (the SITL's
    #: UDP edge, both directions) and on the executors' received Zenoh states; None: none
    faults: dict[str, Any] | None = None
    #: a ``skylane router`` process is the Zenoh hub (``--router``): the ground connects to it
    #: like the executors; False: the ground's session listens and is the hub
    router: bool = False

    # -- derived --------------------------------------------------------------------------
    @cached_property
    def link(self) -> Link:
        return parse_link(self.link_doc, "demo plan")

    @cached_property
    def swapped_link(self) -> Link | None:
        doc = self.swapped_doc()
        return None if doc is None else parse_link(doc, "demo plan (swapped)")

    @property
    def network(self) -> str:
        return str(self.link_doc["network"])

    @property
    def link_id(self) -> str:
        return str(self.link_doc["link"])

    @property
    def n_sitl(self) -> int:
        return len(self.vehicles) + (1 if self.rogue is not None else 0)

    def process_names(self) -> list[str]:
        """The processes that beat the shared clock (all but the world), in the order of
        their beat slots: ground, host0..hostH-1, rogue."""
        rogue = ["rogue"] if self.rogue is not None else []
        return ["ground", *(f"host{h}" for h in range(self.hosts)), *rogue]

    def beat_slot(self, name: str) -> int:
        """Beat slot of process ``name`` (``ground``, ``host<i>``, ``rogue``) in the clock."""
        return self.process_names().index(name)

    @property
    def zenoh_endpoint(self) -> str:
        """The hub's endpoint: the router's with ``router``, else the ground's listener."""
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    def zenoh_settings(self, run_dir: Path, role: str) -> ZenohSettings:
        """A demo session's settings, from ``RUN_DIR/zenoh-<mode>.json5``
        (:func:`write_zenoh_configs`) for ``role``: ``executor`` (a client of the hub),
        ``ground`` or ``service`` (a host's admission client, the operator's swap).

        Without a router the ground's session listens on the hub's endpoint and the
        services are peers of it, as before. With one, every session is a client of the
        router: two peers that do not listen, connected to one router, do not hear each
        other through it (measured here with eclipse-zenoh 1.10: neither puts nor queries
        between two such peers arrived, a client's did), so the ground is a client too.
        """
        ep = (self.zenoh_endpoint,)
        listen = role == "ground" and not self.router
        mode = "client" if self.router or role == "executor" else "peer"
        return ZenohSettings(
            connect=() if listen else ep,
            listen=ep if listen else (),
            config_file=str(run_dir / f"zenoh-{mode}.json5"),
        )

    def swapped_doc(self) -> dict[str, Any] | None:
        if self.swap is None:
            return None
        return {
            **self.link_doc,
            "version": int(self.link_doc["version"]) + 1,
            "v_hat_mps": list(self.swap.v_hat_mps),
        }

    @property
    def fault_config(self) -> FaultConfig | None:
        return None if self.faults is None else FaultConfig(**self.faults)

    def link_at(self, sim_s: float) -> Link:
        """The protocol in force at ``sim_s`` (after the swap, the swapped one)."""
        swapped = self.swapped_link
        if swapped is not None and self.swap is not None and sim_s >= self.swap.at_s:
            return swapped
        return self.link

    def park_enu_m(self, index: int) -> tuple[float, float, float]:
        return (PARK_OFFSET_M + PARK_SPACING_M * index, PARK_OFFSET_M, 0.0)

    def spawn_enu_m(self, q_m: tuple[float, float, float]) -> tuple[float, float, float]:
        from sitl.mavlink_io import Geodesy

        home = Geodesy(*self.home)
        lat, lon, alt = link_to_geodetic(np.array([q_m], dtype=float), self.link)
        e, n, u = home.to_enu(lat[0], lon[0], alt[0])
        return float(e), float(n), float(u)

    # -- files ----------------------------------------------------------------------------
    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)

    def write(self, path: Path) -> None:
        path.write_text(self.to_json())

    @staticmethod
    def read(path: Path) -> Plan:
        doc = json.loads(Path(path).read_text())
        doc["vehicles"] = tuple(
            VehiclePlan(**{**v, "q_spawn_m": tuple(v["q_spawn_m"])}) for v in doc["vehicles"]
        )
        if doc.get("rogue"):
            r = doc["rogue"]
            doc["rogue"] = RoguePlan(**{**r, "q_spawn_m": tuple(r["q_spawn_m"])})
        if doc.get("swap"):
            doc["swap"] = SwapPlan(doc["swap"]["at_s"], tuple(doc["swap"]["v_hat_mps"]))
        doc["home"] = tuple(doc["home"])
        return Plan(**doc)


def write_zenoh_configs(run_dir: Path) -> None:
    """``RUN_DIR/zenoh-client.json5`` and ``zenoh-peer.json5`` (see :data:`ZENOH_RETRY`)."""
    for mode in ("client", "peer"):
        doc = {
            "mode": mode,
            "connect": {"retry": ZENOH_RETRY},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        (run_dir / f"zenoh-{mode}.json5").write_text(json.dumps(doc, indent=1))


def lanes_m(per_period: int, half_width_m: float = 15.0) -> list[tuple[float, float]]:
    """(y, z) of each member of a group at its appearance, link frame: side by side."""
    if per_period == 1:
        return [(0.0, 0.0)]
    if per_period <= 4:
        ys = np.linspace(-half_width_m, half_width_m, per_period)
        return [(float(y), 0.0) for y in ys]
    cols = math.ceil(math.sqrt(per_period))
    ys = np.linspace(-half_width_m, half_width_m, cols)
    zs = np.linspace(-10.0, 10.0, math.ceil(per_period / cols))
    return [(float(y), float(z)) for z in zs for y in ys][:per_period]


def make_plan(
    link_doc: dict[str, Any],
    *,
    mode: str,
    duration_s: float,
    speedup: float,
    per_period: int,
    period_s: float,
    seed: int,
    epoch_unix_s: float,
    hosts: int = 2,
    rogue_at_s: float | None = None,
    swap_at_s: float | None = None,
    swap_v_hat_mps: tuple[float, float, float] = (15.0, 0.0, 0.0),
    approach_m: float = 100.0,
    first_s: float = 4.0,
    start_lead_s: float = 6.0,
    faults: FaultConfig | None = None,
    router: bool = False,
) -> Plan:
    """The paper's experiment for ``duration_s``: one group of ``per_period`` every
    ``period_s``, the first appearing at ``first_s`` (its slot about approach / |v_hat| later).
    """
    doc = {**link_doc, "entries_per_period": per_period, "entry_period_s": period_s}
    link = parse_link(doc, "demo")
    speed = link.speed_hat_mps
    eta_s = approach_m / speed
    groups = max(1, int((duration_s - first_s - eta_s) // period_s) + 1)
    rng = np.random.default_rng(seed)
    vehicles: list[VehiclePlan] = []
    for g in range(groups):
        appear = first_s + g * period_s
        for y, z in lanes_m(per_period):
            index = len(vehicles)
            jitter = rng.uniform(-2.0, 2.0, size=2)  # no two groups exactly alike
            vehicles.append(
                VehiclePlan(
                    vehicle=f"uav{index + 1:03d}",
                    index=index,
                    group=g,
                    q_spawn_m=(-approach_m, y + float(jitter[0]), z + float(jitter[1])),
                    appear_s=appear,
                    start_s=max(0.0, appear - start_lead_s),
                    host=g % max(hosts, 1),
                )
            )
    o = link.origin
    rogue = None
    if rogue_at_s is not None:
        # crosses the link at mid-length from the right (y < 0) to the left, never admitted
        rogue = RoguePlan(
            vehicle="rogue1",
            index=len(vehicles),
            appear_s=rogue_at_s,
            q_spawn_m=(link.exit.b_m[0] * 0.45, -120.0, 5.0),
            course_deg=(link.yaw_deg - 90.0) % 360.0,  # the link's +y direction
            speed_mps=12.0,
        )
    swap = SwapPlan(swap_at_s, swap_v_hat_mps) if swap_at_s is not None else None
    return Plan(
        mode=mode,
        link_doc=doc,
        duration_s=duration_s,
        speedup=speedup,
        per_period=per_period,
        period_s=period_s,
        seed=seed,
        epoch_unix_s=epoch_unix_s,
        home=(o.lat_deg, o.lon_deg, o.alt_m - SITL_BELOW_LINK_M),
        vehicles=tuple(vehicles),
        rogue=rogue,
        swap=swap,
        hosts=hosts,
        approach_m=approach_m,
        faults=None if faults is None or not faults.active else asdict(faults),
        router=router,
    )
