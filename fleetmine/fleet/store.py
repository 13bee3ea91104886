"""Blob stores: where log bytes and results live. A Protocol, two backends, a registry by scheme.

Keys are ``/``-separated relative names (``logs/<sha256>.mcap``, ``results/<sha256>/<processor>/...``).
Every write goes to a temporary name first and is renamed when complete, so a reader never sees a
partial object. OS errors (a full or read-only store) stay builtin ``OSError``; the worker treats
them as transient.
"""

from __future__ import annotations

import logging
import os
import shutil
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from fleetmine.core.errors import FleetError

__all__ = ["STORES", "BlobStore", "DirectoryStore", "FsspecStore", "open_store"]

log = logging.getLogger(__name__)


class BlobStore(Protocol):
    """A content store addressed by relative keys."""

    @property
    def url(self) -> str: ...

    def uri(self, key: str) -> str:
        """The full URI of ``key`` (what announcements and the ledger carry)."""
        ...

    def key_of(self, uri: str) -> str:
        """The key of a URI of this store; FleetError for a URI of another store."""
        ...

    def exists(self, key: str) -> bool: ...

    def put_file(self, key: str, src: Path) -> str:
        """Store a local file under ``key`` atomically (kept as is if ``key`` exists); its URI."""
        ...

    def fetch(self, key: str, dst: Path) -> None:
        """Copy ``key`` into the local file ``dst``."""
        ...

    def put_tree(self, prefix: str, src: Path) -> None:
        """Store every file below the local folder ``src`` under ``prefix/``."""
        ...

    def move_tree(self, src_prefix: str, dst_prefix: str) -> bool:
        """Rename a stored folder; False (and nothing moved) if ``dst_prefix`` exists."""
        ...

    def delete_tree(self, prefix: str) -> None: ...

    def list(self, prefix: str) -> list[str]:
        """Keys of the files below ``prefix`` (sorted)."""
        ...

    def folders(self, prefix: str) -> list[str]:
        """Names of the folders directly below ``prefix`` (sorted), also those that hold only
        hidden temp files (which ``list`` leaves out)."""
        ...


def _check_key(key: str) -> str:
    parts = key.split("/")
    if not key or key.startswith("/") or any(p in {"", ".", ".."} for p in parts):
        raise FleetError(f"The store key {key!r} is not a relative '/'-separated name.")
    return key


def _tmp_name(name: str) -> str:
    return f".{name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"


class DirectoryStore:
    """A folder on a local or shared filesystem (the default)."""

    def __init__(self, url: str) -> None:
        root = url.removeprefix("file://")
        self.root = Path(root).resolve()
        self.url = str(self.root)
        self.root.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        return self.root / _check_key(key)

    def uri(self, key: str) -> str:
        return str(self._path(key))

    def key_of(self, uri: str) -> str:
        path = Path(uri.removeprefix("file://"))
        try:
            return path.resolve().relative_to(self.root).as_posix()
        except ValueError:
            raise FleetError(f"The URI {uri!r} is not in the store {self.url!r}.") from None

    def exists(self, key: str) -> bool:
        return self._path(key).exists()

    def _prune(self, path: Path) -> None:
        """Remove the folders above ``path`` that became empty (up to the store's root)."""
        for parent in path.parents:
            if parent == self.root or self.root not in parent.parents:
                return
            try:
                parent.rmdir()  # only if empty
            except OSError:
                return

    def put_file(self, key: str, src: Path) -> str:
        dst = self._path(key)
        if dst.exists():
            return str(dst)
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(_tmp_name(dst.name))
        try:
            with open(src, "rb") as fin, open(tmp, "wb") as fout:
                shutil.copyfileobj(fin, fout, 1 << 20)
                fout.flush()
                os.fsync(fout.fileno())
            os.replace(tmp, dst)
        finally:
            tmp.unlink(missing_ok=True)
        return str(dst)

    def fetch(self, key: str, dst: Path) -> None:
        shutil.copyfile(self._path(key), dst)

    def put_tree(self, prefix: str, src: Path) -> None:
        for path in sorted(p for p in src.rglob("*") if p.is_file()):
            self.put_file(f"{prefix}/{path.relative_to(src).as_posix()}", path)

    def move_tree(self, src_prefix: str, dst_prefix: str) -> bool:
        dst = self._path(dst_prefix)
        if dst.exists():
            return False
        dst.parent.mkdir(parents=True, exist_ok=True)
        src = self._path(src_prefix)
        try:
            os.rename(src, dst)  # atomic; refuses a non-empty target
        except OSError:
            if dst.exists():
                return False
            raise
        self._prune(src)
        return True

    def delete_tree(self, prefix: str) -> None:
        path = self._path(prefix)
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        self._prune(path)

    def list(self, prefix: str) -> list[str]:
        base = self._path(prefix)
        if not base.is_dir():
            return []
        return sorted(p.relative_to(self.root).as_posix() for p in base.rglob("*")
                      if p.is_file() and not p.name.startswith("."))

    def folders(self, prefix: str) -> list[str]:
        base = self._path(prefix)
        return sorted(p.name for p in base.iterdir() if p.is_dir()) if base.is_dir() else []


