"""Code, access rules and docs agree with the port tables of shared/ports.py.

* the secured profile grants each role exactly what its tables need (and a few properties hold
  that no derivation could give by accident);
* docs/protocol.md's generated ports section is current, and its hand-written key tables name the
  keys, and only the keys, that the tables have, with their message kinds;
* every Zenoh declaration of a service goes through shared/ports.py, and the ports a main names
  exist in its table and are all used.
"""
import ast
import importlib.util
import json
import re
from pathlib import Path

import pytest
import zenoh

from services.recorder import core as recorder_core
from shared import keys, ports
from shared.codec import Kind

ROOT = Path(__file__).resolve().parents[2]
DOC = (ROOT / "docs" / "protocol.md").read_text()

# The helpers, and the operator's client library (the OPERATOR table describes its ports).
DECLARE_OK = ("shared/ports.py", "shared/stack_client.py")
WIRED = {"pid": "PID", "collector": "COLLECTOR", "model_server": "MODEL_SERVER", "virtual_human": "VIRTUAL_HUMAN",
         "router": "ROUTER", "recorder/main.py": "RECORDER", "recorder/replay.py": "REPLAY", "sim": "SIM",
         "interaction": "INTERACTION", "rtde": "RTDE"}
# Where a service's ports are declared besides services/<name>: its client library.
ALSO = {"interaction": ("shared/model_client.py",)}


