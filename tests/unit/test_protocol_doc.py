"""docs/protocol.md names every key of shared/keys.py, every message kind and the codec's header
(tests/unit/test_ports.py checks its key tables against the port tables)."""
import inspect
import re
from pathlib import Path

from shared import codec, keys

DOC = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()


def _documented_keys() -> set[str]:
    out = set()
    for name, fn in inspect.getmembers(keys, inspect.isfunction):
        if name.startswith(("bench_", "_")) or name in ("check_id", "any_sampler", "sampler_of", "alive_all",
                                                        "everything", "alive", "model_server_of"):
            continue
        params = inspect.signature(fn).parameters
        key = keys.any_sampler(fn).replace("*", "<sid>") if "sampler_id" in params else \
            fn("<server id>") if "server_id" in params else fn()
        out.add(key)
    return out


def test_every_key_is_documented():
    missing = sorted(k for k in _documented_keys() if f"`{k}" not in DOC)
    assert not missing, missing


def test_every_kind_and_the_header_are_documented():
    for kind in codec.Kind:
        assert re.search(rf"\| {kind.name} \| {int(kind)} \|", DOC), kind
    assert codec.HEADER.format in DOC and str(codec.HEADER_SIZE) in DOC
    for name, _width in (codec.FIELDS[k] for k in codec.Kind):
        for field in name:
            assert f"`{field}`" in DOC, field
