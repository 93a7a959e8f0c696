"""The ground journal (issue 18 items 1-2): every decision recorded before it is answered,
and a restarted ground that resumes without harm (versions go on, grants are honoured and
never given again, routes kept, open alerts stay open; one ground per journal)."""

from __future__ import annotations

import copy
import json
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ground_testkit import FakeClock, state_of

from ground.journal import events as ev
from ground.journal.events import Event, EventFilter
from ground.journal.recovery import MemoryJournal, recover
from ground.journal.sqlite_io import JournalError, JournalFile, JournalLocked, read_events
from ground.station import GroundStation
from protocols import Network, link_to_document
from skylane.cli import main


def station(network: Network, clock: FakeClock, journal: Any, **kw: Any) -> GroundStation:
    return GroundStation(network, clock=clock, lambda_for=lambda _: 2.0,
                         c_star_for=lambda _: 8.0, journal=journal, **kw)  # fmt: skip


def ask(st: GroundStation, link_id: str, vehicle: str, y_m: float = 0.0) -> dict[str, Any]:
    v_hat = st.broadcaster.links[link_id].v_hat_mps.tolist()
    body = {"vehicle": vehicle, "q_m": [[0.0, y_m, 0.0]], "p_mps": [v_hat]}
    reply: dict[str, Any] = json.loads(st.on_admission(link_id, json.dumps(body).encode()))
    return reply


class Crash(BaseException):
    """The ground process dying (nothing after it runs; not an Exception a guard catches)."""


class CrashAfter:
    """A journal that dies right after it has durably written an event of ``kind``."""

    def __init__(self, inner: JournalFile, kind: str) -> None:
        self.inner, self.kind = inner, kind

    def append(self, event: Event) -> Event:
        stored = self.inner.append(event)
        if event.kind == self.kind:
            raise Crash(stored.seq)
        return stored

    def events(self) -> list[Event]:
        return self.inner.events()


def test_every_decision_is_journaled_before_it_is_answered(demo_network, clock) -> None:
    journal = MemoryJournal()
    st = station(demo_network, clock, journal, routes={"u1": ("F1", "T1")})
    kinds = [e.kind for e in journal.events()]
    assert kinds[0] == ev.GROUND_START
    assert kinds.count(ev.PROTOCOL) == len(demo_network.links) and ev.ROUTE in kinds
    published = dict(st.protocol_publications())
    for e in journal.events():
        if e.kind == ev.PROTOCOL:  # the exact published bytes, signed or not
            key = next(k for k in published if f"/link/{e.link}/" in k)
            assert e.payload == published[key]
            assert e.doc["sha256"] == ev.sha256_hex(published[key])
    n = len(journal.events())
    grant = ask(st, "F1", "a")
    new = journal.events()[n:]
    assert [e.kind for e in new] == [ev.ADMISSION_REQUEST, ev.ADMISSION_DECISION]
    assert new[1].doc["slot_unix_s"] == grant["slot_unix_s"] and new[1].doc["granted"]
    assert new[1].doc["request_seq"] == new[0].seq and new[0].doc["vehicles"] == ["a"]
    bad = json.loads(st.on_admission("NOPE", b'{"vehicle": "a"}'))
    assert not bad["granted"] and journal.events()[-1].doc["reason"] == bad["reason"]
    reply, _ = st.on_route("u2", b'{"links": ["F1", "S1"]}')  # not a junction: refused
    assert not json.loads(reply)["ok"]
    last = journal.events()[-1]
    assert last.kind == ev.OPERATOR and last.doc["action"] == "route" and not last.doc["ok"]
    st.close()
    assert journal.events()[-1].kind == ev.GROUND_STOP


