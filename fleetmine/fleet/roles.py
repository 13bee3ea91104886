"""Least privilege in the PostgreSQL ledger: the grants of an uploader role and a worker role.

Run once by the ledger's owner, after the tables exist (any fleetmine command run by the owner
creates them). Two group roles, without login:

* ``fleet_uploader``: may insert jobs only as new pending rows for its own vehicle and read only
  its own vehicle's rows (row-level security on ``fleet_jobs``; a vehicle's login role is named
  like the vehicle); no update, so it can neither claim, renew, complete nor fail a job;
* ``fleet_worker``: may read, insert and update jobs and worker heartbeats and record restarts;
  no delete and no schema change.

Each vehicle (or upload station) and each worker host logs in with its own role, member of the
group: ``CREATE ROLE car7 LOGIN IN ROLE fleet_uploader`` (a password set with ``\\password``).
"""

from __future__ import annotations

from fleetmine.core.errors import FleetError
from fleetmine.fleet.model import check_chunk

__all__ = ["UPLOADER", "WORKER", "grant_statements", "login_statement"]

UPLOADER = "fleet_uploader"
WORKER = "fleet_worker"

# A new job as an uploader may write it: pending, never claimed, nothing done yet.
_NEW_JOB = ("state = 'pending' AND epoch = 0 AND owner IS NULL AND lease_until IS NULL AND attempts = 0 "
            "AND error IS NULL AND result_uri IS NULL AND finished_at IS NULL AND progress = 0")


def _create_role(name: str) -> str:
    return (f"DO $$ BEGIN IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = '{name}') THEN "
            f"CREATE ROLE {name} NOLOGIN; END IF; END $$")


def grant_statements() -> list[str]:
    """The SQL, in order, that creates both group roles and their grants and policies (idempotent)."""
    policies = {
        "fleet_uploader_insert": f"FOR INSERT TO {UPLOADER} WITH CHECK (vehicle = current_user AND {_NEW_JOB})",
        "fleet_uploader_read": f"FOR SELECT TO {UPLOADER} USING (vehicle = current_user)",
        "fleet_worker_all": f"FOR ALL TO {WORKER} USING (true) WITH CHECK (true)",
    }
    statements = [_create_role(UPLOADER), _create_role(WORKER),
                  f"REVOKE ALL ON fleet_jobs, fleet_workers, fleet_restarts FROM {UPLOADER}, {WORKER}",
                  f"GRANT SELECT, INSERT ON fleet_jobs TO {UPLOADER}",
                  f"GRANT SELECT, INSERT, UPDATE ON fleet_jobs, fleet_workers TO {WORKER}",
                  f"GRANT SELECT, INSERT ON fleet_restarts TO {WORKER}",
                  "ALTER TABLE fleet_jobs ENABLE ROW LEVEL SECURITY"]
    for name, body in policies.items():
        statements += [f"DROP POLICY IF EXISTS {name} ON fleet_jobs", f"CREATE POLICY {name} ON fleet_jobs {body}"]
    return statements


def login_statement(name: str, role: str) -> str:
    """``CREATE ROLE <name> LOGIN IN ROLE <role>`` for a vehicle (uploader) or a worker host."""
    if role not in (UPLOADER, WORKER):
        raise FleetError(f"The ledger role {role!r} is not one of {UPLOADER!r}, {WORKER!r}.")
    check_chunk(name, "ledger login")
    return f'CREATE ROLE "{name}" LOGIN IN ROLE {role}'