def _profile():
    spec = importlib.util.spec_from_file_location("ahl_secure_profile", ROOT / "deploy/zenoh/secure/profile.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# --- the secured profile -------------------------------------------------------------------------
# What each direction of a port needs of the router, written out again here (not imported): the
# profile must grant exactly this for each role's ports.
NEEDS = {ports.PUBLISH: {("ingress", "put")},
         ports.SUBSCRIBE: {("ingress", "declare_subscriber"), ("egress", "put")},
         ports.TOKEN: {("ingress", "liveliness_token")},
         ports.WATCH: {("ingress", "declare_liveliness_subscriber"), ("egress", "liveliness_token")},
         ports.QUERY: {("ingress", "query"), ("egress", "reply"), ("egress", "declare_queryable")},
         ports.QUERYABLE: {("ingress", "declare_queryable"), ("ingress", "reply"), ("egress", "query")}}
EVERYTHING = keys.everything()


def _granted(ac) -> dict[str, set]:
    """role -> {(flow, message, key)} of an access-control config."""
    rules = {r["id"]: r for r in ac["rules"]}
    assert len(rules) == len(ac["rules"]), "two rules share an id"
    assert ac["default_permission"] == "deny" and all(r["permission"] == "allow" for r in rules.values())
    out = {}
    for pol in ac["policies"]:
        (subject,) = pol["subjects"]
        out[subject.removeprefix("who-")] = {(f, m, k) for rid in pol["rules"] for f in rules[rid]["flows"]
                                            for m in rules[rid]["messages"] for k in rules[rid]["key_exprs"]}
    return out


def _expected(tables, sid, reads_everything) -> set:
    granted = [p for t in tables for p in t if p.granted]
    need = set()
    for p in granted:
        key = p.key_for(None if p.every or p.scope != ports.SAMPLER else sid)
        extra = {("ingress", "liveliness_query")} if p.history else set()
        need |= {(f, m, key) for f, m in NEEDS[p.direction] | extra}
    if any(p.direction == ports.PUBLISH for p in granted):
        need.add(("egress", "declare_subscriber", EVERYTHING))
    if reads_everything:
        received = {"put", "liveliness_token"} | ({"reply"} if any(p.direction == ports.QUERY for p in granted) else set())
        need |= {("ingress", m, EVERYTHING) for m in ("declare_subscriber", "declare_liveliness_subscriber",
                                                       "liveliness_query")}
        need |= {("egress", m, EVERYTHING) for m in received}
        need = {(f, m, k) for f, m, k in need if k == EVERYTHING or (f, m, EVERYTHING) not in need}
    return need


def test_the_profile_grants_each_role_what_its_tables_need():
    prof = _profile()
    got = _granted(prof.access_control(["s0", "s1"]))
    want = {role: _expected(t, None, e) for role, (t, e) in prof.ROLES.items()}
    want |= {f"{role}-{sid}": _expected(t, sid, e) for sid in ("s0", "s1") for role, (t, e) in prof.ROLES_PER_SAMPLER.items()}
    assert got.keys() == want.keys()
    for role in want:
        assert got[role] == want[role], (role, sorted(got[role] ^ want[role]))


def test_the_profile_keeps_roles_apart():
    got = _granted(_profile().access_control(["s0", "s1"]))
    who = lambda f, m, k: {r for r, g in got.items() if (f, m, k) in g}  # noqa: E731
    assert who("ingress", "put", keys.sim_state("s0")) == {"sampler-s0", "replay-s0"}
    assert who("ingress", "put", keys.pid_target("s0")) == {"interaction-s0", "rtde-s0"}   # and the collector's ahl/*/...
    assert who("ingress", "put", keys.any_sampler(keys.pid_target)) == {"collector"}
    for key in (keys.model_predict(), keys.model_weights(), keys.model_identity()):
        assert who("ingress", "declare_queryable", key) == {"model-server"}
    assert who("ingress", "declare_queryable", keys.sim_static_torque("s0")) == {"sampler-s0"}
    assert not {m for f, m, _ in got["observer"] if f == "ingress"} - {"declare_subscriber",
                                                                        "declare_liveliness_subscriber", "liveliness_query"}
    for role, g in got.items():   # receiving a key never allows publishing it
        assert ("ingress", "put", EVERYTHING) not in g, role


def test_every_role_has_its_users_and_the_router_takes_the_profile(tmp_path):
    prof = _profile()
    acl = prof.access_control(["s0", "s1"])
    assert all(subject["usernames"] for subject in acl["subjects"]), [s["id"] for s in acl["subjects"] if not s["usernames"]]
    assert all(policy["rules"] for policy in acl["policies"])
    # Zenoh refuses a router config with an empty list anywhere in its access control
    zenoh.Config.from_json5(json.dumps(prof.router_config(tmp_path, tmp_path / "passwords.txt", ["s0", "s1"])))


def test_every_table_belongs_to_a_role():
    prof = _profile()
    used = {t.service for tables, _ in [*prof.ROLES.values(), *prof.ROLES_PER_SAMPLER.values()] for t in tables}
    # The hub's own session is inside the router: its access control does not apply to it.
    assert {t.service for t in ports.TABLES} - used == {"router"}


# --- the docs --------------------------------------------------------------------------------------
def test_the_generated_ports_section_is_current():
    assert ports.doc_section(DOC) == ports.render_markdown(), \
        "docs/protocol.md is out of date: run python -m shared.ports --write docs/protocol.md"


def _key_rows() -> dict[str, str]:
    """Hand-written rows of the Keys tables: key -> the row's message cell (the token table: '')."""
    section = DOC.split("\n## Keys", 1)[1].split(ports.DOC_BEGIN, 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not line.startswith("| `") or len(cells) < 2:
            continue
        for key in re.findall(r"`([^`]+)`", cells[0]):
            rows[key.split("?", 1)[0]] = cells[1] if len(cells) == 5 else ""
    return rows


def _all_ports():
    return [(t, p) for t in ports.TABLES for p in t]


def test_the_key_tables_name_the_ports_keys_and_only_those():
    rows = _key_rows()
    port_keys = {p.doc_key() for _, p in _all_ports()}
    assert not set(rows) - port_keys, f"doc rows naming no port: {sorted(set(rows) - port_keys)}"
    missing = {p.doc_key() for _, p in _all_ports() if "*" not in p.doc_key()} - set(rows)
    assert not missing, f"ports missing from the key tables: {sorted(missing)}"


def test_the_key_tables_give_each_ports_message():
    rows = _key_rows()
    for t, p in _all_ports():
        cell = rows.get(p.doc_key())
        if not cell:      # a token, or a wildcard key (in the generated section only)
            continue
        for kind in (p.kind, p.reply):
            word = kind.name if isinstance(kind, Kind) else {ports.JSON: "JSON", ports.NPZ: ".npz"}.get(kind)
            assert word is None or word in cell, (t.service, p.name, word, cell)


def test_every_documented_key_has_a_port():
    from tests.unit.test_protocol_doc import _documented_keys
    assert _documented_keys() <= {p.doc_key() for _, p in _all_ports()}


# --- the code --------------------------------------------------------------------------------------
DECLARES = {"declare_publisher", "declare_subscriber", "declare_queryable", "declare_token", "declare_querier"}


def _sources():
    for path in sorted([*(ROOT / "services").rglob("*.py"), *(ROOT / "shared").glob("*.py")]):
        yield path.relative_to(ROOT).as_posix(), ast.parse(path.read_text())


def _direct_zenoh_calls(tree) -> list[str]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            owner = ast.unparse(node.func.value)
            if node.func.attr in DECLARES or (node.func.attr in ("get", "put") and owner.endswith("session")):
                found.append(f"line {node.lineno}: {ast.unparse(node.func)}")
    return found


def test_every_declaration_goes_through_the_ports_helpers():
    bad = {}
    for rel, tree in _sources():
        if rel in DECLARE_OK:
            continue
        if calls := _direct_zenoh_calls(tree):
            bad[rel] = calls
    assert not bad, f"declare these through shared/ports.py: {bad}"


def test_wired_services_give_the_base_ports_not_key_strings():
    bad = []
    for rel, tree in _sources():
        if not rel.startswith("services/"):
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                    node.func.attr in ("inbox", "receive", "__init__") and "keys." in ast.unparse(node):
                bad.append(f"{rel}:{node.lineno}")
    assert not bad, bad


def _table_uses(tree) -> dict[str, set]:
    """Table name -> port names a module names (TABLE["name"], and every port of TABLE.by(DIR))."""
    alias = {a.asname or a.name: a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
             and n.module == "shared.ports" for a in n.names}
    tables = {t: getattr(ports, t) for t in set(alias.values()) if isinstance(getattr(ports, t), ports.Table)}
    used = {t: set() for t in tables}
    for node in ast.walk(tree):
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and alias.get(node.value.id) in tables:
            used[alias[node.value.id]].add(node.slice.value if isinstance(node.slice, ast.Constant)
                                           else f"<not a literal: {ast.unparse(node.slice)}>")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "by" and \
                isinstance(node.func.value, ast.Name) and alias.get(node.func.value.id) in tables:
            dirs = {getattr(ports, a.id) for a in node.args}
            used[alias[node.func.value.id]] |= {p.name for p in tables[alias[node.func.value.id]].by(*dirs)}
    return used


@pytest.mark.parametrize("where, table", sorted(WIRED.items()))
def test_a_wired_main_names_ports_of_its_table_and_uses_them_all(where, table):
    used = set()
    for rel, tree in _sources():
        if rel.startswith(f"services/{where}") or rel in ALSO.get(where, ()):
            used |= _table_uses(tree).get(table, set())
    names = {p.name for p in getattr(ports, table)}
    assert used <= names, f"no such port in {table}: {used - names}"
    assert used == names, f"{table} ports that services/{where} never declares: {names - used}"


def test_the_recorder_core_handles_what_the_recorder_subscribes_to():
    subscribed = {p.name: p for p in ports.RECORDER.by(ports.SUBSCRIBE)}
    signals = {s.port: s for s in recorder_core.SIGNALS}
    stats = {name: fn for name, fn, _service in recorder_core.STATS}
    assert set(subscribed) == set(signals) | set(stats) | {recorder_core.PAYLOAD_ESTIMATE_PORT}
    for name, sig in signals.items():
        assert (subscribed[name].key, subscribed[name].kind) == (sig.key_fn, sig.kind), name
    for name, fn in stats.items():
        assert (subscribed[name].key, subscribed[name].kind) == (fn, ports.JSON), name
    assert ports.RECORDER[recorder_core.ROBOT_PORT].direction == ports.QUERY


# --- the tables themselves -------------------------------------------------------------------------
def test_ports_bind_to_their_keys_and_refuse_misuse():
    assert ports.PID["torque"].at("s0").key == keys.pid_torque("s0")
    assert ports.COLLECTOR["samplers"].at().key == keys.alive_all("sampler")
    assert ports.MODEL_SERVER["alive"].at("zid1").key == keys.model_alive("zid1")
    assert ports.INTERACTION["model_alive"].at().key == keys.model_alive()
    assert ports.RECORDER["liveliness"].at().key == keys.alive_all("*")
    with pytest.raises(ValueError):
        ports.publisher(None, ports.COLLECTOR["assign"].at())          # a wildcard
    with pytest.raises(ValueError):
        ports.publisher(None, ports.PID["state"].at("s0"))             # a subscription
    with pytest.raises(ValueError):
        ports.ROUTER["alive"].at("s0")                                 # a global key
    with pytest.raises(KeyError, match="no port"):
        ports.PID["nope"]


def test_encodings_follow_the_message_kind():
    assert str(ports.encoding_of(Kind.STATE)) == "application/octet-stream;ahl-codec/2"
    assert str(ports.encoding_of(ports.JSON)) == "application/json"
    assert ports.encoding_of(ports.EMPTY) is None and ports.encoding_of(ports.ALIVE) is None
