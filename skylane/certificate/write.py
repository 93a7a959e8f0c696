"""Write a certificate into a directory: ``<stem>.html``, ``<stem>.md`` and ``<stem>-figures/``.

``<stem>`` is the analysed file's name without its extension. Each file is written to a
temporary name and renamed, so a reader (or a ground reading ``--certificate``) never sees
half a page. Returns what was written with the SHA-256 of each page: the HTML page's hash is
what ``skylane ground --certificate`` publishes.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from protocols.errors import UserError

from . import figures
from .model import CertificateInput
from .render_html import render_html
from .render_markdown import render_markdown


class ReportError(UserError, OSError):
    """The report directory cannot be written (one line naming it)."""


@dataclass(frozen=True)
class Written:
    """The files of one certificate and the SHA-256 of each page."""

    html: Path
    markdown: Path
    figures: tuple[Path, ...]
    html_sha256: str
    markdown_sha256: str


def figure_set(cert: CertificateInput) -> dict[str, str]:
    """Every figure of ``cert`` as SVG text, by name."""
    out: dict[str, str] = {}
    for s in cert.links:
        lid = s.link.link_id
        out[f"{lid}-tube"] = figures.tube(s)
        out[f"{lid}-lambda"] = figures.lambda_histogram(s)
        out[f"{lid}-capacity"] = figures.capacity(s)
    if cert.junctions:
        out["network"] = figures.network_plan([s.link for s in cert.links], cert.junctions)
    return out


def _put(path: Path, text: str) -> str:
    data = text.encode("utf-8")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ReportError(f"cannot write {path}: {exc.strerror}") from None
    return hashlib.sha256(data).hexdigest()


def write_certificate(cert: CertificateInput, out_dir: Path, stem: str) -> Written:
    """Render ``cert`` and write its pages and figures under ``out_dir`` (made if missing)."""
    fig_dir_name = f"{stem}-figures"
    fig_dir = out_dir / fig_dir_name
    try:
        fig_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"cannot make {fig_dir}: {exc.strerror}") from None
    figs = figure_set(cert)
    paths = []
    for name, svg in figs.items():
        path = fig_dir / f"{name}.svg"
        _put(path, svg)
        paths.append(path)
    html = out_dir / f"{stem}.html"
    md = out_dir / f"{stem}.md"
    html_sha = _put(html, render_html(cert, figs))
    md_sha = _put(md, render_markdown(cert, fig_dir_name))
    return Written(html, md, tuple(paths), html_sha, md_sha)
