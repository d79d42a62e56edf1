"""Every service's ports as data, and the helpers a main declares them with.

A port is a name, a key builder of shared/keys.py, a direction, the message it carries and the
options it is declared with. One table per service (or client role) lists all of its ports; from
the tables come the declarations in the mains (the helpers below), the secured profile's access
rules (deploy/zenoh/secure/profile.py) and the "Ports" section of docs/protocol.md
(``python -m shared.ports --write docs/protocol.md``; tests/unit/test_ports.py checks all three).

    self.pub_torque = self.declare(ports.publisher(session, PID["torque"].at(sid)))
    self.declare(ports.subscriber(session, PID["target"].at(sid), callback))

``Port.at(ident)`` binds a port to its key: ident is the sampler id of a per-sampler key (None: every
sampler, ``ahl/*/...``, for subscriptions and rules only), the server id of ``keys.model_alive``, or
nothing for a global key. Which of the three a builder takes follows from its parameter's name.

Samples carry their encoding: codec frames ``application/octet-stream;ahl-codec/<schema version>``,
JSON ``application/json``, the weights' .npz ``application/octet-stream;npz``. Receivers read the
payload bytes as before; the encoding tells an outside tool what it holds.
"""
from __future__ import annotations

import argparse
import enum
import inspect
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import zenoh

from shared import keys
from shared.codec import SCHEMA_VERSION, Kind


class Dir(str, enum.Enum):
    PUBLISH = "publish"
    SUBSCRIBE = "subscribe"
    QUERY = "query"
    QUERYABLE = "queryable"
    TOKEN = "liveliness token"
    WATCH = "liveliness subscriber"


PUBLISH, SUBSCRIBE, QUERY, QUERYABLE, TOKEN, WATCH = Dir
# Message kinds besides the codec's: a JSON document, .npz bytes, no payload, a liveliness token.
JSON, NPZ, EMPTY, ALIVE = "JSON", "npz", "none", "token"

CODEC_ENCODING = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema(f"ahl-codec/{SCHEMA_VERSION}")
JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON
NPZ_ENCODING = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema("npz")

BLOCK, DROP = zenoh.CongestionControl.BLOCK, zenoh.CongestionControl.DROP
REAL_TIME = zenoh.Priority.REAL_TIME
SAMPLER, SERVER, GLOBAL = "sampler", "server", "global"


def encoding_of(kind) -> zenoh.Encoding | None:
    if isinstance(kind, Kind):
        return CODEC_ENCODING
    return {JSON: JSON_ENCODING, NPZ: NPZ_ENCODING}.get(kind)


def _scope(builder: Callable) -> str:
    params = inspect.signature(builder).parameters
    if "sampler_id" in params:
        return SAMPLER
    if "server_id" in params:
        return SERVER
    if all(p.default is not p.empty for p in params.values()):
        return GLOBAL
    raise ValueError(f"{builder.__name__}: a key builder takes sampler_id, server_id or nothing")


