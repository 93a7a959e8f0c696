"""The fault-injection flags of `skylane demo` and `skylane sitl`: documented, and a bad value
is one clear line with exit status 2 before anything starts."""

from __future__ import annotations

import pytest

from skylane.cli import main

FLAGS = ("--loss", "--delay-ms", "--jitter-ms", "--duplicate", "--reorder", "--fault-seed")


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("command", ["demo", "sitl"])
def test_help_documents_the_fault_flags(capsys: pytest.CaptureFixture[str], command: str) -> None:
    code, out, _ = run(capsys, command, "--help")
    assert code == 0
    for flag in FLAGS:
        assert flag in out
    assert "Fault injection" in out


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("demo", "--loss", "1.5"), "--loss"),
        (("demo", "--duplicate", "-0.1"), "--duplicate"),
        (("demo", "--jitter-ms", "-5"), "--jitter-ms"),
        (("demo", "--reorder", "nan"), "--reorder"),
        (("sitl", "--loss", "1.5"), "--loss"),
        (("sitl", "--delay-ms", "-1"), "--delay-ms"),
        (("sitl", "--fault-seed", "-3"), "--fault-seed"),
    ],
)
def test_bad_values_exit_2_with_one_clear_line(
    capsys: pytest.CaptureFixture[str], args: tuple[str, ...], words: str
) -> None:
    code, _, err = run(capsys, *args)
    assert code == 2
    lines = [line for line in err.splitlines() if line.startswith("Error")]
    assert len(lines) == 1 and words in lines[0], err


def test_fast_mode_refuses_fault_injection(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, "demo", "--fast", "--loss", "0.2", "--out", "/nonexistent/x")
    assert code == 2
    assert "--fast has none" in err and err.count("\n") == 1
