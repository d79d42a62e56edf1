"""shared.models: every kind, the artifact format (files and bytes), provenance, the payload inversion."""
import json

import numpy as np
import pytest

from lab.trainer.solver import fit_readout
from shared import models as M
from shared.elm import ELM, InputScaling
from shared.ur5 import dh
from shared.workspace import uniform_postures


def _elm(n_in, r, seed, x, y, lam):
    return fit_readout(ELM.create(n_in, r, seed), x, y, lam)


def _all_kinds():
    rng = np.random.default_rng(3)
    q = rng.uniform(-1, 1, (40, 6))
    fixed = M.FixedPayloadModel(fit_readout(ELM.create(6, 16, seed=1, scaling=InputScaling.from_data(q)), q,
                                            np.sin(q), 1e-6), 1.0, {"inputs": "q", "R": 16})
    ext = M.InputExtensionModel(_elm(7, 8, 2, rng.random((20, 7)), rng.random((20, 6)), 1e-3))
    pp = M.PayloadPredictorModel(_elm(12, 8, 2, rng.random((20, 12)), rng.random(20), 1e-3))
    spec = ELM.create(6, 10, 4)
    gen = _elm(1, 3, 5, np.array([[0.0], [1.0], [3.0]]), rng.random((3, 60)), 1e-9)
    ms = M.ModelSpaceModel(spec, 6, gen)
    lin = M.AffineModel(spec, 6, rng.random((6, 10)), rng.random((6, 10)))
    nom = M.NominalModel(2.0, (0.0, 0.01, 0.05))
    return q, {"fixed": fixed, "ext": ext, "pp": pp, "ms": ms, "lin": lin, "nom": nom}


def test_one_registry_names_every_kind():
    assert sorted(M.KINDS) == sorted(["fixed", "input_extension", "payload_predictor", "model_space",
                                      "model_space_linear", "nominal"])
    assert {k for k, c in M.KINDS.items() if c.parameterised} == {"input_extension", "model_space",
                                                                 "model_space_linear", "nominal"}
    assert {k for k, c in M.KINDS.items() if c.predicts_payload} == {"payload_predictor", "model_space_linear",
                                                                    "nominal"}


def test_artifact_round_trip_all_kinds_files_and_bytes(tmp_path):
    q, kinds = _all_kinds()
    rng = np.random.default_rng(5)
    p = np.linspace(0, 5, len(q))
    tau = rng.random((len(q), 6))
    for name, model in kinds.items():
        M.save_artifact(tmp_path / name, model, {"metrics": {"mse": 0.5}})
        meta = json.loads((tmp_path / f"{name}.json").read_text())
        assert meta["kind"] == model.kind and meta["version"] == M.ARTIFACT_VERSION
        assert meta["metrics"] == {"mse": 0.5}
        from_file = M.load_artifact(tmp_path / f"{name}.json")
        npz, js = M.artifact_bytes(model)
        from_bytes = M.load_artifact_bytes(npz, js)
        for back in (from_file, from_bytes):
            assert back.kind == model.kind
            if model.predicts_payload:
                np.testing.assert_array_equal(back.predict_payload(q, tau), model.predict_payload(q, tau))
            if not model.predicts_torque:
                with pytest.raises(M.ModelCallError):
                    back.predict_torque(q)
            elif model.kind == "fixed":
                np.testing.assert_array_equal(back.predict_torque(q), model.predict_torque(q))
                np.testing.assert_array_equal(back.predict_torque(q, 1.0), model.predict_torque(q))
                with pytest.raises(M.ModelCallError):
                    back.predict_torque(q, 2.0)
                with pytest.raises(M.ModelCallError):
                    back.predict_payload(q, tau)
            else:
                np.testing.assert_array_equal(back.predict_torque(q, p), model.predict_torque(q, p))
                if model.kind != "nominal":
                    with pytest.raises(M.ModelCallError):
                        back.predict_torque(q, None)
    # a directory works too, and tampering is detected, in files and in bytes
    d = tmp_path / "dir"
    d.mkdir()
    M.save_artifact(d, kinds["fixed"])
    assert (d / "model.npz").exists() and (d / "model.json").exists()
    npz = (d / "model.npz").read_bytes()
    (d / "model.npz").write_bytes(npz[:-1] + b"x")
    with pytest.raises(ValueError, match="sha256"):
        M.load_artifact(d)
    with pytest.raises(ValueError, match="sha256"):
        M.load_artifact_bytes(npz[:-1] + b"x", (d / "model.json").read_bytes())
    with pytest.raises(ValueError, match="kind"):
        M.load_artifact_bytes(npz, json.dumps({**json.loads((d / "model.json").read_text()), "kind": "x"}))
    with pytest.raises(ValueError, match="object"):
        M.load_artifact_bytes(npz, b"[1, 2]")