@dataclass(frozen=True)
class Port:
    """One input or output. reply: the answer's kind (queries). congestion, priority, express:
    publisher options (None: Zenoh's default). complete: queryable option. history: a liveliness
    subscriber also hears the tokens that exist already. every: declared once for every sampler
    (or server) id, on the wildcard key, rather than per id. when: the condition under which the
    service declares it ("" = always). granted: the secured profile allows it (False only where
    the profile does not grant what the code asks; docs/security.md)."""
    name: str
    key: Callable[..., str]
    direction: Dir
    kind: object
    reply: object = None
    congestion: zenoh.CongestionControl | None = None
    priority: zenoh.Priority | None = None
    express: bool | None = None
    complete: bool | None = None
    history: bool | None = None
    every: bool = False
    when: str = ""
    granted: bool = True

    def __post_init__(self):
        d = self.direction
        if (d in (TOKEN, WATCH)) != (self.kind == ALIVE):
            raise ValueError(f"{self.name}: liveliness ports, and only they, carry kind {ALIVE!r}")
        if (d in (QUERY, QUERYABLE)) != (self.reply is not None):
            raise ValueError(f"{self.name}: queries and queryables, and only they, name a reply kind")
        if d != PUBLISH and (self.congestion, self.priority, self.express) != (None, None, None):
            raise ValueError(f"{self.name}: congestion, priority and express are publisher options")
        if (d != QUERYABLE and self.complete is not None) or (d != WATCH and self.history is not None):
            raise ValueError(f"{self.name}: complete is a queryable's option, history a liveliness subscriber's")
        if self.every and _scope(self.key) == GLOBAL:
            raise ValueError(f"{self.name}: every applies to per-sampler and per-server keys")

    @property
    def scope(self) -> str:
        return _scope(self.key)

    def key_for(self, ident: str | None = None) -> str:
        """The key (expression) of this port for one sampler or server id (None: every one)."""
        scope = self.scope
        if self.every and ident is not None:
            raise ValueError(f"{self.name}: declared for every id at once, not for {ident!r}")
        if scope == SAMPLER:
            return keys.any_sampler(self.key) if ident is None else self.key(ident)
        if scope == SERVER:
            return self.key(ident)
        if ident is not None:
            raise ValueError(f"{self.name}: a global key takes no id, got {ident!r}")
        return self.key()

    def at(self, ident: str | None = None) -> "Bound":
        return Bound(self, self.key_for(ident))

    def doc_key(self) -> str:
        """The key as docs/protocol.md writes it: ``<sid>`` and ``<server id>`` for the ids."""
        if self.every:
            return self.key_for(None)
        if self.scope == SAMPLER:
            parts = keys.any_sampler(self.key).split("/")
            return "/".join([parts[0], "<sid>", *parts[2:]])
        return self.key("<server id>") if self.scope == SERVER else self.key()

    def message(self) -> str:
        name = lambda k: k.name if isinstance(k, Kind) else k  # noqa: E731
        return name(self.kind) if self.reply is None else f"{name(self.kind)} -> {name(self.reply)}"

    def options(self) -> str:
        opts = [str(v).rsplit(".", 1)[-1] for v in (self.congestion, self.priority) if v is not None]
        opts += [n for n in ("express", "complete", "history") if getattr(self, n)]
        opts += [f"only {self.when}"] if self.when else []
        opts += ["not granted by the secured profile"] if not self.granted else []
        return ", ".join(opts) or "–"


@dataclass(frozen=True)
class Bound:
    """A port with its key: what the helpers declare."""
    port: Port
    key: str


class Table:
    """The ports of one service or client role, by name."""

    def __init__(self, service: str, title: str, *ports: Port):
        self.service, self.title, self.ports = service, title, ports
        self._by_name = {p.name: p for p in ports}
        if len(self._by_name) != len(ports):
            raise ValueError(f"{service}: two ports share a name")

    def __getitem__(self, name: str) -> Port:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"{self.service} has no port {name!r} (shared/ports.py)") from None

    def __iter__(self):
        return iter(self.ports)

    def by(self, *directions: Dir) -> tuple[Port, ...]:
        return tuple(p for p in self.ports if p.direction in directions)


# --- the tables ------------------------------------------------------------------------------------
_HOT = dict(congestion=BLOCK, priority=REAL_TIME, express=True)   # one exchange per control tick

SIM = Table(
    "sim", "Simulator (`python -m services.sim`)",
    Port("state", keys.sim_state, PUBLISH, Kind.STATE, **_HOT),
    Port("stats", keys.sim_stats, PUBLISH, JSON),
    Port("samples", keys.sampler_samples, PUBLISH, Kind.SAMPLES, congestion=BLOCK, when="lockstep"),
    Port("torque", keys.pid_torque, SUBSCRIBE, Kind.TORQUE),
    Port("teleport", keys.sim_teleport, SUBSCRIBE, Kind.TELEPORT),
    Port("payload", keys.sim_payload, SUBSCRIBE, Kind.PAYLOAD),
    Port("wrench", keys.sim_wrench, SUBSCRIBE, Kind.WRENCH),
    Port("assign", keys.sampler_assign, SUBSCRIBE, Kind.ASSIGN, when="lockstep"),
    Port("static_torque", keys.sim_static_torque, QUERYABLE, Kind.STATIC_REQUEST, Kind.STATIC_REPLY),
    Port("robot", keys.sim_robot, QUERYABLE, EMPTY, JSON),
    Port("job", keys.sampler_job, QUERYABLE, JSON, JSON, when="lockstep"),
    Port("collector", keys.collector_alive, WATCH, ALIVE, when="lockstep"),
    Port("alive", keys.sim_alive, TOKEN, ALIVE),
    Port("sampler_alive", keys.sampler_alive, TOKEN, ALIVE, when="lockstep"),
)

PID = Table(
    "pid", "PID controller (`python -m services.pid`)",
    Port("torque", keys.pid_torque, PUBLISH, Kind.TORQUE, **_HOT),
    Port("stats", keys.pid_stats, PUBLISH, JSON),
    Port("state", keys.sim_state, SUBSCRIBE, Kind.STATE),
    Port("target", keys.pid_target, SUBSCRIBE, Kind.TARGET),
    Port("alive", keys.pid_alive, TOKEN, ALIVE),
)

