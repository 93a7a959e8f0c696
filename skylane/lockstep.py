"""The lockstep harness: the SITL core and onboard executors wired in memory, on simulated time.

No sockets: the SITL core (:class:`sitl.core.Sitl`, or a subclass such as the demo's
``WorldSitl``) hands its datagrams to a sink, and each executor's
:class:`~onboard.autopilot.mavlink_io.MavlinkLink` (the real one, with its encoder, decoder
and signing) sends its frames to memory. :class:`LockstepHarness` moves them between the two
(:meth:`~LockstepHarness.exchange`), meets each autopilot as :func:`onboard.startup.start`
does (:meth:`~LockstepHarness.meet`), and builds each :class:`~onboard.runner.Runner` on the
SITL's clock (:meth:`~LockstepHarness.runner`), with any
:class:`~onboard.ports.ZenohPort` (an in-memory bus, or none). The caller steps it: advance
the SITL, exchange, tick the runners, exchange. Deterministic for a seed.

Used by ``skylane demo --fast`` (:mod:`skylane.demo.fast`) and by the closed-loop tests
(tests/onboard/lockstep_kit.py).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Generic, TypeVar

from onboard.autopilot.adapters import envelope_param_names, stream_requests
from onboard.autopilot.mavlink_io import MavlinkLink
from onboard.config import RunnerConfig
from onboard.ports import ZenohPort
from onboard.runner import Runner
from onboard.startup import build_runner
from protocols.wire.endpoints import parse_endpoint
from sitl.core import Sitl

S = TypeVar("S", bound=Sitl)
#: what the executors' links are labelled with (they open no socket)
MEMORY_ENDPOINT = "udpin://127.0.0.1:1"


class LockstepHarness(Generic[S]):
    """A SITL core and the executors' MAVLink links, exchanging frames in memory.

    Parameters
    ----------
    make_sitl : callable
        Builds the SITL given the sink of its datagrams, ``sink(vehicle_index, data)``.
    epoch_unix_s : float
        The executors' Unix time at simulated time 0 (their clock is epoch + sitl.time_s).
    param_timeout_s : float
        Simulated seconds :meth:`meet` waits for the envelope parameters (as ``start``).
    """

    def __init__(
        self,
        make_sitl: Callable[[Callable[[int, bytes], None]], S],
        epoch_unix_s: float,
        *,
        param_timeout_s: float = 3.0,
    ) -> None:
        self.epoch_unix_s = epoch_unix_s
        self.param_timeout_s = param_timeout_s
        self.links: dict[int, MavlinkLink] = {}
        #: vehicles whose telemetry is not delivered (a lost link, in tests)
        self.muted: set[int] = set()
        self._to_sitl: dict[int, list[bytes]] = {}
        self._from_sitl: dict[int, list[bytes]] = {}
        self._asked_s: dict[int, float] = {}
        self.sitl: S = make_sitl(self._from_sitl_sink)

    def _from_sitl_sink(self, index: int, data: bytes) -> None:
        self._from_sitl.setdefault(index, []).append(data)

    def now(self) -> float:
        """The executors' clock: Unix seconds of the SITL's simulated time."""
        return self.epoch_unix_s + self.sitl.time_s

    def attach(self, index: int) -> MavlinkLink:
        """A MAVLink link to SITL vehicle ``index`` (0-based), on the simulated clock."""
        out = self._to_sitl.setdefault(index, [])
        mav = MavlinkLink(parse_endpoint(MEMORY_ENDPOINT), clock=self.now, sink=out.append)
        self.links[index] = mav
        return mav

    def detach(self, index: int) -> None:
        """Forget vehicle ``index``'s link (its executor has stopped)."""
        self.links.pop(index, None)
        self._to_sitl.pop(index, None)
        self._asked_s.pop(index, None)

    def outbox(self, index: int) -> list[bytes]:
        """The frames vehicle ``index``'s executor sent since the last exchange."""
        return list(self._to_sitl.get(index, ()))

    def exchange(self) -> None:
        """The executors' frames to the SITL, then the SITL's to the executors."""
        self.flush_to_sitl()
        self.flush_to_executors()

    def flush_to_sitl(self) -> None:
        for index, out in self._to_sitl.items():
            frames = list(out)
            out.clear()
            for data in frames:
                self.sitl.receive(index, data)

    def flush_to_executors(self) -> None:
        """Feed each attached link its datagrams; a detached or muted vehicle's are dropped."""
        inbox, self._from_sitl = self._from_sitl, {}
        for index, frames in inbox.items():
            mav = self.links.get(index)
            if mav is None or index in self.muted:
                continue
            for data in frames:
                mav.feed(data, datagram=True)

    def meet(self, index: int) -> bool:
        """One step of meeting vehicle ``index``'s autopilot, as ``onboard.startup.start``
        does: our HEARTBEAT until the autopilot's is heard, then the telemetry streams and
        the envelope parameters asked for once. True once the parameters are in, or
        ``param_timeout_s`` after they were asked for."""
        mav = self.links[index]
        mav.send_heartbeat()
        status = mav.store.status
        if status is None or status.kind is None:
            return False
        if index not in self._asked_s:
            self._ask(index)
        done = all(n in mav.store.params for n in envelope_param_names(status.kind))
        return done or self.sitl.time_s - self._asked_s[index] > self.param_timeout_s

    def meet_all(self, step_s: float, *, settle_steps: int = 4, max_steps: int = 100) -> None:
        """Meet every attached autopilot at once: HEARTBEATs until every one is heard, then
        the streams and envelope parameters asked for, and ``settle_steps`` steps of
        ``step_s`` for the answers (the SITL answers within one)."""
        for _ in range(max_steps):
            for mav in self.links.values():
                mav.send_heartbeat()
            self._step(step_s)
            if all(m.store.status is not None for m in self.links.values()):
                break
        else:
            raise RuntimeError(f"not every autopilot answered within {max_steps} steps")
        for index in self.links:
            self._ask(index)
        for _ in range(settle_steps):
            self._step(step_s)

    def _ask(self, index: int) -> None:
        """Ask vehicle ``index``'s autopilot (heard) for the streams and envelope parameters."""
        mav = self.links[index]
        status = mav.store.status
        if status is None or status.kind is None:
            raise RuntimeError(f"vehicle {index}: not an autopilot skylane drives ({status})")
        self._asked_s[index] = self.sitl.time_s
        for request in stream_requests():
            mav.send_command(request)
        for name in envelope_param_names(status.kind):
            mav.request_param(name)

    def _step(self, step_s: float) -> None:
        self.flush_to_sitl()
        self.sitl.advance(step_s)
        self.flush_to_executors()

    def runner(self, index: int, cfg: RunnerConfig, zio: ZenohPort | None = None) -> Runner:
        """The executor of vehicle ``index`` (met), on the simulated clock."""
        return build_runner(cfg, self.links[index], zio, clock=self.now)
