"""Handling benchmarks (docs/handling.md, "Benchmarks"):

  python -m benchmarks.bench_handling [--models models/default] [--queries 2000] [--pushes 5]

1. model-server query latency p50/p99 (one posture) against a raw Zenoh query round trip (an echo
   queryable in another process) in the same run, over the same hub;
2. in-process batched predictions per second (shared.elm model, 1 M postures), and the model
   server's answer to one posture timed in process (back to back, and with pauses);
3. push onset -> first target update at 500 Hz real time, on the robot profile the model was learned on
   with that profile's hand-guiding settings (deploy/config/handling*.toml): wall time from the WRENCH put to the first
   TARGET seen, and simulator time from the first STATE carrying the wrench to the STATE the target
   answers.
"""
import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from shared import codec, keys, models
from shared.codec import Kind
from shared.model_client import encode_request
from lab.harness import ServiceProcess, free_port, wait_port
from shared.stack_client import StackClient, wait_alive
from lab.harness import StatsWatch
from lab.handling.common import settings_file
from shared.workspace import uniform_postures
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config



def echo_main(hub: str) -> None:
    """A raw queryable that echoes the payload (the floor of a query round trip)."""
    import queue
    from shared.service import install_shutdown
    stop = install_shutdown()
    with zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[hub])) as s:
        qs = queue.SimpleQueue()
        s.declare_queryable(keys.bench_echo(), qs.put, complete=True)
        token = s.liveliness().declare_token(keys.bench_echo_alive())
        while not stop.is_set():
            try:
                q = qs.get(timeout=0.1)
            except queue.Empty:
                continue
            q.reply(q.key_expr, q.payload.to_bytes() if q.payload is not None else b"")
            q.drop()
        token.undeclare()


def _lat(session, selector, payload, n):
    out = []
    key, _, params = selector.partition("?")
    querier = session.declare_querier(key, timeout=5.0)
    kw = {"parameters": params} if params else {}
    for _ in range(20):
        list(querier.get(payload=payload, **kw))
    for _ in range(n):
        t0 = time.perf_counter()
        for r in querier.get(payload=payload, **kw):
            assert r.ok is not None, r.err.payload.to_bytes()
        out.append((time.perf_counter() - t0) * 1e6)
    querier.undeclare()
    a = np.asarray(out)
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)), "n": n}


def bench_answer_in_process(model_dir: Path, name: str, n: int = 2000) -> dict:
    """The model server's answer to a one-posture query (services.model_server.core.answer_predict),
    called in this process without Zenoh: back to back, and with 0.3 ms pauses between calls (as the
    server idles between queries). Its time per query, beside what the server reports over Zenoh."""
    import logging
    from services.model_server.core import ModelStore, answer_predict
    store = ModelStore(model_dir, logging.getLogger("bench"))
    store.scan()
    req = encode_request(uniform_postures(1, seed=2))
    for _ in range(200):
        answer_predict(store, req, name)
    out = {}
    for label, pause_s in (("back_to_back_p50_us", 0.0), ("paused_p50_us", 3e-4)):
        t = np.empty(n)
        for i in range(n):
            if pause_s:
                time.sleep(pause_s)
            t0 = time.perf_counter()
            answer_predict(store, req, name)
            t[i] = time.perf_counter() - t0
        out[label] = float(np.percentile(t, 50) * 1e6)
    return out


def bench_predictions_per_s(model, n=1_000_000):
    q = uniform_postures(n, seed=1)
    model.predict_torque(q[:10000])
    t0 = time.perf_counter()
    model.predict_torque(q)
    dt = time.perf_counter() - t0
    return {"postures": n, "seconds": dt, "postures_per_s": n / dt}


