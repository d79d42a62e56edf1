"""Where the interaction service's models come from: the model server, or this process.

A source hands the service a ``ModelSet`` (torque model, optional payload predictor) whenever it has
a new one (``poll``), says whether the service must hold for a reason of its own (``hold_reason``:
e.g. the model server is gone) and reports its counters (``stats``). The service checks every set
it gets (kind against the payload mode, robot description against the simulator's) before use.

* ``ServerSource``: artifacts fetched from the model server at start and when its metadata announces
  new weights for the configured artifact, on a side thread (the tick loop never waits for it), at
  most once per ``refetch_min_s``, and only when the announced sha256 differs from the one held.
  Holding while the server in use is gone (its liveliness token, which names it, went) until a
  server hands out a verified model again; another token alone lifts nothing.
* ``LocalSource``: a model made in this process (the nominal analytic model, or an artifact file);
  it never changes and never holds.

Trust (shared.trust): given a ``verifier``, a source hands out only artifacts it vouches for (signed
with a trusted key for the name asked for, or pinned by digest). ``ServerSource`` asks every
weights queryable and takes the first verified reply whose signed release is not below the one in
use (a rollback); the Zenoh id of the session that sent it becomes the one model server in use,
and replies (and metadata) from any other session are refused until that server's liveliness token
goes; then the next server to hand out a verified model is taken (a rogue that copied genuine
artifacts is only ever trusted for those). With a server key (``trust.server_key_file``) a server is
taken only once it proves it holds that key (``_proven_server``: HMAC of a fresh nonce and its own
id), so a rogue is never used at all. Refused artifacts are counted (``models_untrusted``,
``renames``, ``rollbacks``, ``foreign_replies``), logged with a rate limit and never loaded; a newer version
that fails leaves the verified model in use. Without a verifier (``verifier=None``) nothing is
authenticated: the service warns once at start.
"""
from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass

import zenoh

from shared import models, ports
from shared.model_client import MetaWatch, ModelServerError, NoAcceptableReply, fetch_model, fetch_verified, replier_of
from shared.ports import INTERACTION
from shared.service import Rejections
from shared.trust import UntrustedModel, new_nonce, release_of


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

    def __init__(self, torque: models.Model, label: str, payload: models.Model | None = None, trust: str | None = None):
        self._set = ModelSet(torque, payload, label)
        self._given = False
        self.trust = trust

    @classmethod
    def nominal(cls, payload_kg: float, payload_cog_m) -> "LocalSource":
        # Made here from the published UR5 parameters: no artifact, nothing to authenticate.
        return cls(models.NominalModel(payload_kg, payload_cog_m), f"nominal analytic model ({payload_kg:g} kg)",
                   trust="built in")

    @classmethod
    def from_file(cls, path: str, payload_path: str = "", verifier=None) -> "LocalSource":
        """Artifact files; with a verifier, one it does not vouch for raises shared.trust.UntrustedModel
        (the service does not start)."""
        trust = [verified_file(p, verifier) for p in (path, payload_path) if p]
        payload = models.load_artifact(payload_path) if payload_path else None
        return cls(models.load_artifact(path), f"artifact file {path}", payload, "; ".join(trust) if verifier else None)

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
        return {"model_source": "local", "server_alive": None, "model_trust": self.trust}

    def close(self) -> None:
        pass


def verified_file(path: str, verifier) -> str:
    """How verifier vouches for the artifact at path (shared.trust.Verifier.verify); raises
    UntrustedModel naming the file when it does not."""
    if verifier is None:
        return "unverified"
    npz_path, json_path = models.artifact_paths(path)
    try:
        return verifier.verify(npz_path.read_bytes(), json.loads(json_path.read_text()))
    except ValueError as e:   # UntrustedModel, or metadata that is no JSON
        raise UntrustedModel(f"{json_path}: {e}") from None


