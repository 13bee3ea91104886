"""``fleetmine recover``: what a truncated or damaged MCAP still holds is kept, the loss is stated."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from fleetmine.core.errors import ContractError
from fleetmine.core.recover import RECOVERY_METADATA, recover_mcap, recovery_of


def _write(path: Path, n: int = 300, chunk_size: int = 2000, compression: str = "zstd") -> Path:
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size, compression=CompressionType[compression.upper()])
        w.start(profile="test", library="recover-tests")
        sid = w.register_schema("t.Blob", "jsonschema", b"{}")
        a = w.register_channel("/a", "json", sid)
        b = w.register_channel("/b", "json", sid, {"k": "v"})
        w.add_metadata("drive", {"vehicle": "car9"})
        w.add_attachment(1, 2, "calib.txt", "text/plain", b"fx=1")
        for i in range(n):
            w.add_message(a if i % 3 else b, log_time=1000 + i, publish_time=1000 + i, data=b'{"i": %d, "p": "%s"}' % (i, b"x" * (i % 40)))
        w.finish()
    return path


def _chunks(path: Path) -> list:  # type: ignore[type-arg]
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages(log_time_order=False)]


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_cut_mid_chunk_keeps_every_complete_chunk(tmp_path: Path, compression: str) -> None:
    whole = _write(tmp_path / "whole.mcap", compression=compression)
    chunks = _chunks(whole)
    assert len(chunks) >= 5
    victim = chunks[3]
    data = whole.read_bytes()
    cut_at = victim.chunk_start_offset + victim.chunk_length // 2
    (tmp_path / "cut.mcap").write_bytes(data[:cut_at])
    report = recover_mcap(tmp_path / "cut.mcap", tmp_path / "out.mcap")
    kept = _messages(tmp_path / "out.mcap")
    expected = [m for m in _messages(whole) if m[1] < victim.message_start_time]
    assert kept == expected and report.messages == len(expected) and report.chunks == 3
    assert report.lost_bytes == cut_at - victim.chunk_start_offset and not report.complete
    assert report.last_complete_ns == victim.message_start_time - 1 and report.first_ns == 1000
    meta = recovery_of(tmp_path / "out.mcap")
    assert meta is not None and meta["lost_bytes"] == str(report.lost_bytes) and meta["messages"] == str(len(expected))
    from mcap.reader import make_reader

    with open(tmp_path / "out.mcap", "rb") as fh:  # a complete MCAP again: summary, metadata, attachment
        reader = make_reader(fh)
        assert reader.get_summary() is not None and reader.get_header().profile == "test"
        assert {m.name for m in reader.iter_metadata()} == {"drive", RECOVERY_METADATA}
        assert [a.name for a in reader.iter_attachments()] == ["calib.txt"]
        channels = {c.topic: dict(c.metadata) for c in reader.get_summary().channels.values()}
        assert channels == {"/a": {}, "/b": {"k": "v"}}


def test_complete_file_loses_nothing_and_a_bad_chunk_is_skipped(tmp_path: Path) -> None:
    whole = _write(tmp_path / "whole.mcap")
    report = recover_mcap(whole, tmp_path / "same.mcap")
    assert report.complete and report.lost_bytes == 0 and report.messages == 300
    assert "nothing lost" in report.summary()
    whole = _write(tmp_path / "plain.mcap", compression="none")
    victim = _chunks(whole)[2]
    data = bytearray(whole.read_bytes())
    # the chunk's framing stays whole, the first record inside it claims 2**40 bytes
    data[victim.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + 8 + 1 + 5] = 1
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    report = recover_mcap(tmp_path / "bad.mcap", tmp_path / "fixed.mcap")
    assert report.dropped_chunks == 1 and report.complete
    assert report.lost_bytes == victim.chunk_length
    lost_times = {m[1] for m in _messages(whole)} - {m[1] for m in _messages(tmp_path / "fixed.mcap")}
    assert lost_times and min(lost_times) == victim.message_start_time and max(lost_times) == victim.message_end_time


def test_nothing_recoverable_writes_nothing(tmp_path: Path) -> None:
    whole = _write(tmp_path / "whole.mcap")
    first = _chunks(whole)[0]
    (tmp_path / "cut.mcap").write_bytes(whole.read_bytes()[: first.chunk_start_offset + 10])
    with pytest.raises(ContractError, match="holds no complete message"):
        recover_mcap(tmp_path / "cut.mcap", tmp_path / "out.mcap")
    (tmp_path / "junk.mcap").write_bytes(b"PK\x03\x04 not an mcap")
    with pytest.raises(ContractError, match="not an MCAP file"):
        recover_mcap(tmp_path / "junk.mcap", tmp_path / "out.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap", "junk.mcap", "whole.mcap"]


def test_recover_command(tmp_path: Path) -> None:
    from fleetmine.cli import app

    whole = _write(tmp_path / "whole.mcap")
    (tmp_path / "cut.mcap").write_bytes(whole.read_bytes()[: _chunks(whole)[4].chunk_start_offset + 20])
    runner = CliRunner()
    result = runner.invoke(app, ["recover", str(tmp_path / "cut.mcap"), "-o", str(tmp_path / "out.mcap")])
    assert result.exit_code == 0, result.output
    assert "lost 20 of" in result.output and "kept" in result.output and "last complete log time" in result.output
    assert recovery_of(tmp_path / "out.mcap")["lost_bytes"] == "20"
    result = runner.invoke(app, ["recover", str(whole), "-o", str(tmp_path / "x.mcap"), "--json"])
    assert result.exit_code == 0 and '"complete": "True"' in result.output
    (tmp_path / "junk.mcap").write_bytes(b"junk")
    result = runner.invoke(app, ["recover", str(tmp_path / "junk.mcap"), "-o", str(tmp_path / "y.mcap")])
    assert result.exit_code == 1 and "not an MCAP file" in result.output and not (tmp_path / "y.mcap").exists()
