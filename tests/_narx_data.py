"""Test data of a known NARX system and the streaming reference run, shared by the NARX tests."""

from __future__ import annotations

import numpy as np

from cosim.identification import fann


def teacher_data(N=600, seed=0, n_h=4):
    """Data from a known NARX network (2 inputs, 2 outputs, lags 1/1, delay 1): the system to recover."""
    rng = np.random.default_rng(seed)
    w = fann.init_weights(4, n_h, 2, 123)
    w["W2"] *= 0.6
    t = np.arange(N)
    U = np.column_stack([np.sin(0.05 * t) + 0.3 * rng.standard_normal(N),
                         np.cos(0.031 * t) + 0.3 * rng.standard_normal(N)])
    Y = np.zeros((N, 2))
    for k in range(1, N):
        Y[k] = fann.forward(w, np.concatenate([U[k - 1], Y[k - 1]])[None], "tanh")[0]
    return U, Y


def stream_run(stream, U, Y, feedback, y0):
    """``stream.step`` over the samples, fed the measured ``Y[k-1]`` or its own last output (``y0`` before ``k = 0``)."""
    out, prev = [], np.asarray(y0, dtype=float)
    for k in range(len(U)):
        yk = stream.step(U[k], prev)
        out.append(yk)
        prev = Y[k] if feedback == "measured" else yk
    return np.array(out)
