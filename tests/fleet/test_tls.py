"""TLS on the router link (certificates made with the openssl CLI), together with usrpwd."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import fleet_helpers as fh
import pytest

from fleetmine.fleet.transport import Transport, ZenohSettings, open_router

pytestmark = [pytest.mark.timeout(60),
              pytest.mark.skipif(shutil.which("openssl") is None, reason="the openssl CLI is not installed")]


def _certs(folder: Path) -> dict[str, Path]:
    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=folder, timeout=30)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
        "-subj", "/CN=fleet-test-ca")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "router.key", "-out", "router.csr", "-subj", "/CN=localhost")
    (folder / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    run("x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
        "-out", "router.pem", "-days", "2", "-extfile", "ext.cnf")
    return {n: folder / f"{n}" for n in ("ca.pem", "router.pem", "router.key")}


def test_tls_with_credentials(tmp_path: Path) -> None:
    certs = _certs(tmp_path)
    (tmp_path / "users").write_text("worker:pw1\n")
    endpoint = f"tls/127.0.0.1:{fh.free_port()}"
    router = open_router(ZenohSettings(mode="router", listen=(endpoint,), dictionary_file=str(tmp_path / "users"),
                                       tls_certificate=str(certs["router.pem"]), tls_private_key=str(certs["router.key"]),
                                       tls_root_ca=str(certs["ca.pem"])))
    try:
        heard: list[str] = []
        good = ZenohSettings(connect=(endpoint,), user="worker", password="pw1", tls_root_ca=str(certs["ca.pem"]))
        sub = Transport(good, subscriptions=(("fleet/**", lambda k, p: heard.append(p.decode())),))
        pub = Transport(good)
        assert sub.ensure() and pub.ensure()
        time.sleep(0.3)
        assert pub.put("fleet/car1/logs/x", b"over-tls")
        fh.wait_until(lambda: heard == ["over-tls"], 5, "the message over TLS")
        assert Transport(ZenohSettings(connect=(endpoint,), tls_root_ca=str(certs["ca.pem"]))).ensure() is False
        no_ca = ZenohSettings(connect=(endpoint,), user="worker", password="pw1")
        assert Transport(no_ca).ensure() is False  # the router's certificate is not trusted
        sub.close()
        pub.close()
    finally:
        router.close()
