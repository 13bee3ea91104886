"""Zenoh for the fleet: settings (a documented TOML file), key expressions, sessions and a router.

Zenoh only carries signals here (announcements, presence, progress, events); losing one delays
a job and never loses it, because the ledger is swept periodically. Anything that matters is put
with congestion control BLOCK; progress uses DROP. Multicast scouting and gossip are always off
and endpoints are explicit (see research/zenoh.md, pitfalls 1 and 12).

The settings file (``--zenoh fleet.toml``)::

    [zenoh]
    prefix = "fleet"                       # key-expression prefix of this pool
    mode = "client"                        # client (workers, uploaders) | peer | router
    connect = ["tcp/10.0.0.5:7447"]        # the router(s)
    listen = []                            # what a router listens on
    user = "worker"                        # usrpwd authentication
    password_file = "/etc/fleetmine/zenoh.password"   # or password_env = "FLEETMINE_ZENOH_PASSWORD"
    dictionary_file = "/etc/fleetmine/zenoh.users"    # router only: "user:password" lines
    lease_ms = 10000                       # transport lease (how fast a frozen peer is seen gone)
    tls_root_ca = "/etc/fleetmine/ca.pem"  # TLS, when endpoints are tls/...: the CA of the router
    tls_certificate = "/etc/fleetmine/router.pem"     # router only
    tls_private_key = "/etc/fleetmine/router.key"     # router only
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from fleetmine.core.errors import FleetError
from fleetmine.fleet.model import check_chunk

__all__ = ["Keys", "Transport", "ZenohSettings", "load_settings", "open_router", "router_locators"]

log = logging.getLogger(__name__)

_MODES = ("client", "peer", "router")


@dataclass(frozen=True, kw_only=True)
class ZenohSettings:
    """How to reach the pool's zenoh network. ``password`` is never shown in a repr."""

    prefix: str = "fleet"
    mode: str = "client"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ()
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    dictionary_file: str | None = None
    lease_ms: int = 10_000
    tls_root_ca: str | None = None
    tls_certificate: str | None = None
    tls_private_key: str | None = None
    shared_memory: bool = True

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise FleetError(f"The zenoh mode {self.mode!r} is not one of {list(_MODES)}.")
        for chunk in self.prefix.split("/"):
            check_chunk(chunk, "key-expression prefix chunk")
        if (self.user is None) != (self.password is None):
            raise FleetError("The zenoh settings give a user without a password or a password without a user.")

    def with_endpoints(self, *, connect: tuple[str, ...] | None = None, listen: tuple[str, ...] | None = None,
                       mode: str | None = None) -> ZenohSettings:
        return replace(self, connect=self.connect if connect is None else connect,
                       listen=self.listen if listen is None else listen, mode=mode or self.mode)


def _password(table: dict[str, Any], source: Path) -> str | None:
    if "password_file" in table:
        return Path(table["password_file"]).expanduser().read_text().strip()
    if "password_env" in table:
        name = table["password_env"]
        if name not in os.environ:
            raise FleetError(f"The zenoh settings {str(source)!r} name the password variable {name!r}, "
                             "which is not set.")
        return os.environ[name]
    return table.get("password")


def load_settings(path: Path | None, **overrides: Any) -> ZenohSettings:
    """Read ``[zenoh]`` from a TOML file (defaults when ``path`` is None), then apply ``overrides``."""
    table: dict[str, Any] = {}
    if path is not None:
        try:
            table = dict(tomllib.loads(Path(path).read_text()).get("zenoh", {}))
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise FleetError(f"The zenoh settings {str(path)!r} cannot be read: {err}.") from err
        table["password"] = _password(table, Path(path))
        for name in ("password_file", "password_env"):
            table.pop(name, None)
        for name in ("connect", "listen"):
            if name in table:
                table[name] = tuple(table[name])
    table.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return ZenohSettings(**table)
    except TypeError as err:
        raise FleetError(f"The zenoh settings {str(path)!r} have an unknown or mistyped key: {err}.") from err


def config_values(settings: ZenohSettings, access: dict[str, Any] | None = None) -> dict[str, Any]:
    """The zenoh configuration of ``settings`` as ``path -> value`` (for ``zenoh.Config`` or a
    zenohd file): no scouting, explicit endpoints, auth, TLS, and ``access`` as the router's
    ``access_control`` (see ``fleet.acl``)."""
    values: dict[str, Any] = {
        "mode": settings.mode,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "connect/endpoints": list(settings.connect if settings.mode != "router" else ()),
        "listen/endpoints": list(settings.listen),
        "transport/link/tx/lease": settings.lease_ms,
        "transport/shared_memory/enabled": settings.shared_memory,
    }
    if settings.mode == "router":
        values["adminspace/enabled"] = True
    if settings.user is not None:
        values["transport/auth/usrpwd/user"] = settings.user
        values["transport/auth/usrpwd/password"] = settings.password
    if settings.dictionary_file is not None:
        values["transport/auth/usrpwd/dictionary_file"] = settings.dictionary_file
    tls = {"root_ca_certificate": settings.tls_root_ca, "listen_certificate": settings.tls_certificate,
           "listen_private_key": settings.tls_private_key}
    for key, value in tls.items():
        if value is not None:
            values[f"transport/link/tls/{key}"] = value
    if access is not None:
        values["access_control"] = access
    return values


def zenoh_config(settings: ZenohSettings, access: dict[str, Any] | None = None) -> Any:
    """The ``zenoh.Config`` for ``settings`` (and the router's ``access`` rules)."""
    import zenoh

    conf = zenoh.Config()
    for key, value in config_values(settings, access).items():
        conf.insert_json5(key, json.dumps(value))
    return conf


