"""Trusted models (shared/trust.py): keys, signatures, pins, and the consumers that refuse the rest."""
import json
import os
import stat

import numpy as np
import pytest

from lab.fixtures import (
    fixed_model,
    rogue_artifact,
    trust_key,
    write_synthetic_artifacts,
)
from lab.trainer.main import main as trainer
from services.interaction.sources import LocalSource
from shared import models, trust
from shared.codec import Kind, encode
from shared.model_client import ModelServerError, check_predict_reply
from shared.trust import TrustConfig, TrustError, UntrustedModel, Verifier


def _artifact(path):
    npz, js = models.artifact_paths(path)
    return npz.read_bytes(), json.loads(js.read_text())


@pytest.fixture
def signed(tmp_path):
    """A small signed fixed model and its key file."""
    key = tmp_path / "model.key"
    kid = trust.generate_key(key, "k1")
    models.save_artifact(tmp_path / "m", fixed_model(n=300, hidden=40))
    trust.sign_artifact(tmp_path / "m", key)
    return tmp_path / "m", key, kid


def test_key_files_are_private_never_overwritten_and_checked(tmp_path):
    key = tmp_path / "k" / "model.key"
    kid = trust.generate_key(key)
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert list(trust.load_keys(key)) == [kid] and len(trust.load_keys(key)[kid]) == trust.KEY_BYTES
    with pytest.raises(TrustError, match="never overwritten"):
        trust.generate_key(key)
    key.chmod(0o640)
    with pytest.raises(TrustError, match="chmod 600"):
        trust.load_keys(key)
    bad = tmp_path / "bad.key"
    for text, why in (("k1 abcd\n", "at least 32 bytes"), ("k1\n", "KEY_ID HEX"), ("# only a comment\n", "no key"),
                      (f"k/1 {'00' * 32}\n", "key id"), (f"k1 {'00' * 32}\nk1 {'11' * 32}\n", "twice")):
        bad.write_text(text)
        bad.chmod(0o600)
        with pytest.raises(TrustError, match=why):
            trust.load_keys(bad)
    with pytest.raises(TrustError, match="No such file"):
        Verifier(TrustConfig(trust_key_file=str(tmp_path / "missing.key")))
    with pytest.raises(ValueError, match="64 lowercase hex"):
        TrustConfig(pinned_sha256=("abc",))


def test_signed_artifact_verifies_and_any_change_does_not(signed):
    path, key, kid = signed
    v = Verifier(TrustConfig(trust_key_file=str(key)))
    npz, meta = _artifact(path)
    assert meta["signature"]["alg"] == "hmac-sha256" and meta["signature"]["key_id"] == kid
    assert v.verify(npz, meta) == f"signed with key {kid}"
    # One metadata value changed (the payload a fixed model claims), the signature kept: refused.
    forged = json.loads(json.dumps(meta))
    forged["model"]["payload_kg"] = 1.0
    with pytest.raises(UntrustedModel, match="bad signature"):
        v.verify(npz, forged)
    # Other weights with a matching sha256 in the metadata (what a rogue server would serve).
    other, ometa = models.artifact_bytes(fixed_model(n=300, hidden=40, seed=1))
    ometa = json.loads(ometa)
    ometa["signature"] = meta["signature"]
    with pytest.raises(UntrustedModel, match="bad signature"):
        v.verify(other, ometa)
    # Weights that do not match the metadata's sha256; the signature dropped; an unknown key id.
    with pytest.raises(UntrustedModel, match="sha256"):
        v.verify(npz[:-1] + b"x", meta)
    unsigned = {k: x for k, x in meta.items() if k != "signature"}
    with pytest.raises(UntrustedModel, match="unsigned"):
        v.verify(npz, unsigned)
    with pytest.raises(UntrustedModel, match="not in the trusted key file"):
        v.verify(npz, {**meta, "signature": {**meta["signature"], "key_id": "k9"}})
    with pytest.raises(UntrustedModel, match="metadata is not a JSON object"):
        v.verify(npz, [meta])


