"""Model server: the service over loopback Zenoh."""
import shutil
import time

import numpy as np
import pytest

from lab.fixtures import fixed_model, write_synthetic_artifacts
from shared import codec, keys, models
from shared.codec import Kind
from shared.model_client import MetaWatch, ModelServerError, encode_request, fetch_meta, fetch_model, predict
from shared.stack_client import wait_alive
from shared.workspace import uniform_postures

pytestmark = pytest.mark.integration
Q = uniform_postures(5, seed=3)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    write_synthetic_artifacts(d, hidden=200, n=1500)
    return d


def test_service_over_zenoh(services, session, model_dir, tmp_path):
    d = tmp_path / "models"
    shutil.copytree(model_dir, d)
    server = services("services.model_server", "--model-dir", d, "--scan-period-s", "0.2")
    wait_alive(session, keys.model_alive())
    watch = MetaWatch(session)
    meta = fetch_meta(session)
    assert set(meta["models"]) == {"fixed_0kg", "param"}
    assert meta["models"]["param"]["kind"] == "model_space_linear"
    local = models.load_artifact(d / "fixed_0kg")
    # One posture and a batch; parameterised with a payload per row.
    np.testing.assert_allclose(predict(session, Q[0], model="fixed_0kg"), local.predict_torque(Q[:1]))
    np.testing.assert_allclose(predict(session, Q, model="fixed_0kg"), local.predict_torque(Q))
    pl = models.load_artifact(d / "param")
    np.testing.assert_allclose(predict(session, Q, [0, 1, 2, 3, 4], model="param"),
                               pl.predict_torque(Q, np.arange(5.0)))
    # Weights handed out: the client evaluates the same model locally.
    remote, rmeta = fetch_model(session, "fixed_0kg")
    np.testing.assert_allclose(remote.predict_torque(Q), local.predict_torque(Q))
    assert rmeta["weights_sha256"] == meta["models"]["fixed_0kg"]["sha256"]
    # Malformed queries: error replies, never a crash.
    errors = 0
    for bad in (b"", b"x" * 30, encode_request(Q)[:-3], codec.encode(Kind.TARGET, 0, 0.0, Q)):
        for reply in session.get(keys.model_predict() + "?model=fixed_0kg", payload=bad, timeout=5.0):
            errors += reply.ok is None
    for reply in session.get(keys.model_predict(), timeout=5.0):   # no payload at all
        errors += reply.ok is None
    assert errors == 5
    with pytest.raises(ModelServerError):
        predict(session, Q, model="param")        # needs a payload
    with pytest.raises(ModelServerError):
        fetch_model(session, "missing")
    assert server.alive()
    # A new version of an artifact is picked up without a restart.
    v1 = meta["models"]["fixed_0kg"]["version"]
    models.save_artifact(d / "fixed_0kg", fixed_model(payload_kg=1.0, n=800, hidden=100))
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (watch.version_of("fixed_0kg") or (v1,))[0] == v1:
        time.sleep(0.05)
    assert watch.version_of("fixed_0kg")[0] == v1 + 1
    assert fetch_meta(session)["models"]["fixed_0kg"]["payload_kg"] == 1.0
    with pytest.raises(ModelServerError):
        predict(session, Q, model="fixed_0kg", payload_kg=0.0)   # now a 1 kg model
    assert watch.alive
    server.stop()
    deadline = time.monotonic() + 30
    while watch.alive and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not watch.alive
    watch.close()