class FsspecStore:
    """Any fsspec filesystem (``s3://bucket/fleet``, ``memory://fleet``, ...).

    Renames on object stores are copy-then-delete, so ``move_tree`` is not atomic there; the
    ledger, not the store, decides which result is final, and the worker's reconcile repairs an
    interrupted move.
    """

    def __init__(self, url: str) -> None:
        import fsspec

        self.url = url.rstrip("/")
        self.fs: Any
        self.fs, root = fsspec.core.url_to_fs(self.url)
        self.root = root.rstrip("/")
        self.fs.makedirs(self.root, exist_ok=True)

    def _path(self, key: str) -> str:
        return f"{self.root}/{_check_key(key)}"

    def uri(self, key: str) -> str:
        return f"{self.url}/{_check_key(key)}"

    def key_of(self, uri: str) -> str:
        if not uri.startswith(self.url + "/"):
            raise FleetError(f"The URI {uri!r} is not in the store {self.url!r}.")
        return _check_key(uri[len(self.url) + 1:])

    def exists(self, key: str) -> bool:
        return bool(self.fs.exists(self._path(key)))

    def put_file(self, key: str, src: Path) -> str:
        dst = self._path(key)
        if not self.fs.exists(dst):
            parent, _, name = dst.rpartition("/")
            tmp = f"{parent}/{_tmp_name(name)}"
            self.fs.makedirs(parent, exist_ok=True)
            self.fs.put_file(str(src), tmp)
            self.fs.mv(tmp, dst)
        return self.uri(key)

    def fetch(self, key: str, dst: Path) -> None:
        self.fs.get_file(self._path(key), str(dst))

    def put_tree(self, prefix: str, src: Path) -> None:
        for path in sorted(p for p in src.rglob("*") if p.is_file()):
            self.put_file(f"{prefix}/{path.relative_to(src).as_posix()}", path)

    def move_tree(self, src_prefix: str, dst_prefix: str) -> bool:
        if self.fs.exists(self._path(dst_prefix)):
            return False
        for key in self.list(src_prefix):
            dst = self._path(f"{dst_prefix}/{key[len(src_prefix) + 1:]}")
            self.fs.makedirs(dst.rpartition("/")[0], exist_ok=True)
            self.fs.mv(self._path(key), dst)
        self.delete_tree(src_prefix)
        return True

    def delete_tree(self, prefix: str) -> None:
        path = self._path(prefix)
        if self.fs.exists(path):
            self.fs.rm(path, recursive=True)

    def list(self, prefix: str) -> list[str]:
        base = self._path(prefix)
        if not self.fs.exists(base):
            return []
        found = self.fs.find(base)
        keys = (str(p).lstrip("/")[len(self.root.lstrip("/")) + 1:] for p in found)
        return sorted(k for k in keys if not k.rsplit("/", 1)[-1].startswith("."))

    def folders(self, prefix: str) -> list[str]:
        base = self._path(prefix)
        if not self.fs.exists(base):
            return []
        return sorted(str(e["name"]).rstrip("/").rsplit("/", 1)[-1] for e in self.fs.ls(base, detail=True)
                      if e.get("type") == "directory")


StoreFactory = Callable[[str], BlobStore]

STORES: Mapping[str, StoreFactory] = {"": DirectoryStore, "file": DirectoryStore}


def open_store(url: str, registry: Mapping[str, StoreFactory] = STORES) -> BlobStore:
    """Open the store at ``url``: a folder path or ``file://`` by default, any other fsspec URL
    through ``FsspecStore`` unless ``registry`` names its scheme."""
    scheme = url.split("://", 1)[0] if "://" in url else ""
    factory = registry.get(scheme, FsspecStore)
    try:
        return factory(url)
    except (ImportError, ValueError) as err:
        raise FleetError(f"The blob store {url!r} cannot be opened: {err}.") from err
