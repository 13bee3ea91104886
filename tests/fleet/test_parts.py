"""Unit tests of the fleet's parts: packing, stores, rendezvous hashing, processors, settings."""

from __future__ import annotations

import threading
from pathlib import Path

import fleet_helpers as fh
import pytest

from fleetmine.core.errors import FleetError
from fleetmine.fleet.ledger import open_ledger
from fleetmine.fleet.model import Announcement, JobState, LogKind
from fleetmine.fleet.packing import kind_of, pack_folder, sha256_file, unpack_folder
from fleetmine.fleet.processors import JobInput, PermanentJobError, check_mcap, make_processor
from fleetmine.fleet.store import DirectoryStore, FsspecStore, open_store
from fleetmine.fleet.transport import Keys, load_settings
from fleetmine.fleet.upload import upload
from fleetmine.fleet.worker import Worker, WorkerConfig, preferred_owner

pytestmark = pytest.mark.timeout(60)


def _folder(root: Path) -> Path:
    drive = root / "2011_09_26_drive_0001_sync"
    (drive / "image_02" / "data").mkdir(parents=True)
    (drive / "image_02" / "data" / "0000000000.png").write_bytes(b"png-bytes")
    (drive / "image_02" / "timestamps.txt").write_text("2011-09-26 13:02:25.964389445\n")
    return drive


def test_pack_is_deterministic_and_round_trips(tmp_path: Path) -> None:
    a, b = _folder(tmp_path / "a"), _folder(tmp_path / "b")
    (b / "image_02" / "timestamps.txt").touch()  # a different mtime must not change the bytes
    pack_folder(a, tmp_path / "a.tar")
    pack_folder(b, tmp_path / "b.tar")
    assert sha256_file(tmp_path / "a.tar") == sha256_file(tmp_path / "b.tar")
    top = unpack_folder(tmp_path / "a.tar", tmp_path / "out")
    assert top.name == a.name
    assert (top / "image_02" / "data" / "0000000000.png").read_bytes() == b"png-bytes"


def test_kind_of(tmp_path: Path) -> None:
    assert kind_of(_folder(tmp_path)) is LogKind.RAW
    assert kind_of(fh.write_mcap(tmp_path / "x.mcap", 1)) is LogKind.MCAP
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(FleetError, match="neither a folder nor an MCAP"):
        kind_of(tmp_path / "x.txt")


@pytest.mark.parametrize("make", [lambda p: DirectoryStore(str(p)), lambda p: FsspecStore(f"file://{p}")],
                         ids=["directory", "fsspec"])
def test_store_contract(tmp_path: Path, make) -> None:  # type: ignore[no-untyped-def]
    store = make(tmp_path / "store")
    src = tmp_path / "src.bin"
    src.write_bytes(b"abc")
    uri = store.put_file("logs/a.bin", src)
    assert store.key_of(uri) == "logs/a.bin" and store.exists("logs/a.bin")
    store.fetch("logs/a.bin", tmp_path / "back.bin")
    assert (tmp_path / "back.bin").read_bytes() == b"abc"
    tree = tmp_path / "tree"
    (tree / "sub").mkdir(parents=True)
    (tree / "sub" / "f.txt").write_text("x")
    (tree / "g.txt").write_text("y")
    store.put_tree("attempts/1", tree)
    assert store.list("attempts/1") == ["attempts/1/g.txt", "attempts/1/sub/f.txt"]
    assert store.move_tree("attempts/1", "results/1") is True
    store.put_tree("attempts/2", tree)
    assert store.move_tree("attempts/2", "results/1") is False
    assert store.list("results/1") == ["results/1/g.txt", "results/1/sub/f.txt"]
    store.delete_tree("attempts/2")
    assert store.list("attempts/2") == []
    (tmp_path / "store" / "attempts" / "3" / "1-w").mkdir(parents=True)  # only a hidden temp file inside
    (tmp_path / "store" / "attempts" / "3" / "1-w" / ".f.tmp-1-2").write_text("")
    store.put_tree("attempts/3/2-w", tree)
    assert store.list("attempts/3/1-w") == [] and store.folders("attempts/3") == ["1-w", "2-w"]
    assert store.folders("attempts/3/2-w") == ["sub"] and store.folders("attempts/none") == []
    with pytest.raises(FleetError, match="not a relative"):
        store.put_file("../evil", src)


def test_memory_store_by_url() -> None:
    store = open_store("memory://fleet-test-store")
    assert isinstance(store, FsspecStore)


