"""The study's C time loops (cosim/identification/study/engine.py) against the numpy reference of fann."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.identification import fann
from cosim.identification.study import engine


def stack(rng, B, n_x, n_h, n_y, hidden_mask=None, input_mask=None):
    w = {"W1": rng.uniform(-0.5, 0.5, (B, n_h, n_x)), "b1": rng.uniform(-0.5, 0.5, (B, n_h)),
         "W2": rng.uniform(-0.5, 0.5, (B, n_y, n_h)), "b2": rng.uniform(-0.5, 0.5, (B, n_y))}
    if hidden_mask is not None:  # padding as the study makes it: zero weights
        w["W1"] *= hidden_mask[:, :, None]
        w["b1"] *= hidden_mask
        w["W2"] *= hidden_mask[:, None, :]
    if input_mask is not None:
        w["W1"] *= input_mask[:, None, :]
    return w


@pytest.mark.parametrize("activation", ["tanh", "rbf"])
@pytest.mark.parametrize("grouped", [False, True])
def test_online_run_is_the_numpy_loop(activation, grouped):
    # moderate learning rates: there the on-line dynamics do not amplify rounding (see test_study)
    rng = np.random.default_rng(3)
    B, N, n_x, n_h, n_y, G = 24, 300, 9, 5, 3, 3
    hm = (rng.uniform(size=(B, n_h)) > 0.3).astype(float)
    im = (rng.uniform(size=(B, n_x)) > 0.3).astype(float)
    w = stack(rng, B, n_x, n_h, n_y, hm, im)
    X = rng.standard_normal((G, N, n_x) if grouped else (N, n_x))
    T = 0.3 * rng.standard_normal((G, N, n_y) if grouped else (N, n_y))
    kw = dict(hidden_mask=hm, input_mask=im, start=rng.integers(0, 4, B), limit=50.0,
              groups=rng.integers(0, G, B) if grouped else None)
    gamma = np.linspace(0.01, 0.3, B)
    ref, ours = fann.online_run(w, X, T, gamma, activation, **kw), engine.online_run(w, X, T, gamma, activation, **kw)
    np.testing.assert_array_equal(ours.diverged, ref.diverged)
    np.testing.assert_allclose(ours.sq_error, ref.sq_error, rtol=1e-12)
    for k in ("W1", "b1", "W2", "b2"):
        np.testing.assert_allclose(ours.weights[k], ref.weights[k], rtol=1e-12, atol=1e-13, err_msg=k)
    for k in w:  # the initial weights are not modified
        assert not np.shares_memory(ours.weights[k], w[k])


def test_divergence_freezes_the_network_as_the_numpy_loop_does():
    rng = np.random.default_rng(5)
    B, N = 6, 200
    w = stack(rng, B, 4, 3, 2)
    X, T = 3.0 * rng.standard_normal((N, 4)), 3.0 * rng.standard_normal((N, 2))
    gamma = np.array([0.01, 0.02, 40.0, 0.03, 80.0, 0.01])  # two learning rates that blow up at once
    ref, ours = fann.online_run(w, X, T, gamma, "tanh", limit=1e3), engine.online_run(w, X, T, gamma, "tanh", limit=1e3)
    assert ref.diverged.tolist() == [False, False, True, False, True, False]
    np.testing.assert_array_equal(ours.diverged, ref.diverged)
    assert np.isnan(ours.sq_error[ours.diverged]).all() and np.isfinite(ours.sq_error[~ours.diverged]).all()
    for k in ("W1", "b1", "W2", "b2"):
        assert not ours.weights[k][ours.diverged].any()  # frozen at zero
        np.testing.assert_allclose(ours.weights[k], ref.weights[k], rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("activation", ["tanh", "rbf"])
@pytest.mark.parametrize("grouped", [False, True])
def test_freerun_is_the_numpy_loop(activation, grouped):
    rng = np.random.default_rng(7)
    B, N, n_xu, n_h, n_y, G, k0 = 10, 150, 4, 4, 2, 2, 3
    cols = [(0, 1), (1, 1), (0, 2), (1, 3)]
    hm = (rng.uniform(size=(B, n_h)) > 0.25).astype(float)
    w = stack(rng, B, n_xu + len(cols), n_h, n_y, hm)
    w["W1"][:, :, n_xu:] *= 0.3  # mild feedback: the simulations stay finite
    shape = (G,) if grouped else ()
    Xu, Y0, Yr = (rng.standard_normal(shape + s) for s in ((N, n_xu), (k0, n_y), (N, n_y)))
    kw = dict(hidden_mask=hm, start=rng.integers(0, 5, B), Y_rest=Yr, groups=rng.integers(0, G, B) if grouped else None)
    ref = fann.freerun_batch(w, Xu, Y0, cols, activation, **kw)
    ours = engine.freerun_batch(w, Xu, Y0, cols, activation, **kw)
    assert np.isfinite(ref).all()
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-14)


def test_freerun_that_blows_up_is_nan_throughout():
    rng = np.random.default_rng(9)
    w = stack(rng, 3, 3, 2, 1)
    w["W2"][1, 0, 0] = np.inf  # network 1's weights left the finite range (a bounded layer cannot blow up)
    Xu, Y0 = rng.standard_normal((400, 2)), np.ones((1, 1))
    ref = fann.freerun_batch(w, Xu, Y0, [(0, 1)], "tanh")
    ours = engine.freerun_batch(w, Xu, Y0, [(0, 1)], "tanh")
    assert np.isnan(ref[1]).all() and np.isfinite(ref[[0, 2]]).all()
    np.testing.assert_array_equal(np.isnan(ours).all(axis=(1, 2)), np.isnan(ref).all(axis=(1, 2)))
    np.testing.assert_allclose(ours[[0, 2]], ref[[0, 2]], rtol=1e-12)


def test_bad_arguments():
    rng = np.random.default_rng(0)
    w = stack(rng, 2, 3, 2, 1)
    X, T = np.zeros((5, 3)), np.zeros((5, 1))
    with pytest.raises(ValueError, match="activation must be one of"):
        engine.online_run(w, X, T, 0.1, "relu")
    with pytest.raises(ValueError, match="masked regressor columns of W1"):
        engine.online_run(w, X, T, 0.1, "tanh", input_mask=np.array([[1.0, 0.0, 1.0], [1.0, 1.0, 1.0]]))
    with pytest.raises(ValueError, match="do not match weights"):
        engine.online_run(w, np.zeros((5, 4)), T, 0.1, "tanh")
    with pytest.raises(ValueError, match="must be 3-D"):
        engine.online_run(w, X, T, 0.1, "tanh", groups=[0, 0])
    with pytest.raises(ValueError, match="start needs Y_rest"):
        engine.freerun_batch(w, np.zeros((5, 2)), np.zeros((1, 1)), [(0, 1)], "tanh", start=[0, 1])
