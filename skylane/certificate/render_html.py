"""The certificate as one self-contained HTML page: inline CSS, inline SVG, no script, no fetch.

The only ``<script>`` is the JSON manifest (type ``application/json``, never executed) that
``skylane ground --certificate`` reads (protocols/wire/certificate.py). Figures come in as SVG
strings (``figures``); every other text is escaped here.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from html import escape

from protocols.wire.certificate import embed_html

from . import wording
from .model import CertificateInput, LinkSection

CSS = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 70em;
       padding: 0 1.5em; color: #1b1b1b; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { border-bottom: 2px solid #1f77b4; padding-bottom: 0.2em; margin-top: 2em; }
h3 { margin-top: 1.4em; }
table { border-collapse: collapse; margin: 0.6em 0; }
th, td { border: 1px solid #c8c8c8; padding: 0.25em 0.6em; vertical-align: top;
         text-align: left; }
th { background: #f0f4f8; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
code, .hash { font-family: ui-monospace, monospace; font-size: 0.92em; word-break: break-all; }
figure { margin: 0.8em 0; }
figure svg { max-width: 100%; height: auto; }
dl.assume dt { font-weight: 600; margin-top: 0.5em; }
dl.assume dd { margin-left: 1.5em; }
.lead { color: #444; }
"""


def _cell(text: str, numeric: bool = False) -> str:
    cls = ' class="num"' if numeric else ""
    return f"<td{cls}>{escape(text)}</td>"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]], numeric: set[int]) -> str:
    head = "".join(f"<th>{escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(_cell(c, k in numeric) for k, c in enumerate(row)) + "</tr>"
        for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _pairs(rows: Iterable[tuple[str, str]]) -> str:
    hashed = ' class="hash"'
    body = "".join(
        f"<tr><th>{escape(k)}</th><td{hashed if 'SHA-256' in k else ''}>{escape(v)}</td></tr>"
        for k, v in rows
    )
    return f"<table><tbody>{body}</tbody></table>"


def _figure(svg: str, caption: str) -> str:
    return f"<figure>{svg}<figcaption>{escape(caption)}</figcaption></figure>"


def _link(cert: CertificateInput, s: LinkSection, figs: Mapping[str, str]) -> str:
    lk = s.link
    lid = lk.link_id
    lam = s.lam
    parts = [
        f'<section class="link" id="link-{escape(lid)}">',
        f"<h2>Link {escape(lid)} v{lk.version}</h2>",
        "<h3>The tube and its set A</h3>",
        _figure(
            figs[f"{lid}-tube"],
            f"{lid}: the tube (walls) and the set A, d_hat_b inside "
            "every wall; left across v_hat with the entry slots, right in plan.",
        ),
        _pairs(wording.link_parameters(s)),
        "<h3>Safety constants</h3>",
        _table(wording.CONSTANT_HEADER, wording.constant_rows(s), {1, 2}),
        f"<p>c* is set by <code>{escape(s.binding)}</code>.</p>",
        "<h3>The lambda distribution</h3>",
        _figure(
            figs[f"{lid}-lambda"],
            f"{lid}: every trial of Prop. 1's lambda "
            f"({lam.trials} trials, seed {lam.seed}); the certificate uses the max.",
        ),
        "<h3>Capacity per closed loop</h3>",
        _figure(
            figs[f"{lid}-capacity"],
            f"{lid}: certified (Prop. 3, lines) and empirical "
            "(simulated, markers) sUAS per hour against the entry period.",
        ),
        _table(wording.AIRFRAME_HEADER, wording.airframe_rows(s), {1, 3, 5}),
        "<h3>Assumptions under which each number holds</h3>",
        '<dl class="assume">',
        *(f"<dt>{escape(k)}</dt><dd>{escape(v)}</dd>" for k, v in wording.assumptions(cert, s)),
        "</dl>",
        "</section>",
    ]
    return "\n".join(parts)


def render_html(cert: CertificateInput, figs: Mapping[str, str]) -> str:
    """The page. ``figs`` maps ``<link>-tube``, ``<link>-lambda``, ``<link>-capacity`` (and
    ``network`` for a network with junctions) to SVG text."""
    title = f"Link certificate: {cert.network}"
    hashes = [(s.link.link_id, f"v{s.link.version}", s.protocol_sha256) for s in cert.links]
    body = [
        f"<h1>{escape(title)}</h1>",
        '<p class="lead">What the analysis of this protocol document certifies, the '
        "numbers the paper prints beside ours, and the assumptions each holds under. "
        "Written by <code>skylane link check --report</code> (docs/certificate.md).</p>",
        '<section id="identity"><h2>The document</h2>',
        _pairs(wording.provenance_lines(cert)),
        _table(("link", "version", "protocol SHA-256 (as the ground publishes it)"), hashes, set()),
        "</section>",
        '<section id="summary"><h2>Summary</h2><ul>',
        *(f"<li>{escape(line)}</li>" for line in wording.summary(cert)),
        "</ul></section>",
        *(_link(cert, s, figs) for s in cert.links),
    ]
    if cert.junctions:
        body += [
            '<section id="junctions"><h2>Junctions</h2>',
            _figure(figs["network"], "The network in plan, every link in the first one's frame."),
            _table(wording.JUNCTION_HEADER, wording.junction_table(cert), {3, 4, 5}),
            f"<p>{escape(wording.junction_assumptions())}</p>",
            "</section>",
        ]
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{escape(title)}</title>\n<style>{CSS}</style>\n"
        f"{embed_html(cert.manifest())}\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )
