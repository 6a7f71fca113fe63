"""A Silverbox-like stand-in data set: a forced Duffing oscillator driven by random-phase multisines, with noise.

The real benchmark this stands in for is held back; this one has the same kind: an electronic
mass-spring-damper with a cubic spring, sampled at 610.35 Hz, trained on ten periods of random-phase
odd multisines (8192 samples each) and tested on an "arrow": band-limited Gaussian noise whose
amplitude grows linearly to 1.4 times the training RMS; its last Gaussian peaks exceed the multisines' (crest factor
about 3), so the end of the test extrapolates a little, as in the original.

    m y'' + c y' + k y + k3 y^3 = u,    y measured with additive white noise

Integrated with RK4 (:func:`symbolic.integrators.rk4`, 8 sub-steps per sample, the input held over
each sample) through a casadi ``mapaccum``; nothing is stored on disk unless ``--out`` is given.

Run: ``python benchmarks/silverbox_like.py --out data.csv`` writes columns ``t [s]``, ``u [V]``, ``y [V]``.
"""

from __future__ import annotations

import argparse

import casadi as ca
import numpy as np

from symbolic.integrators import rk4

FS = 610.35  # Hz, the Silverbox sampling rate
PERIOD = 8192
N_TRAIN_PERIODS = 10
N_TEST = 20000
#: Physical parameters (SI-like units; the outputs are volts in the electronic original).
PARAMS = {"m": 1.0, "c": 2 * 0.06 * 2 * np.pi * 45.0, "k": (2 * np.pi * 45.0) ** 2, "k3": 1.0e6}


def multisine(n: int, f_max: float, rms: float, rng) -> np.ndarray:
    """One period of a random-phase odd multisine, flat amplitude up to ``f_max`` [Hz], scaled to ``rms``."""
    k = np.arange(1, n // 2)
    f = k * FS / n
    lines = k[(f <= f_max) & (k % 2 == 1)]
    t = np.arange(n) / FS
    phases = rng.uniform(0, 2 * np.pi, len(lines))
    u = np.sum(np.cos(2 * np.pi * np.outer(t, lines * FS / n) + phases), axis=1)
    return u * rms / np.std(u)


def arrow(n: int, f_max: float, peak_rms: float, rng) -> np.ndarray:
    """Band-limited Gaussian noise (FFT-filtered to ``f_max``) with an RMS growing linearly from 0 to ``peak_rms``."""
    spec = np.fft.rfft(rng.standard_normal(n))
    spec[np.fft.rfftfreq(n, 1 / FS) > f_max] = 0.0
    u = np.fft.irfft(spec, n)
    return u / np.std(u) * peak_rms * np.linspace(0.0, 1.0, n)


def simulate(u: np.ndarray, substeps: int = 8) -> np.ndarray:
    """Noise-free output ``y(k)`` of the Duffing oscillator at rest at ``k = 0``, the input held over each sample."""
    p = PARAMS
    x = ca.SX.sym("x", 2)
    uk = ca.SX.sym("u")

    def f(t, x):
        return ca.vertcat(x[1], (uk - p["c"] * x[1] - p["k"] * x[0] - p["k3"] * x[0] ** 3) / p["m"])

    step = ca.Function("duffing_step", [x, uk], [rk4(f, 0.0, x, 1.0 / FS, substeps), x[0]])
    X, Y = step.mapaccum("duffing", len(u))(ca.DM.zeros(2), ca.DM(u).T)
    return np.asarray(Y).ravel()


def make(seed: int = 0, noise_std: float = 2.0e-4, rms: float = 2500.0) -> dict:
    """The data set: ``u`` and ``y`` [V] of ``10 * 8192 + 20000`` samples, and the train/test index ranges.

    The training part is ten multisine realisations back to back (one continuous run), the test
    part the arrow, after a 2000-sample rest so that it starts near rest.
    """
    rng = np.random.default_rng(seed)
    train_u = np.concatenate([multisine(PERIOD, 200.0, rms, rng) for _ in range(N_TRAIN_PERIODS)])
    rest = np.zeros(2000)
    test_u = arrow(N_TEST, 200.0, 1.4 * rms, rng)
    u = np.concatenate([train_u, rest, test_u])
    y = simulate(u)
    y_meas = y + noise_std * rng.standard_normal(len(y))
    n_train = len(train_u)
    return {"t": np.arange(len(u)) / FS, "u": u, "y": y_meas, "y_true": y,
            "train": (0, n_train), "test": (n_train + len(rest), len(u))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="CSV file to write")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from cosim.io import write_csv

    d = make(args.seed)
    write_csv(args.out, {"t": d["t"], "u": d["u"], "y": d["y"]}, units={"t": "s", "u": "V", "y": "V"})
    print(f"wrote {args.out}: train {d['train'][0]}:{d['train'][1]}, test {d['test'][0]}:{d['test'][1]}")


if __name__ == "__main__":
    main()
