"""lab.trainer.solver: the ridge readout (Eq. 3) against an independent least-squares solution."""
import numpy as np
import pytest
import torch

from lab.trainer.solver import ridge_readout


@pytest.mark.parametrize("lam", [1e-6, 1e-2, 3.0])
def test_ridge_readout_matches_lstsq_on_augmented_system(lam):
    rng = np.random.default_rng(1)
    h = rng.uniform(0, 1, (50, 12))
    t = rng.standard_normal((50, 3))
    w = ridge_readout(torch.as_tensor(h), torch.as_tensor(t), lam).numpy()
    # min ||H W^T - T||^2 + lam ||W||^2 == lstsq of [H; sqrt(lam) I] W^T = [T; 0]
    a = np.vstack([h, np.sqrt(lam) * np.eye(12)])
    rhs = np.vstack([t, np.zeros((12, 3))])
    ref = np.linalg.lstsq(a, rhs, rcond=None)[0].T
    np.testing.assert_allclose(w, ref, rtol=1e-8, atol=1e-10)


def test_ridge_eigh_fallback_on_singular_gram():
    h = np.ones((10, 4))  # rank 1
    t = np.arange(10.0)[:, None]
    w = ridge_readout(torch.as_tensor(h), torch.as_tensor(t), 0.0).numpy()
    # minimum-norm solution of a rank-1 system: W spread evenly over the 4 identical columns
    np.testing.assert_allclose(w, np.full((1, 4), t.mean() / 4), rtol=1e-10)
