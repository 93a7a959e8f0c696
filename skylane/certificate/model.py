"""What a link certificate says: plain dataclasses, filled by ``build`` and read by the renderers.

One :class:`CertificateInput` per certificate: the document's provenance, one
:class:`LinkSection` per link (its safety constants, lambda, entry bound and a list of
:class:`AirframeRow`: the double integrator of the paper first, then any fitted closed loop an
airframe-aware analysis adds), and the junction verdicts of a network. Units are SI, rates in
sUAS per hour.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from protocols.control.lam import LambdaEstimate
from protocols.document.link import Link
from protocols.wire.certificate import MANIFEST_SCHEMA

DOUBLE_INTEGRATOR = "double integrator (the paper's model)"


@dataclass(frozen=True)
class Curve:
    """sUAS per hour against the entry period T.

    ``resolved`` (empirical curves): False where the search was pruned, so the value is a
    verified safe rate but not the largest (a lower bound). Empty: every point resolved.
    """

    periods_s: tuple[float, ...]
    per_hour: tuple[float, ...]
    resolved: tuple[bool, ...] = ()


@dataclass(frozen=True)
class AirframeRow:
    """One closed loop's figures for a link.

    Attributes
    ----------
    name : str
        The loop, e.g. ``DOUBLE_INTEGRATOR`` or ``"ArduPlane (fitted)"``.
    lambda_s : float
        The lambda used for the certified numbers (the max over the trials), s.
    certified_per_hour : float
        Prop. 3's rate at the link's entry period.
    best_period_s, best_per_hour : float
        The entry period with the highest certified rate, and that rate.
    lambda_trials_s : tuple of float
        Every trial's value (the histogram); empty if the analysis kept none.
    overshoot : float or None
        The simulated entries' peak H over c* (above 1: c* exceeded); None when not
        simulated (the double integrator: H never rises between entries, Theorem 1).
    certified, empirical : Curve or None
        Capacity curves; None when not computed.
    empirical_best_per_hour : float or None
        The best simulated safe rate, confirmed at half the step.
    assumptions : tuple of str
        What these numbers assume beyond the link-wide assumptions.
    """

    name: str
    lambda_s: float
    certified_per_hour: float
    best_period_s: float
    best_per_hour: float
    lambda_trials_s: tuple[float, ...] = ()
    overshoot: float | None = None
    certified: Curve | None = None
    empirical: Curve | None = None
    empirical_best_per_hour: float | None = None
    assumptions: tuple[str, ...] = ()


@dataclass(frozen=True)
class ConstantRow:
    """A safety constant: computed, as the paper prints it, and why they differ."""

    key: str
    label: str
    computed: float
    printed: float | None
    explanation: str


@dataclass
class LinkSection:
    """Everything the certificate says about one link (``airframes`` may be appended to)."""

    link: Link
    protocol_sha256: str
    constants: tuple[ConstantRow, ...]
    binding: str
    c_star: float
    r_star_m: float
    lam: LambdaEstimate
    kappa: float
    gamma: float
    m_max: int
    certified_per_hour: float
    entry_slots: int
    airframes: list[AirframeRow] = field(default_factory=list)


@dataclass(frozen=True)
class JunctionRow:
    """A junction's transition (protocols.control.entry.transition) and its verdict."""

    upstream: str
    downstream: str
    kappa: float
    gamma: float
    m_max: int
    verdict: str
    ramps_needed: int | None
    suggested_v_hat_mps: tuple[float, ...] | None
    loop: str = DOUBLE_INTEGRATOR


@dataclass(frozen=True)
class Provenance:
    """Which document was analysed: its canonical hash and its signature status.

    ``document_sha256`` is SHA-256 over the canonical JSON (RFC 8785) of the document (of the
    payload for a signed file, so it equals the envelope's ``payload_sha256``).
    ``signature`` is ``"unsigned"``, ``"signed, not verified"`` (no trust store given) or
    ``"signed, verified"`` (with a key of ``trust_dir``).
    """

    file_name: str
    kind: str  # "link", "network" or "signed link"
    document_sha256: str
    file_sha256: str
    signature: str
    key_id: str | None = None
    trust_dir: str | None = None


@dataclass
class CertificateInput:
    """A whole certificate; the renderers turn it into HTML and Markdown."""

    network: str
    provenance: Provenance
    links: list[LinkSection]
    junctions: list[JunctionRow]
    options: Mapping[str, Any]
    generated_utc: str
    command: str

    def manifest(self) -> dict[str, Any]:
        """The machine-readable summary embedded in both pages (protocols/wire/certificate.py)."""
        p = self.provenance
        return {
            "schema": MANIFEST_SCHEMA,
            "network": self.network,
            "generated_utc": self.generated_utc,
            "command": self.command,
            "document": {
                "file": p.file_name,
                "kind": p.kind,
                "canonical_sha256": p.document_sha256,
                "file_sha256": p.file_sha256,
                "signature": p.signature,
                "key_id": p.key_id,
            },
            "links": [
                {
                    "link": s.link.link_id,
                    "version": s.link.version,
                    "protocol_sha256": s.protocol_sha256,
                    "c_star": round(s.c_star, 6),
                    "lambda_s": round(s.lam.max_s, 6),
                    "m_max": s.m_max,
                    "entry_period_s": s.link.entry_period_s,
                    "certified_per_hour": round(s.certified_per_hour, 3),
                    "airframes": [a.name for a in s.airframes],
                }
                for s in self.links
            ],
            "junctions": [
                {
                    "from": j.upstream,
                    "to": j.downstream,
                    "loop": j.loop,
                    "verdict": j.verdict,
                    "m_max": j.m_max,
                }
                for j in self.junctions
            ],
        }
