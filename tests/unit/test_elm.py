"""shared.elm: the forward pass (Eq. 2), input scaling, nested hidden layers, the CPU kernel."""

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


def test_cpu_fast_path_threads_chunks_and_float32():
    """The fused CPU kernel equals hidden() @ W_out^T for any chunking and the threaded split;
    float32 prediction is close."""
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
