"""The link certificate (`skylane link check --report`), its reference on the wire, and the
ground that publishes it (`skylane ground --certificate`) to an executor that logs it.

Lean: lambda from a few trials, the empirical curve over two periods of one simulated
minute, one in-process Zenoh exchange on 127.0.0.1.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import shutil
import socket
import time
from html import escape
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ground.broadcaster import Broadcaster
from ground.certificates import Certificates, read_certificate
from protocols import Network, load_link, parse_link
from protocols.control.lam import estimate_lambda
from protocols.control.safety import safety_constants
from protocols.document.loader import link_to_document
from protocols.wire import topics
from protocols.wire.canonical import canonical_json
from protocols.wire.certificate import (
    CertificateError,
    embed_html,
    embed_markdown,
    extract_manifest,
    parse_certificate_ref,
    published_protocol_sha256,
)
from protocols.wire.keys import generate_private_key, load_private_key, write_key_pair
from protocols.wire.signing import Signer, sign_document
from skylane.certificate import build, figures
from skylane.certificate.model import CertificateInput
from skylane.certificate.provenance import describe
from skylane.certificate.render_html import render_html
from skylane.certificate.render_markdown import render_markdown
from skylane.certificate.write import figure_set, write_certificate
from skylane.cli import main
from skylane.commands.link import junction_reports, report_link
from tests.kit.waiting import wait_for

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "examples" / "paper-link.json"
NETWORK = ROOT / "examples" / "network-demo.json"
DOCS = ROOT / "docs" / "certificate"
WHEN = "2026-01-01T00:00:00Z"


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    """``skylane ARGS`` in-process: exit status and stderr."""
    code = main(list(args))
    return code, capsys.readouterr().err


def _certificate(path: Path, trials: int = 6, hours: float = 0.0) -> CertificateInput:
    from skylane.certificate.provenance import load_document

    doc = load_document(path)
    network = (
        doc if isinstance(doc, Network) else Network(name=doc.network, links={doc.link_id: doc})
    )
    reports = {
        lid: report_link(lk, trials=trials, seed=0, entry_speed_error_mps=2.0)
        for lid, lk in network.links.items()
    }
    options = {"trials": trials, "seed": 0, "entry_speed_error_mps": 2.0, "report_hours": hours,
               "report_periods_s": "10,20", "max_group": 4, "dt_s": 0.5}  # fmt: skip
    return build.certificate_input(
        network, reports, junction_reports(network, reports), describe(path),
        options=options, command="test", hours=hours, periods_s=[5.0, 10.0, 20.0, 30.0],
        empirical_periods_s=[10.0, 20.0], max_group=4, dt_s=0.5, workers=1, when_utc=WHEN,
    )  # fmt: skip


@pytest.fixture(scope="module")
def paper_cert() -> CertificateInput:
    return _certificate(PAPER, hours=60.0 / 3600.0)


def test_the_page_says_every_constant_with_the_papers_value_and_why(
    paper_cert: CertificateInput,
) -> None:
    figs = figure_set(paper_cert)
    html = render_html(paper_cert, figs)
    md = render_markdown(paper_cert, "figs")
    link = load_link(PAPER)
    c = safety_constants(link)
    for key in ("c1_star", "c2_star", "c3_star", "c_star"):
        for page in (html, md.replace("\\*", "*")):
            assert f"{getattr(c, key):.4f}" in page
            assert f"{c.printed[key]:.4f}" in page
    for text in c.explanations.values():  # the HTML escapes quotes, the Markdown asterisks
        assert escape(text) in html
        assert text.replace("*", "\\*").replace("|", "\\|") in md
    # self-contained: the figures inline, nothing fetched, no script but the JSON manifest
    assert html.count("<svg") == 3 and set(figs) == {"L1-tube", "L1-lambda", "L1-capacity"}
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", html)
    assert re.findall(r"<script[^>]*>", html) == [
        '<script type="application/json" id="skylane-certificate">'
    ]
    for name in figs:
        assert f"(figs/{name}.svg)" in md
    # both pages carry the same manifest, with the document's canonical hash
    digest = hashlib.sha256(canonical_json(json.loads(PAPER.read_bytes()))).hexdigest()
    for page in (html, md):
        manifest = extract_manifest(page)
        assert manifest["document"]["canonical_sha256"] == digest
        assert manifest["links"][0]["protocol_sha256"] == digest
        assert manifest["document"]["signature"] == "unsigned"


def test_rendering_is_a_function_of_the_analysis(paper_cert: CertificateInput) -> None:
    first = render_html(paper_cert, figure_set(paper_cert))
    again = render_html(paper_cert, figure_set(paper_cert))
    assert first == again
    later = CertificateInput(**{**paper_cert.__dict__, "generated_utc": "2027-01-01T00:00:00Z"})
    assert render_html(later, figure_set(later)).replace("2027-01-01", "2026-01-01") == first


def test_the_lambda_histogram_holds_every_trial_and_the_curves_their_points(
    paper_cert: CertificateInput,
) -> None:
    s = paper_cert.links[0]
    row = s.airframes[0]
    assert len(row.lambda_trials_s) == s.lam.trials == 6
    assert max(row.lambda_trials_s) == pytest.approx(s.lam.max_s, rel=1e-12)
    assert float(np.median(row.lambda_trials_s)) == pytest.approx(s.lam.median_s, rel=1e-12)
    # certified: Prop. 3 at T = 20 s is what `link check` reports
    assert row.certified is not None
    assert row.certified.per_hour[row.certified.periods_s.index(20.0)] == s.certified_per_hour
    # empirical: one simulated minute per cell found safe groups at both periods
    assert row.empirical is not None and row.empirical.periods_s == (10.0, 20.0)
    assert all(y > 0 for y in row.empirical.per_hour)
    svg = figures.capacity(s)
    assert svg.count("empirical") >= 1 and "certified" in svg


def test_an_airframe_row_appended_by_another_analysis_is_drawn(
    paper_cert: CertificateInput,
) -> None:
    from dataclasses import replace

    from skylane.certificate.model import AirframeRow, Curve

    s = replace(paper_cert.links[0], airframes=list(paper_cert.links[0].airframes))
    s.airframes.append(
        AirframeRow("fitted loop X", 4.0, 360.0, 8.0, 900.0, (3.5, 4.0), 0.12,
                    Curve((10.0, 20.0), (720.0, 360.0)), None, None, ("X lags u by 1 s",))
    )  # fmt: skip
    cert = CertificateInput(**{**paper_cert.__dict__, "links": [s]})
    html = render_html(cert, figure_set(cert))
    assert "fitted loop X" in html and "<td>0.12</td>" in html and "X lags u by 1 s" in html
    assert "fitted loop X: 2 trials" in figures.lambda_histogram(s)


def test_a_network_certificate_has_every_junction_verdict_and_the_plan() -> None:
    cert = _certificate(NETWORK, trials=2)
    # the per-link figures are the paper link's (tested above); the plan is the network's own
    figs = {f"{s.link.link_id}-{k}": "<svg></svg>" for s in cert.links
            for k in ("tube", "lambda", "capacity")}  # fmt: skip
    figs["network"] = figures.network_plan([s.link for s in cert.links], cert.junctions)
    html = render_html(cert, figs)
    assert len(cert.junctions) == 7 and html.count("<svg") == 3 * 8 + 1
    for j in cert.junctions:
        assert f"<td>{j.upstream}</td><td>{j.downstream}</td>" in html
    assert "needs a ramp link" in html  # B1 -> S2 in examples/network-demo.json
    assert "[10.0, 0.0, 0.0]" in html  # its suggested ramp v_hat
    manifest = extract_manifest(html)
    assert [e["link"] for e in manifest["links"]] == [s.link.link_id for s in cert.links]
    for e, s in zip(manifest["links"], cert.links, strict=True):
        assert (
            e["protocol_sha256"]
            == hashlib.sha256(canonical_json(link_to_document(s.link))).hexdigest()
        )


def test_a_signed_file_is_certified_with_its_key_id_verified_or_not(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pair = write_key_pair(tmp_path / "keys")

    signed = tmp_path / "signed.json"
    envelope = sign_document(json.loads(PAPER.read_bytes()), load_private_key(pair.private_path))
    signed.write_bytes(canonical_json(envelope))
    trust = tmp_path / "trust"
    trust.mkdir()
    shutil.copy(pair.public_path, trust)
    digest = hashlib.sha256(canonical_json(json.loads(PAPER.read_bytes()))).hexdigest()
    p = describe(signed)
    assert (p.signature, p.key_id, p.document_sha256) == (
        "signed, not verified",
        envelope["key_id"],
        digest,
    )
    assert describe(signed, trust).signature == "signed, verified"
    other = tmp_path / "other"
    other.mkdir()
    with pytest.raises(Exception, match="unknown key"):
        describe(signed, other)
    out = tmp_path / "out"
    check = ["link", "check", str(signed), "--trials", "2", "--report", str(out)]
    code, err = run(capsys, *check, "--report-hours", "0", "--trust", str(trust))
    assert code == 0, err
    page = (out / "signed.html").read_text()
    assert "signed, verified" in page and envelope["key_id"] in page
    code, err = run(capsys, *check, "--report-hours", "0", "--trust", str(other))
    assert code == 2 and "unknown key" in err
    code, err = run(capsys, "link", "check", str(PAPER), "--trust", str(trust))
    assert code == 2 and "--trust DIR needs --report DIR" in err
    code, err = run(capsys, *check, "--report-periods-s", "10,20.2")
    assert code == 2 and "not a multiple of 0.5 s" in err


def test_the_committed_certificate_is_of_the_current_protocol_and_analysis() -> None:
    """docs/certificate/ holds `skylane link check examples/paper-link.json --report
    docs/certificate`'s output; regenerate it when this fails (docs/certificate.md)."""
    html = (DOCS / "paper-link.html").read_text()
    md = (DOCS / "paper-link.md").read_text()
    manifest = extract_manifest(html)
    assert extract_manifest(md) == manifest
    link = load_link(PAPER)
    entry = manifest["links"][0]
    assert (
        entry["protocol_sha256"]
        == hashlib.sha256(canonical_json(link_to_document(link))).hexdigest()
    )
    assert entry["c_star"] == round(safety_constants(link).c_star, 6)
    lam = estimate_lambda(link, trials=64, seed=0)  # `link check`'s defaults, as committed
    assert entry["lambda_s"] == round(lam.max_s, 6)
    rep = report_link(link, trials=64, seed=0, entry_speed_error_mps=2.0)
    assert (entry["m_max"], entry["certified_per_hour"]) == (rep.m_max, rep.certified_per_hour)
    for name in re.findall(r"\]\((paper-link-figures/[^)]+\.svg)\)", md):
        assert (DOCS / name).read_text().startswith("<svg")


