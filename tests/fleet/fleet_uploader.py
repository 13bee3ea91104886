"""An uploader process of the chaos test: ``python fleet_uploader.py LEDGER STORE ZENOH VEHICLE FILE...``."""

from __future__ import annotations

import sys
from pathlib import Path

from fleetmine.fleet.ledger import open_ledger
from fleetmine.fleet.store import open_store
from fleetmine.fleet.transport import Transport, load_settings
from fleetmine.fleet.upload import upload


def main(argv: list[str]) -> None:
    ledger_url, store_url, zenoh_file, vehicle, processor, *files = argv
    ledger, store = open_ledger(ledger_url), open_store(store_url)
    transport = Transport(load_settings(Path(zenoh_file)))
    try:
        for name in files:
            upload(Path(name), vehicle=vehicle, store=store, ledger=ledger, transport=transport, processor=processor)
    finally:
        transport.close()
        ledger.close()


if __name__ == "__main__":
    main(sys.argv[1:])
