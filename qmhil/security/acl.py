"""Who may do what on a team's bus: the grants of every role, and the Zenoh router config that enforces them.

Pure: :func:`role_grants` lists, per Zenoh user name, the key expressions the role publishes, subscribes,
declares liveliness tokens on and watches (DESIGN §4: the supervisor alone publishes the setpoints and the
object reference; agent *i* alone its own ``vehicle/i/…`` outputs; the plant alone the device topics,
``object/state`` and ``plant/truth``, the cues of its node lockstep; the recorder and the orchestrator's
monitor only subscribe). :func:`access_control` turns the grants into Zenoh's ``access_control`` block
(deny by default) and :func:`router_config` into the router's whole JSON5 config with user/password
authentication (``transport/auth/usrpwd`` with a ``dictionary_file``).

The rules, on the router (Zenoh checks each message on the face it enters or leaves by):

* publish: ``put`` and ``delete`` *ingress* (from the client to the router) on the role's keys; a put by
  anyone else is dropped by the router, silently (the sender gets no error, a subscriber never sees it);
* subscribe: ``declare_subscriber`` ingress and ``put``/``delete`` *egress* (router → client) on the keys
  the role may read;
* liveliness: ``liveliness_token`` ingress on the role's own token, ``declare_liveliness_subscriber`` and
  ``liveliness_query`` ingress on what it watches;
* declarations travelling to a client (``declare_subscriber``, ``liveliness_token``, ``reply`` egress)
  are allowed for every authenticated role on the team's space: they carry who listens, not data, and a
  client that is not told of a subscriber does not route its puts to it.

Every key expression a qmhil process uses (:mod:`qmhil.bus.keys`) is covered; ``qmhil_bench/**`` is the
benchmark's reference traffic (``qmhil bench sitl``), granted to the monitor.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from qmhil.bus.keys import TeamKeys

__all__ = ["BENCH_KEYS", "Grants", "access_control", "role_grants", "role_user", "router_config"]

BENCH_KEYS = "qmhil_bench/**"
"""Key space of ``qmhil bench sitl``'s reference put/get (outside the team's, so the recorder ignores it)."""


@dataclass(frozen=True)
class Grants:
    """What one Zenoh user may do (key expressions)."""

    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    watch: tuple[str, ...] = ()


def role_user(role: str, index: int = 0) -> str:
    """The Zenoh user name of a process: ``agent-<i>`` for agents, the role otherwise."""
    return f"agent-{int(index)}" if role == "agent" else role


def role_grants(team: str, n_vehicles: int) -> dict[str, Grants]:
    """Per user name (:func:`role_user`): the grants of every process of a team of ``n_vehicles``."""
    k = TeamKeys(team)
    p = k.prefix
    v = f"{p}/vehicle/*"
    out: dict[str, Grants] = {
        "supervisor": Grants(
            publish=(f"{v}/setpoint", k.object_reference(), k.allocation()),
            subscribe=(k.object_state(),),
            tokens=(k.alive("supervisor", 0),),
            watch=(k.alive_all("agent"),),
        ),
        "plant": Grants(
            publish=(f"{v}/ft", f"{v}/arm/state", k.object_state(), k.plant_truth()),
            subscribe=(f"{v}/arm/command", k.allocation()),
            tokens=(k.alive("plant", 0),),
        ),
        "recorder": Grants(subscribe=(k.all(),), tokens=(k.alive("recorder", 0),), watch=(k.alive_all(),)),
        "monitor": Grants(publish=(BENCH_KEYS,), subscribe=(k.all(), BENCH_KEYS), watch=(k.alive_all(),)),
    }
    for i in range(n_vehicles):
        out[role_user("agent", i)] = Grants(
            publish=(k.status(i), k.arm_command(i), k.params(i), f"{p}/vehicle/{i}/mavlink"),
            subscribe=(k.setpoint(i), k.ft(i), k.arm_state(i)),
            tokens=(k.alive("agent", i),),
            watch=(k.alive_all("supervisor"),),
        )
    return out


def access_control(team: str, grants: Mapping[str, Grants]) -> dict[str, Any]:
    """Zenoh's ``access_control`` block for ``grants`` (deny by default; subjects matched by user name)."""
    space = (f"{TeamKeys(team).prefix}/**", BENCH_KEYS)
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def rule(rid: str, flow: str, messages: list[str], keys: tuple[str, ...]) -> str | None:
        if not keys:
            return None
        rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": messages,
                      "key_exprs": list(keys)})
        return rid

    for user, g in grants.items():
        ids = [
            rule(f"{user}/publish", "ingress", ["put", "delete"], g.publish),
            rule(f"{user}/subscribe", "ingress", ["declare_subscriber"], g.subscribe),
            rule(f"{user}/receive", "egress", ["put", "delete"], g.subscribe),
            rule(f"{user}/token", "ingress", ["liveliness_token"], g.tokens),
            rule(f"{user}/watch", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], g.watch),
            rule(f"{user}/declarations", "egress", ["declare_subscriber", "liveliness_token", "reply"], space),
        ]
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"id": user, "rules": [r for r in ids if r is not None], "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_config(team: str, grants: Mapping[str, Grants], dictionary_file: str) -> dict[str, Any]:
    """The router's Zenoh config (JSON-able): user/password authentication against ``dictionary_file``
    (one ``user:password`` per line) and :func:`access_control`. Mode and endpoints are set on top of it by
    :func:`qmhil.bus.session.zenoh_config`."""
    return {
        "transport": {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}},
        "access_control": access_control(team, grants),
    }