# ----------------------------------------------------------------------------- on the wire
def test_manifest_blocks_round_trip_and_bad_ones_are_refused() -> None:
    manifest = {"schema": "skylane.certificate/1", "network": "n", "note": "</script> & <b>",
                "links": [{"link": "L1", "version": 2, "protocol_sha256": "a" * 64}]}  # fmt: skip
    assert extract_manifest(f"<html>{embed_html(manifest)}</html>") == manifest
    assert "</script> &" not in embed_html(manifest)
    assert extract_manifest(f"# x\n\n{embed_markdown(manifest)}\n") == manifest
    with pytest.raises(CertificateError, match="no skylane-certificate block"):
        extract_manifest("<html></html>", "f.html")
    bad = {**manifest, "links": [{"link": "L1", "version": 2, "protocol_sha256": "xyz"}]}
    with pytest.raises(CertificateError, match=r"links\[0\]"):
        extract_manifest(embed_html(bad))
    with pytest.raises(CertificateError, match="schema"):
        extract_manifest(embed_html({**manifest, "schema": "other/1"}))


def _cert_file(tmp_path: Path, cert: CertificateInput) -> Path:
    return write_certificate(cert, tmp_path / "cert", "paper-link").html


def test_the_ground_names_the_certificate_of_each_published_protocol(
    tmp_path: Path, paper_cert: CertificateInput
) -> None:
    page = _cert_file(tmp_path, paper_cert)
    network = Network(name="purdue-demo", links={"L1": load_link(PAPER)})
    for signer in (None, Signer(generate_private_key())):
        b = Broadcaster(network, signer=signer)
        certs = Certificates.load([page], network)
        [ref_pub] = certs.follow(b.protocol_publications())
        assert ref_pub[0] == topics.certificate_key("purdue-demo", "L1")
        ref = parse_certificate_ref(ref_pub[1], "purdue-demo")
        assert isinstance(ref, dict)
        assert ref["certificate_sha256"] == hashlib.sha256(page.read_bytes()).hexdigest()
        assert ref["protocol_sha256"] == published_protocol_sha256(b.protocol_publications()[0][1])
        assert certs.follow(b.protocol_publications()) == []  # unchanged: nothing new to put
        doc = dict(link_to_document(b.links["L1"]), v_max_mps=24)
        b.swap(doc)
        [after] = certs.follow(b.protocol_publications())
        swapped = parse_certificate_ref(after[1])
        assert isinstance(swapped, dict)
        assert swapped["certificate_sha256"] is None and swapped["version"] == 2
        assert certs.current() == [after]


