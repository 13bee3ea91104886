"""Fixtures of the fleet tests: a parametrised ledger (SQLite and a throwaway PostgreSQL), a
store folder, a Python zenoh router with usrpwd authentication on 127.0.0.1:<free port>."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

import fleet_helpers as fh  # registered by tests/conftest.py


@pytest.fixture(scope="session")
def pg_cluster() -> Iterator[fh.PostgresCluster]:
    if fh.PG_BIN is None:
        pytest.skip("PostgreSQL server binaries are not installed")
    cluster = fh.PostgresCluster()
    yield cluster
    cluster.destroy()


@pytest.fixture(params=["sqlite", "postgres"])
def backend(request: pytest.FixtureRequest, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> fh.LedgerBackend:
    """A fresh ledger of each kind; PostgreSQL's password reaches libpq through PGPASSWORD (in this
    process and the workers' environment), never through the URL."""
    if request.param == "sqlite":
        return fh.LedgerBackend("sqlite", f"sqlite://{tmp_path / 'ledger.db'}", {}, None)
    cluster = request.getfixturevalue("pg_cluster")
    for key, value in cluster.env().items():
        monkeypatch.setenv(key, value)
    return fh.LedgerBackend("postgres", cluster.create_db(), cluster.env(), cluster)


@pytest.fixture
def pg_env(backend: fh.LedgerBackend) -> fh.LedgerBackend:
    return backend


@pytest.fixture
def zenoh_net(tmp_path: Path) -> Iterator[dict[str, object]]:
    """A router (in this process) with authentication; settings files for each role."""
    from fleetmine.fleet.transport import load_settings, open_router, router_locators

    folder = tmp_path / "zenoh"
    folder.mkdir()
    endpoint = f"tcp/127.0.0.1:{fh.free_port()}"
    files = fh.zenoh_files(folder, endpoint)
    router_settings = load_settings(files["router"])
    session = open_router(router_settings)
    assert router_locators(session) == [endpoint]
    net: dict[str, object] = {"endpoint": endpoint, "files": files, "router": session,
                              "router_settings": router_settings}
    yield net
    current = net["router"]
    if current is not None:
        current.close()  # type: ignore[attr-defined]


@pytest.fixture
def pool(tmp_path: Path, backend: fh.LedgerBackend, zenoh_net: dict[str, object]) -> Iterator[fh.Pool]:
    p = fh.Pool(tmp_path, backend, zenoh_net)
    yield p
    p.close()
