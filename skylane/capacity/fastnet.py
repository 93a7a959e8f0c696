"""The fast path over a network: many links, per-link neighbour search, junctions, entries, exits.

State lives in one reference frame (the first link's frame); every link frame is an exact
affine image of it (protocols.document.frames.link_to_link_affine: rotation R_l and shift t_l, so
``q_l = R_l q + t_l``). Each RK4 stage evaluates, link by link, the law of that link
(protocols.control.apf.acceleration) on the link's own vehicles plus the vehicles of nearby links
that are within r* (+ a margin) of its tube, in that link's frame (what an executor flying
that link computes from the neighbours it senses), and turns the command back into the
reference frame. The neighbour search therefore runs per link, on a few hundred vehicles.

After each step (protocols.control.sim.rk4_step):
- junctions: a vehicle whose chosen next link is ``n`` switches to ``n``'s protocol when it is
  inside A_current ∩ A_next (protocols.document.geometry.in_junction, called on the few vehicles
  that
  a cheap affine pre-test finds), then draws its next link among ``n.next_links`` (seeded);
- exits: a vehicle past its link's exit face leaves (``missed`` counts those that left a link
  with a next link without transiting);
- entries: every source link (no upstream link) receives its ``entries_per_period`` vehicles
  every ``entry_period_s`` on its entrance slots (skylane.capacity.fastpath.entry_group).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from protocols.control.apf import acceleration, acceleration_all_pairs
from protocols.control.sim import rk4_step, sample_in_set_A
from protocols.document.frames import link_to_link_affine
from protocols.document.geometry import in_junction, inside_A, tube_halfspaces
from protocols.document.link import FloatArray, Link, Network
from skylane.capacity.fastpath import beyond_exit, entrance_lattice, entrance_offset_m, entry_group

IntArray = np.ndarray


def _no_dissipation(p: FloatArray) -> float:
    return 0.0


@dataclass(frozen=True)
class _Batch:
    """One protocol class's neighbour sets for a step: rows of the state they gather, the
    per-row rotation and shift into the (side by side) link frames, and where the own
    vehicles sit in the batch."""

    link: Link
    rows: np.ndarray
    rot: FloatArray
    shift: FloatArray
    own_at: np.ndarray
    own_ids: np.ndarray
    blocks: list[tuple[int, int, int, int]]  # per link: its rows [lo, hi), own rows [olo, ohi)


@dataclass(frozen=True)
class Counters:
    """What happened so far: vehicles entered, exited, transited junctions, missed a junction."""

    entered: int
    exited: int
    transitions: int
    missed: int


class NetworkSim:
    """Lockstep simulation of a network (see the module docstring).

    Parameters
    ----------
    network : Network
    dt_s : float
        RK4 step, s.
    seed : int
        Seed of entries and route choices.
    entry_speed_error_mps : float
        Bound on ``|p - v_hat|`` of entrants, m/s.
    entries : bool
        Whether source links receive entries.
    method : {"batched", "per-link", "all-pairs"}
        How each link's law is evaluated: one protocols.control.apf.acceleration call per protocol
        class (default), one per link, or protocols.control.apf.acceleration_all_pairs per link (the
        O(n^2) reference). All three give the same u up to rounding.
    """

    def __init__(
        self,
        network: Network,
        *,
        dt_s: float = 0.1,
        seed: int = 0,
        entry_speed_error_mps: float = 0.0,
        entries: bool = True,
        method: str = "batched",
    ) -> None:
        if method not in ("batched", "per-link", "all-pairs"):
            raise ValueError(f"method must be batched, per-link or all-pairs, not {method!r}")
        self.method = method
        self.network = network
        self.links: list[Link] = list(network.links.values())
        self.index = {lk.link_id: k for k, lk in enumerate(self.links)}
        self.dt_s = float(dt_s)
        self.rng = np.random.default_rng(seed)
        self.entry_speed_error_mps = float(entry_speed_error_mps)
        ref = self.links[0]
        self.rot: list[FloatArray] = []
        self.shift: list[FloatArray] = []
        for lk in self.links:
            r, t = link_to_link_affine(ref, lk)
            self.rot.append(r)
            self.shift.append(t)
        self.next_ids = [[self.index[n] for n in lk.next_links] for lk in self.links]
        upstream = {n for lk in self.links for n in lk.next_links}
        self.sources = [k for k, lk in enumerate(self.links) if lk.link_id not in upstream]
        self.entries = entries
        self.slots = [entrance_lattice(lk) for lk in self.links]
        self.margin_m = 2.0 * max(lk.v_max_mps for lk in self.links) * self.dt_s
        self.halfspaces = [self._expanded(lk) for lk in self.links]
        self.near = self._near_links()
        self.klass = self._protocol_classes()
        self.spacing_m = 4.0 * max(self._length(lk) for lk in self.links) + 1000.0
        self.q = np.zeros((0, 3))
        self.p = np.zeros((0, 3))
        self.link_of = np.zeros(0, dtype=np.intp)
        self.next_of = np.zeros(0, dtype=np.intp)
        self.vid = np.zeros(0, dtype=np.int64)
        self._next_vid = 0
        self.step_count = 0
        self._entered = self._exited = self._transitions = self._missed = 0

    # -- geometry helpers -------------------------------------------------------------------
    def _expanded(self, lk: Link) -> tuple[FloatArray, FloatArray]:
        """The tube grown by r* + margin on every face (A q <= b'), in the link's frame."""
        a, b = tube_halfspaces(lk)
        return a, b + (lk.r_star_m + self.margin_m) * np.linalg.norm(a, axis=1)

    @staticmethod
    def _length(lk: Link) -> float:
        return float(np.ptp(np.concatenate([lk.entrance.b_m, lk.exit.b_m])))

    def to_link(self, k: int, q_ref: FloatArray) -> FloatArray:
        """Reference-frame positions (N, 3) in link k's frame."""
        out: FloatArray = q_ref @ self.rot[k].T + self.shift[k]
        return out

    def from_link(self, k: int, q_link: FloatArray) -> FloatArray:
        """Link k's frame positions (N, 3) in the reference frame."""
        out: FloatArray = (q_link - self.shift[k]) @ self.rot[k]
        return out

    def _near_links(self) -> list[list[int]]:
        """For each link, the other links whose tubes come within r* + margin of it.

        Bounding spheres (from the tube's vertices) rule most pairs out; for the rest, points
        of link j's tube (its vertices and a seeded sample, ~10 m apart) are carried into link
        k's grown tube.
        """
        pts = [self._tube_points(k) for k in range(len(self.links))]
        centre = [pt.mean(axis=0) for pt in pts]
        radius = [
            float(np.linalg.norm(pt - c, axis=1).max()) for pt, c in zip(pts, centre, strict=True)
        ]
        grow = [lk.r_star_m + self.margin_m for lk in self.links]
        near: list[list[int]] = []
        for k in range(len(self.links)):
            a, b = self.halfspaces[k]
            near.append(
                [
                    j
                    for j in range(len(self.links))
                    if j != k
                    and float(np.linalg.norm(centre[j] - centre[k]))
                    <= radius[j] + radius[k] + grow[k]
                    and bool(((self.to_link(k, pts[j]) @ a.T) <= b).all(axis=1).any())
                ]
            )
        return near

    def _tube_points(self, k: int) -> FloatArray:
        """Vertices of link k's tube and a seeded sample of its inside, reference frame."""
        a, b = tube_halfspaces(self.links[k])
        verts = []
        for rows in itertools.combinations(range(len(b)), 3):
            m = a[list(rows)]
            if abs(np.linalg.det(m)) < 1e-9:
                continue
            v = np.linalg.solve(m, b[list(rows)])
            if (a @ v <= b + 1e-6).all():
                verts.append(v)
        vs = np.array(verts)
        lo, hi = vs.min(axis=0), vs.max(axis=0)
        n = int(min(max(np.prod(hi - lo) / 10.0**3, 100.0), 100_000))
        cand = np.random.default_rng(k).uniform(lo, hi, size=(n, 3))
        inside = cand[(cand @ a.T <= b).all(axis=1)]
        return self.from_link(k, np.concatenate([vs, inside]))

    # -- vehicles ---------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Vehicles in the network."""
        return int(self.q.shape[0])

    def counters(self) -> Counters:
        """Entries, exits, junction transitions and missed junctions so far."""
        return Counters(self._entered, self._exited, self._transitions, self._missed)

    def add(self, link_id: str, q_link_m: FloatArray, p_link_mps: FloatArray) -> np.ndarray:
        """Put vehicles on ``link_id`` at positions/velocities in that link's frame; returns
        their ids. Each draws its next link."""
        k = self.index[link_id]
        q = np.asarray(q_link_m, dtype=np.float64).reshape(-1, 3)
        p = np.asarray(p_link_mps, dtype=np.float64).reshape(-1, 3)
        m = q.shape[0]
        ids = np.arange(self._next_vid, self._next_vid + m, dtype=np.int64)
        self._next_vid += m
        self.q = np.concatenate([self.q, self.from_link(k, q)])
        self.p = np.concatenate([self.p, p @ self.rot[k]])
        self.link_of = np.concatenate([self.link_of, np.full(m, k, dtype=np.intp)])
        self.next_of = np.concatenate([self.next_of, self._draw_next(np.full(m, k))])
        self.vid = np.concatenate([self.vid, ids])
        return ids

    def _draw_next(self, links: np.ndarray) -> np.ndarray:
        out = np.full(links.shape[0], -1, dtype=np.intp)
        for i, k in enumerate(links.tolist()):
            choices = self.next_ids[k]
            if choices:
                out[i] = choices[int(self.rng.integers(len(choices)))]
        return out

    def populate(self, n_total: int, *, speed_error_mps: float = 0.0) -> None:
        """Spread ``n_total`` vehicles over every link's set A, in proportion to its length,
        with velocities v_hat + N(0, s^2) (a steady network to start a run from)."""
        lengths = np.array(
            [float(np.ptp(np.concatenate([lk.entrance.b_m, lk.exit.b_m]))) for lk in self.links]
        )
        share = np.floor(n_total * lengths / lengths.sum()).astype(int)
        share[: n_total - int(share.sum())] += 1
        for k, lk in enumerate(self.links):
            m = int(share[k])
            if m == 0:
                continue
            e = lk.v_hat_mps / lk.speed_hat_mps
            s0 = float(entrance_offset_m(lk, np.zeros((1, 3)))[0])
            q = sample_in_set_A(lk, np.full(m, lengths[k] - 1.0), self.rng) + (s0 + 0.5) * e
            p = lk.v_hat_mps + speed_error_mps * self.rng.standard_normal((m, 3))
            self.add(lk.link_id, q, p)

    # -- the law over the network -----------------------------------------------------------
    def _protocol_classes(self) -> list[int]:
        """Class index per link: links whose law is the same function of link-frame states
        (walls, v_hat, K, eps, d_hat, d_hat_b; entrance and exit play no part in it)."""
        keys: dict[bytes, int] = {}
        out = []
        for lk in self.links:
            key = b"".join(
                np.asarray(x, dtype=np.float64).tobytes()
                for x in (
                    lk.walls.A,
                    lk.walls.b_m,
                    lk.v_hat_mps,
                    [lk.K_per_s, lk.eps, lk.d_hat_m, lk.d_hat_b_m],
                )
            )
            out.append(keys.setdefault(key, len(keys)))
        return out

    def _groups(self) -> list[_Batch]:
        """Per protocol class, the batched neighbour sets of this step.

        Link k's set is its own vehicles plus the vehicles of its nearby links inside its tube
        grown by r* + margin (a vehicle moves less than the margin in a step, and pairs at
        or beyond r* contribute exactly 0, so this set holds every neighbour that matters
        during the step). The sets of the links of one class are laid side by side along the
        class's v_hat, ``spacing`` apart in their link frames: the walls are parallel to
        v_hat, so each vehicle's wall term is unchanged, and no pair spans two sets. One
        call of protocols.control.apf.acceleration then serves the whole class.
        """
        order = np.argsort(self.link_of, kind="stable")
        bounds = np.searchsorted(self.link_of[order], np.arange(len(self.links) + 1))
        own = [order[bounds[k] : bounds[k + 1]] for k in range(len(self.links))]
        per_class: dict[int, list[tuple[int, np.ndarray, np.ndarray]]] = {}
        for k in range(len(self.links)):
            if own[k].size == 0:
                continue
            others = [own[j] for j in self.near[k] if own[j].size]
            ghosts = np.zeros(0, dtype=np.intp)
            if others:
                cand = np.concatenate(others)
                a, b = self.halfspaces[k]
                ghosts = cand[((self.to_link(k, self.q[cand]) @ a.T) <= b).all(axis=1)]
            per_class.setdefault(self.klass[k], []).append((k, own[k], ghosts))
        batches = []
        for _, members in sorted(per_class.items()):
            link = self.links[members[0][0]]
            e = link.v_hat_mps / link.speed_hat_mps
            rows, rot, shift, own_at, own_ids = [], [], [], [], []
            blocks = []
            at = oat = 0
            for slot, (k, mine, ghosts) in enumerate(members):
                sub = np.concatenate([mine, ghosts])
                rows.append(sub)
                rot.append(np.broadcast_to(self.rot[k], (sub.size, 3, 3)))
                shift.append(
                    np.broadcast_to(self.shift[k] + slot * self.spacing_m * e, (sub.size, 3))
                )
                own_at.append(np.arange(at, at + mine.size))
                own_ids.append(mine)
                blocks.append((at, at + sub.size, oat, oat + mine.size))
                at += sub.size
                oat += mine.size
            batches.append(
                _Batch(
                    link=link,
                    rows=np.concatenate(rows),
                    rot=np.concatenate(rot),
                    shift=np.concatenate(shift),
                    own_at=np.concatenate(own_at),
                    own_ids=np.concatenate(own_ids),
                    blocks=blocks,
                )
            )
        return batches

    def acceleration(self, q: FloatArray, p: FloatArray, batches: list[_Batch]) -> FloatArray:
        """u (N, 3) in the reference frame: each vehicle flies its own link's law."""
        u = np.zeros_like(q)
        for bt in batches:
            ql = np.einsum("nij,nj->ni", bt.rot, q[bt.rows]) + bt.shift
            pl = np.einsum("nij,nj->ni", bt.rot, p[bt.rows])
            if self.method == "batched":
                ul = acceleration(ql, pl, bt.link)[bt.own_at]
            else:  # the reference evaluations: one call per link (cells or all pairs)
                law = acceleration if self.method == "per-link" else acceleration_all_pairs
                ul = np.empty((bt.own_at.size, 3))
                for lo, hi, olo, ohi in bt.blocks:
                    ul[olo:ohi] = law(ql[lo:hi], pl[lo:hi], bt.link)[: ohi - olo]
            u[bt.own_ids] = np.einsum("nji,nj->ni", bt.rot[bt.own_at], ul)
        return u

    def step(self) -> None:
        """Entries, one RK4 step of every vehicle, then junction transitions and exits."""
        if self.entries:
            self._enter()
        if self.n:
            groups = self._groups()
            self.q, self.p, _ = rk4_step(
                self.q,
                self.p,
                self.dt_s,
                lambda q, p: self.acceleration(q, p, groups),
                _no_dissipation,
            )
            self._transit()
            self._exit()
        self.step_count += 1

    def run(self, duration_s: float) -> None:
        """Advance ``duration_s`` (rounded to whole steps)."""
        for _ in range(round(duration_s / self.dt_s)):
            self.step()

    def _enter(self) -> None:
        for k in self.sources:
            lk = self.links[k]
            every = max(1, round(lk.entry_period_s / self.dt_s))
            if self.step_count % every:
                continue
            slots, jit = self.slots[k]
            m = min(lk.entries_per_period, slots.shape[0])
            q, p = entry_group(lk, m, self.rng, self.entry_speed_error_mps, slots, jit)
            self.add(lk.link_id, q, p)
            self._entered += m

    def _transit(self) -> None:
        for n in np.unique(self.next_of[self.next_of >= 0]).tolist():
            who = np.flatnonzero(self.next_of == n)
            pre = inside_A(self.to_link(n, self.q[who]), self.links[n])
            who = who[pre]
            if who.size == 0:
                continue
            for k in np.unique(self.link_of[who]).tolist():
                cur = who[self.link_of[who] == k]
                ql = self.to_link(k, self.q[cur])
                go = cur[in_junction(ql, self.links[k], self.links[n])]
                if go.size:
                    self.link_of[go] = n
                    self.next_of[go] = self._draw_next(np.full(go.size, n))
                    self._transitions += int(go.size)

    def _exit(self) -> None:
        gone = np.zeros(self.n, dtype=bool)
        for k in np.unique(self.link_of).tolist():
            idx = np.flatnonzero(self.link_of == k)
            out = idx[beyond_exit(self.to_link(k, self.q[idx]), self.links[k])]
            gone[out] = True
        if gone.any():
            self._missed += int(np.count_nonzero(gone & (self.next_of >= 0)))
            self._exited += int(np.count_nonzero(gone))
            keep = ~gone
            self.q, self.p = self.q[keep], self.p[keep]
            self.link_of, self.next_of, self.vid = (
                self.link_of[keep],
                self.next_of[keep],
                self.vid[keep],
            )

    def states_in_link(self, link_id: str) -> tuple[FloatArray, FloatArray, np.ndarray]:
        """Positions, velocities (link frame) and ids of the vehicles on ``link_id``."""
        k = self.index[link_id]
        idx = np.flatnonzero(self.link_of == k)
        return self.to_link(k, self.q[idx]), self.p[idx] @ self.rot[k].T, self.vid[idx]
