"""The chaos steps' notation (``PART@T[+DOWN]``), fast: in the default suite."""

from __future__ import annotations

import pytest

from skylane.demo.chaos import ChaosStep, parse_step


def test_parse_step_reads_steps_and_names_bad_ones() -> None:
    assert parse_step("ground@60+10") == ChaosStep("ground", 60.0, 10.0)
    assert parse_step("host1@5") == ChaosStep("host1", 5.0, 5.0)
    for bad in ("ground", "ground@x", "world@5", "host@5", "ground@5+-1"):
        with pytest.raises(ValueError, match="PART"):
            parse_step(bad)