def test_restart_resumes_versions_routes_grants_and_open_alerts(
    demo_network, clock, tmp_path: Path
) -> None:
    path = tmp_path / "g.journal"
    link = demo_network.links["F1"]
    with JournalFile(path, demo_network.name) as journal:
        first = station(demo_network, clock, journal, routes={"u1": ("F1", "T1")})
        doc = copy.deepcopy(demo_network.links["T2"].document)
        doc["v_hat_mps"] = [15, 0, 0]
        reply, _ = first.on_swap("T2", json.dumps(doc).encode())
        swapped = json.loads(reply)["version"]
        first.on_route("u1", b'{"links": ["F2", "T1"]}')
        grants = [ask(first, "F1", v, y) for v, y in (("a", -3.0), ("b", 3.0), ("c", 0.0))]
        assert [g["granted"] for g in grants] == [True] * 3
        # a rogue inside F1 opens an alert episode
        first.on_state(state_of(link, "rogue", [50.0, 0.0, 0.0], [12.0, 0, 0], clock.t, 1).encode())
        assert [p[0].split("/")[-2] for p in first.tick()] == ["rogue"]
        versions = {lid: lk.version for lid, lk in first.broadcaster.links.items()}
        payloads = dict(first.protocol_publications())
        # no close(): the process died with the journal as it was
    with JournalFile(path, demo_network.name) as journal:
        clock.t += 1.0
        again = station(demo_network, clock, journal, routes={"u1": ("F1", "T1")})
        assert not again.recovered.clean_stop and again.recovered.starts == 1
        assert {lid: lk.version for lid, lk in again.broadcaster.links.items()} == versions
        assert dict(again.protocol_publications()) == payloads  # the same bytes, T2's swap too
        assert again.broadcaster.routes["u1"] == ("F2", "T1")  # the operator's route kept
        assert again.broadcaster.route_entry("u1")[1] == 2
        # the grants are honoured: a retry gets the very same slot, a newcomer a later one
        for g in grants:
            assert ask(again, "F1", g["vehicles"][0])["slot_unix_s"] == g["slot_unix_s"]
        later = ask(again, "F1", "d")
        assert later["granted"] and later["slot_unix_s"] > max(g["slot_unix_s"] for g in grants)
        # the rogue's episode is still open: seeing it again publishes nothing new
        again.on_state(state_of(link, "rogue", [60.0, 0.0, 0.0], [12.0, 0, 0], clock.t, 2).encode())
        assert again.tick() == []
        assert ("rogue", "rogue") in again.monitor.book.active()
        reply, _ = again.on_swap("T2", json.dumps(doc).encode())
        assert json.loads(reply)["version"] == swapped + 1  # never a repeated version
        again.close()
    assert recover(read_events(path)).clean_stop


def test_crash_between_grant_and_its_acknowledgement(demo_network, clock, tmp_path) -> None:
    """The ground dies after writing a grant and before the vehicle hears of it: the
    restarted ground gives the vehicle that slot when it asks again, never gives its place
    to anyone else, and never re-uses a protocol version."""
    path = tmp_path / "g.journal"
    m, period = demo_network.links["F1"].entries_per_period, demo_network.links["F1"].entry_period_s
    with JournalFile(path, demo_network.name) as journal:
        first = station(demo_network, clock, journal)
        granted = ask(first, "F1", "a", -3.0)
        doc = copy.deepcopy(demo_network.links["T1"].document)
        doc["v_hat_mps"] = [14, 0, 0]
        first.on_swap("T1", json.dumps(doc).encode())
        first.journal = CrashAfter(journal, ev.ADMISSION_DECISION)
        with pytest.raises(Crash):
            ask(first, "F1", "b", 3.0)  # the reply (the acknowledgement) is never sent
        used_versions = {lid: lk.version for lid, lk in first.broadcaster.links.items()}
    lost = [e for e in read_events(path) if e.kind == ev.ADMISSION_DECISION][-1].doc
    assert lost["granted"] and lost["vehicles"] == ["b"]
    with JournalFile(path, demo_network.name) as journal:
        clock.t += 0.5
        again = station(demo_network, clock, journal)
        retry = ask(again, "F1", "b", 3.0)
        assert retry["slot_unix_s"] == lost["slot_unix_s"]
        others = [ask(again, "F1", f"n{i}", 6.0 * (i % m) - 3.0) for i in range(2 * m)]
        slots = np.array([granted["slot_unix_s"], retry["slot_unix_s"]]
                         + [o["slot_unix_s"] for o in others if o["granted"]])  # fmt: skip
        for s in slots:  # still no window of T with more than M entries
            assert np.sum((slots >= s) & (slots < s + period)) <= m
        for lid, lk in again.broadcaster.links.items():
            assert lk.version >= used_versions[lid]
        doc["v_hat_mps"] = [13, 0, 0]
        reply, _ = again.on_swap("T1", json.dumps(doc).encode())
        assert json.loads(reply)["version"] == used_versions["T1"] + 1


def test_a_network_file_edited_while_down_gets_a_new_version(demo_network, clock, tmp_path):
    path = tmp_path / "g.journal"
    with JournalFile(path, demo_network.name) as journal:
        station(demo_network, clock, journal).close()
    edited = {**demo_network.links}
    doc = copy.deepcopy(demo_network.links["B1"].document)
    doc["v_hat_mps"] = [11, 0, 0]
    from protocols import parse_link

    edited["B1"] = parse_link(doc, "edited")
    net = Network(demo_network.name, edited, demo_network.document)
    with JournalFile(path, demo_network.name) as journal:
        again = station(net, clock, journal)
        b1 = again.broadcaster.links["B1"]
        assert b1.version == demo_network.links["B1"].version + 1
        assert link_to_document(b1)["v_hat_mps"] == [11, 0, 0]
        assert again.broadcaster.links["F1"].version == demo_network.links["F1"].version
        why = [e.doc["why"] for e in journal.events() if e.kind == ev.PROTOCOL and e.link == "B1"]
        assert why == ["start", "file changed"]


