"""Generate the secured profile: the router's Zenoh config (TLS, user/password, access control), a
password dictionary and one client config per user.

    python deploy/zenoh/secure/profile.py --certs deploy/zenoh/secure/certs --out deploy/zenoh/secure/certs \
        --samplers s0,s1 [--users-file passwords.txt]

Roles (docs/security.md), every key from shared/keys.py (ahl/<sampler_id>/... and ahl/model/...):
  sampler      user sim-<sid>: publishes its own state, stats and samples, holds its own liveliness
               tokens, answers its own static-torque, robot and job queries; receives its own
               torque, teleport, payload, wrench and assignments
  controller   user pid-<sid>: publishes its own torque and stats, its own liveliness token; receives
               its own state and targets
  collector    users collector, operator: publishes targets, teleports, payloads, wrenches and
               assignments of any sampler, its progress and liveliness; queries static torque, robot,
               job and the payload estimate; reads everything
  model server user model-server: publishes ahl/model/meta and stats, holds ahl/model/alive/<id>, answers
               ahl/model/predict, weights and meta; nothing else
  interaction  user interaction-<sid>: publishes its own target, status, stats and payload estimate,
               its own token; answers its own payload query; receives its own state, its own
               simulator's token, the model server's metadata and tokens; queries its own
               simulator's robot and the model server (weights, meta, predict)
  virtual human user human-<sid>: publishes its own wrench, its own token (alive/push); receives its
               own state
  recorder     user recorder: reads everything (as an observer), publishes ahl/recorder/stats and
               holds ahl/*/alive/recorder tokens
  replay       user replay-<sid>: publishes the state and torque of sampler id <sid> (the id it
               replays as) and its token alive/replay; receives nothing
  observer     user observer: reads everything (subscribe, liveliness), publishes and queries nothing
Default permission: deny. Ingress (client -> router) and egress (router -> client) rules are split,
so that being allowed to receive a key never allows publishing it; only its own role may declare a
queryable and reply on a key, so a rogue static-torque, predict or weights replier logged in under
any other role is never asked. A publisher also needs the egress `declare_subscriber` of the keys it
publishes: a declared Zenoh publisher sends only once the router has told it of a matching
subscriber (without it, measured: only the first put got through); every role is told of every
subscriber, so that a wildcard subscription of a role that reads everything (``ahl/s0/*/stats``)
reaches publishers declared before it; a querier, likewise, the egress `declare_queryable` of the
keys it queries.
"""
import argparse
import json
import secrets
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from shared import keys  # noqa: E402

DECLARES = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]


def _rule(rid, flow, messages, key_exprs):
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs}


def _readers(rid):
    """A publisher is told of every subscriber: a wildcard one (``ahl/s0/*/stats``) is no
    subscription of the publisher's exact keys, and a publisher declared before it would never
    send to it (measured). What the router then forwards is still its ingress rules' own keys."""
    return _rule(rid, "egress", ["declare_subscriber"], [keys.everything()])


def sampler_rules(sid: str) -> list[dict]:
    inputs = [keys.sim_teleport(sid), keys.sim_payload(sid), keys.sim_wrench(sid), keys.pid_torque(sid),
              keys.sampler_assign(sid)]
    served = [keys.sim_static_torque(sid), keys.sim_robot(sid), keys.sampler_job(sid)]
    outputs = [keys.sim_state(sid), keys.sim_stats(sid), keys.sampler_samples(sid)]
    return [
        _rule(f"sim-{sid}-out", "ingress", ["put"], outputs),
        _rule(f"sim-{sid}-token", "ingress", ["liveliness_token"], [keys.alive(sid, "sim"), keys.sampler_alive(sid)]),
        _rule(f"sim-{sid}-listen", "ingress", ["declare_subscriber"], inputs),
        _rule(f"sim-{sid}-watch", "ingress", ["declare_liveliness_subscriber"], [keys.collector_alive()]),
        _rule(f"sim-{sid}-collector", "egress", ["liveliness_token"], [keys.collector_alive()]),
        _rule(f"sim-{sid}-serve", "ingress", ["declare_queryable", "reply"], served),
        _rule(f"sim-{sid}-in", "egress", ["put"], inputs),
        _rule(f"sim-{sid}-queries", "egress", ["query"], served),
        # A declared publisher sends only where the router has told it of a matching subscriber.
        _readers(f"sim-{sid}-readers"),
    ]


def controller_rules(sid: str) -> list[dict]:
    inputs = [keys.sim_state(sid), keys.pid_target(sid)]
    return [
        _rule(f"pid-{sid}-out", "ingress", ["put"], [keys.pid_torque(sid), keys.pid_stats(sid)]),
        _rule(f"pid-{sid}-token", "ingress", ["liveliness_token"], [keys.alive(sid, "pid")]),
        _rule(f"pid-{sid}-listen", "ingress", ["declare_subscriber"], inputs),
        _rule(f"pid-{sid}-in", "egress", ["put"], inputs),
        _readers(f"pid-{sid}-readers"),
    ]