def test_model_space_mixed_payloads_equal_per_payload_calls():
    rng = np.random.default_rng(4)
    spec = ELM.create(6, 10, 4)
    gen = _elm(1, 3, 5, np.array([[0.0], [1.0], [3.0]]), rng.random((3, 60)), 1e-9)
    for model in (M.ModelSpaceModel(spec, 6, gen), M.AffineModel(spec, 6, rng.random((6, 10)), rng.random((6, 10)))):
        q = rng.uniform(-1, 1, (30, 6))
        p = rng.choice([0.5, 2.0, 4.0], 30)
        mixed = model.predict_torque(q, p)
        for v in (0.5, 2.0, 4.0):
            m = p == v
            np.testing.assert_allclose(mixed[m], model.predict_torque(q[m], v), rtol=1e-12, atol=1e-12)
            h = spec.hidden(q[m]).numpy()
            np.testing.assert_allclose(mixed[m], h @ model.readout(v).T, rtol=1e-12, atol=1e-12)


def test_precision_float32_except_method_ii():
    rng = np.random.default_rng(4)
    x = rng.uniform(-3, 3, (50, 6))
    m = ELM.create(6, 30, seed=1, scaling=InputScaling.from_data(x))
    m.set_readout(rng.standard_normal((6, 30)))
    fixed = M.FixedPayloadModel(m, 0.0).set_precision("float32")
    assert fixed.precision == "float32"
    np.testing.assert_allclose(fixed.predict_torque(x), m.predict(x, precision="float32"))
    spec = ELM.create(6, 50, seed=2, scaling=InputScaling.from_data(x))
    gen = ELM.create(1, 4, seed=3, scaling=InputScaling.from_data(np.array([[0.0], [5.0]])))
    gen.set_readout(rng.standard_normal((6 * 50, 4)))
    assert M.ModelSpaceModel(spec, 6, gen).set_precision("float32").precision == "float64"
    with pytest.raises(ValueError, match="precision"):
        fixed.set_precision("float16")


def test_least_squares_payload_by_hand():
    # a = (1, 2), b = (1, 1), tau = a + 3 b -> p = 3;  b = 0 -> NaN
    a = np.array([[1.0, 2.0], [0.0, 0.0]])
    b = np.array([[1.0, 1.0], [0.0, 0.0]])
    tau = np.array([[4.0, 5.0], [1.0, 1.0]])
    p = M.least_squares_payload(a, b, tau)
    assert p[0] == pytest.approx(3.0) and np.isnan(p[1])
    # not on the line: (tau - a) = (2, 4) -> b.(tau-a)/b.b = 6 / 2 = 3
    assert M.least_squares_payload(a[:1], b[:1], np.array([[3.0, 6.0]]))[0] == pytest.approx(3.0)


def test_nominal_model_is_the_dh_static_torque_and_inverts_it():
    q = uniform_postures(20, seed=2)
    cog = (0.02, -0.01, 0.06)
    m = M.NominalModel(1.5, cog)
    np.testing.assert_allclose(m.predict_torque(q), dh.static_torque(q, 1.5, cog), atol=1e-9)
    np.testing.assert_allclose(m.predict_torque(q, 4.0), dh.static_torque(q, 4.0, cog), atol=1e-9)
    tau = dh.static_torque(q, 3.25, cog)
    np.testing.assert_allclose(m.predict_payload(q, tau), 3.25, atol=1e-9)
    assert m.robot is not None and m.robot["profile"] is None and not m.profile_matters


def test_provenance_joins_the_datasets():
    prov = M.provenance([{"path": "a", "payload_range_kg": [0.0, 1.0], "payload_cogs_m": [[0, 0, 0.05]]},
                         {"path": "b", "payload_range_kg": [3.0, 5.0], "payload_cogs_m": [[0, 0, 0.05], [0.1, 0, 0]]}],
                        {"hash": "h", "arm_hash": "a"}, {"kind": "fixed"})
    assert prov["payload_range_kg"] == [0.0, 5.0]
    assert prov["payload_cogs_m"] == [[0, 0, 0.05], [0.1, 0, 0]]
    _, kinds = _all_kinds()
    model = kinds["lin"]
    model.metadata["provenance"] = prov
    assert model.payload_range_kg == (0.0, 5.0) and model.robot["hash"] == "h"
    model.metadata["provenance"] = {"payload_range_kg": "junk"}
    assert model.payload_range_kg is None and model.robot is None
