"""Least privilege on zenoh: the router's access-control rules, generated from the fleet's roles.

The roles come from an ``[access]`` table in the router's settings file (the same file the pool
and ``fleetmine zenohd-config`` read)::

    [access]
    vehicles = ["car7", "car8"]    # zenoh usernames; a vehicle's user is its vehicle name
    workers = ["worker"]           # users the workers log in with
    monitors = ["monitor"]         # users of `fleetmine status` and dashboards

Each role may do only its part of the protocol (zenoh 1.x ``access_control``: rules, subjects
by username, policies; default deny, so anything not listed is dropped by the router):

* a vehicle ``v`` may only put announcements under ``<prefix>/v/logs/**``: no other vehicle's
  prefix, no job progress or events, no worker token, no subscription;
* workers may subscribe to announcements, declare their token under ``<prefix>/workers/*``,
  watch and query the other workers' tokens, and put progress and events under
  ``<prefix>/jobs/**``; they may not announce logs;
* monitors may subscribe to ``<prefix>/jobs/**`` and watch and query the workers' tokens.

Claims and commits happen in the ledger, which has its own roles (README, Fleet security).
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleetmine.core.errors import FleetError
from fleetmine.fleet.model import check_chunk
from fleetmine.fleet.transport import ZenohSettings, config_values

__all__ = ["AccessPlan", "access_control", "load_access", "zenohd_config"]


@dataclass(frozen=True, kw_only=True)
class AccessPlan:
    """Who is who on the pool's zenoh network (zenoh usernames per role)."""

    prefix: str = "fleet"
    vehicles: tuple[str, ...] = ()
    workers: tuple[str, ...] = ()
    monitors: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        seen: dict[str, str] = {}
        for role in ("vehicles", "workers", "monitors"):
            for user in getattr(self, role):
                check_chunk(user, f"{role[:-1]} user")
                if user in seen:
                    raise FleetError(f"The zenoh user {user!r} is listed as both {seen[user]} and {role}; "
                                     "one user has one role.")
                seen[user] = role
        if not self.workers:
            raise FleetError("The [access] table lists no workers user: the pool could not run.")


def load_access(path: Path | None, prefix: str = "fleet") -> AccessPlan | None:
    """The ``[access]`` table of the settings file ``path`` (None when it has none)."""
    if path is None:
        return None
    try:
        table = tomllib.loads(Path(path).read_text()).get("access")
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise FleetError(f"The zenoh settings {str(path)!r} cannot be read: {err}.") from err
    if table is None:
        return None
    unknown = set(table) - {"vehicles", "workers", "monitors"}
    if unknown:
        raise FleetError(f"The [access] table of {str(path)!r} has unknown keys {sorted(unknown)}; "
                         "known are vehicles, workers and monitors.")
    return AccessPlan(prefix=prefix, **{k: tuple(v) for k, v in table.items()})


def _rule(rule_id: str, flows: list[str], messages: list[str], keys: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": keys}


def access_control(plan: AccessPlan) -> dict[str, Any]:
    """The zenoh 1.x ``access_control`` object for ``plan`` (for a Python router or zenohd)."""
    p = plan.prefix
    announcements, jobs, tokens = f"{p}/*/logs/**", f"{p}/jobs/**", f"{p}/workers/*"
    rules = [
        _rule("worker-in", ["ingress"], ["declare_subscriber"], [announcements, jobs]),
        _rule("worker-in-jobs", ["ingress"], ["put", "delete"], [jobs]),
        _rule("worker-in-tokens", ["ingress"], ["liveliness_token", "declare_liveliness_subscriber",
                                                 "liveliness_query"], [tokens]),
        _rule("worker-out", ["egress"], ["put"], [announcements, jobs]),
        _rule("worker-out-tokens", ["egress"], ["liveliness_token", "reply"], [tokens]),
        _rule("monitor-in", ["ingress"], ["declare_subscriber"], [jobs]),
        _rule("monitor-in-tokens", ["ingress"], ["declare_liveliness_subscriber", "liveliness_query"], [tokens]),
        _rule("monitor-out", ["egress"], ["put"], [jobs]),
        _rule("monitor-out-tokens", ["egress"], ["liveliness_token", "reply"], [tokens]),
    ]
    subjects = [{"id": "workers", "usernames": list(plan.workers)}]
    policies = [{"id": "workers", "subjects": ["workers"],
                 "rules": ["worker-in", "worker-in-jobs", "worker-in-tokens", "worker-out", "worker-out-tokens"]}]
    if plan.monitors:
        subjects.append({"id": "monitors", "usernames": list(plan.monitors)})
        policies.append({"id": "monitors", "subjects": ["monitors"],
                         "rules": ["monitor-in", "monitor-in-tokens", "monitor-out", "monitor-out-tokens"]})
    for vehicle in plan.vehicles:
        rules.append(_rule(f"vehicle-{vehicle}", ["ingress"], ["put"], [f"{p}/{vehicle}/logs/**"]))
        subjects.append({"id": f"vehicle-{vehicle}", "usernames": [vehicle]})
        policies.append({"id": f"vehicle-{vehicle}", "subjects": [f"vehicle-{vehicle}"], "rules": [f"vehicle-{vehicle}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def zenohd_config(settings: ZenohSettings, plan: AccessPlan | None) -> str:
    """A zenohd configuration file (JSON, which is JSON5) equal to what the pool's Python router
    runs with: router mode, listen endpoints, no scouting, authentication, TLS and ``plan``'s rules."""
    nested: dict[str, Any] = {}
    values = config_values(settings.with_endpoints(mode="router"), access_control(plan) if plan else None)
    for path, value in values.items():
        node = nested
        *parents, leaf = path.split("/")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    header = "// zenohd configuration written by `fleetmine zenohd-config` (fleetmine.fleet.acl)\n"
    return header + json.dumps(nested, indent=2) + "\n"