def collector_rules() -> list[dict]:
    every = keys.any_sampler
    commands = [every(keys.sim_teleport), every(keys.sim_payload), every(keys.sim_wrench), every(keys.pid_target),
                every(keys.sampler_assign)]
    served = [every(keys.sim_static_torque), every(keys.sim_robot), every(keys.sampler_job),
              every(keys.interaction_payload)]
    return [
        _rule("collector-commands", "ingress", ["put"], commands + [keys.collector_progress()]),
        _rule("collector-token", "ingress", ["liveliness_token"], [keys.collector_alive()]),
        _rule("collector-read", "ingress", DECLARES, [keys.everything()]),
        _rule("collector-query", "ingress", ["query"], served),
        _rule("collector-recv", "egress", ["put", "liveliness_token", "reply"], [keys.everything()]),
        _readers("collector-readers"),
        _rule("collector-servers", "egress", ["declare_queryable"], served),
    ]


def observer_rules(role: str = "observer") -> list[dict]:
    return [
        _rule(f"{role}-read", "ingress", DECLARES, [keys.everything()]),
        _rule(f"{role}-recv", "egress", ["put", "liveliness_token"], [keys.everything()]),
    ]


def model_server_rules() -> list[dict]:
    served = [keys.model_predict(), keys.model_weights(), keys.model_meta(), keys.model_identity()]
    outputs = [keys.model_meta(), keys.model_stats()]
    return [
        _rule("model-out", "ingress", ["put"], outputs),
        _rule("model-token", "ingress", ["liveliness_token"], [keys.model_alive()]),
        _rule("model-serve", "ingress", ["declare_queryable", "reply"], served),
        _rule("model-queries", "egress", ["query"], served),
        _readers("model-readers"),
    ]


def interaction_rules(sid: str) -> list[dict]:
    outputs = [keys.pid_target(sid), keys.interaction_status(sid), keys.interaction_stats(sid),
               keys.interaction_payload(sid)]
    inputs = [keys.sim_state(sid), keys.model_meta()]
    queried = [keys.sim_robot(sid), keys.model_weights(), keys.model_meta(), keys.model_predict(),
               keys.model_identity()]
    served = [keys.interaction_payload(sid)]        # payload mode estimated: the newest estimate
    watched = [keys.model_alive(), keys.alive(sid, "sim")]
    return [
        _rule(f"interaction-{sid}-out", "ingress", ["put"], outputs),
        _rule(f"interaction-{sid}-token", "ingress", ["liveliness_token"], [keys.interaction_alive(sid)]),
        _rule(f"interaction-{sid}-listen", "ingress", ["declare_subscriber"], inputs),
        _rule(f"interaction-{sid}-watch", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], watched),
        _rule(f"interaction-{sid}-query", "ingress", ["query"], queried),
        _rule(f"interaction-{sid}-serve", "ingress", ["declare_queryable", "reply"], served),
        _rule(f"interaction-{sid}-queries", "egress", ["query"], served),
        _rule(f"interaction-{sid}-in", "egress", ["put"], inputs),
        _rule(f"interaction-{sid}-server", "egress", ["liveliness_token"], watched),
        _rule(f"interaction-{sid}-replies", "egress", ["reply"], queried),
        _readers(f"interaction-{sid}-readers"),
        _rule(f"interaction-{sid}-servers", "egress", ["declare_queryable"], queried),
    ]


def virtual_human_rules(sid: str) -> list[dict]:
    return [
        _rule(f"human-{sid}-out", "ingress", ["put"], [keys.sim_wrench(sid)]),
        _rule(f"human-{sid}-token", "ingress", ["liveliness_token"], [keys.alive(sid, "push")]),
        _rule(f"human-{sid}-listen", "ingress", ["declare_subscriber"], [keys.sim_state(sid)]),
        _rule(f"human-{sid}-in", "egress", ["put"], [keys.sim_state(sid)]),
        _readers(f"human-{sid}-readers"),
    ]


def recorder_rules() -> list[dict]:
    return observer_rules("recorder") + [
        _rule("recorder-out", "ingress", ["put"], [keys.recorder_stats()]),
        _rule("recorder-token", "ingress", ["liveliness_token"], [keys.any_sampler(lambda s: keys.alive(s, "recorder"))]),
        _readers("recorder-readers"),
    ]


def replay_rules(sid: str) -> list[dict]:
    outputs = [keys.sim_state(sid), keys.pid_torque(sid)]
    return [
        _rule(f"replay-{sid}-out", "ingress", ["put"], outputs),
        _rule(f"replay-{sid}-token", "ingress", ["liveliness_token"], [keys.alive(sid, "replay")]),
        _readers(f"replay-{sid}-readers"),
    ]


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
    return u


def access_control(samplers) -> dict:
    groups = {"collector": collector_rules(), "observer": observer_rules(), "model-server": model_server_rules(),
              "recorder": recorder_rules()}
    for sid in samplers:
        groups[f"sampler-{sid}"] = sampler_rules(sid)
        groups[f"controller-{sid}"] = controller_rules(sid)
        groups[f"interaction-{sid}"] = interaction_rules(sid)
        groups[f"human-{sid}"] = virtual_human_rules(sid)
        groups[f"replay-{sid}"] = replay_rules(sid)
    users = users_for(samplers)
    rules, subjects, policies = [], [], []
    for role, role_rules in groups.items():
        rules += role_rules
        subjects.append({"id": f"who-{role}", "usernames": sorted(u for u, r in users.items() if r == role)})
        policies.append({"rules": [r["id"] for r in role_rules], "subjects": [f"who-{role}"]})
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