COLLECTOR = Table(
    "collector", "Collector (`python -m services.collector`), per sampler that joins",
    Port("progress", keys.collector_progress, PUBLISH, JSON),
    # DROP: across hosts a put towards a dead link would hold the router's receive from the collector.
    Port("assign", keys.sampler_assign, PUBLISH, Kind.ASSIGN, congestion=DROP),
    Port("samples", keys.sampler_samples, SUBSCRIBE, Kind.SAMPLES),
    Port("samplers", keys.sampler_alive, WATCH, ALIVE, history=True, every=True),
    Port("robot", keys.sim_robot, QUERY, EMPTY, JSON),
    Port("job", keys.sampler_job, QUERY, JSON, JSON),
    Port("alive", keys.collector_alive, TOKEN, ALIVE),
)

OPERATOR = Table(
    "operator", "Clients and demos (`shared/stack_client.py`; the collector role's `operator` user)",
    Port("teleport", keys.sim_teleport, PUBLISH, Kind.TELEPORT, congestion=BLOCK),
    Port("payload", keys.sim_payload, PUBLISH, Kind.PAYLOAD, congestion=BLOCK),
    Port("wrench", keys.sim_wrench, PUBLISH, Kind.WRENCH, congestion=BLOCK),
    Port("target", keys.pid_target, PUBLISH, Kind.TARGET, congestion=BLOCK),
    Port("state", keys.sim_state, SUBSCRIBE, Kind.STATE),
    Port("static_torque", keys.sim_static_torque, QUERY, Kind.STATIC_REQUEST, Kind.STATIC_REPLY),
    Port("robot", keys.sim_robot, QUERY, EMPTY, JSON),
    Port("payload_estimate", keys.interaction_payload, QUERY, EMPTY, JSON),
    Port("identify", keys.interaction_identify, QUERY, JSON, JSON),
)

MODEL_SERVER = Table(
    "model_server", "Model server (`python -m services.model_server`)",
    Port("meta", keys.model_meta, PUBLISH, JSON),
    Port("stats", keys.model_stats, PUBLISH, JSON),
    Port("predict", keys.model_predict, QUERYABLE, Kind.PREDICT_REQUEST, Kind.PREDICT_REPLY, complete=True),
    Port("weights", keys.model_weights, QUERYABLE, EMPTY, NPZ, complete=True),
    Port("meta_query", keys.model_meta, QUERYABLE, EMPTY, JSON, complete=True),
    Port("identity", keys.model_identity, QUERYABLE, EMPTY, JSON, complete=True),
    Port("alive", keys.model_alive, TOKEN, ALIVE),
)

INTERACTION = Table(
    "interaction", "Interaction service (`python -m services.interaction`, with `shared/model_client.py`)",
    Port("target", keys.pid_target, PUBLISH, Kind.TARGET, **_HOT),
    Port("status", keys.interaction_status, PUBLISH, Kind.INTERACTION),
    Port("stats", keys.interaction_stats, PUBLISH, JSON),
    Port("payload", keys.interaction_payload, PUBLISH, JSON, when="payload mode estimated"),
    Port("payload_query", keys.interaction_payload, QUERYABLE, EMPTY, JSON, when="payload mode estimated"),
    Port("identify", keys.interaction_identify, QUERYABLE, JSON, JSON, when="payload mode estimated"),
    Port("guiding", keys.interaction_guiding, QUERYABLE, JSON, JSON),
    Port("state", keys.sim_state, SUBSCRIBE, Kind.STATE),
    Port("model_meta", keys.model_meta, SUBSCRIBE, JSON),
    Port("sim_alive", keys.sim_alive, WATCH, ALIVE, history=True),
    Port("model_alive", keys.model_alive, WATCH, ALIVE, history=True, every=True),
    Port("sim_robot", keys.sim_robot, QUERY, EMPTY, JSON),
    Port("predict", keys.model_predict, QUERY, Kind.PREDICT_REQUEST, Kind.PREDICT_REPLY),
    Port("weights", keys.model_weights, QUERY, EMPTY, NPZ),
    Port("meta", keys.model_meta, QUERY, EMPTY, JSON),
    Port("identity", keys.model_identity, QUERY, EMPTY, JSON),
    Port("alive", keys.interaction_alive, TOKEN, ALIVE),
)

