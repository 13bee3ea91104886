"""Turning an upload into deterministic bytes: MCAP files as they are, folders as a reproducible tar.

The same folder always packs to the same bytes (sorted names, fixed mtime, uid/gid 0, no user
names, fixed modes), so two uploads of one drive hash alike and become one job.
"""

from __future__ import annotations

import hashlib
import io
import tarfile
from pathlib import Path

from fleetmine.core.errors import FleetError
from fleetmine.fleet.model import LogKind

__all__ = ["MCAP_MAGIC", "kind_of", "pack_folder", "sha256_file", "unpack_folder"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
_FIXED_MTIME = 0


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def kind_of(path: Path) -> LogKind:
    """A folder is a raw source; a file must be an MCAP (checked by its magic bytes)."""
    if path.is_dir():
        return LogKind.RAW
    if not path.is_file():
        raise FleetError(f"The log {str(path)!r} does not exist.")
    with open(path, "rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise FleetError(f"The log {str(path)!r} is neither a folder nor an MCAP file (bad magic bytes).")
    return LogKind.MCAP


def _add(tar: tarfile.TarFile, path: Path, name: str) -> None:
    info = tar.gettarinfo(str(path), arcname=name)
    info.mtime = _FIXED_MTIME
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    if info.isdir():
        info.mode = 0o755
        tar.addfile(info)
    elif info.isfile():
        info.mode = 0o644
        with open(path, "rb") as fh:
            tar.addfile(info, fh)
    else:
        raise FleetError(f"The raw log contains {str(path)!r}, which is neither a file nor a folder.")


def pack_folder(folder: Path, out: Path) -> None:
    """Write ``folder`` (its name as the top entry) into the tar file ``out`` deterministically."""
    entries = sorted(folder.rglob("*"), key=lambda p: p.relative_to(folder).as_posix())
    with open(out, "wb") as raw, tarfile.open(fileobj=raw, mode="w", format=tarfile.PAX_FORMAT) as tar:
        _add(tar, folder, folder.name)
        for path in entries:
            _add(tar, path, f"{folder.name}/{path.relative_to(folder).as_posix()}")


def unpack_folder(archive: Path, dest: Path) -> Path:
    """Extract a packed raw log into ``dest``; the path of its top folder."""
    try:
        with tarfile.open(archive, mode="r") as tar:
            names = tar.getnames()
            tops = {n.split("/", 1)[0] for n in names}
            if len(tops) != 1:
                raise FleetError(f"The raw log {str(archive)!r} must hold exactly one top folder, not {sorted(tops)}.")
            tar.extractall(dest, filter="data")
    except (tarfile.TarError, EOFError, io.UnsupportedOperation) as err:
        raise FleetError(f"The raw log {str(archive)!r} is not a readable tar archive: {err}.") from err
    return dest / tops.pop()
