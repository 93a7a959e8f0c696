"""``skylane keys`` and ``skylane protocol``: files, modes, exit codes and messages."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from protocols.wire.keys import load_public_key
from protocols.wire.signing import key_id_of
from skylane.cli import main

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "examples" / "paper-link.json"
BAD_LINKS = ROOT / "tests" / "data" / "bad-links"
BAD_PROTOCOLS = ROOT / "tests" / "data" / "bad-protocols"
TEST_TRUST = ROOT / "tests" / "data" / "keys" / "trust"


def run(capsys: pytest.CaptureFixture[str], *args: Any) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def keyring(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[Path, Path, str]:
    """(private key file, trust directory holding its .pub, key id)."""
    code, out, _ = run(capsys, "keys", "new", "--out", tmp_path / "ground")
    assert code == 0
    key_id = out.strip()
    trust = tmp_path / "trust"
    trust.mkdir()
    pub = tmp_path / "ground" / f"{key_id}.pub"
    (trust / pub.name).write_bytes(pub.read_bytes())
    return tmp_path / "ground" / f"{key_id}.key", trust, key_id


def _link_file(tmp_path: Path, **changes: Any) -> Path:
    doc = json.loads(PAPER.read_text())
    doc.update(changes)
    path = tmp_path / "link.json"
    path.write_text(json.dumps(doc))
    return path


def test_keys_new_writes_a_0600_private_key_and_a_pub_named_by_key_id(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run(capsys, "keys", "new", "--out", tmp_path / "k")
    assert code == 0
    key_id = out.strip()
    assert len(key_id) == 16 and int(key_id, 16) >= 0
    private, public = tmp_path / "k" / f"{key_id}.key", tmp_path / "k" / f"{key_id}.pub"
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    assert key_id_of(load_public_key(public)) == key_id
    assert "keep it secret" in err
    # a second key into the same directory: a new pair, the first untouched
    before = private.read_bytes()
    code, out2, _ = run(capsys, "keys", "new", "--out", tmp_path / "k")
    assert code == 0 and out2.strip() != key_id and private.read_bytes() == before
    assert run(capsys, "keys", "id", private)[1].strip() == key_id
    assert run(capsys, "keys", "id", public)[1].strip() == key_id


def test_keys_new_into_a_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "f").write_text("x")
    code, out, err = run(capsys, "keys", "new", "--out", tmp_path / "f")
    assert code == 2 and out == ""
    assert "is a file" in err


def test_sign_then_verify_exits_0_with_a_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], keyring: tuple[Path, Path, str]
) -> None:
    key, trust, key_id = keyring
    signed = tmp_path / "L1.signed.json"
    code, out, _ = run(capsys, "protocol", "sign", PAPER, "--key", key, "--out", signed)
    assert code == 0 and f"key {key_id}" in out
    assert json.loads(signed.read_bytes())["payload"] == json.loads(PAPER.read_text())
    code, out, err = run(capsys, "protocol", "verify", signed, "--trust", trust, "--now", 1e9)
    assert code == 0, err
    assert out.count("\n") == 1 and out.startswith("valid: purdue-demo/L1 v1, key " + key_id)


@pytest.mark.parametrize(
    ("extra", "field", "reason"),
    [
        (["--flown-version", "1"], "payload.version", "not newer than the flown v1"),
        (["--now", "4102444800"], "payload.valid_until_unix_s", "expired"),
    ],
)
def test_verify_refusals_exit_2_with_the_reason(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    keyring: tuple[Path, Path, str],
    extra: list[str],
    field: str,
    reason: str,
) -> None:
    key, trust, _ = keyring
    signed = tmp_path / "s.json"
    assert run(capsys, "protocol", "sign", PAPER, "--key", key, "--out", signed)[0] == 0
    code, out, err = run(capsys, "protocol", "verify", signed, "--trust", trust, *extra)
    assert code == 2 and out == ""
    assert err.startswith(f"{signed}: {field}: ") and reason in err


def test_verify_with_an_empty_store_and_a_removed_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], keyring: tuple[Path, Path, str]
) -> None:
    key, trust, key_id = keyring
    signed = tmp_path / "s.json"
    run(capsys, "protocol", "sign", PAPER, "--key", key, "--out", signed)
    (trust / f"{key_id}.pub").unlink()
    code, _, err = run(capsys, "protocol", "verify", signed, "--trust", trust)
    assert code == 2 and f"key_id: unknown key '{key_id}'" in err


def test_sign_refuses_an_invalid_document_with_the_validation_lines(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], keyring: tuple[Path, Path, str]
) -> None:
    key, _, _ = keyring
    bad = _link_file(tmp_path, eps=0, K_per_s=-1)
    signed = tmp_path / "s.json"
    code, out, err = run(capsys, "protocol", "sign", bad, "--key", key, "--out", signed)
    assert code == 2 and out == "" and not signed.exists()
    lines = err.splitlines()
    assert lines == [
        f"{bad}: eps: must be > 0 (the sigma-norm parameter), got 0",
        f"{bad}: K_per_s: must be > 0 (the velocity gain), got -1",
    ] or sorted(lines) == sorted(
        [
            f"{bad}: eps: must be > 0 (the sigma-norm parameter), got 0",
            f"{bad}: K_per_s: must be > 0 (the velocity gain), got -1",
        ]
    )


def test_sign_a_bad_link_file_and_with_a_bad_key_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], keyring: tuple[Path, Path, str]
) -> None:
    key, _, _ = keyring
    out_file = tmp_path / "s.json"
    code, _, err = run(
        capsys, "protocol", "sign", BAD_LINKS / "nan-value.json", "--key", key, "--out", out_file
    )
    assert code == 2 and "d_hat_m: must be a finite number, got NaN" in err
    not_a_key = _link_file(tmp_path)
    code, _, err = run(capsys, "protocol", "sign", PAPER, "--key", not_a_key, "--out", out_file)
    assert code == 2 and "not an Ed25519 private key" in err and not out_file.exists()


@pytest.mark.parametrize(
    "name", ["bad-signature.json", "unknown-key-id.json", "too-large.json", "payload-nan.json"]
)
def test_verify_refuses_committed_bad_protocols(
    capsys: pytest.CaptureFixture[str], name: str
) -> None:
    expected = json.loads((BAD_PROTOCOLS / "expected.json").read_text())[name]
    path = BAD_PROTOCOLS / name
    code, _, err = run(capsys, "protocol", "verify", path, "--trust", TEST_TRUST, "--now", 1.7e9)
    assert code == 2
    field = f"{expected['field']}: " if expected["field"] else ""
    assert err.startswith(f"{path}: {field}") and expected["reason"] in err


def test_verify_a_missing_file_and_a_missing_trust_dir_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run(capsys, "protocol", "verify", tmp_path / "nope", "--trust", TEST_TRUST)
    assert code == 2 and "no such file" in err
    signed = BAD_PROTOCOLS / "bad-signature.json"
    code, _, err = run(capsys, "protocol", "verify", signed, "--trust", tmp_path / "none")
    assert code == 2 and "trust store is not an existing directory" in err


@pytest.mark.timeout(60)
def test_the_console_script_exits_2_on_a_refusal(tmp_path: Path) -> None:
    # Once through a real process: exit status and stderr as a shell user sees them.
    proc = subprocess.run(
        [
            *(sys.executable, "-m", "skylane", "protocol", "verify"),
            *(BAD_PROTOCOLS / "expired.json", "--trust", TEST_TRUST, "--now", "1700000100"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert "payload.valid_until_unix_s: expired" in proc.stderr
