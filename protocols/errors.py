"""Typed errors a user can cause. Each carries every problem found, not just the first."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Problem:
    """One reason a document is refused.

    Attributes
    ----------
    field : str
        Dotted path of the offending field (``walls.b_m``, ``links[2].v_hat_mps``), or ``""``
        for the document as a whole.
    reason : str
        Human-readable reason, phrased so that ``f"{field}: {reason}"`` reads as a sentence.
    """

    field: str
    reason: str

    def __str__(self) -> str:
        return f"{self.field}: {self.reason}" if self.field else self.reason


class ProtocolRejected(ValueError):
    """A protocol or network document failed validation; ``problems`` lists every reason."""

    def __init__(self, problems: list[Problem] | tuple[Problem, ...], source: str = "") -> None:
        self.problems: tuple[Problem, ...] = tuple(problems)
        self.source = source
        prefix = f"{source}: " if source else ""
        super().__init__("; ".join(prefix + str(p) for p in self.problems) or "rejected")

    def lines(self) -> list[str]:
        """One ``SOURCE: field: reason`` line per problem, for the command line."""
        prefix = f"{self.source}: " if self.source else ""
        return [prefix + str(p) for p in self.problems]


class LinkInfeasible(ValueError):
    """A link or junction whose safety conditions cannot be met (e.g. T <= lambda)."""
