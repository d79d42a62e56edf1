"""Where the interaction service's models come from: the model server, or this process.

A source hands the service a ``ModelSet`` (torque model, optional payload predictor) whenever it has
a new one (``poll``), says whether the service must hold for a reason of its own (``hold_reason``:
e.g. the model server is gone) and reports its counters (``stats``). The service checks every set
it gets (kind against the payload mode, robot description against the simulator's) before use.

* ``ServerSource``: artifacts fetched from the model server at start and when its metadata announces
  new weights for the configured artifact, on a side thread (the tick loop never waits for it), at
  most once per ``refetch_min_s``, and only when the announced sha256 differs from the one held.
  Holding while the server's liveliness token is gone.
* ``LocalSource``: a model made in this process (the nominal analytic model, or an artifact file);
  it never changes and never holds.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

from shared import models
from shared.model_client import MetaWatch, ModelServerError, fetch_model


class BackgroundTask:
    """Runs fn on a daemon thread, one run at a time: start() while a run is going does nothing."""

    def __init__(self, fn, name: str):
        self.fn, self.name = fn, name
        self.running = False

    def start(self) -> None:
        if self.running:
            return
        self.running = True

        def work():
            try:
                self.fn()
            finally:
                self.running = False
        threading.Thread(target=work, daemon=True, name=self.name).start()


@dataclass(frozen=True)
class ModelSet:
    torque: models.Model
    payload: models.Model | None
    label: str          # where it came from, for the log and the stats


class LocalSource:
    """A fixed model set made in this process."""

    def __init__(self, torque: models.Model, label: str, payload: models.Model | None = None):
        self._set = ModelSet(torque, payload, label)
        self._given = False

    @classmethod
    def nominal(cls, payload_kg: float, payload_cog_m) -> "LocalSource":
        return cls(models.NominalModel(payload_kg, payload_cog_m), f"nominal analytic model ({payload_kg:g} kg)")

    @classmethod
    def from_file(cls, path: str, payload_path: str = "") -> "LocalSource":
        payload = models.load_artifact(payload_path) if payload_path else None
        return cls(models.load_artifact(path), f"artifact file {path}", payload)

    def start(self, wait_s: float) -> None:
        pass

    def poll(self) -> ModelSet | None:
        if self._given:
            return None
        self._given = True
        return self._set

    def hold_reason(self) -> str | None:
        return None

    def stats(self) -> dict:
        return {"model_source": "local", "server_alive": None}

    def close(self) -> None:
        pass


class ServerSource:
    """Models fed by the model server (see the module docstring)."""

    def __init__(self, session, torque_name: str, payload_name: str, log: logging.Logger,
                 refetch_min_s: float = 1.0, retry_s: float = 1.0):
        self.session, self.torque_name, self.payload_name, self.log = session, torque_name, payload_name, log
        self.refetch_min_s, self.retry_s = refetch_min_s, retry_s
        self.watch = MetaWatch(session)
        self._lock = threading.Lock()
        self._ready: ModelSet | None = None
        self._held_sha = None          # sha256 of the torque model's weights we hold
        self._last_fetch = -1e9
        self._fetch_task = BackgroundTask(self._fetch, "model-fetch")
        self._was_alive = False
        self.counters = dict(fetches=0, fetch_errors=0)

    def start(self, wait_s: float) -> None:
        if self.watch.wait_alive(wait_s):
            self._fetch()

    def _fetch(self) -> None:
        """Fetch the configured artifacts (blocking); the result is handed out by poll()."""
        self._last_fetch = time.monotonic()
        self.counters["fetches"] += 1
        try:
            torque, meta = fetch_model(self.session, self.torque_name)
            payload = fetch_model(self.session, self.payload_name)[0] if self.payload_name else None
        except (ModelServerError, OSError) as e:
            self.counters["fetch_errors"] += 1
            self.log.warning("cannot fetch model %r from the model server: %s", self.torque_name, e)
            return
        with self._lock:
            self._ready = ModelSet(torque, payload, f"{self.torque_name} from the model server")
            self._held_sha = meta.get("weights_sha256")

    def poll(self) -> ModelSet | None:
        """A newly fetched set (once), starting a fetch when one is due."""
        alive = self.watch.alive
        if alive and not self._fetch_task.running:
            announced = self.watch.version_of(self.torque_name)
            since = time.monotonic() - self._last_fetch
            new_version = announced is not None and self._held_sha is not None and announced[1] != self._held_sha
            back = not self._was_alive
            nothing_yet = self._held_sha is None
            if (new_version and since >= self.refetch_min_s) or (back and since >= self.retry_s) or \
                    (nothing_yet and since >= self.retry_s):
                self._fetch_task.start()
        self._was_alive = alive
        with self._lock:
            ready, self._ready = self._ready, None
        return ready

    def hold_reason(self) -> str | None:
        return None if self.watch.alive else "model server gone"

    def stats(self) -> dict:
        return {"model_source": "server", "server_alive": self.watch.alive,
                "meta_rejected": self.watch.rejected, **self.counters}

    def close(self) -> None:
        self.watch.close()
