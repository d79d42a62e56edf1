"""Identify the payload of a running stack's arms with its interaction service's payload wizard.

The interaction service (payload mode estimated) runs two-sided rests at a few postures
(docs/handling.md, "Payload identification"); this prints the result from its payload key.

    python -m lab.identify --connect tcp/127.0.0.1:7447 --sampler-id s0 [--postures 4] [--arms 0,1]

Prints one JSON object: the identification ({"arms", "taken", "aborted", "postures",
"unsettled_rests"}) and, per arm identified, the payload now in use (in_use_mass_kg, in_use_cog_m),
the estimate's std and whether it is confident. Exit status 0 when every arm asked for was taken.
"""
from __future__ import annotations

import argparse
import json
import threading
import time
from dataclasses import dataclass, field

import zenoh

from lab import add_other_config_args, config_or_exit
from shared import keys
from shared.config import require
from shared.stack_client import StackClient
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args


@dataclass(frozen=True)
class IdentifyConfig:
    sampler_id: str = field(default="s0", metadata={"help": "sampler stack whose interaction service identifies"})
    arms: tuple[int, ...] = field(default=(), metadata={"help": "arms to identify (default: every arm)"})
    postures: int = field(default=4, metadata={"help": "postures of two-sided rests (the arm's own first)"})
    timeout_s: float = field(default=300.0, metadata={"help": "wall time to wait for the result"})

    def __post_init__(self):
        keys.check_id(self.sampler_id)
        require(1 <= self.postures <= 7, "postures must be 1..7")
        require(self.timeout_s > 0, "timeout_s must be > 0")


class _Newest:
    """The newest JSON on the payload key."""

    def __init__(self, session: zenoh.Session, sid: str):
        self.msg, self._lock = None, threading.Lock()
        self._sub = session.declare_subscriber(keys.interaction_payload(sid), self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.msg = json.loads(sample.payload.to_bytes())

    def get(self):
        with self._lock:
            return self.msg


def identify(session: zenoh.Session, cfg: IdentifyConfig) -> dict:
    newest = _Newest(session, cfg.sampler_id)
    request = {"postures": cfg.postures, **({"arms": list(cfg.arms)} if cfg.arms else {})}
    started = StackClient(session, cfg.sampler_id).identify(request)
    deadline, running = time.monotonic() + cfg.timeout_s, False
    while time.monotonic() < deadline:
        msg = newest.get()
        # the service publishes its start at once: a result seen before it is an earlier one's
        running |= msg is not None and bool(msg.get("identifying"))
        if running and not msg.get("identifying") and msg.get("identification") is not None:
            arms = [a for a in msg["arms"] if a["arm"] in started["arms"]]
            return {"identification": msg["identification"],
                    "arms": [{k: a[k] for k in ("arm", "in_use_mass_kg", "in_use_cog_m", "mass_std_kg", "cog_std_m",
                                                  "confident", "in_use", "identified")} for a in arms]}
        time.sleep(0.1)
    raise TimeoutError(f"no identification result within {cfg.timeout_s} s")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.identify", description=__doc__.splitlines()[0])
    add_zenoh_args(p)
    add_other_config_args(p, IdentifyConfig)
    args = p.parse_args(argv)
    cfg = config_or_exit(p, IdentifyConfig, args)
    with zenoh.open(zenoh_config_from_args(args)) as session:
        out = identify(session, cfg)
    print(json.dumps(out, indent=1))
    r = out["identification"]
    return 0 if not r["aborted"] and sorted(r["taken"]) == sorted(r["arms"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