def test_the_ground_refuses_a_certificate_of_another_network_or_link(
    tmp_path: Path, paper_cert: CertificateInput, capsys: pytest.CaptureFixture[str]
) -> None:
    page = _cert_file(tmp_path, paper_cert)
    other = Network(name="elsewhere", links={"L1": parse_link(
        dict(json.loads(PAPER.read_bytes()), network="elsewhere"))})  # fmt: skip
    with pytest.raises(CertificateError, match="for network 'purdue-demo'"):
        read_certificate(page, other)
    l2 = parse_link(dict(json.loads(PAPER.read_bytes()), link="L2"))
    with pytest.raises(CertificateError, match="L1 that 'purdue-demo' does not have"):
        read_certificate(page, Network(name="purdue-demo", links={"L2": l2}))
    code, err = run(capsys, "ground", "--network", str(PAPER), "--no-journal",
                    "--certificate", str(PAPER))  # fmt: skip
    assert code == 2 and "no skylane-certificate block" in err
    assert len(err.strip().splitlines()) == 1


def _listen_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.timeout(60)
def test_an_executor_logs_the_certificate_its_protocol_was_flown_under(
    tmp_path: Path, paper_cert: CertificateInput, caplog: pytest.LogCaptureFixture
) -> None:
    from ground.station import GroundStation
    from ground.zenoh_io import GroundNode, open_session
    from onboard.zenoh_io import ZenohIO
    from protocols.wire.endpoints import EndpointError
    from protocols.wire.zenoh_config import ZenohSettings

    page = _cert_file(tmp_path, paper_cert)
    sha = hashlib.sha256(page.read_bytes()).hexdigest()
    network = Network(name="purdue-demo", links={"L1": load_link(PAPER)})
    station = GroundStation(network, clock=time.time, lambda_for=lambda _: 3.0)
    for attempt in range(3):  # a port taken between the probe and the listen: try another
        endpoint = f"tcp/127.0.0.1:{_listen_port()}"
        try:
            session = open_session(ZenohSettings(listen=[endpoint]))
            break
        except EndpointError:
            if attempt == 2:
                raise
    with session, GroundNode(station, session, Certificates.load([page], network)) as node:
        zio = ZenohIO("purdue-demo", "uav1", clock=time.time,
                      settings=ZenohSettings(connect=(endpoint,)))  # fmt: skip
        with caplog.at_level(logging.INFO, "skylane.onboard.zenoh"), zio:
            zio.watch_links(["L1"])  # a late joiner: the reference comes by its get
            got = wait_for(lambda: zio.certificates.get("L1"), 15, "the certificate reference")
            assert got["certificate_sha256"] == sha and got["version"] == 1
            assert any(sha in r.getMessage() and "L1 v1" in r.getMessage()
                       for r in caplog.records)  # fmt: skip
            doc = dict(link_to_document(network.links["L1"]), v_max_mps=24)
            reply, pubs = station.on_swap("L1", json.dumps(doc).encode())
            assert json.loads(reply)["ok"]
            node.publish(pubs)  # the swapped protocol, then its reference: no certificate
            gone = wait_for(
                lambda: (r := zio.certificates.get("L1")) and r["version"] == 2 and r,
                15, "the swapped protocol's reference",
            )  # fmt: skip
            assert gone["certificate_sha256"] is None


