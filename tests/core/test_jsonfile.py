"""core.jsonfile.read_json_object: the one reader of small JSON files that stages read back."""

from __future__ import annotations

import pytest

from fleetmine.core.errors import DiscoveryError, ReportError
from fleetmine.core.jsonfile import read_json_object


def test_reads_an_object(tmp_path):
    path = tmp_path / "summary.json"
    path.write_text('{"fleetmine": "mining", "frames": 3}')
    assert read_json_object(path, ReportError, "a mining summary") == {"fleetmine": "mining", "frames": 3}


@pytest.mark.parametrize(("text", "match"), [
    ("{not json", r"summary\.json' does not read as JSON \(a mining summary\)"),
    (b"\xff\xfe\x00", r"does not read as JSON"),
    ("[1, 2]", r"summary\.json' holds a JSON list, not a mining summary \(a JSON object\)"),
    ('"text"', r"holds a JSON str"),
])
def test_names_the_file_and_the_problem(tmp_path, text, match):
    path = tmp_path / "summary.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ReportError, match=match):
        read_json_object(path, ReportError, "a mining summary")


def test_missing_file_raises_the_callers_error(tmp_path):
    with pytest.raises(DiscoveryError, match=r"gone\.json' does not read as JSON \(a ledger\)"):
        read_json_object(tmp_path / "gone.json", DiscoveryError, "a ledger")
