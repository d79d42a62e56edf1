"""The simulator's static-torque queries (queryable SIM["static_torque"] of shared/ports.py, declared by the service):
STATIC_REQUEST (postures, payload rows) -> STATIC_REPLY (the exact static torque of each, attachment
included), answered on a worker thread of its own."""
import queue
import threading
import time

import numpy as np
import zenoh

from services.sim.core import SimConfig
from shared import codec, ports
from shared.ports import SIM
from shared.codec import CodecError, Kind
from shared.limits import payload_problem, rows_in_joint_limits

STATIC_CHUNK = 32      # postures of a static-torque query computed between two yields of the GIL


class StaticWorker:
    """Static-torque queries, answered on a thread of their own with a model of their own, so an
    expensive query never delays a tick. At most cfg.static_query_queue wait (more get an error
    reply at once); at most cfg.static_query_max_postures postures per query."""

    def __init__(self, static, cfg: SimConfig, rejections, counters, log):
        self.static, self.cfg, self.rejections, self.counters, self.log = static, cfg, rejections, counters, log
        self.queue = queue.Queue(cfg.static_query_queue)
        threading.Thread(target=self._work, daemon=True, name="static-torque").start()

    def submit(self, query: zenoh.Query) -> None:   # Zenoh's thread: enqueue or refuse, no work
        try:
            self.queue.put_nowait(query)
        except queue.Full:
            self.rejections.reject("static_torque", "too many static-torque queries waiting")
            query.reply_err(b"busy: too many static-torque queries waiting")
            query.drop()

    def _static_yielding(self, q, payload) -> np.ndarray:
        """The static torques in chunks, giving the interpreter lock away between them: a 1024-posture
        query holds it for ~10 ms otherwise, and the real-time tick waits on it (a brake under a
        flood of such queries)."""
        out = np.empty_like(q)
        for i in range(0, len(q), STATIC_CHUNK):
            out[i:i + STATIC_CHUNK] = self.static(q[i:i + STATIC_CHUNK], payload[i:i + STATIC_CHUNK])
            time.sleep(0)
        return out

    def _work(self) -> None:
        while True:
            query = self.queue.get()
            try:
                if query.payload is None:
                    raise CodecError("static_torque query carries no payload")
                msg = codec.decode(query.payload.to_bytes(), Kind.STATIC_REQUEST)
                if msg.arms > self.cfg.static_query_max_postures:
                    raise CodecError(f"{msg.arms} postures: at most {self.cfg.static_query_max_postures} per query")
                if not rows_in_joint_limits(msg["q"]).all():
                    raise CodecError("posture outside the joint limits")
                if (problem := payload_problem(msg["payload"])) is not None:
                    raise CodecError(problem)
                tau = self._static_yielding(msg["q"], msg["payload"])
                ports.reply(query, SIM["static_torque"], codec.encode(Kind.STATIC_REPLY, msg.seq, msg.sim_time_s, tau))
                self.counters["static_queries"] += 1
            except CodecError as e:
                self.rejections.reject("static_torque", e)
                query.reply_err(str(e).encode())
            except Exception as e:  # noqa: BLE001 - a closing session: the worker ends with the process
                self.log.debug("static-torque reply failed: %s", e)
            finally:
                query.drop()
