"""Trusted models: artifacts authenticated with a key the operator controls, verified before use.

An artifact's metadata carries ``"signature": {"alg": "hmac-sha256", "key_id": ID, "value": HEX}``,
an HMAC-SHA256 over ``models.signed_bytes(npz, metadata)``: the weights' sha256 and the canonical
JSON of every other metadata entry (kind, model description, provenance with the robot
description's hash, ...). Signing adds two entries that the signature then covers: ``"name"``, the
name the artifact is served under (``models.artifact_name``), and ``"release"``, an integer that
grows with every signing (the signing time in ms since 1970, or the next integer after the
artifact's previous release, whichever is larger; ``--release N`` sets it). Changing one byte of
the weights or one value of the metadata, or dropping the signature, makes the artifact
unverifiable. A consumer (the interaction service) builds a ``Verifier`` from its ``TrustConfig``
and calls ``verify(npz, metadata, name)`` before it loads anything: a model that fails is never
loaded, and a signed artifact offered under another name than it was signed for is refused (a
rename). Refusing a rollback (a release below one already in use) is the consumer's: it knows what
it holds (shared.model_client.fetch_verified's ``min_release``).

Keys (docs/security.md, "Model keys"): a key file holds one key per line, ``KEY_ID HEX`` (32 random
bytes = 64 hex digits; lines starting with # are comments). The first key signs; every key in the
file verifies, so a key is rotated by adding a new first line, re-signing the artifacts
(``python -m lab.trainer sign``), and then deleting the old line. A key file readable by group or
others is refused (chmod 600), as ssh does. ``python -m lab.trainer keygen --key FILE`` makes one.

Alternatively (or as well), the configuration pins artifacts by digest: ``pinned_sha256`` lists
``artifact_digest(npz, metadata)`` values (``python -m lab.trainer digest ARTIFACT``): exactly these
artifacts are accepted, signed or not.

    verifier = Verifier(TrustConfig(trust_key_file="models/default/model.key"))
    how = verifier.verify(npz, meta)        # "signed with key k1" | raises UntrustedModel
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import secrets
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path

from shared import models
from shared.config import require

ALG = "hmac-sha256"
SIGNATURE_FIELD = models.SIGNATURE_FIELD
KEY_BYTES = 32
DEFAULT_KEY_NAME = "model.key"        # deploy/: models/default/model.key (git-ignored)
_KEY_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_HEX64_RE = re.compile(r"^[0-9a-f]{64}$")


class TrustError(ValueError):
    """A key file or trust setting that cannot be used (missing, malformed, readable by others)."""


class UntrustedModel(ValueError):
    """An artifact that the configured keys and pins do not vouch for: it must not be loaded.
    ``reason``: "rename" for a signature made for another name, else "untrusted"."""

    def __init__(self, message: str, reason: str = "untrusted"):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class TrustConfig:
    """What a model consumer trusts (the interaction service's ``[trust]`` settings)."""
    SECTION = "trust"
    trust_key_file: str = field(default="", metadata={"help": "key file (KEY_ID HEX lines, mode 600) whose keys verify model signatures ('' = none)"})
    require_signed_models: bool = field(default=True, metadata={"help": "refuse a model that no key or pin vouches for (false: load it, with a warning)"})
    pinned_sha256: tuple[str, ...] = field(default=(), metadata={"help": "artifact digests accepted even unsigned (python -m lab.trainer digest ARTIFACT)"})
    server_key_file: str = field(default="", metadata={"help": "key file (KEY_ID HEX, mode 600) the model server proves its identity with: only a server that does is used ('' = any server that hands out verified models)"})

    def __post_init__(self):
        bad = [p for p in self.pinned_sha256 if not _HEX64_RE.match(str(p))]
        require(not bad, f"pinned_sha256 entries must be 64 lowercase hex digits, got {bad}")


# --- keys ----------------------------------------------------------------------------------------
def check_key_id(key_id: str) -> str:
    if not isinstance(key_id, str) or not _KEY_ID_RE.match(key_id):
        raise TrustError(f"key id must match {_KEY_ID_RE.pattern}, got {key_id!r}")
    return key_id


def new_key_id() -> str:
    return time.strftime("k%Y%m%d-") + secrets.token_hex(3)


def generate_key(path, key_id: str = "") -> str:
    """Create a key file with one fresh key (mode 600, never overwriting one); returns its key id."""
    key_id = check_key_id(key_id or new_key_id())
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise TrustError(f"{path} exists: a key file is never overwritten (add a key by hand to rotate)") from None
    with os.fdopen(fd, "w") as f:
        f.write(f"# model signing key (docs/security.md): KEY_ID HEX; keep it private (mode 600)\n"
                f"{key_id} {secrets.token_hex(KEY_BYTES)}\n")
    return key_id


def load_keys(path) -> dict[str, bytes]:
    """key id -> key of a key file, the signing key first (see the module docstring)."""
    path = Path(path)
    try:
        st = path.stat()
        text = path.read_text()
    except OSError as e:
        raise TrustError(f"key file {path}: {e}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise TrustError(f"key file {path} is accessible by group or others (mode {stat.S_IMODE(st.st_mode):o}): chmod 600 it")
    out: dict[str, bytes] = {}
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            if len(parts) != 2:
                raise ValueError("expected KEY_ID HEX")
            kid = check_key_id(parts[0])
            key = bytes.fromhex(parts[1])
            if len(key) < KEY_BYTES:
                raise ValueError(f"a key needs at least {KEY_BYTES} bytes ({2 * KEY_BYTES} hex digits)")
        except ValueError as e:
            raise TrustError(f"key file {path}, line {n}: {e}") from None
        if kid in out:
            raise TrustError(f"key file {path}, line {n}: key id {kid!r} given twice")
        out[kid] = key
    if not out:
        raise TrustError(f"key file {path} holds no key")
    return out


# --- signing -------------------------------------------------------------------------------------
def artifact_digest(npz: bytes, metadata: dict) -> str:
    """sha256 of what a signature covers: the value ``pinned_sha256`` lists."""
    return hashlib.sha256(models.signed_bytes(npz, metadata)).hexdigest()


def _mac(key: bytes, npz: bytes, metadata: dict) -> str:
    return hmac.new(key, models.signed_bytes(npz, metadata), hashlib.sha256).hexdigest()


def release_of(metadata) -> int | None:
    """The artifact's signed release number, or None when it has none (or a malformed one)."""
    r = metadata.get("release") if isinstance(metadata, dict) else None
    return r if isinstance(r, int) and not isinstance(r, bool) and r >= 0 else None


def next_release(metadata: dict) -> int:
    """The release a new signature gets: the signing time in ms, above the artifact's previous one."""
    return max(time.time_ns() // 1_000_000, (release_of(metadata) or 0) + 1)


def sign_metadata(npz: bytes, metadata: dict, key_id: str, key: bytes, name: str, release: int | None = None) -> dict:
    """metadata with name, release (default next_release) and its signature (a new dict; an old
    signature is replaced)."""
    if hashlib.sha256(npz).hexdigest() != metadata.get("weights_sha256"):
        raise TrustError("the weights do not match the sha256 in the metadata: refusing to sign")
    if not isinstance(name, str) or not name:
        raise TrustError("an artifact is signed for a name (the name it is served under)")
    release = next_release(metadata) if release is None else release
    if not isinstance(release, int) or isinstance(release, bool) or release < 0:
        raise TrustError(f"release must be an integer >= 0, got {release!r}")
    out = {k: v for k, v in metadata.items() if k != SIGNATURE_FIELD}
    out.update(name=name, release=release)
    out[SIGNATURE_FIELD] = {"alg": ALG, "key_id": check_key_id(key_id), "value": _mac(key, npz, out)}
    return out


def sign_artifact(path, key_file, key_id: str = "", release: int | None = None) -> dict:
    """Sign an artifact on disk (``path``: as shared.models.artifact_paths) in place, atomically,
    for the name it is served under; key_id picks a key of the file (default: its first); release
    defaults to next_release. Returns {"metadata", "key_id", "digest", "name", "release"}."""
    keys = load_keys(key_file)
    kid = key_id or next(iter(keys))
    if kid not in keys:
        raise TrustError(f"key file {key_file} has no key {kid!r}; it has {sorted(keys)}")
    npz_path, json_path = models.artifact_paths(path)
    npz = npz_path.read_bytes()
    meta = json.loads(json_path.read_text())
    if not isinstance(meta, dict):
        raise TrustError(f"{json_path}: the metadata is not a JSON object")
    signed = sign_metadata(npz, meta, kid, keys[kid], models.artifact_name(json_path), release)
    models.write_metadata(json_path, signed)
    return {"metadata": str(json_path), "key_id": kid, "digest": artifact_digest(npz, signed),
            "name": signed["name"], "release": signed["release"]}


def signature_of(metadata) -> dict | None:
    """The metadata's signature entry if it is well formed, else None."""
    sig = metadata.get(SIGNATURE_FIELD) if isinstance(metadata, dict) else None
    if isinstance(sig, dict) and sig.get("alg") == ALG and isinstance(sig.get("key_id"), str) \
            and isinstance(sig.get("value"), str):
        return sig
    return None


# --- server identity ---------------------------------------------------------------------------
SERVER_PROOF_TAG = b"ahl-model-server-v1\n"
_NONCE_RE = re.compile(r"^[0-9a-f]{16,64}$")


def new_nonce() -> str:
    return secrets.token_hex(16)


def server_proof(key: bytes, nonce: str, server_id: str) -> str:
    """HMAC-SHA256 of the client's nonce and the answering server's own Zenoh id: a proof that a
    relaying rogue (another id) cannot reuse."""
    return hmac.new(key, SERVER_PROOF_TAG + nonce.encode() + b"\n" + server_id.encode(), hashlib.sha256).hexdigest()


def identity_reply(keys: dict[str, bytes], nonce: str, server_id: str) -> dict:
    """What the model server answers an identity query with (its first key); ValueError on a bad nonce."""
    if not isinstance(nonce, str) or not _NONCE_RE.match(nonce):
        raise ValueError("nonce must be 16 to 64 lowercase hex digits")
    kid = next(iter(keys))
    return {"server_id": server_id, "key_id": kid, "proof": server_proof(keys[kid], nonce, server_id)}


# --- verifying -----------------------------------------------------------------------------------
class Verifier:
    """Says whether an artifact may be loaded, from a TrustConfig (keys are read once, here: a
    missing or unsafe key file stops the service at start with a TrustError)."""

    def __init__(self, cfg: TrustConfig):
        self.cfg = cfg
        self.keys = load_keys(cfg.trust_key_file) if cfg.trust_key_file else {}
        self.server_keys = load_keys(cfg.server_key_file) if cfg.server_key_file else {}
        self.pins = frozenset(cfg.pinned_sha256)

    def describe(self) -> dict:
        return {"key_ids": sorted(self.keys), "pinned": len(self.pins), "require_signed_models": self.cfg.require_signed_models,
                "server_key_ids": sorted(self.server_keys)}

    def server_proven(self, reply, nonce: str, server_id: str) -> str | None:
        """None when an identity reply (JSON object) proves that server_id holds a server key, else why not."""
        if not isinstance(reply, dict) or not all(isinstance(reply.get(k), str) for k in ("server_id", "key_id", "proof")):
            return "not an identity reply"
        if reply["server_id"] != server_id:
            return f"the proof names server {reply['server_id']!r}, the reply came from {server_id!r} (relayed)"
        key = self.server_keys.get(reply["key_id"])
        if key is None:
            return f"key {reply['key_id']!r} is not in the server key file"
        if not hmac.compare_digest(server_proof(key, nonce, server_id), reply["proof"]):
            return "wrong proof (another key, or another nonce)"
        return None

    def verify(self, npz: bytes, metadata, name: str | None = None) -> str:
        """How the artifact is trusted ("signed with key ID", "pinned digest ...", "unverified ...");
        raises UntrustedModel when it must not be loaded. name: the name it is offered under
        (None: not checked, e.g. a file the operator names): a signature made for another name,
        or one that names none, vouches for nothing here."""
        if not isinstance(metadata, dict):
            raise UntrustedModel("the metadata is not a JSON object")
        if hashlib.sha256(npz).hexdigest() != metadata.get("weights_sha256"):
            raise UntrustedModel("the weights do not match the sha256 in the metadata")
        problem = self._check(npz, metadata)
        if problem is None and name is not None and signature_of(metadata) is not None \
                and metadata.get("name") != name:
            signed_for = metadata.get("name")
            problem = (f"signed for artifact {signed_for!r}, offered as {name!r} (a rename)" if signed_for
                       else "the signature names no artifact (sign it again: python -m lab.trainer sign)")
            if self.pins and artifact_digest(npz, metadata) in self.pins:
                problem = None   # pinned: exactly this artifact is wanted, under whatever name
            elif not self.cfg.require_signed_models:
                return f"unverified ({problem}; require_signed_models is off)"
            else:
                raise UntrustedModel(problem, "rename")
        if problem is None:
            sig = signature_of(metadata)
            if sig is not None and sig["key_id"] in self.keys:
                return f"signed with key {sig['key_id']}"
            return f"pinned digest {artifact_digest(npz, metadata)[:12]}"
        if not self.cfg.require_signed_models:
            return f"unverified ({problem}; require_signed_models is off)"
        raise UntrustedModel(problem)

    def _check(self, npz: bytes, metadata: dict) -> str | None:
        """None if a key or a pin vouches for the artifact, else why not."""
        sig = signature_of(metadata)
        if sig is not None and sig["key_id"] in self.keys:
            if hmac.compare_digest(_mac(self.keys[sig["key_id"]], npz, metadata), sig["value"]):
                return None
            why = f"bad signature (key {sig['key_id']}): the artifact was changed after signing, or signed with another key"
        elif sig is not None:
            why = f"signed with key {sig['key_id']!r}, which is not in the trusted key file (have {sorted(self.keys)})"
        elif metadata.get(SIGNATURE_FIELD) is not None:
            why = "malformed signature entry"
        else:
            why = "unsigned"
        if self.pins and artifact_digest(npz, metadata) in self.pins:
            return None
        if not self.keys and not self.pins:
            why += "; no trust key (trust_key_file) or pinned digest (pinned_sha256) is configured"
        return why


__all__ = [
    "DEFAULT_KEY_NAME",
    "TrustConfig",
    "TrustError",
    "UntrustedModel",
    "Verifier",
    "artifact_digest",
    "generate_key",
    "identity_reply",
    "load_keys",
    "new_nonce",
    "server_proof",
    "next_release",
    "release_of",
    "sign_artifact",
    "sign_metadata",
    "signature_of",
]