def test_pins_rotation_and_the_unsigned_opt_out(signed, tmp_path):
    path, key, kid = signed
    npz, meta = _artifact(path)
    unsigned = {k: x for k, x in meta.items() if k != "signature"}
    digest = trust.artifact_digest(npz, meta)
    assert digest == trust.artifact_digest(npz, unsigned)       # the signature is not part of it
    assert Verifier(TrustConfig(pinned_sha256=(digest,))).verify(npz, unsigned).startswith("pinned digest")
    with pytest.raises(UntrustedModel, match="unsigned"):
        Verifier(TrustConfig(pinned_sha256=("0" * 64,))).verify(npz, unsigned)     # pinned: another artifact
    with pytest.raises(UntrustedModel, match="no trust key"):
        Verifier(TrustConfig()).verify(npz, unsigned)
    assert Verifier(TrustConfig(require_signed_models=False)).verify(npz, unsigned).startswith("unverified")
    # Rotation: a new key first in the file signs; the old one still verifies until removed.
    rotated = tmp_path / "rotated.key"
    old_line = next(ln for ln in key.read_text().splitlines() if ln.startswith(kid))
    fd = os.open(rotated, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, f"k2 {'ab' * 32}\n{old_line}\n".encode())
    os.close(fd)
    v = Verifier(TrustConfig(trust_key_file=str(rotated)))
    assert v.verify(npz, meta) == f"signed with key {kid}"
    r = trust.sign_artifact(path, rotated, release=meta["release"])   # the same release: the same digest
    npz, meta = _artifact(path)
    assert r["key_id"] == meta["signature"]["key_id"] == "k2" and r["digest"] == digest
    assert v.verify(npz, meta) == "signed with key k2"
    with pytest.raises(UntrustedModel):
        Verifier(TrustConfig(trust_key_file=str(key))).verify(npz, meta)   # the old file alone: k2 unknown


def test_a_signature_binds_the_name_and_a_growing_release(signed, tmp_path):
    path, key, kid = signed
    npz, meta = _artifact(path)
    v = Verifier(TrustConfig(trust_key_file=str(key)))
    name = models.artifact_name(path)
    assert meta["name"] == name and isinstance(meta["release"], int)
    assert v.verify(npz, meta, name) == f"signed with key {kid}"
    # Served under another name (a signed model of one payload offered as another): refused.
    with pytest.raises(UntrustedModel, match=rf"signed for artifact '{name}', offered as 'fixed_3kg'"):
        v.verify(npz, meta, "fixed_3kg")
    # The name is signed: editing it breaks the signature.
    with pytest.raises(UntrustedModel, match="bad signature"):
        v.verify(npz, {**meta, "name": "fixed_3kg"}, "fixed_3kg")
    # A signature from before names were signed vouches for no name.
    old = trust.sign_metadata(npz, {k: x for k, x in meta.items() if k not in ("name", "release")}, kid,
                              trust.load_keys(key)[kid], name)
    old = {k: x for k, x in old.items() if k != "name"}
    with pytest.raises(UntrustedModel):
        v.verify(npz, old, name)
    # Each signing gets a release above the last; --release sets one.
    again = trust.sign_artifact(path, key)
    assert again["release"] > meta["release"] and again["name"] == name
    assert trust.sign_artifact(path, key, release=7)["release"] == 7
    with pytest.raises(trust.TrustError, match="release"):
        trust.sign_artifact(path, key, release=-1)
    assert trust.release_of({"release": True}) is None and trust.release_of({"release": 3}) == 3