@dataclass(frozen=True)
class Keys:
    """The key expressions of one pool (``prefix``)."""

    prefix: str

    def announce(self, vehicle: str, log_id: str) -> str:
        return f"{self.prefix}/{check_chunk(vehicle, 'vehicle name')}/logs/{log_id}"

    @property
    def announcements(self) -> str:
        return f"{self.prefix}/*/logs/*"

    def worker(self, worker_id: str) -> str:
        return f"{self.prefix}/workers/{check_chunk(worker_id, 'worker id')}"

    @property
    def workers(self) -> str:
        return f"{self.prefix}/workers/*"

    def job(self, log_id: str, what: str) -> str:
        return f"{self.prefix}/jobs/{log_id}/{what}"

    @property
    def jobs(self) -> str:
        return f"{self.prefix}/jobs/**"


def open_router(settings: ZenohSettings, access: dict[str, Any] | None = None) -> Any:
    """Open a Python zenoh session in router mode (the one-machine pool's hub), enforcing the
    ``access`` rules (``fleet.acl.access_control``) when given."""
    import zenoh

    if not settings.listen:
        raise FleetError("A zenoh router needs at least one listen endpoint, e.g. tcp/127.0.0.1:7447.")
    if access is not None and settings.dictionary_file is None:
        raise FleetError("Access-control rules name zenoh users, so the router needs authentication "
                         "(dictionary_file) too.")
    try:
        return zenoh.open(zenoh_config(settings.with_endpoints(mode="router"), access))
    except zenoh.ZError as err:
        raise FleetError(f"The zenoh router could not listen on {list(settings.listen)}: {err}") from err


def router_locators(session: Any, timeout_s: float = 2.0) -> list[str]:
    """The endpoints a router really listens on (port 0 resolved), read from its admin space."""
    for reply in session.get(f"@/{session.zid()}/router", timeout=timeout_s):
        if reply.ok is not None:
            return list(json.loads(reply.ok.payload.to_string()).get("locators", []))
    return []


Callback = Callable[[str, bytes], None]


class Transport:
    """One process's zenoh session, opened lazily and reopened with backoff when the router is away.

    Callbacks run on zenoh's threads: they must only hand the data over (e.g. to a queue).
    """

    def __init__(self, settings: ZenohSettings, *, token: str | None = None,
                 subscriptions: tuple[tuple[str, Callback], ...] = (),
                 on_liveliness: Callable[[str, bool], None] | None = None, retry_s: float = 2.0) -> None:
        self.settings = settings
        self.keys = Keys(settings.prefix)
        self._token_key = token
        self._subscriptions = subscriptions
        self._on_liveliness = on_liveliness
        self._retry_s = retry_s
        self._next_try = 0.0
        self._session: Any = None
        self.opened_at = 0.0
        self._handles: list[Any] = []
        self._lock = threading.Lock()

    @property
    def connected(self) -> bool:
        return self._session is not None

    def ensure(self) -> bool:
        """Open the session if it is not open and the retry delay has passed; True when open."""
        if self._session is not None:
            return True
        if time.monotonic() < self._next_try:
            return False
        self._next_try = time.monotonic() + self._retry_s
        try:
            self._open()
        except Exception as err:  # noqa: BLE001 - zenoh.ZError or OS trouble: retry later
            log.warning("zenoh is unreachable at %s (%s); retrying in %.0f s",
                        list(self.settings.connect), err, self._retry_s)
            self.close()
            return False
        return True

    def _open(self) -> None:
        import zenoh

        session = zenoh.open(zenoh_config(self.settings))
        self._session = session
        self.opened_at = time.monotonic()
        for key, callback in self._subscriptions:
            self._handles.append(session.declare_subscriber(key, _sample_callback(callback)))
        if self._on_liveliness is not None:
            on_live = self._on_liveliness

            def handler(s) -> None:
                on_live(str(s.key_expr), s.kind == zenoh.SampleKind.PUT)

            self._handles.append(session.liveliness().declare_subscriber(self.keys.workers, handler, history=True))
        if self._token_key is not None:
            self._handles.append(session.liveliness().declare_token(self._token_key))

    def linked(self) -> bool:
        """Open and, for a client, connected to a router right now (peers: to any peer or router)."""
        if self._session is None:
            return False
        info = self._session.info
        return bool(info.routers_zid()) or (self.settings.mode != "client" and bool(info.peers_zid()))

    def put(self, key: str, payload: bytes, *, block: bool = True) -> bool:
        """Publish once; False (logged) when zenoh is unreachable: the ledger sweep covers it."""
        import zenoh

        if not self.ensure():
            return False
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        try:
            self._session.put(key, payload, congestion_control=cc, encoding=zenoh.Encoding.APPLICATION_JSON)
        except zenoh.ZError as err:
            log.warning("publishing on %s failed: %s", key, err)
            return False
        return True

    def get_live(self, key: str, timeout_s: float = 1.0) -> list[str]:
        """Keys of the liveliness tokens alive under ``key`` right now."""
        if not self.ensure():
            return []
        replies = self._session.liveliness().get(key, timeout=timeout_s)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def close(self) -> None:
        handles, self._handles = self._handles, []
        for handle in reversed(handles):
            try:
                handle.undeclare()
            except Exception:  # the session may already be gone
                log.debug("undeclaring a zenoh entity failed", exc_info=True)
        session, self._session = self._session, None
        if session is not None:
            session.close()


def _sample_callback(callback: Callback) -> Callable[[Any], None]:
    def on_sample(sample: Any) -> None:
        try:
            callback(str(sample.key_expr), sample.payload.to_bytes())
        except Exception:  # never let a bad message kill zenoh's thread
            log.exception("a zenoh callback failed on %s", sample.key_expr)
    return on_sample
