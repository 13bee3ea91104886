"""Discovery over a fleet store: every mined log's tracks read and clustered as one collection.

The fleet's ``mine`` processor commits one result per log under
``<store>/results/<log sha256>/mine-<version>/`` holding ``collection/<table>/recording=<id>/part-0.parquet``
(the recording id is ``<vehicle>-<log hash[:12]>``, unique across the fleet) with the tracks'
embeddings already computed by the worker. The store is any folder or fsspec URL; this module
reads its layout directly (the discovery stage does not import the fleet stage).

``gather_store`` copies the partitions of recordings it has not seen yet into a local *fleet
collection* (``<work>/collection``; recordings already there keep their cluster columns, so new
logs are assigned to the stored clustering). ``<work>/gathered.json`` records which result each
local copy came from: a log re-mined under a newer processor version (``mine-v0.10.0`` is newer
than ``mine-v0.9.0``: versions compare by their numbers) replaces its old copy and is assigned
again like a new log. ``gather_store`` also links or fetches the recordings into
``<work>/recordings/<id>.mcap`` when crops are needed. ``publish_collection`` writes the clustered
partitions back to ``<store>/discovery/collection/`` (each partition written under a temporary
name, then renamed), where DuckDB or pyarrow read the whole fleet's clusters.
"""

from __future__ import annotations

import json
import os
import re
import uuid
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from fleetmine.core.errors import DiscoveryError
from fleetmine.core.jsonfile import read_json_object

__all__ = ["GatheredStore", "StoreRecording", "discover_store", "gather_store", "publish_collection", "scan_store",
           "version_key"]

Progress = Callable[[str, int, int], None]
TABLES = ("observations", "tracks", "statistics", "frames")
PUBLISHED = "discovery/collection"
GATHERED = "gathered.json"


@dataclass(frozen=True, kw_only=True)
class StoreRecording:
    """One mined log in the store: its recording id, result folder and recording file (store paths)."""

    recording: str
    log_id: str
    result: str
    source: str


@dataclass(frozen=True, kw_only=True)
class GatheredStore:
    """The local fleet collection of a store and what the last gather added."""

    url: str
    collection: Path
    recordings_dir: Path
    recordings: tuple[StoreRecording, ...]
    added: tuple[str, ...]


def _open(url: str) -> tuple[Any, str]:
    import fsspec

    try:
        fs, root = fsspec.core.url_to_fs(url.rstrip("/"))
    except (ImportError, ValueError) as err:
        raise DiscoveryError(f"the fleet store {url!r} cannot be opened: {err}") from err
    return fs, root.rstrip("/")


def _is_local(fs: Any) -> bool:
    return "file" in (fs.protocol if isinstance(fs.protocol, tuple) else (fs.protocol,))


def version_key(result: str) -> tuple[tuple[int, int | str], ...]:
    """Sort key of a result folder by its processor version: numbers compare as numbers."""
    name = result.rstrip("/").rpartition("/")[2]
    return tuple((0, int(bit)) if bit.isdigit() else (1, bit) for bit in re.split(r"(\d+)", name) if bit)


def scan_store(url: str) -> list[StoreRecording]:
    """Every mined recording of the store (the newest processor version per recording id)."""
    fs, root = _open(url)
    if not fs.exists(f"{root}/results"):
        raise DiscoveryError(f"the fleet store {url!r} has no results/ folder (no log was mined there yet).")
    found: dict[str, StoreRecording] = {}
    for part in sorted(fs.glob(f"{root}/results/*/*/collection/tracks/recording=*/part-0.parquet")):
        bits = str(part).rstrip("/").split("/")
        recording, result, log_id = bits[-2].split("=", 1)[1], "/".join(bits[:-4]), bits[-6]
        source = f"{result}/recording.mcap" if fs.exists(f"{result}/recording.mcap") else f"{root}/logs/{log_id}.mcap"
        if recording not in found or version_key(result) > version_key(found[recording].result):
            found[recording] = StoreRecording(recording=recording, log_id=log_id, result=result, source=source)
    if not found:
        raise DiscoveryError(f"the fleet store {url!r} holds no mined track collection under results/*/*/collection.")
    return [found[k] for k in sorted(found)]


def _copy_in(fs: Any, src: str, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.partial-{os.getpid()}")
    try:
        fs.get_file(src, str(tmp))
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)


def _read_sources(work: Path) -> dict[str, str]:
    path = work / GATHERED
    if not path.is_file():
        return {}
    sources = read_json_object(path, DiscoveryError,
                               "a mapping of recording ids to store results; remove it to gather every log again")
    return {str(k): str(v) for k, v in sources.items()}


