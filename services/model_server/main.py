"""Model server service: answers predictions, publishes model metadata and hands out the weights.

Ports (docs/protocol.md, "Adaptive handling"):
  queryable ahl/model/predict?model=NAME   PREDICT_REQUEST -> PREDICT_REPLY (error reply if malformed)
  queryable ahl/model/weights?model=NAME   -> .npz bytes, attachment: the artifact's JSON metadata
  queryable ahl/model/meta                 -> JSON of every artifact (name, kind, version, sha256, ...)
  publisher ahl/model/meta                 same JSON, on every change and once per meta_period_s
  publisher ahl/model/stats                JSON counters, once per stats_period_s
  liveliness ahl/model/alive
The model directory is rescanned every scan_period_s: a new or changed artifact is picked up without
a restart (its version counter goes up, the metadata is republished at once).
"""
import json
import logging
import queue
import threading
import time

import numpy as np
import zenoh

from services.model_server.core import ModelServerConfig, ModelStore, RequestError, answer_predict
from shared import keys
from shared.codec import CodecError
from shared.service import Periodic, Service, parse, serve

SERVICE = "model_server"


def _model_param(query: zenoh.Query) -> str:
    return query.parameters.get("model") or ""


class ModelServer(Service):
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: ModelServerConfig, log: logging.Logger):
        super().__init__(session, cfg, log, keys.model_alive(), keys.model_stats(), cfg.stats_period_s)
        self.store = ModelStore(cfg.model_dir, log)
        self.counters.update(predict_queries=0, predicted_postures=0, weights_queries=0, meta_queries=0, reloads=0)
        self._latency_us = []
        self.store.scan()
        log.info("models: %s", {n: (e.metadata.get("kind"), e.version) for n, e in self.store.entries.items()})
        self.pub_meta = self.declare(session.declare_publisher(keys.model_meta()))
        self.queries = queue.SimpleQueue()
        self.declare(session.declare_queryable(keys.model_predict(), self.queries.put, complete=True))
        self.declare(session.declare_queryable(keys.model_weights(), self._on_weights, complete=True))
        self.declare(session.declare_queryable(keys.model_meta(), self._on_meta, complete=True))

    # Weights and metadata queries are rare and cheap (file bytes): answered from Zenoh's thread.
    def _on_weights(self, query: zenoh.Query) -> None:
        self.counters["weights_queries"] += 1
        try:
            npz, meta = self.store.weights(_model_param(query), self.cfg.default_model)
            query.reply(query.key_expr, npz, attachment=meta)
        except (RequestError, OSError) as e:
            self.rejections.reject("weights", e)
            query.reply_err(str(e).encode())
        finally:
            query.drop()

    def _on_meta(self, query: zenoh.Query) -> None:
        self.counters["meta_queries"] += 1
        query.reply(query.key_expr, json.dumps(self.store.meta()).encode())
        query.drop()

    def _answer(self, query: zenoh.Query) -> None:
        t0 = time.perf_counter()
        try:
            if query.payload is None:
                raise CodecError("predict query carries no payload")
            reply = answer_predict(self.store, query.payload.to_bytes(), _model_param(query), self.cfg.default_model)
            query.reply(query.key_expr, reply)
            self.counters["predict_queries"] += 1
            self.counters["predicted_postures"] += (len(reply) - 24) // 48
        except (CodecError, RequestError) as e:
            self.rejections.reject("predict", e)
            query.reply_err(str(e).encode())
        finally:
            query.drop()
        if len(self._latency_us) < 65536:
            self._latency_us.append((time.perf_counter() - t0) * 1e6)

    def publish_meta(self) -> None:
        self.pub_meta.put(json.dumps(self.store.meta()).encode())

    def _housekeeping(self, stop) -> None:
        scan, meta = Periodic(self.cfg.scan_period_s), Periodic(self.cfg.meta_period_s)
        self.publish_meta()
        while not stop.wait(0.05):
            if scan.due():
                changed = self.store.scan()
                if changed:
                    self.counters["reloads"] += len(changed)
                    self.log.info("loaded %s", {n: self.store.entries[n].version for n in changed})
                    self.publish_meta()
            if meta.due():
                self.publish_meta()
            self.publish_stats_if_due()

    def stats(self) -> dict:
        lat = np.asarray(self._latency_us[-4096:]) if self._latency_us else None
        return dict(**self.base_stats(), models=sorted(self.store.entries), generation=self.store.generation,
                    handle_p50_us=None if lat is None else float(np.percentile(lat, 50)),
                    handle_p99_us=None if lat is None else float(np.percentile(lat, 99)))

    def run(self, stop) -> None:
        house = threading.Thread(target=self._housekeeping, args=(stop,), daemon=True, name="model-house")
        house.start()
        while not stop.is_set():
            try:
                query = self.queries.get(timeout=0.1)
            except queue.Empty:
                continue
            self._answer(query)
        house.join(1.0)


def run(conf: zenoh.Config, cfg: ModelServerConfig, stop, log: logging.Logger) -> dict:
    return serve(conf, cfg, log, "model server", lambda session: ModelServer(session, cfg, log), stop)


def main(argv=None) -> None:
    _, cfg, conf, log, stop = parse("ahl-model-server", __doc__.splitlines()[0], ModelServerConfig, argv,
                                    logger=lambda a: "model_server")
    run(conf, cfg, stop, log)


if __name__ == "__main__":
    main()