def test_rendezvous_is_stable_and_spreads() -> None:
    workers = {"w1", "w2", "w3"}
    owners = [preferred_owner(f"{i:064x}", workers) for i in range(300)]
    assert owners == [preferred_owner(f"{i:064x}", set(workers)) for i in range(300)]
    assert all(owners.count(w) > 60 for w in workers)
    # removing a worker moves only its own jobs
    after = [preferred_owner(f"{i:064x}", {"w1", "w2"}) for i in range(300)]
    assert all(a == b for a, b in zip(owners, after, strict=True) if b != "w3" and a != "w3")


def test_check_mcap_refuses_truncated_and_garbage(tmp_path: Path) -> None:
    check_mcap(fh.write_mcap(tmp_path / "ok.mcap", 1))
    with pytest.raises(PermanentJobError, match="truncated"):
        check_mcap(fh.write_truncated(tmp_path / "cut.mcap", 1))
    (tmp_path / "junk.mcap").write_bytes(b"nope" * 10)
    with pytest.raises(PermanentJobError, match="bad magic"):
        check_mcap(tmp_path / "junk.mcap")


def test_processor_registry(tmp_path: Path) -> None:
    proc = make_processor("sleep", {"seconds": "0.01", "steps": "2"})
    beats: list[tuple[float, str]] = []
    job = JobInput(log_id="x", vehicle="v", kind=LogKind.MCAP, path=fh.write_mcap(tmp_path / "a.mcap", 1), epoch=1)
    out = tmp_path / "out"
    out.mkdir()
    proc.process(job, out, lambda f, s: beats.append((f, s)))
    assert beats == [(0.5, "sleep"), (1.0, "sleep")]
    with pytest.raises(FleetError, match="unknown; known ones are"):
        make_processor("nope")
    with pytest.raises(FleetError, match="cannot be loaded"):
        make_processor("no_such_module:thing")


def test_settings_file_keeps_the_password_out_of_repr(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "pw").write_text("s3cret\n")
    (tmp_path / "a.toml").write_text(f'[zenoh]\nuser = "w"\npassword_file = "{tmp_path / "pw"}"\n'
                                     'connect = ["tcp/127.0.0.1:1"]\n')
    settings = load_settings(tmp_path / "a.toml")
    assert settings.password == "s3cret" and "s3cret" not in repr(settings)
    (tmp_path / "b.toml").write_text('[zenoh]\nuser = "w"\npassword_env = "FLEET_TEST_PW"\n')
    monkeypatch.delenv("FLEET_TEST_PW", raising=False)
    with pytest.raises(FleetError, match="FLEET_TEST_PW"):
        load_settings(tmp_path / "b.toml")
    (tmp_path / "c.toml").write_text('[zenoh]\nmood = "x"\n')
    with pytest.raises(FleetError, match="unknown or mistyped key"):
        load_settings(tmp_path / "c.toml")
    assert Keys("fleet").announce("veh1", "ab") == "fleet/veh1/logs/ab"
    with pytest.raises(FleetError, match="may only use"):
        Keys("fleet").announce("veh/1", "ab")


def test_upload_twice_is_one_job_and_a_worker_without_zenoh_runs_it(tmp_path: Path) -> None:
    url = f"sqlite://{tmp_path / 'ledger.db'}"
    ledger, store = open_ledger(url), DirectoryStore(str(tmp_path / "store"))
    drive = _folder(tmp_path / "raw")
    first = upload(drive, vehicle="veh1", store=store, ledger=ledger, transport=None, processor="checksum")
    again = upload(drive, vehicle="veh1", store=store, ledger=ledger, transport=None, processor="checksum")
    assert first.new and not again.new and first.announcement == again.announcement
    assert first.announcement.kind == "raw" and first.announcement.uri.endswith(".tar")
    config = WorkerConfig(ledger_url=url, store_url=str(tmp_path / "store"), processor="checksum", max_jobs=1,
                          poll_s=0.1, lease_s=5)
    Worker(config).run(threading.Event())
    job = ledger.get(first.announcement.log_id)
    assert job is not None and job.state is JobState.DONE and job.attempts == 0
    key = store.key_of(job.result_uri)
    assert store.list(key) == [f"{key}/checksum.json"]
    assert store.list("attempts") == []


def test_announcement_round_trip_and_bad_payload() -> None:
    ann = Announcement(log_id="a", uri="u", sha256="a", vehicle="v")
    assert Announcement.decode(ann.encode()) == ann
    with pytest.raises(FleetError, match="could not be decoded"):
        Announcement.decode(b'{"x": 1}')