def _write_sources(work: Path, sources: dict[str, str]) -> None:
    work.mkdir(parents=True, exist_ok=True)
    tmp = work / f".{GATHERED}.partial-{os.getpid()}"
    tmp.write_text(json.dumps(dict(sorted(sources.items())), indent=1))
    os.replace(tmp, work / GATHERED)


def _copy_recording(fs: Any, rec: StoreRecording, collection: Path) -> None:
    """Every table's partition of one result into the local collection, replacing an older copy."""
    part = f"recording={rec.recording}/part-0.parquet"
    (collection / "tracks" / part).unlink(missing_ok=True)  # absent until the copy is complete
    for table in TABLES:  # tracks last: a gather cut short leaves the recording absent
        if table == "tracks":
            continue
        if fs.exists(f"{rec.result}/collection/{table}/{part}"):
            _copy_in(fs, f"{rec.result}/collection/{table}/{part}", collection / table / part)
        else:
            (collection / table / part).unlink(missing_ok=True)  # the older result's table
    _copy_in(fs, f"{rec.result}/collection/tracks/{part}", collection / "tracks" / part)


def gather_store(url: str, work: str | os.PathLike[str], *, recordings: bool = False,
                 progress: Progress | None = None) -> GatheredStore:
    """Bring ``<work>/collection`` up to date with the store's mined logs (see the module doc)."""
    fs, _ = _open(url)
    work = Path(work)
    collection, rec_dir = work / "collection", work / "recordings"
    found = scan_store(url)
    sources = _read_sources(work)
    added = []
    for done, rec in enumerate(found, start=1):
        present = (collection / "tracks" / f"recording={rec.recording}/part-0.parquet").is_file()
        if not present or sources.get(rec.recording, rec.result) != rec.result:
            _copy_recording(fs, rec, collection)
            added.append(rec.recording)
        sources[rec.recording] = rec.result
        if progress is not None:
            progress("gather", done, len(found))
    _write_sources(work, sources)
    gathered = GatheredStore(url=url, collection=collection, recordings_dir=rec_dir, recordings=tuple(found),
                             added=tuple(added))
    if recordings:
        fetch_recordings(gathered, progress=progress)
    return gathered


def fetch_recordings(gathered: GatheredStore, *, progress: Progress | None = None) -> None:
    """``<work>/recordings/<id>.mcap`` for every recording: a link into a local store, else a copy."""
    fs, _ = _open(gathered.url)
    gathered.recordings_dir.mkdir(parents=True, exist_ok=True)
    for done, rec in enumerate(gathered.recordings, start=1):
        dst = gathered.recordings_dir / f"{rec.recording}.mcap"
        if not dst.exists():
            if not fs.exists(rec.source):
                raise DiscoveryError(f"the recording of {rec.recording!r} is missing from the fleet store "
                                     f"{gathered.url!r} (looked for {rec.source!r}).")
            if _is_local(fs):
                dst.unlink(missing_ok=True)  # a dangling link of a moved store
                dst.symlink_to(Path(rec.source).resolve())
            else:
                _copy_in(fs, rec.source, dst)
        if progress is not None:
            progress("recordings", done, len(gathered.recordings))


def publish_collection(gathered: GatheredStore) -> list[str]:
    """Write the local fleet collection's partitions to ``<store>/discovery/collection``; the paths."""
    fs, root = _open(gathered.url)
    written = []
    for table in TABLES:
        for part in sorted((gathered.collection / table).glob("recording=*/part-0.parquet")):
            dst = f"{root}/{PUBLISHED}/{table}/{part.parent.name}/part-0.parquet"
            parent = dst.rpartition("/")[0]
            tmp = f"{parent}/.part-0.parquet.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
            fs.makedirs(parent, exist_ok=True)
            fs.put_file(str(part), tmp)
            fs.mv(tmp, dst)
            written.append(dst)
    return written


def _missing_embeddings(collection: Path) -> bool:
    from fleetmine.core.collection import read_table

    return read_table(collection, "tracks")["embedding"].null_count > 0


def discover_store(url: str, work: str | os.PathLike[str], config: Any, *, progress: Progress | None = None,
                   publish: bool = True) -> tuple[Any, GatheredStore]:
    """``fleetmine discover --store``: gather, embed what the workers did not, cluster all tracks
    of all logs together (or assign the new ones), write back locally and to the store."""
    from fleetmine.discovery.pipeline import discover

    gathered = gather_store(url, work, progress=progress)
    needs_crops = (config.embed.force or _missing_embeddings(gathered.collection)
                   or (config.out is not None and config.galleries))
    if needs_crops:
        fetch_recordings(gathered, progress=progress)
    crops = replace(config.embed.crops, search=(*config.embed.crops.search, gathered.recordings_dir))
    config = replace(config, embed=replace(config.embed, crops=crops))
    result = discover(gathered.collection, config, progress=progress)
    if publish:
        publish_collection(gathered)
    return result, gathered
