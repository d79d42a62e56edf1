"""Generate the secured profile: the router's Zenoh config (TLS, user/password, access control), a
password dictionary and one client config per user.

    python deploy/zenoh/secure/profile.py --certs deploy/zenoh/secure/certs --out deploy/zenoh/secure/certs \
        --samplers s0,s1 [--users-file passwords.txt]

Roles (docs/security.md), each granted the ports of its tables in shared/ports.py (ROLES below):
  sampler       user sim-<sid>: the simulator's ports (SIM), its own sampler id's keys
  controller    user pid-<sid>: the PID's (PID)
  collector     users collector, operator: the collector's and the clients' ports (COLLECTOR, OPERATOR)
                of any sampler, and it reads everything
  model server  user model-server: the model server's (MODEL_SERVER); its token any ahl/model/alive/<id>
  interaction   user interaction-<sid>: the interaction service's (INTERACTION)
  virtual human user human-<sid>: the virtual human's (VIRTUAL_HUMAN)
  recorder      user recorder: the recorder's (RECORDER) of any sampler, and it reads everything
  replay        user replay-<sid>: the replay's (REPLAY), publishing as sampler id <sid>
  rtde          user rtde-<sid>: the RTDE endpoint's (RTDE)
  observer      user observer: reads everything, publishes and queries nothing
What each direction of a port asks of the router is GRANTS below. Default permission: deny. Ingress
(client -> router) and egress (router -> client) rules are split, so that being allowed to receive a
key never allows publishing it; only its own role may declare a queryable and reply on a key, so a
rogue static-torque, predict or weights replier logged in under any other role is never asked. A
publisher also needs the egress `declare_subscriber` of the keys it publishes: a declared Zenoh
publisher sends only once the router has told it of a matching subscriber (without it, measured: only
the first put got through); every role that publishes is told of every subscriber, so that a wildcard
subscription of a role that reads everything (``ahl/s0/*/stats``) reaches publishers declared before
it; a querier, likewise, is told of the queryables it queries (egress `declare_queryable`). A role
that reads everything may declare any subscription and liveliness subscription or query and receives
every put and token (and every reply, if it queries). A key another key of the same rule covers is
left out.
"""
import argparse
import json
import secrets
import sys
from collections import defaultdict
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from shared import keys  # noqa: E402
from shared.ports import (COLLECTOR, INTERACTION, MODEL_SERVER, OPERATOR, PID, PUBLISH, QUERY,  # noqa: E402
                          QUERYABLE, RECORDER, REPLAY, RTDE, SAMPLER, SIM, SUBSCRIBE, TOKEN, VIRTUAL_HUMAN, WATCH)

DECLARES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
# What a port of each direction needs: (flow, message) on its key. A liveliness subscriber with
# history also sends a liveliness query.
GRANTS = {
    PUBLISH: (("ingress", "put"),),
    SUBSCRIBE: (("ingress", "declare_subscriber"), ("egress", "put")),
    TOKEN: (("ingress", "liveliness_token"),),
    WATCH: (("ingress", "declare_liveliness_subscriber"), ("egress", "liveliness_token")),
    QUERY: (("ingress", "query"), ("egress", "reply"), ("egress", "declare_queryable")),
    QUERYABLE: (("ingress", "declare_queryable"), ("ingress", "reply"), ("egress", "query")),
}
# role -> (its tables, it reads everything); per sampler id: "<role>-<sid>", granted that id's keys.
ROLES_PER_SAMPLER = {"sampler": ((SIM,), False), "controller": ((PID,), False), "interaction": ((INTERACTION,), False),
                     "human": ((VIRTUAL_HUMAN,), False), "replay": ((REPLAY,), False), "rtde": ((RTDE,), False)}
ROLES = {"collector": ((COLLECTOR, OPERATOR), True), "observer": ((), True), "model-server": ((MODEL_SERVER,), False),
         "recorder": ((RECORDER,), True)}


def _covered(key: str, others) -> bool:
    ke = zenoh.KeyExpr(key)
    return any(o != key and zenoh.KeyExpr(o).includes(ke) for o in others)


def permissions(tables, sid: str | None, reads_everything: bool) -> dict[tuple[str, str], list[str]]:
    """(flow, message) -> key expressions a role needs for the ports of its tables; sid: the one
    sampler id it is granted (None: every sampler)."""
    ports = [p for t in tables for p in t if p.granted]
    grants = defaultdict(set)
    for p in ports:
        key = p.key_for(sid if p.scope == SAMPLER and not p.every else None)
        for flow_message in GRANTS[p.direction] + ((("ingress", "liveliness_query"),) if p.history else ()):
            grants[flow_message].add(key)
    if any(p.direction == PUBLISH for p in ports):
        grants["egress", "declare_subscriber"].add(keys.everything())
    if reads_everything:
        for message in DECLARES:
            grants["ingress", message].add(keys.everything())
        for message in ("put", "liveliness_token") + (("reply",) if any(p.direction == QUERY for p in ports) else ()):
            grants["egress", message].add(keys.everything())
    return {fm: sorted(k for k in ks if not _covered(k, ks)) for fm, ks in sorted(grants.items())}


