"""The peer of ``bench_simerr.py``: jax-sysid's residual RNN (linear ARX initialisation in balanced form, nx = 10,
L-BFGS on simulation error with the initial state optimised), run in a separate environment.

jax-sysid is not a dependency of this project; install it in a venv outside the repository and run
this script with that venv's Python (``bench_simerr.py --peer-python`` does it)::

    python3 -m venv /work/wt/simerr-peer && /work/wt/simerr-peer/bin/pip install jax-sysid
    /work/wt/simerr-peer/bin/python benchmarks/peer_jax_sysid.py data.npz --nx 10 --lbfgs 2000

Reads an NPZ with ``u``, ``y``, ``train`` (a, b) and ``test`` (c, d); prints one JSON line with the
free-run RMSE on the test range (initial state estimated by jax-sysid's ``learn_x0`` on the test
data) and the training time. Only numpy, scipy and jax-sysid are imported.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import scipy.linalg as sla


def arx_state_space(U, Y, na, nb):
    """Least-squares ARX(na, nb) with u(k) .. u(k-nb+1) and y(k-1) .. y(k-na) (SISO), as (A, B, C, D)."""
    k0 = max(na, nb - 1)
    rows = [np.concatenate([U[k - np.arange(nb)], Y[k - 1 - np.arange(na)]]) for k in range(k0, len(U))]
    X = np.array(rows)
    theta, *_ = np.linalg.lstsq(X, Y[k0:], rcond=None)
    b, a = theta[:nb], theta[nb:]
    n = max(na, nb - 1)
    a = np.concatenate([a, np.zeros(n - na)])
    b = np.concatenate([b, np.zeros(n + 1 - nb)])
    # y(k) = sum a_i y(k-i) + sum b_j u(k-j): observer canonical form with feedthrough b_0
    A = np.zeros((n, n))
    A[:, 0] = a
    A[:-1, 1:] = np.eye(n - 1)
    B = (b[1:] + a * b[0])[:, None]
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    D = np.array([[b[0]]])
    return A, B, C, D


def balanced(A, B, C):
    """Square-root balanced realisation (stable A): T such that both Gramians equal diag(hsv)."""
    Wc = sla.solve_discrete_lyapunov(A, B @ B.T)
    Wo = sla.solve_discrete_lyapunov(A.T, C.T @ C)
    Lc = np.linalg.cholesky(Wc + 1e-12 * np.eye(len(A)))
    Lo = np.linalg.cholesky(Wo + 1e-12 * np.eye(len(A)))
    Uu, s, Vt = np.linalg.svd(Lo.T @ Lc)
    S = np.diag(s ** -0.5)
    T = Lc @ Vt.T @ S
    Ti = S @ Uu.T @ Lo.T
    return Ti @ A @ T, Ti @ B, C @ T


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("--nx", type=int, default=10)
    ap.add_argument("--hidden", type=int, default=10)
    ap.add_argument("--lbfgs", type=int, default=2000)
    ap.add_argument("--adam", type=int, default=0)
    args = ap.parse_args()
    import jax
    import jax.numpy as jnp
    from jax_sysid.models import Model

    jax.config.update("jax_enable_x64", True)
    d = np.load(args.data)
    u, y = d["u"], d["y"]
    a, b = d["train"]
    c, e = d["test"]
    um, us = u[a:b].mean(), u[a:b].std()
    ym, ys = y[a:b].mean(), y[a:b].std()
    U = ((u - um) / us)[:, None]
    Y = ((y - ym) / ys)[:, None]
    t0 = time.perf_counter()
    A, B, C, D = arx_state_space(U[a:b, 0], Y[a:b, 0], args.nx, args.nx)
    A, B, C = balanced(A, B, C)
    nx, nh = args.nx, args.hidden
    rng = np.random.default_rng(0)

    def state_fcn(x, u, p):
        A, B, C, D, W1, W2, W3, b1, W4, W5, W6, b2 = p
        return A @ x + B @ u + W3 @ jnp.tanh(W1 @ x + W2 @ u + b1)

    def output_fcn(x, u, p):
        A, B, C, D, W1, W2, W3, b1, W4, W5, W6, b2 = p
        return C @ x + D @ u + W6 @ jnp.tanh(W4 @ x + W5 @ u + b2)

    model = Model(nx, 1, 1, state_fcn=state_fcn, output_fcn=output_fcn)
    small = 0.1
    model.init(params=[A, B, C, D, small * rng.standard_normal((nh, nx)), small * rng.standard_normal((nh, 1)),
                       np.zeros((nx, nh)), np.zeros(nh), small * rng.standard_normal((nh, nx)),
                       small * rng.standard_normal((nh, 1)), np.zeros((1, nh)), np.zeros(nh)])
    model.loss(rho_x0=1e-4, rho_th=1e-6)
    model.optimization(adam_epochs=args.adam, lbfgs_epochs=args.lbfgs, iprint=-1)
    model.fit(Y[a:b], U[a:b])
    seconds = time.perf_counter() - t0
    x0 = model.learn_x0(U[c:e], Y[c:e], verbosity=False)
    Yh, _ = model.predict(x0, U[c:e])
    yh = np.asarray(Yh)[:, 0] * ys + ym
    rmse = float(np.sqrt(np.mean((yh - y[c:e]) ** 2)))
    print(json.dumps({"method": f"jax-sysid residual RNN nx={nx} (ARX init, balanced), L-BFGS {args.lbfgs}",
                      "test_rmse": rmse, "seconds": seconds}))


if __name__ == "__main__":
    main()