def test_the_janitor_removes_a_failed_jobs_attempts_up_to_its_epoch(tmp_path: Path) -> None:
    """A worker killed on a bad log leaves hidden temp files; the job then fails on another worker.
    The janitor deletes the attempts of epochs up to the one it failed in, and keeps the attempt of
    the job requeued after that (a higher epoch)."""
    from fleetmine.fleet.attempt import attempt_key, attempts_prefix
    from fleetmine.fleet.janitor import repair_results
    from fleetmine.fleet.ledger import open_ledger
    from fleetmine.fleet.model import Announcement
    from fleetmine.fleet.processors import NoopProcessor
    from fleetmine.fleet.store import DirectoryStore

    root = tmp_path / "store"
    store, proc = DirectoryStore(str(root)), NoopProcessor()
    ledger = open_ledger(f"sqlite://{tmp_path / 'ledger.db'}")
    sha = "cd" * 32
    ledger.add_job(Announcement(log_id=sha, uri=f"/logs/{sha}.mcap", sha256=sha, vehicle="veh1", size=1,
                                processor=proc.name))
    killed = root / attempt_key(sha, proc, 1, "w-1")  # a worker name with a dash
    killed.mkdir(parents=True)
    (killed / ".out.json.tmp-123-abcd").write_text("partial")
    claim = ledger.claim(sha, "w2", 30.0)
    assert ledger.fail(claim, "truncated: nothing could be recovered")
    assert store.list("attempts") == [] and store.folders(attempts_prefix(sha, proc)) == ["1-w-1"]
    assert repair_results(ledger, store, processor=proc) == 1
    assert not (root / "attempts").exists() or not any((root / "attempts").iterdir())
    # the janitor read the failed job, then it was requeued and claimed again (a higher epoch) before the
    # janitor got to its folders: the new attempt is not the janitor's to delete
    from fleetmine.fleet.model import JobState

    seen = ledger.jobs(JobState.FAILED)
    stale = root / attempt_key(sha, proc, claim.epoch, "w2")
    stale.mkdir(parents=True)
    (stale / ".x.tmp-1-2").write_text("")
    assert ledger.requeue(sha)
    again = ledger.claim(sha, "w3", 30.0)
    live = root / attempt_key(sha, proc, again.epoch, "w3")
    live.mkdir(parents=True)
    (live / "out.json").write_text("{}")

    class _Seen:
        def jobs(self, state, limit=100):  # type: ignore[no-untyped-def]
            return seen if state is JobState.FAILED else []

    assert again.epoch > claim.epoch and repair_results(_Seen(), store, processor=proc) == 1  # type: ignore[arg-type]
    assert not stale.exists() and store.list("attempts") == [f"{attempt_key(sha, proc, again.epoch, 'w3')}/out.json"]
    ledger.close()


def test_the_janitor_removes_a_done_jobs_stale_attempts_even_of_hidden_temp_files(tmp_path: Path) -> None:
    from fleetmine.fleet.attempt import attempt_key, result_key
    from fleetmine.fleet.janitor import repair_results
    from fleetmine.fleet.ledger import open_ledger
    from fleetmine.fleet.model import Announcement
    from fleetmine.fleet.processors import NoopProcessor
    from fleetmine.fleet.store import DirectoryStore

    store, proc = DirectoryStore(str(tmp_path / "store")), NoopProcessor()
    ledger = open_ledger(f"sqlite://{tmp_path / 'ledger.db'}")
    sha = "ab" * 32
    ledger.add_job(Announcement(log_id=sha, uri=f"/logs/{sha}.mcap", sha256=sha, vehicle="veh1", size=1,
                                processor=proc.name))
    claim = ledger.claim(sha, "w2", 30.0)
    winner = attempt_key(sha, proc, claim.epoch, "w2")
    (tmp_path / "store" / winner).mkdir(parents=True)
    (tmp_path / "store" / winner / "out.json").write_text("{}")
    assert ledger.commit(claim, store.uri(result_key(sha, proc)))
    # a worker SIGKILLed inside put_file left only its hidden temp file, which store.list does not show
    killed = tmp_path / "store" / attempt_key(sha, proc, 1, "w1")
    killed.mkdir(parents=True)
    (killed / ".out.json.tmp-123-abcd").write_text("partial")
    assert store.list(attempt_key(sha, proc, 1, "w1")) == []
    assert repair_results(ledger, store, processor=proc) >= 2  # the promotion and the clean-up
    assert store.list(f"results/{sha}") == [f"{result_key(sha, proc)}/out.json"]
    assert not (tmp_path / "store" / "attempts").exists() or not any((tmp_path / "store" / "attempts").iterdir())
    ledger.close()