def test_the_airframe_analysis_of_link_check_becomes_rows_and_curves(
    paper_cert: CertificateInput,
) -> None:
    from dataclasses import replace

    from skylane.analysis.certify import analyse_link
    from skylane.certificate.airframes import add_empirical, append_analyses

    link = load_link(PAPER)
    a = analyse_link(link, "arducopter", trials=4, entry_copies=1, entry_duration_s=20.0)
    s = replace(paper_cert.links[0], airframes=list(paper_cert.links[0].airframes))
    rows: list[Any] = []
    analyses = {"arducopter": ({"L1": a}, [])}
    append_analyses([s], rows, analyses, [10.0, 20.0, 40.0], 4)
    add_empirical([s], analyses, [20.0], max_group=2, entry_speed_error_mps=2.0,
                  hours=10.0 / 3600.0, seed=0)  # fmt: skip
    row = s.airframes[1]
    assert row.name == "arducopter (closed loop)" and row.lambda_s == a.lam.lam.max_s
    assert row.overshoot == pytest.approx(a.entry_h_max / a.constants.c_star)
    assert row.certified_per_hour == a.m_max * 3600.0 / link.entry_period_s
    assert row.certified is not None and row.certified.periods_s == (10.0, 20.0, 40.0)
    assert row.certified.per_hour[1] == row.certified_per_hour  # the curve at the link's T
    assert row.empirical is not None and row.empirical.periods_s == (20.0,)
    assert any(a.verdict in text for text in row.assumptions)