VIRTUAL_HUMAN = Table(
    "virtual_human", "Virtual human (`python -m services.virtual_human`)",
    Port("wrench", keys.sim_wrench, PUBLISH, Kind.WRENCH, congestion=BLOCK),
    Port("state", keys.sim_state, SUBSCRIBE, Kind.STATE),
    Port("alive", keys.push_alive, TOKEN, ALIVE),
)

# The recorder's subscriptions, per recorded sampler: their names are the recorder core's ports.
RECORDER = Table(
    "recorder", "Recorder (`python -m services.recorder`), per recorded sampler",
    Port("stats", keys.recorder_stats, PUBLISH, JSON),
    Port("state", keys.sim_state, SUBSCRIBE, Kind.STATE),
    Port("torque", keys.pid_torque, SUBSCRIBE, Kind.TORQUE),
    Port("target", keys.pid_target, SUBSCRIBE, Kind.TARGET),
    Port("wrench", keys.sim_wrench, SUBSCRIBE, Kind.WRENCH),
    Port("payload", keys.sim_payload, SUBSCRIBE, Kind.PAYLOAD),
    Port("interaction", keys.interaction_status, SUBSCRIBE, Kind.INTERACTION),
    Port("sim_stats", keys.sim_stats, SUBSCRIBE, JSON),
    Port("pid_stats", keys.pid_stats, SUBSCRIBE, JSON),
    Port("interaction_stats", keys.interaction_stats, SUBSCRIBE, JSON),
    Port("payload_estimate", keys.interaction_payload, SUBSCRIBE, JSON),
    # The secured profile lets the recorder read, not query: there it records no robot description.
    Port("robot", keys.sim_robot, QUERY, EMPTY, JSON, granted=False),
    Port("liveliness", keys.alive_all, WATCH, ALIVE, history=True),
    Port("alive", keys.recorder_alive, TOKEN, ALIVE),
)

REPLAY = Table(
    "replay", "Replay (`python -m services.recorder.replay`), publishing as sampler `<sid>`",
    Port("state", keys.sim_state, PUBLISH, Kind.STATE, congestion=BLOCK),
    Port("torque", keys.pid_torque, PUBLISH, Kind.TORQUE, congestion=BLOCK),
    Port("alive", keys.replay_alive, TOKEN, ALIVE),
)

RTDE = Table(
    "rtde", "RTDE endpoint (`python -m services.rtde`): UR's RTDE and Dashboard server for one arm",
    Port("stats", keys.rtde_stats, PUBLISH, JSON),
    Port("command", keys.pid_target, PUBLISH, Kind.TARGET, **_HOT),
    Port("state", keys.sim_state, SUBSCRIBE, Kind.STATE),
    Port("target", keys.pid_target, SUBSCRIBE, Kind.TARGET),
    Port("torque", keys.pid_torque, SUBSCRIBE, Kind.TORQUE),
    Port("sim_robot", keys.sim_robot, QUERY, EMPTY, JSON),
    Port("guiding", keys.interaction_guiding, QUERY, JSON, JSON),
    Port("interaction_alive", keys.interaction_alive, WATCH, ALIVE, history=True),
    Port("alive", keys.rtde_alive, TOKEN, ALIVE),
)

ROUTER = Table(
    "router", "Hub (`python -m services.router`)",
    Port("alive", keys.router_alive, TOKEN, ALIVE),
)

TABLES = (SIM, PID, COLLECTOR, OPERATOR, MODEL_SERVER, INTERACTION, VIRTUAL_HUMAN, RECORDER, REPLAY, RTDE, ROUTER)


# --- declaring a port ------------------------------------------------------------------------------
def _expect(bound: Bound, *directions: Dir, concrete: bool = False) -> Port:
    port = bound.port
    if port.direction not in directions:
        raise ValueError(f"port {port.name} ({bound.key}) is a {port.direction.value}, not a "
                         f"{' / '.join(d.value for d in directions)}")
    if concrete and "*" in bound.key:
        raise ValueError(f"port {port.name}: {bound.key} is a wildcard; give the id to publish or announce as")
    return port


def _given(**opts) -> dict:
    return {k: v for k, v in opts.items() if v is not None}


def publisher(session: zenoh.Session, bound: Bound) -> zenoh.Publisher:
    """A publisher with the port's encoding, congestion control, priority and express."""
    p = _expect(bound, PUBLISH, concrete=True)
    return session.declare_publisher(bound.key, **_given(encoding=encoding_of(p.kind), congestion_control=p.congestion,
                                                         priority=p.priority, express=p.express))


