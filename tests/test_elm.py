"""shared.elm: forward pass, ridge readout, nesting, models and artifacts."""
import json

import numpy as np
import pytest
import torch

from shared import elm as E


def test_forward_matches_hand_written_formula():
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 3, (17, 4))
    sc = E.InputScaling.from_data(x)
    m = E.ELM.create(4, 9, seed=3, scaling=sc)
    m.set_readout(rng.standard_normal((2, 9)))
    # Eq. 2 by hand: y_o = sum_j W_out[o, j] / (1 + exp(-(sum_k W_inp[j, k] xs_k + b_j)))
    xs = (x - sc.center) / sc.half_range
    expected = np.zeros((17, 2))
    for n in range(17):
        for o in range(2):
            for j in range(9):
                a = sum(m.w_inp[j, k] * xs[n, k] for k in range(4)) + m.bias[j]
                expected[n, o] += m.w_out[o, j] / (1.0 + np.exp(-a))
    np.testing.assert_allclose(m.predict(x), expected, rtol=1e-12, atol=1e-12)
    out_t = m.predict(torch.as_tensor(x))
    assert isinstance(out_t, torch.Tensor) and out_t.dtype == torch.float64
    np.testing.assert_allclose(m.predict(x, chunk_rows=5), expected, rtol=1e-12, atol=1e-12)


def test_scaling_maps_range_to_unit_interval():
    x = np.array([[0.0, 5.0, 2.0], [4.0, 7.0, 2.0]])
    sc = E.InputScaling.from_data(x)
    xs = (x - sc.center) / sc.half_range
    np.testing.assert_allclose(xs[:, :2], [[-1, -1], [1, 1]])
    assert sc.half_range[2] == 1.0  # constant column


def test_hidden_units_are_nested_and_uniform():
    w_big, b_big = E.draw_hidden_parameters(6, 300, seed=7, weight_scale=2.0, bias_scale=0.5)
    w, b = E.draw_hidden_parameters(6, 70, seed=7, weight_scale=2.0, bias_scale=0.5)
    np.testing.assert_array_equal(w, w_big[:70])
    np.testing.assert_array_equal(b, b_big[:70])
    assert np.abs(w_big).max() <= 2.0 and np.abs(b_big).max() <= 0.5
    assert abs(w_big.mean()) < 0.15 and abs(w_big.std() - 2.0 / np.sqrt(3)) < 0.05
    w2, _ = E.draw_hidden_parameters(6, 70, seed=8)
    assert not np.allclose(w2, w[:, :] / 2.0)


@pytest.mark.parametrize("lam", [1e-6, 1e-2, 3.0])
def test_ridge_readout_matches_lstsq_on_augmented_system(lam):
    rng = np.random.default_rng(1)
    h = rng.uniform(0, 1, (50, 12))
    t = rng.standard_normal((50, 3))
    w = E.ridge_readout(torch.as_tensor(h), torch.as_tensor(t), lam).numpy()
    # min ||H W^T - T||^2 + lam ||W||^2 == lstsq of [H; sqrt(lam) I] W^T = [T; 0]
    a = np.vstack([h, np.sqrt(lam) * np.eye(12)])
    rhs = np.vstack([t, np.zeros((12, 3))])
    ref = np.linalg.lstsq(a, rhs, rcond=None)[0].T
    np.testing.assert_allclose(w, ref, rtol=1e-8, atol=1e-10)


def test_ridge_eigh_fallback_on_singular_gram():
    h = np.ones((10, 4))  # rank 1
    t = np.arange(10.0)[:, None]
    w = E.ridge_readout(torch.as_tensor(h), torch.as_tensor(t), 0.0).numpy()
    # minimum-norm solution of a rank-1 system: W spread evenly over the 4 identical columns
    np.testing.assert_allclose(w, np.full((1, 4), t.mean() / 4), rtol=1e-10)


def _fixed_model():
    rng = np.random.default_rng(2)
    q = rng.uniform(-1, 1, (40, 6))
    m = E.ELM.create(6, 16, seed=1, scaling=E.InputScaling.from_data(q)).fit(q, np.sin(q), 1e-6)
    return E.FixedPayloadModel(m, 1.0, {"inputs": "q", "R": 16}), q


