"""The certificate's Markdown twin: the HTML page's text and tables, figures as SVG files beside it.

Same sentences and rows as the page (``wording``); the figures are linked as
``<figures_dir>/<name>.svg`` (relative), the manifest is a fenced ``json skylane-certificate``
block at the end (protocols/wire/certificate.py).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from protocols.wire.certificate import embed_markdown

from . import wording
from .model import CertificateInput, LinkSection


def _text(text: str) -> str:
    """Asterisks (c*, c1*) escaped so that they never read as emphasis."""
    return text.replace("*", "\\*")


def _esc(text: str) -> str:
    """Table-cell safe: asterisks and pipes escaped, no line breaks."""
    return _text(text).replace("|", "\\|").replace("\n", " ")


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(_esc(h) for h in header) + " |"]
    out.append("|" + "|".join("---" for _ in header) + "|")
    out += ["| " + " | ".join(_esc(c) for c in row) + " |" for row in rows]
    return out


def _pairs(rows: Iterable[tuple[str, str]]) -> list[str]:
    return _table(("", ""), ((k, f"`{v}`" if "SHA-256" in k else v) for k, v in rows))


def _link(cert: CertificateInput, s: LinkSection, figures_dir: str) -> list[str]:
    lid = s.link.link_id
    lam = s.lam
    out = [
        f"## Link {lid} v{s.link.version}",
        "",
        "### The tube and its set A",
        "",
        f"![{lid}: the tube and the set A, across v_hat and in plan]({figures_dir}/{lid}-tube.svg)",
        "",
        *_pairs(wording.link_parameters(s)),
        "",
        "### Safety constants",
        "",
        *_table(wording.CONSTANT_HEADER, wording.constant_rows(s)),
        "",
        f"c* is set by `{s.binding}`.",
        "",
        "### The lambda distribution",
        "",
        f"![{lid}: {lam.trials} lambda trials]({figures_dir}/{lid}-lambda.svg)",
        "",
        "### Capacity per closed loop",
        "",
        f"![{lid}: certified and empirical capacity]({figures_dir}/{lid}-capacity.svg)",
        "",
        *_table(wording.AIRFRAME_HEADER, wording.airframe_rows(s)),
        "",
        "### Assumptions under which each number holds",
        "",
    ]
    out += [f"- **{_text(k)}**: {_text(v)}" for k, v in wording.assumptions(cert, s)]
    return [*out, ""]


def render_markdown(cert: CertificateInput, figures_dir: str) -> str:
    """The Markdown twin; figures are expected at ``figures_dir/<name>.svg``."""
    hashes = [(s.link.link_id, f"v{s.link.version}", f"`{s.protocol_sha256}`") for s in cert.links]
    out = [
        f"# Link certificate: {cert.network}",
        "",
        "What the analysis of this protocol document certifies, the numbers the paper prints "
        "beside ours, and the assumptions each holds under. Written by "
        "`skylane link check --report` (docs/certificate.md); the HTML page beside it says the "
        "same with the figures inline.",
        "",
        "## The document",
        "",
        *_pairs(wording.provenance_lines(cert)),
        "",
        *_table(("link", "version", "protocol SHA-256 (as the ground publishes it)"), hashes),
        "",
        "## Summary",
        "",
        *(f"- {_text(line)}" for line in wording.summary(cert)),
        "",
    ]
    for s in cert.links:
        out += _link(cert, s, figures_dir)
    if cert.junctions:
        out += [
            "## Junctions",
            "",
            f"![the network in plan]({figures_dir}/network.svg)",
            "",
            *_table(wording.JUNCTION_HEADER, wording.junction_table(cert)),
            "",
            _text(wording.junction_assumptions()),
            "",
        ]
    out += ["## Machine-readable summary", "", embed_markdown(cert.manifest()), ""]
    return "\n".join(out)
