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