def main(argv=None) -> int:
    if argv is None and len(sys.argv) > 2 and sys.argv[1] == "echo":
        echo_main(sys.argv[2])
        return 0
    p = argparse.ArgumentParser(prog="bench_handling", description=__doc__.splitlines()[0])
    p.add_argument("--models", default="models/default", help="model directory (built by deploy/build_default_model.sh)")
    p.add_argument("--model", default="fixed_0kg")
    p.add_argument("--queries", type=int, default=2000)
    p.add_argument("--pushes", type=int, default=5)
    p.add_argument("--out", default="", help="write the results as JSON here")
    a = p.parse_args(argv)
    res = {}
    load0 = round(os.getloadavg()[0], 1)
    model_dir = Path(a.models)
    if not (model_dir / f"{a.model}.json").exists():
        from lab.fixtures import write_synthetic_artifacts
        model_dir = Path(tempfile.mkdtemp(prefix="ahl-bench-models-"))
        write_synthetic_artifacts(model_dir, param=False)
        res["models"] = "synthetic (models/default missing)"
    model = models.load_artifact(model_dir / a.model)
    # The stack runs the robot profile the model was learned on (the interaction service refuses others).
    profile = ((model.robot or {}).get("profile") or {}).get("name") or "ideal"
    res["profile"] = profile
    res["in_process"] = bench_predictions_per_s(model)
    res["answer_in_process"] = bench_answer_in_process(model_dir, a.model)
    print("in-process:", res["in_process"], res["answer_in_process"], flush=True)
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    logs = Path(tempfile.mkdtemp(prefix="ahl-bench-"))
    procs = [ServiceProcess("services.router", "--listen", hub, log_dir=logs)]
    wait_port(port)
    try:
        procs.append(ServiceProcess("benchmarks.bench_handling", "echo", hub, log_dir=logs, name="echo"))
        procs.append(ServiceProcess("services.model_server", "--connect", hub, "--model-dir", model_dir, log_dir=logs))
        with zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[hub])) as s:
            wait_alive(s, keys.model_alive())
            wait_alive(s, keys.bench_echo_alive())
            req = encode_request(uniform_postures(1, seed=2))
            # Interleave the two so both see the same machine load.
            raw, srv = [], []
            for _ in range(4):
                raw.append(_lat(s, keys.bench_echo(), req, a.queries // 4))
                srv.append(_lat(s, f"{keys.model_predict()}?model={a.model}", req, a.queries // 4))
            pick = lambda rs, k: float(np.median([r[k] for r in rs]))  # noqa: E731
            res["query_latency"] = {"raw_zenoh_p50_us": pick(raw, "p50_us"), "raw_zenoh_p99_us": pick(raw, "p99_us"),
                                    "model_server_p50_us": pick(srv, "p50_us"), "model_server_p99_us": pick(srv, "p99_us"),
                                    "queries": a.queries}
            # The server's own time per answered query (decode, checks, forward pass, encode, reply
            # call) on the thread that received it: how much of the difference is its Python work.
            server_stats = StatsWatch(s, keys.model_stats()).wait(lambda x: x.get("predict_queries", 0) >= a.queries)
            res["query_latency"].update(server_handle_p50_us=server_stats["handle_p50_us"],
                                        server_handle_p99_us=server_stats["handle_p99_us"])
            print("query latency:", res["query_latency"], flush=True)
            # Push onset -> first target update.
            sid = "bh"
            procs.append(ServiceProcess("services.sim", "--connect", hub, "--sampler-id", sid, "--clock-mode", "realtime",
                                        "--profile", profile, log_dir=logs))
            procs.append(ServiceProcess("services.pid", "--connect", hub, "--sampler-id", sid, "--profile", profile,
                                        log_dir=logs))
            # the profile's hand-guiding settings (deploy/config/handling*.toml: ur5 runs the friction-aware rule)
            procs.append(ServiceProcess("services.interaction", "--settings", settings_file(profile), "--connect", hub,
                                        "--sampler-id", sid, "--torque-model", a.model,
                                        "--trust-key-file", model_dir / "model.key", log_dir=logs, name="interaction"))
            for k in (keys.alive(sid, "sim"), keys.alive(sid, "pid"), keys.interaction_alive(sid)):
                wait_alive(s, k, 60)
            c = StackClient(s, sid)
            c.wait_state(timeout_s=20)
            c.teleport(np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2]]))
            stats = StatsWatch(s, keys.interaction_stats(sid))
            q0 = [1.0, -1.2, 1.9, -1.5, 0.3, 0.2]
            stats.wait(lambda x: not x["holding"] and x["target"] and np.allclose(x["target"][0], q0, atol=1e-3), 60)
            seen = {"state_wall": {}, "first_target": None}
            onset = {"t": None}

            def on_state(sample):
                m = codec.decode(sample.payload.to_bytes(), Kind.STATE)
                if onset["t"] is not None and m["status"][0, codec.STATUS_WRENCH_N] > 0 and "push_state" not in seen:
                    seen["push_state"] = (m.seq, m.sim_time_s, time.perf_counter())
                seen["state_wall"][m.seq] = m.sim_time_s

            def on_target(sample):
                if onset["t"] is not None and seen["first_target"] is None:
                    m = codec.decode(sample.payload.to_bytes(), Kind.TARGET)
                    seen["first_target"] = (m.seq, m.sim_time_s, time.perf_counter())

            subs = [s.declare_subscriber(keys.sim_state(sid), on_state), s.declare_subscriber(keys.pid_target(sid), on_target)]
            rows = []
            for i in range(a.pushes):
                seen.update(first_target=None)
                seen.pop("push_state", None)
                onset["t"] = time.perf_counter()
                d = np.array([1.0, 0, 0]) if i % 2 == 0 else np.array([-1.0, 0, 0])
                c.wrench(np.r_[30.0 * d, 0, 0, 0][None])
                deadline = time.monotonic() + 3
                while seen["first_target"] is None and time.monotonic() < deadline:
                    time.sleep(0.001)
                c.wrench(np.zeros((1, 6)))
                ft, ps = seen["first_target"], seen.get("push_state")
                if ft is not None and ps is not None:
                    rows.append({"wall_ms": (ft[2] - onset["t"]) * 1e3, "sim_ms": (ft[1] - ps[1]) * 1e3,
                                 "state_to_target_wall_ms": None})
                onset["t"] = None
                time.sleep(1.5)
            for sub in subs:
                sub.undeclare()
            if rows:
                res["push_to_first_update"] = {"pushes": len(rows), "force_n": 30.0,
                                               "wall_ms_median": float(np.median([r["wall_ms"] for r in rows])),
                                               "wall_ms_max": float(np.max([r["wall_ms"] for r in rows])),
                                               "sim_ms_median": float(np.median([r["sim_ms"] for r in rows])),
                                               "sim_ms_max": float(np.max([r["sim_ms"] for r in rows]))}
            res["interaction_stats"] = {k: v for k, v in stats.wait(lambda x: True).items()
                                        if k in ("tick_p50_us", "tick_p99_us", "states", "ticks")}
            print("push:", res.get("push_to_first_update"), res["interaction_stats"], flush=True)
            c.close()
    finally:
        for pr in reversed(procs):
            pr.stop()
    res["load_avg"] = [load0, round(os.getloadavg()[0], 1)]
    print(json.dumps(res, indent=2))
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
