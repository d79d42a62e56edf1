"""Model server service: answers predictions, publishes model metadata and hands out the weights.

Ports (shared/ports.py, MODEL_SERVER; docs/protocol.md):
  queryable ahl/model/predict?model=NAME   PREDICT_REQUEST -> PREDICT_REPLY (error reply if malformed)
  queryable ahl/model/weights?model=NAME   -> .npz bytes, attachment: the artifact's JSON metadata
  queryable ahl/model/meta                 -> JSON of every artifact (name, kind, version, sha256, ...)
  queryable ahl/model/identity?nonce=HEX   -> {"server_id", "key_id", "proof"}: HMAC of the nonce and its id
                                              with its server key (server_key_file; error reply without one)
  publisher ahl/model/meta                 same JSON, on every change and once per meta_period_s
  publisher ahl/model/stats                JSON counters, once per stats_period_s
  liveliness ahl/model/alive/<server id>   (its Zenoh id: a client tells which server went)
The model directory is rescanned every scan_period_s: a new or changed artifact is picked up without
a restart (its version counter goes up, the metadata is republished at once). The metadata names
this server (``server_id``: its Zenoh id, the replier id of its weights replies).

Predict queries wait in a bounded queue (predict_queue): one that finds it full gets a "busy" error
reply at once (counted: predict_busy), so a flood costs no memory; they are answered one at a time
on the loop's thread within the bounds of core.answer_predict (batch size, joint limits, actuator
limits), every refusal an error reply, counted. A small query (at most inline_max_postures) that
finds nobody waiting is answered at once on the thread that received it: the hand-guiding loop's
one-posture query then costs no hand-over between threads; a larger one, or one behind others,
waits its turn.
"""
import collections
import json
import logging
import queue
import threading
import time

import numpy as np
import zenoh

from services.model_server.core import ModelServerConfig, ModelStore, RequestError, answer_predict
from shared import codec, ports
from shared.codec import CodecError, Kind
from shared.ports import MODEL_SERVER as PORTS
from shared.service import Periodic, Service, parse, serve
from shared.trust import identity_reply, load_keys

SERVICE = "model_server"


def _model_param(query: zenoh.Query) -> str:
    return query.parameters.get("model") or ""


class ModelServer(Service):
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: ModelServerConfig, log: logging.Logger):
        super().__init__(session, cfg, log, PORTS["alive"].at(str(session.info.zid())), PORTS["stats"].at(),
                         cfg.stats_period_s)
        self.store = ModelStore(cfg.model_dir, log)
        self.server_id = str(session.info.zid())
        self.counters.update(predict_queries=0, predicted_postures=0, weights_queries=0, meta_queries=0, reloads=0,
                             predict_busy=0, predict_inline=0, predict_refused=0, predict_outside_limits=0,
                             predict_torque_beyond_limits=0, predict_batch_too_large=0, identity_queries=0)
        self._latency_us = collections.deque(maxlen=4096)
        self.store.scan()
        log.info("models: %s", {n: (e.metadata.get("kind"), e.version, e.describe()["signed_key_id"])
                                for n, e in self.store.entries.items()})
        self.pub_meta = self.declare(ports.publisher(session, PORTS["meta"].at()))
        self.queries = queue.Queue(cfg.predict_queue)
        self._predicting = threading.Lock()     # one prediction at a time, inline or on the loop
        self._inline_bytes = codec.message_size(Kind.PREDICT_REQUEST, cfg.inline_max_postures) if cfg.inline_max_postures else -1
        self.declare(ports.queryable(session, PORTS["predict"].at(), self._submit))
        self.declare(ports.queryable(session, PORTS["weights"].at(), self._on_weights))
        self.declare(ports.queryable(session, PORTS["meta_query"].at(), self._on_meta))
        # its identity: a key file read once (a missing or unsafe one stops the server at start)
        self.server_keys = load_keys(cfg.server_key_file) if cfg.server_key_file else {}
        self.declare(ports.queryable(session, PORTS["identity"].at(), self._on_identity))

    # Weights and metadata queries are rare and cheap (file bytes): answered from Zenoh's thread.
    def _on_weights(self, query: zenoh.Query) -> None:
        self.counters["weights_queries"] += 1
        try:
            npz, meta = self.store.weights(_model_param(query), self.cfg.default_model)
            ports.reply(query, PORTS["weights"], npz, attachment=meta)
        except (RequestError, OSError) as e:
            self.rejections.reject("weights", e)
            query.reply_err(str(e).encode())
        finally:
            query.drop()

    def _on_identity(self, query: zenoh.Query) -> None:
        self.counters["identity_queries"] += 1
        ports.answer(query, PORTS["identity"], lambda: self._identity(query), self.rejections, "identity")

    def _identity(self, query: zenoh.Query) -> dict:
        if not self.server_keys:
            raise ValueError("this model server has no server key (server_key_file)")
        return identity_reply(self.server_keys, query.parameters.get("nonce") or "", self.server_id)

    def _on_meta(self, query: zenoh.Query) -> None:
        self.counters["meta_queries"] += 1
        ports.reply(query, PORTS["meta_query"], self.meta_json())
        query.drop()

    def meta_json(self) -> bytes:
        return json.dumps({**self.store.meta(), "server_id": self.server_id}).encode()

    def _submit(self, query: zenoh.Query) -> None:   # Zenoh's thread: small and first: answer; else enqueue or refuse
        payload = query.payload
        if payload is not None and len(payload) <= self._inline_bytes and self.queries.empty() \
                and self._predicting.acquire(blocking=False):
            try:
                self.counters["predict_inline"] += 1
                self._answer(query)
            finally:
                self._predicting.release()
            return
        try:
            self.queries.put_nowait(query)
        except queue.Full:
            self.counters["predict_busy"] += 1
            self.rejections.reject("predict", f"busy: {self.cfg.predict_queue} predict queries waiting")
            query.reply_err(b"busy: too many predict queries waiting")
            query.drop()

    def _answer(self, query: zenoh.Query) -> None:
        t0 = time.perf_counter()
        try:
            if query.payload is None:
                raise CodecError("predict query carries no payload")
            reply = answer_predict(self.store, query.payload.to_bytes(), _model_param(query), self.cfg.default_model,
                                   self.cfg.max_batch_postures)
            ports.reply(query, PORTS["predict"], reply)
            self.counters["predict_queries"] += 1
            self.counters["predicted_postures"] += (len(reply) - 24) // 48
        except (CodecError, RequestError) as e:
            self.counters[getattr(e, "reason", "predict_refused")] += 1
            self.rejections.reject("predict", e)
            query.reply_err(str(e).encode())
        finally:
            query.drop()
        self._latency_us.append((time.perf_counter() - t0) * 1e6)

    def publish_meta(self) -> None:
        self.pub_meta.put(self.meta_json())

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
        lat = np.array(list(self._latency_us)) if self._latency_us else None   # list(): one atomic copy
        return dict(**self.base_stats(), models=sorted(self.store.entries), generation=self.store.generation,
                    server_id=self.server_id, predict_waiting=self.queries.qsize(),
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
            with self._predicting:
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
