"""Model server core: the artifact store and predictions from request bytes, in-process."""
import numpy as np
import pytest

from lab.fixtures import write_synthetic_artifacts
from services.model_server.core import ModelStore, RequestError, answer_predict
from shared import codec
from shared.codec import Kind
from shared.model_client import encode_request
from shared.workspace import uniform_postures

Q = uniform_postures(5, seed=3)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    write_synthetic_artifacts(d, hidden=200, n=1500)
    return d


def test_store_answers_and_rejects(model_dir):
    store = ModelStore(model_dir)
    assert sorted(store.scan()) == ["fixed_0kg", "param"]
    assert store.scan() == []   # nothing changed
    fixed = store.get("fixed_0kg").model
    raw = answer_predict(store, encode_request(Q, seq=4), "fixed_0kg")
    m = codec.decode(raw, Kind.PREDICT_REPLY)
    assert m.seq == 4
    np.testing.assert_allclose(m["tau"], fixed.predict_torque(Q))
    raw = answer_predict(store, encode_request(Q, 2.0), "param")
    np.testing.assert_allclose(codec.decode(raw)["tau"], store.get("param").model.predict_torque(Q, 2.0))
    with pytest.raises(RequestError):
        answer_predict(store, encode_request(Q), "param")            # parameterised without payload
    with pytest.raises(RequestError):
        answer_predict(store, encode_request(Q, 3.0), "fixed_0kg")   # fixed model, other payload
    with pytest.raises(RequestError):
        answer_predict(store, encode_request(Q), "nope")
    with pytest.raises(codec.CodecError):
        answer_predict(store, b"garbage", "fixed_0kg")


def test_predictions_stay_within_the_arm_and_actuator_limits(model_dir, tmp_path):
    from lab.fixtures import rogue_artifact
    store = ModelStore(model_dir)
    store.scan()
    far = Q.copy()
    far[2, 1] = 7.0                                     # beyond the 2 pi joint limit
    with pytest.raises(RequestError, match="outside the joint limits") as e:
        answer_predict(store, encode_request(far), "fixed_0kg")
    assert e.value.reason == "predict_outside_limits"
    with pytest.raises(RequestError, match="at most 4 per query") as e:
        answer_predict(store, encode_request(Q), "fixed_0kg", max_postures=4)
    assert e.value.reason == "predict_batch_too_large"
    with pytest.raises(RequestError, match="payload must be in 0..50") as e:
        answer_predict(store, encode_request(Q, 60.0), "param")
    bad_flag = codec.encode(Kind.PREDICT_REQUEST, 0, 0.0, Q, np.tile([0.0, 0.5, 0, 0, 0, 0], (5, 1)))
    with pytest.raises(RequestError, match="0 or 1"):
        answer_predict(store, bad_flag, "fixed_0kg")
    # A model whose answers exceed the actuator limits (readout x 100: ~5000 Nm on joint 2) is never
    # answered for: an error reply, no torque at all.
    d = tmp_path / "m"
    rogue_artifact(d, "huge", readout_scale=100.0)
    store = ModelStore(d)
    store.scan()
    with pytest.raises(RequestError, match="beyond the actuator limits") as e:
        answer_predict(store, encode_request(Q), "huge")
    assert e.value.reason == "predict_torque_beyond_limits"


def test_metadata_names_the_signing_key_and_a_resign_is_a_change(model_dir, tmp_path):
    import shutil

    from lab.fixtures import trust_key
    from shared import trust
    d = tmp_path / "m"
    shutil.copytree(model_dir, d)
    store = ModelStore(d)
    store.scan()
    meta = store.meta()["models"]
    assert meta["fixed_0kg"]["signed_key_id"] == meta["param"]["signed_key_id"] == "synthetic"
    assert store.scan() == []
    key = tmp_path / "new.key"
    trust.generate_key(key, "k2")
    trust.sign_artifact(d / "fixed_0kg", key)            # a key rotation: same weights, new signature
    assert store.scan() == ["fixed_0kg"]
    assert store.meta()["models"]["fixed_0kg"]["signed_key_id"] == "k2"
    assert store.get("fixed_0kg").version == 2 and trust_key(d).exists()