def test_artifact_round_trip_all_kinds(tmp_path):
    fixed, q = _fixed_model()
    rng = np.random.default_rng(3)
    ext = E.InputExtensionModel(E.ELM.create(7, 8, 2).fit(rng.random((20, 7)), rng.random((20, 6)), 1e-3))
    pp = E.PayloadPredictorModel(E.ELM.create(12, 8, 2).fit(rng.random((20, 12)), rng.random(20), 1e-3))
    spec = E.ELM.create(6, 10, 4)
    gen = E.ELM.create(1, 3, 5).fit(np.array([[0.0], [1.0], [3.0]]), rng.random((3, 60)), 1e-9)
    ms = E.ModelSpaceModel(spec, 6, generalist=gen)
    lin = E.ModelSpaceModel(spec, 6, affine=(rng.random((6, 10)), rng.random((6, 10))))
    p = np.linspace(0, 5, len(q))
    for name, model in (("fixed", fixed), ("ext", ext), ("pp", pp), ("ms", ms), ("lin", lin)):
        stem = tmp_path / name
        E.save_artifact(stem, model, {"metrics": {"mse": 0.5}, "dataset_manifest_hash": "abc"})
        meta = json.loads((tmp_path / f"{name}.json").read_text())
        assert meta["kind"] == model.kind and meta["version"] == E.ARTIFACT_VERSION
        assert meta["metrics"] == {"mse": 0.5}
        back = E.load_artifact(tmp_path / f"{name}.json")
        assert back.kind == model.kind
        if model.kind == "payload_predictor":
            tau = rng.random((len(q), 6))
            np.testing.assert_array_equal(back.predict_payload(q, tau), model.predict_payload(q, tau))
            with pytest.raises(NotImplementedError):
                back.predict_torque(q)
        elif model.kind == "fixed":
            np.testing.assert_array_equal(back.predict_torque(q), model.predict_torque(q))
            np.testing.assert_array_equal(back.predict_torque(q, 1.0), model.predict_torque(q))
            with pytest.raises(ValueError):
                back.predict_torque(q, 2.0)
        else:
            np.testing.assert_array_equal(back.predict_torque(q, p), model.predict_torque(q, p))
            with pytest.raises(ValueError):
                back.predict_torque(q, None)
    # a directory works too, and tampering is detected
    d = tmp_path / "dir"
    d.mkdir()
    E.save_artifact(d, fixed)
    assert (d / "model.npz").exists() and (d / "model.json").exists()
    (d / "model.npz").write_bytes((d / "model.npz").read_bytes()[:-1] + b"x")
    with pytest.raises(ValueError):
        E.load_artifact(d)


def test_model_space_mixed_payloads_equal_per_payload_calls():
    rng = np.random.default_rng(4)
    spec = E.ELM.create(6, 10, 4)
    gen = E.ELM.create(1, 3, 5).fit(np.array([[0.0], [1.0], [3.0]]), rng.random((3, 60)), 1e-9)
    for model in (E.ModelSpaceModel(spec, 6, generalist=gen),
                  E.ModelSpaceModel(spec, 6, affine=(rng.random((6, 10)), rng.random((6, 10))))):
        q = rng.uniform(-1, 1, (30, 6))
        p = rng.choice([0.5, 2.0, 4.0], 30)
        mixed = model.predict_torque(q, p)
        for v in (0.5, 2.0, 4.0):
            m = p == v
            np.testing.assert_allclose(mixed[m], model.predict_torque(q[m], v), rtol=1e-12, atol=1e-12)
            h = spec.hidden(q[m]).numpy()
            np.testing.assert_allclose(mixed[m], h @ model.readout(v).T, rtol=1e-12, atol=1e-12)


def test_cpu_fast_path_threads_chunks_and_float32():
    """The fused CPU kernel equals hidden() @ W_out^T for any chunking and the threaded split;
    float32 prediction is close; Method II stays float64."""
    rng = np.random.default_rng(4)
    x = rng.uniform(-3, 3, (E.PREDICT_PARALLEL_MIN_ROWS + 777, 6))
    m = E.ELM.create(6, 300, seed=1, scaling=E.InputScaling.from_data(x))
    m.set_readout(rng.standard_normal((6, 300)))
    ref = m.hidden(x).numpy() @ m.w_out.T
    for cr in (None, 7, 64, 5000):
        np.testing.assert_allclose(m.predict(x, chunk_rows=cr), ref, rtol=1e-12, atol=1e-11)
    np.testing.assert_allclose(m.predict(x[:3]), ref[:3], rtol=1e-12, atol=1e-11)
    assert m.predict(x[:0]).shape == (0, 6)
    f32 = m.predict(x, precision="float32")
    assert f32.dtype == np.float64 and np.abs(f32 - ref).max() < 1e-4 * np.abs(ref).max()
    with pytest.raises(ValueError, match="precision"):
        m.predict(x, precision="float16")
    fixed = E.FixedPayloadModel(m, 0.0).set_precision("float32")
    assert fixed.precision == "float32"
    np.testing.assert_allclose(fixed.predict_torque(x), f32)
    spec = E.ELM.create(6, 50, seed=2, scaling=E.InputScaling.from_data(x))
    gen = E.ELM.create(1, 4, seed=3, scaling=E.InputScaling.from_data(np.array([[0.0], [5.0]])))
    gen.set_readout(rng.standard_normal((6 * 50, 4)))
    ms = E.ModelSpaceModel(spec, 6, generalist=gen).set_precision("float32")
    assert ms.precision == "float64"