def role_rules(role: str, tables, sid: str | None = None, reads_everything: bool = False) -> list[dict]:
    return [{"id": f"{role}-{flow}-{message}", "permission": "allow", "flows": [flow], "messages": [message],
             "key_exprs": key_exprs}
            for (flow, message), key_exprs in permissions(tables, sid, reads_everything).items()]


def users_for(samplers) -> dict[str, str]:
    """user -> role policy id."""
    u = {"collector": "collector", "operator": "collector", "observer": "observer", "model-server": "model-server",
         "recorder": "recorder"}
    for sid in samplers:
        u[f"sim-{sid}"] = f"sampler-{sid}"
        u[f"pid-{sid}"] = f"controller-{sid}"
        u[f"interaction-{sid}"] = f"interaction-{sid}"
        u[f"human-{sid}"] = f"human-{sid}"
        u[f"replay-{sid}"] = f"replay-{sid}"
        u[f"rtde-{sid}"] = f"rtde-{sid}"
    return u


def access_control(samplers) -> dict:
    groups = {role: role_rules(role, tables, None, everything) for role, (tables, everything) in ROLES.items()}
    for sid in samplers:
        for role, (tables, everything) in ROLES_PER_SAMPLER.items():
            groups[f"{role}-{sid}"] = role_rules(f"{role}-{sid}", tables, sid, everything)
    users = users_for(samplers)
    rules, subjects, policies = [], [], []
    for role, rules_of_role in groups.items():
        rules += rules_of_role
        subjects.append({"id": f"who-{role}", "usernames": sorted(u for u, r in users.items() if r == role)})
        policies.append({"rules": [r["id"] for r in rules_of_role], "subjects": [f"who-{role}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def router_config(certs: Path, passwords: Path, samplers, lease_ms: int = 3000) -> dict:
    return {
        "mode": "router",
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "shared_memory": {"enabled": False},
            "link": {"tx": {"lease": lease_ms, "keep_alive": 4},
                     "tls": {"listen_certificate": str(certs / "router.pem"),
                             "listen_private_key": str(certs / "router.key")}},
            "auth": {"usrpwd": {"dictionary_file": str(passwords)}},
        },
        "access_control": access_control(samplers),
    }


def client_config(certs: Path, user: str | None, password: str | None, lease_ms: int = 3000) -> dict:
    tx = {"lease": lease_ms, "keep_alive": 4}
    link = {"tx": tx, "tls": {"root_ca_certificate": str(certs / "ca.pem")}}
    transport = {"shared_memory": {"enabled": False}, "link": link}
    if user is not None:
        transport["auth"] = {"usrpwd": {"user": user, "password": password}}
    return {"mode": "client",
            "connect": {"endpoints": ["tls/localhost:7447"], "timeout_ms": -1, "exit_on_failure": False,
                        "retry": {"period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2}},
            "scouting": {"multicast": {"enabled": False}}, "transport": transport}


def write_profile(certs, out, samplers, passwords: dict | None = None) -> dict[str, str]:
    """Write router.json5, passwords.txt and client-<user>.json5 into out; returns user -> password."""
    certs, out = Path(certs).resolve(), Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    users = users_for(samplers)
    pw = {u: (passwords or {}).get(u) or secrets.token_urlsafe(18) for u in users}
    dictionary = out / "passwords.txt"
    dictionary.write_text("".join(f"{u}:{p}\n" for u, p in pw.items()))
    dictionary.chmod(0o600)
    (out / "router.json5").write_text(json.dumps(router_config(certs, dictionary, samplers), indent=2))
    for u, p in pw.items():
        f = out / f"client-{u}.json5"
        f.write_text(json.dumps(client_config(certs, u, p), indent=2))
        f.chmod(0o600)
    return pw


def main(argv=None) -> None:
    here = Path(__file__).resolve().parent
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--certs", type=Path, default=here / "certs", help="directory made by make_certs.sh")
    ap.add_argument("--out", type=Path, default=here / "certs", help="where the configs go (keep it private)")
    ap.add_argument("--samplers", default="s0,s1", help="comma-separated sampler ids")
    args = ap.parse_args(argv)
    sids = [keys.check_id(s) for s in args.samplers.split(",") if s]
    pw = write_profile(args.certs, args.out, sids)
    print(f"wrote {args.out}/router.json5, passwords.txt and client configs for {', '.join(pw)}")


if __name__ == "__main__":
    main()