def test_one_ground_per_journal(demo_network, tmp_path, capsys) -> None:
    path = tmp_path / "g.journal"
    net_file = tmp_path / "net.json"
    net_file.write_text(json.dumps(demo_network.document))
    with JournalFile(path, demo_network.name):
        with pytest.raises(JournalLocked, match="another ground is running"):
            JournalFile(path, demo_network.name)
        code = main(["ground", "--network", str(net_file), "--journal", str(path), "--no-view"])
        err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "another ground is running" in err[0]
    with JournalFile(path, demo_network.name):  # released when the holder closed it
        pass
    with pytest.raises(JournalError, match="journal of network"):
        JournalFile(path, "elsewhere")


def test_refuses_what_is_not_a_journal_or_too_new(tmp_path) -> None:
    junk = tmp_path / "junk.journal"
    junk.write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(JournalError, match=r"junk\.journal"):
        JournalFile(junk, "net")
    with pytest.raises(JournalError, match="no such journal"):
        read_events(tmp_path / "missing.journal")
    newer = tmp_path / "newer.journal"
    JournalFile(newer, "net").close()
    with sqlite3.connect(newer) as conn:
        newer_version = str(ev.SCHEMA_VERSION + 1)
        conn.execute("UPDATE meta SET value = ? WHERE key = 'version'", (newer_version,))
    with pytest.raises(JournalError, match="newer than this skylane"):
        read_events(newer)


def _journal_with_events(path: Path) -> None:
    with JournalFile(path, "net") as j:
        j.append(Event(0, 100.0, ev.GROUND_START, doc={"network": "net", "resumed": False}))
        doc = {"version": 1, "sha256": ev.sha256_hex(b'{"v":1}'), "why": "start"}
        j.append(Event(0, 101.0, ev.PROTOCOL, link="L1", payload=b'{"v":1}', doc=doc))
        j.append(Event(0, 102.0, ev.ADMISSION_REQUEST, "u1", "L1", {"vehicles": ["u1", "u2"]}))
        j.append(Event(0, 103.0, ev.ALERT, "u3", "L1", {"kind": "stale", "reason": "no state"}))


def test_journal_command_lists_filters_and_exports(tmp_path, capsys) -> None:
    path = tmp_path / "g.journal"
    _journal_with_events(path)
    assert main(["journal", str(path), "--vehicle", "u2"]) == 0  # a member of the group
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1 and "admission_request" in out[0]
    assert main(["journal", str(path), "--link", "L1", "--kind", "alert", "--kind",
                 "protocol", "--format", "jsonl"]) == 0  # fmt: skip
    rows = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [r["kind"] for r in rows] == ["protocol", "alert"] and rows[0]["payload"] == '{"v":1}'
    assert main(["journal", str(path), "--since", "101.5", "--until", "1970-01-01T00:01:42Z",
                 "--format", "csv", "--out", str(tmp_path / "x.csv")]) == 0  # fmt: skip
    text = (tmp_path / "x.csv").read_text().splitlines()
    assert text[0].startswith("seq,t_unix_s,utc,kind") and len(text) == 2
    assert ",admission_request," in text[1]
    assert main(["journal", str(path), "--kind", "nonsense"]) == 2
    assert "not a journal kind" in capsys.readouterr().err
    assert main(["journal", str(path), "--since", "yesterday"]) == 2
    assert "ISO 8601" in capsys.readouterr().err


def test_filter_matches_group_members_and_time_bounds() -> None:
    e = Event(1, 10.0, ev.ADMISSION_DECISION, "a", "L", {"vehicles": ["a", "b"]})
    assert EventFilter(vehicle="b").matches(e) and not EventFilter(vehicle="c").matches(e)
    assert EventFilter(since_unix_s=10.0, until_unix_s=10.0).matches(e)
    assert not EventFilter(since_unix_s=10.5).matches(e)
    assert not EventFilter(kinds=(ev.ALERT,)).matches(e)


def test_an_aircraft_inside_on_its_grant_gets_it_again(demo_network, clock, tmp_path) -> None:
    """A restarted executor (require admission) asks again from inside the link, long after
    its slot: a restarted ground answers with the grant it kept, not a new, later slot."""
    path = tmp_path / "g.journal"
    link = demo_network.links["F1"]
    with JournalFile(path, demo_network.name) as journal:
        first = station(demo_network, clock, journal)
        grant = ask(first, "F1", "a")
    clock.t += 3 * link.entry_period_s
    with JournalFile(path, demo_network.name) as journal:
        again = station(demo_network, clock, journal)
        again.on_state(state_of(link, "a", [80.0, 0.0, 0.0], [12.0, 0, 0], clock.t, 1).encode())
        assert again.tick() == []  # authorised by the kept grant: not a rogue
        assert ask(again, "F1", "a")["slot_unix_s"] == grant["slot_unix_s"]
        assert ask(again, "F1", "z")["slot_unix_s"] >= clock.t  # a newcomer: a new slot
