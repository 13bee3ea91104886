"""A fleet run: the pool (router with authentication, worker subprocesses, SQLite ledger, folder
store) mines *and embeds* uploaded synthetic logs, then one ``fleetmine discover --store``
clusters the tracks of all logs together and writes the cluster columns back; a log uploaded
later joins the stored clusters on the next run."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import fleet_helpers as fh  # registered by tests/conftest.py
import pyarrow.parquet as pq
import pytest

from fleetmine.core.collection import read_table
from fleetmine.fleet.embedding import recording_id
from fleetmine.fleet.model import JobState

samples = pytest.importorskip("fleetmine.samples")
pytestmark = [pytest.mark.timeout(420), pytest.mark.slow]


@pytest.fixture
def pool(tmp_path: Path) -> Iterator[fh.Pool]:
    from fleetmine.fleet.transport import load_settings, open_router

    folder = tmp_path / "zenoh"
    folder.mkdir()
    endpoint = f"tcp/127.0.0.1:{fh.free_port()}"
    files = fh.zenoh_files(folder, endpoint)
    router = open_router(load_settings(files["router"]))
    backend = fh.LedgerBackend("sqlite", f"sqlite://{tmp_path / 'ledger.db'}", {}, None)
    p = fh.Pool(tmp_path, backend, {"endpoint": endpoint, "files": files, "router": router}, processor="mine")
    try:
        yield p
    finally:
        p.close()
        router.close()


def _drive(tmp: Path, seed: int, vehicle: str, raw: bool = False) -> Path:
    drive = samples.generate(kind="kitti", frames=6, seed=seed, size="small")
    if raw:
        return samples.write_kitti_raw(drive, tmp / f"raw{seed}").parent
    return samples.write_mcap(drive, tmp / f"drive{seed}.mcap", vehicle=vehicle)


def _cli(pool: fh.Pool, tmp: Path, command: str, *extra: str) -> str:
    cmd = [sys.executable, "-m", "fleetmine.cli", command, "--store", str(pool.store_dir), "--work",
           str(tmp / "work"), *extra]
    out = subprocess.run(cmd, capture_output=True, env={**pool.procs.env, "COLUMNS": "200"}, cwd=fh.REPO,
                         timeout=240, check=False)
    assert out.returncode == 0, out.stdout.decode()[-3000:] + out.stderr.decode()[-3000:]
    return out.stdout.decode()


def _discover(pool: fh.Pool, tmp: Path, *extra: str) -> str:
    return _cli(pool, tmp, "discover", "--min-size", "3", "--reduce", "none", "--method", "hdbscan", *extra)


def _published(store: Path) -> dict[str, list[dict]]:
    rows: dict[str, list[dict]] = {}
    for part in sorted((store / "discovery" / "collection" / "tracks").glob("recording=*/part-0.parquet")):
        rows[part.parent.name.split("=", 1)[1]] = pq.read_table(part).to_pylist()
    return rows


def test_pool_mines_and_embeds_then_one_discover_clusters_every_log(pool: fh.Pool, tmp_path: Path) -> None:
    pool.worker()
    pool.worker()
    pool.wait_workers(2)
    uploads = [(_drive(tmp_path, 11, "car1"), "car1"), (_drive(tmp_path, 12, "car2"), "car2"),
               (_drive(tmp_path, 13, "car2", raw=True), "car2")]
    ids = {pool.upload(path, vehicle=vehicle): vehicle for path, vehicle in uploads}
    fh.wait_until(lambda: pool.settled(3), 300, "3 mined logs", interval_s=0.5)
    expected = set()
    for log_id, vehicle in ids.items():
        assert pool.ledger.get(log_id).state is JobState.DONE, pool.procs.logs()
        pool.results(log_id)
        rec = recording_id(vehicle, log_id)
        expected.add(rec)
        [result] = (pool.store_dir / "results" / log_id).iterdir()
        tracks = read_table(result / "collection", "tracks")
        assert set(tracks["recording"].to_pylist()) == {rec}  # unique per log, not "log"
        assert len(tracks) and tracks["embedding"].null_count == 0  # embedded on the worker
        assert tracks["cluster_id"].null_count == len(tracks)

    text = _discover(pool, tmp_path, "-o", str(tmp_path / "disc"))
    assert "3 recordings (3 new)" in " ".join(text.split())
    published = _published(pool.store_dir)
    assert set(published) == expected  # tracks of every log, in one clustering
    rows = [r | {"recording": rec} for rec, part in published.items() for r in part]
    assert all(r["cluster_id"] is not None and r["cluster_probability"] is not None for r in rows)
    clusters = {r["cluster_id"] for r in rows} - {-1}
    assert clusters
    spanning = [c for c in clusters if len({r["recording"] for r in rows if r["cluster_id"] == c}) >= 2]
    assert spanning, "no cluster holds tracks of two logs: the logs were not clustered together"
    local = read_table(tmp_path / "work" / "collection", "tracks")
    assert local["cluster_id"].null_count == 0 and len(local) == len(rows)
    assert (tmp_path / "disc" / "galleries" / "index.html").is_file()  # crops read from the store's recordings
    # the other discovery commands take the store too
    probe = rows[0]
    text = _cli(pool, tmp_path, "similar", str(probe["track_id"]), "--recording", probe["recording"], "-k", "5")
    assert sum(rec in text for rec in expected) >= 2, text  # neighbours from more than one log
    _cli(pool, tmp_path, "gallery", "-o", str(tmp_path / "gal"))
    assert (tmp_path / "gal" / "galleries" / "index.html").is_file()

    late = pool.upload(_drive(tmp_path, 14, "car3"), vehicle="car3")
    fh.wait_until(lambda: pool.settled(4), 200, "the late log", interval_s=0.5)
    assert pool.ledger.get(late).state is JobState.DONE, pool.procs.logs()
    pool.results(late)
    text = " ".join(_discover(pool, tmp_path, "--recluster-share", "0.5").split())
    assert "assigned" in text and "1 new" in text
    published = _published(pool.store_dir)
    assert set(published) == expected | {recording_id("car3", late)}
    assert all(r["cluster_id"] is not None for part in published.values() for r in part)
