"""A zenoh client in its own process for the access-control tests:
``fleet_acl_client.py SETTINGS [--token KEY] [--put KEY ...]`` connects with the settings file's
credentials, declares the token, puts each key (payload: the key), waits, and exits 0."""

from __future__ import annotations

import argparse
import time

from fleetmine.fleet.transport import Transport, load_settings


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("settings")
    parser.add_argument("--token")
    parser.add_argument("--put", action="append", default=[])
    parser.add_argument("--hold", type=float, default=1.5)
    args = parser.parse_args()
    transport = Transport(load_settings(args.settings), token=args.token)
    if not transport.ensure():
        raise SystemExit("could not connect")
    time.sleep(0.3)
    for key in args.put:
        transport.put(key, key.encode())
    time.sleep(args.hold)
    transport.close()


if __name__ == "__main__":
    main()
