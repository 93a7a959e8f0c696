"""tests/data/bad-protocols/: each file is refused by the verifier with its specific reason."""

from __future__ import annotations

import pytest

from protocols import ProtocolRejected
from protocols.wire.keys import TrustStore
from protocols.wire.signing import verify_envelope
from tests.kit.bad_protocols import BAD, CASES, DATA, DEFAULTS, generator, good_envelope


@pytest.fixture(scope="module")
def store() -> TrustStore:
    return TrustStore(DATA / DEFAULTS["trust"])


def test_at_least_30_cases_and_every_file_is_indexed() -> None:
    files = sorted(p.name for p in BAD.iterdir() if p.name != "expected.json")
    assert files == sorted(CASES)
    assert len(CASES) >= 30


def test_committed_files_are_what_the_generator_makes() -> None:
    built = generator.build()
    for name, data in built.items():
        assert (DATA / name).read_bytes() == data, f"tests/data/{name} is stale: regenerate it"


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_protocol_is_refused_with_its_reason(name: str, store: TrustStore) -> None:
    case = CASES[name]
    path = BAD / name
    with pytest.raises(ProtocolRejected) as info:
        verify_envelope(
            path.read_bytes(),
            store,
            now_unix_s=case.get("now_unix_s", DEFAULTS["now_unix_s"]),
            flown_version=case.get("flown_version", DEFAULTS["flown_version"]),
            source=str(path),
        )
    exc = info.value
    matching = [p for p in exc.problems if p.field == case["field"] and case["reason"] in p.reason]
    assert matching, f"no problem ({case['field']!r}, ...{case['reason']!r}...) in {exc.problems}"
    assert all(line.startswith(f"{path}: ") for line in exc.lines())


def test_the_base_document_itself_verifies(store: TrustStore) -> None:
    # Guards the cases above: each is refused for its own reason, not because all are bad.
    good = good_envelope()
    link = verify_envelope(good, store, now_unix_s=DEFAULTS["now_unix_s"], flown_version=4)
    assert (link.link_id, link.version) == ("L1", 5)