def test_trainer_keygen_sign_digest_and_train_sign_key(tmp_path, capsys):
    key = tmp_path / "model.key"
    assert trainer(["keygen", "--key", str(key), "--key-id", "kx"]) == 0
    assert trainer(["keygen", "--key", str(key), "--if-missing"]) == 0
    with pytest.raises(SystemExit, match="never overwritten"):
        trainer(["keygen", "--key", str(key)])
    assert trainer(["train", "--kind", "nominal", "--out", str(tmp_path / "nom"), "--sign-key", str(key)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["signed_key_id"] == "kx"
    v = Verifier(TrustConfig(trust_key_file=str(key)))
    assert v.verify(*_artifact(tmp_path / "nom")) == "signed with key kx"
    models.save_artifact(tmp_path / "plain", fixed_model(n=300, hidden=40))
    assert trainer(["sign", "--key", str(key), str(tmp_path / "plain.json")]) == 0
    assert v.verify(*_artifact(tmp_path / "plain")) == "signed with key kx"
    capsys.readouterr()
    assert trainer(["digest", str(tmp_path / "plain")]) == 0
    assert json.loads(capsys.readouterr().out)["digest"] == trust.artifact_digest(*_artifact(tmp_path / "plain"))
    with pytest.raises(SystemExit, match="no key 'nope'"):
        trainer(["sign", "--key", str(key), "--key-id", "nope", str(tmp_path / "plain")])


def test_a_resaved_model_drops_its_old_signature(signed):
    path = signed[0]
    m = models.load_artifact(path)
    assert "signature" in m.metadata
    _, meta = models.artifact_bytes(m)
    assert "signature" not in json.loads(meta)


def test_fixtures_sign_and_rogue_artifacts_do_not_verify(tmp_path):
    write_synthetic_artifacts(tmp_path, hidden=40, n=300)
    v = Verifier(TrustConfig(trust_key_file=str(trust_key(tmp_path))))
    for name in ("fixed_0kg", "param"):
        assert v.verify(*_artifact(tmp_path / name)).startswith("signed with key synthetic")
    rogue = rogue_artifact(tmp_path / "rogue", hidden=40, n=300)
    with pytest.raises(UntrustedModel, match="unsigned"):
        v.verify(*_artifact(rogue))
    # Signed, but with the attacker's own key: still refused.
    trust.generate_key(tmp_path / "attacker.key", "synthetic")
    rogue = rogue_artifact(tmp_path / "rogue2", hidden=40, n=300, key_file=tmp_path / "attacker.key")
    with pytest.raises(UntrustedModel, match="bad signature"):
        v.verify(*_artifact(rogue))
    # The rogue model's torque is its readout scale off the real one.
    real, fake = models.load_artifact(tmp_path / "fixed_0kg"), models.load_artifact(rogue)
    q = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2]])
    assert np.abs(fake.predict_torque(q)).max() > 1.2 * np.abs(real.predict_torque(q)).max()


def test_local_source_refuses_an_unverifiable_file(signed, tmp_path):
    path, key, kid = signed
    v = Verifier(TrustConfig(trust_key_file=str(key)))
    src = LocalSource.from_file(str(path), verifier=v)
    assert src.stats()["model_trust"] == f"signed with key {kid}" and src.poll() is not None
    rogue = rogue_artifact(tmp_path / "r", hidden=40, n=300)
    with pytest.raises(UntrustedModel, match="unsigned"):
        LocalSource.from_file(str(rogue), verifier=v)


def test_predict_replies_are_checked_by_the_client():
    ok = np.full((3, 6), 1.0)
    assert check_predict_reply(encode(Kind.PREDICT_REPLY, 0, 0.0, ok), 3).shape == (3, 6)
    with pytest.raises(ModelServerError, match="K = 1"):
        check_predict_reply(encode(Kind.PREDICT_REPLY, 0, 0.0, ok[:1]), 3)     # one row for three postures
    with pytest.raises(ModelServerError, match="actuator"):
        check_predict_reply(encode(Kind.PREDICT_REPLY, 0, 0.0, ok * 1234.5), 3)
    with pytest.raises(ModelServerError, match="malformed"):
        check_predict_reply(encode(Kind.STATIC_REPLY, 0, 0.0, ok), 3)