def subscriber(session: zenoh.Session, bound: Bound, handler) -> zenoh.Subscriber:
    """A subscriber; handler: a callback or a Zenoh channel."""
    _expect(bound, SUBSCRIBE)
    return session.declare_subscriber(bound.key, handler)


def queryable(session: zenoh.Session, bound: Bound, handler) -> zenoh.Queryable:
    p = _expect(bound, QUERYABLE, concrete=True)
    return session.declare_queryable(bound.key, handler, **_given(complete=p.complete))


def reply(query: zenoh.Query, port: Port, payload, **kw) -> None:
    """Answer a query of a queryable port on the query's key, with the reply kind's encoding."""
    _expect(Bound(port, ""), QUERYABLE)
    query.reply(query.key_expr, payload, **_given(encoding=encoding_of(port.reply)), **kw)


def answer(query: zenoh.Query, port: Port, compute, rejections, what: str, errors=(ValueError,), **kw) -> bool:
    """Reply to a query of a queryable port with compute()'s payload (bytes, or a dict: JSON) or,
    where compute raises one of errors, refuse it: counted and logged in rejections under what, and
    an error reply saying why. The query is dropped either way; True when answered."""
    try:
        payload = compute()
        reply(query, port, json.dumps(payload).encode() if isinstance(payload, dict) else payload, **kw)
        return True
    except errors as e:
        rejections.reject(what, e)
        query.reply_err(str(e).encode())
        return False
    finally:
        query.drop()


def selector_of(bound: Bound, params: dict | None = None) -> str:
    """The port's key with ``?k=v&...`` of params (none: the key)."""
    return bound.key + ("?" + "&".join(f"{k}={v}" for k, v in params.items()) if params else "")


def query(session: zenoh.Session, bound: Bound, payload=None, params: dict | None = None, **kw):
    """session.get on the port's key (``?k=v&...`` from params), the payload with its kind's
    encoding; kw: Zenoh's get options (target, consolidation, timeout). Returns the replies."""
    p = _expect(bound, QUERY)
    selector = selector_of(bound, params)
    if payload is not None:
        kw.update(payload=payload, **_given(encoding=encoding_of(p.kind)))
    return session.get(selector, **kw)


def token(session: zenoh.Session, bound: Bound) -> zenoh.LivelinessToken:
    _expect(bound, TOKEN, concrete=True)
    return session.liveliness().declare_token(bound.key)


def watch(session: zenoh.Session, bound: Bound, handler) -> zenoh.Subscriber:
    """A liveliness subscriber (with history where the port says so)."""
    p = _expect(bound, WATCH)
    return session.liveliness().declare_subscriber(bound.key, handler, **_given(history=p.history))


# --- the docs --------------------------------------------------------------------------------------
DOC_BEGIN = "<!-- ports: generated from shared/ports.py by `python -m shared.ports --write docs/protocol.md` -->"
DOC_END = "<!-- ports: end -->"


def render_markdown(tables=TABLES) -> str:
    """The "Ports" section's tables: every port of every table, with direction, key, message, options."""
    out = []
    for t in tables:
        out += [f"#### {t.title}", "", "| port | direction | key | message | options |",
                "| --- | --- | --- | --- | --- |"]
        out += [f"| {p.name} | {p.direction.value} | `{p.doc_key()}` | {p.message()} | {p.options()} |" for p in t]
        out.append("")
    return "\n".join(out).rstrip("\n")


def doc_section(text: str) -> str:
    """What stands between the markers in a doc (ValueError without them)."""
    m = re.search(re.escape(DOC_BEGIN) + r"\n(.*?)\n" + re.escape(DOC_END), text, re.S)
    if m is None:
        raise ValueError("the doc has no generated ports section (its markers are missing)")
    return m.group(1)


def write_doc(path: Path) -> bool:
    """Rewrite the generated section of the doc at path; True when it changed."""
    text = Path(path).read_text()
    new = text.replace(DOC_BEGIN + "\n" + doc_section(text) + "\n", DOC_BEGIN + "\n" + render_markdown() + "\n", 1)
    if new != text:
        Path(path).write_text(new)
    return new != text


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="Print the ports tables as markdown, or rewrite a doc's section.")
    ap.add_argument("--write", type=Path, help="a doc with the ports markers (docs/protocol.md)")
    args = ap.parse_args(argv)
    if args.write is None:
        print(render_markdown())
    else:
        print(f"{args.write}: {'updated' if write_doc(args.write) else 'already current'}")


if __name__ == "__main__":
    main()