class ServerSource:
    """Models fed by the model server (see the module docstring)."""

    def __init__(self, session, torque_name: str, payload_name: str, log: logging.Logger,
                 refetch_min_s: float = 1.0, retry_s: float = 1.0, verifier=None):
        self.session, self.torque_name, self.payload_name, self.log = session, torque_name, payload_name, log
        self.refetch_min_s, self.retry_s = refetch_min_s, retry_s
        self.verifier = verifier
        self.watch = MetaWatch(session)
        self._lock = threading.Lock()
        self._ready: ModelSet | None = None
        self._held_sha = None          # sha256 of the torque model's weights we hold
        self._held = None              # (torque, payload model) weights' sha256 handed out last
        self._last_fetch = -1e9
        self._fetch_task = BackgroundTask(self._fetch, "model-fetch")
        self._was_alive = False
        self.server_id: str | None = None   # Zenoh id of the model server in use
        self.trust: str | None = None       # how the model in use was vouched for
        self.untrusted: str | None = None   # why the newest refused artifact was refused
        self.refusals = Rejections(log)     # rate-limited log of refused replies
        self.releases: dict[str, int] = {}  # artifact name -> the highest release taken into use
        self.counters = dict(fetches=0, fetch_errors=0, models_untrusted=0, renames=0, rollbacks=0,
                             foreign_replies=0, servers_lost=0, servers_unproven=0)
        if verifier is None:
            log.warning("models from the model server are NOT authenticated: no trust settings (shared.trust)")
        else:
            log.info("models from the model server are verified: %s", verifier.describe())

    def start(self, wait_s: float) -> None:
        if self.watch.wait_alive(wait_s):
            self._fetch()

    def _fetch(self) -> None:
        """Fetch the configured artifacts (blocking); the result is handed out by poll()."""
        self._last_fetch = time.monotonic()
        self.counters["fetches"] += 1
        try:
            if self.verifier is None:
                torque, meta = fetch_model(self.session, self.torque_name)
                payload = fetch_model(self.session, self.payload_name)[0] if self.payload_name else None
                server, trust = None, "unverified"
            else:
                server_id = self.server_id
                if server_id is None and self.verifier.server_keys:
                    server_id = self._proven_server()     # the operator names its server by a key
                t = self._verified(self.torque_name, server_id)
                p = self._verified(self.payload_name, t.replier) if self.payload_name else None
                for name, got in ((self.torque_name, t), (self.payload_name, p)):
                    if got is not None:
                        self.releases[name] = max(self.releases.get(name, 0), release_of(got.metadata) or 0)
                torque, meta, payload, server = t.model, t.metadata, (p.model if p else None), t.replier
                trust = t.trust if p is None else f"{t.trust}; payload model {p.trust}"
        except (ModelServerError, OSError) as e:
            self.counters["fetch_errors"] += 1
            self.refusals.reject("weights", f"cannot fetch model {self.torque_name!r} from the model server: {e}")
            return
        identity = (meta.get("weights_sha256"), None if payload is None else payload.metadata.get("weights_sha256"))
        with self._lock:
            self.trust, self.untrusted = trust, None
            # Only other artifacts are new: the same ones come again when, e.g., forged metadata
            # announced another sha256.
            if identity != self._held:
                self._ready = ModelSet(torque, payload, f"{self.torque_name} from the model server")
                self._held, self._held_sha = identity, identity[0]
            if server is not None and self.server_id != server:
                self.server_id = self.watch.server_id = server
                self.log.info("model server in use: %s (%s)", server, trust)

    def _proven_server(self, timeout_s: float = 5.0) -> str:
        """The Zenoh id of a model server that proves it holds a server key (trust.server_key_file):
        every identity queryable is asked with a fresh nonce; the proof must name the replier."""
        nonce, why = new_nonce(), []
        for reply in ports.query(self.session, INTERACTION["identity"].at(), params={"nonce": nonce},
                                 target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE,
                                 timeout=timeout_s):
            who = replier_of(reply)
            if reply.ok is None:
                problem = "error reply: " + reply.err.payload.to_bytes().decode(errors="replace")[:200]
            else:
                try:
                    problem = self.verifier.server_proven(json.loads(reply.ok.payload.to_bytes()), nonce, who)
                except (ValueError, RecursionError):
                    problem = "identity reply is not JSON"
            if problem is None:
                return who
            self.counters["servers_unproven"] += 1
            why.append(f"{who or '?'}: {problem}")
            self.refusals.reject("server identity", f"model server {who or '?'} not used: {problem}")
        raise ModelServerError("no model server proved its identity with the server key "
                               f"({'; '.join(why) or f'no identity reply within {timeout_s} s'})")

    def _verified(self, name: str, server_id: str | None):
        try:
            got = fetch_verified(self.session, name, self.verifier, server_id, min_release=self.releases.get(name))
        except NoAcceptableReply as e:
            self._count_refused(e.refused)
            raise
        self._count_refused(got.refused)
        return got

    def _count_refused(self, refused) -> None:
        for who, kind, why in refused:
            if kind in ("untrusted", "rename"):
                self.counters["models_untrusted"] += 1
                self.counters["renames"] += kind == "rename"
                self.untrusted = f"from {who or '?'}: {why}"
                self.refusals.reject("untrusted model", f"never loaded (from {who or '?'}): {why}")
            elif kind == "rollback":
                self.counters["rollbacks"] += 1
                self.untrusted = f"from {who or '?'}: {why}"
                self.refusals.reject("rollback", f"never loaded (from {who or '?'}): {why}")
            elif kind == "foreign":
                self.counters["foreign_replies"] += 1

    def poll(self) -> ModelSet | None:
        """A newly fetched set (once), starting a fetch when one is due."""
        if self.server_id is not None and not self.watch.is_alive(self.server_id):
            # The server in use is gone (its own token went, whatever other tokens exist): the next
            # one to hand out a verified model is taken.
            self.log.warning("model server %s gone", self.server_id)
            self.counters["servers_lost"] += 1
            self.server_id = self.watch.server_id = None
        alive = self.watch.alive
        if alive and not self._fetch_task.running:
            announced = self.watch.version_of(self.torque_name)
            since = time.monotonic() - self._last_fetch
            new_version = announced is not None and self._held_sha is not None and announced[1] != self._held_sha
            back = not self._was_alive
            nothing_yet = self._held_sha is None
            no_server = self.verifier is not None and self.server_id is None
            if (new_version and since >= self.refetch_min_s) or \
                    ((back or nothing_yet or no_server) and since >= self.retry_s):
                self._fetch_task.start()
        self._was_alive = alive
        with self._lock:
            ready, self._ready = self._ready, None
        return ready

    def hold_reason(self) -> str | None:
        """"model server gone" unless the server in use is alive (verified: the one that handed
        out the model in use; unverified: any)."""
        if self.verifier is None:
            return None if self.watch.alive else "model server gone"
        return None if self.server_id is not None and self.watch.is_alive(self.server_id) else "model server gone"

    def stats(self) -> dict:
        return {"model_source": "server", "server_alive": self.hold_reason() is None, "server_id": self.server_id,
                "model_release": self.releases.get(self.torque_name), "servers_seen": len(self.watch.servers_alive()),
                "model_trust": self.trust, "model_untrusted": self.untrusted,
                "meta_rejected": self.watch.rejected, "meta_foreign": self.watch.foreign, **self.counters}

    def close(self) -> None:
        self.watch.close()
