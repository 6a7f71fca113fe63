"""Why 100 back-propagation iterations do not reach seed 001's MSSE (0.002659) on the simulated PAM arm: a measurement.

Run:  python benchmarks/bench_pam_bp.py [--seeds 5] [--long 5000]

The inverse NARX11 model of seed 001 (8 inputs, 5 tanh, 2 linear outputs; 40-80 s of the PRBS
experiment of :func:`cosim.experiments.pam.experiment.run_experiment`, PRBS seed 0) is trained by the
variants of back-propagation that a fair reading of the paper allows: min-max scaling to [-1, 1] of
inputs and outputs (MATLAB's ``mapminmax``) or unscaled inputs in degrees and newtons, constant
learning rate and momentum over a grid, MATLAB's adaptive rate (``traingdx``), Nguyen-Widrow or
uniform initial weights, per-sample (incremental) back-propagation for 100 epochs, and
Levenberg-Marquardt. For each: the training MSSE of eq. (6) (scaled voltages, the final model,
one-step) after 100 iterations, median and range over ``--seeds`` initial weight sets, and the
iterations the adaptive rule needs to reach the paper's value. The persistence predictor
``u(k) = u(k-1)`` (an input of the model) is the floor a network reaches by copying that input.
"""

from __future__ import annotations

import argparse

import numpy as np

from cosim.experiments.pam import PAPER_MSSE, TRAIN_WINDOW, inverse_data, run_experiment
from cosim.identification import fann
from cosim.identification.narx import NARX

NARX11 = dict(input_lags=2, output_lags=1, input_delay=0, hidden=5, activation="tanh")


def training_msse(model: NARX, Z, U) -> float:
    Zs, Us = model._scaled(Z, U)
    X, T = model.spec_.build(Zs, Us)
    e = fann.forward(model.weights_, X, "tanh") - T
    return float(np.sum(e * e) / (2 * len(e)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--long", type=int, default=5000, help="iterations of the long adaptive run")
    args = ap.parse_args()
    t, Z, U = inverse_data(run_experiment(seed=0))
    mask = (t >= TRAIN_WINDOW[0] - 1e-9) & (t < TRAIN_WINDOW[1] - 1e-9)
    Z, U = Z[mask], U[mask]
    degrees = [(-np.pi / 180, np.pi / 180)] * 2 + [(-1.0, 1.0)]  # declared: 1 deg and 1 N per scaled unit

    variants = {"bp lr 0.5, momentum 0.5 (pipeline)": dict(method="bp", learning_rate=0.5, momentum=0.5)}
    for lr in (0.1, 0.5, 1.0):
        for mc in (0.0, 0.9):
            variants[f"bp lr {lr}, momentum {mc}"] = dict(method="bp", learning_rate=lr, momentum=mc)
    variants.update({
        "bp traingdx (lr 0.01 adaptive, momentum 0.9)": dict(method="bp", learning_rate=0.01, momentum=0.9,
                                                              adaptive=True),
        "bp traingdx, Nguyen-Widrow init": dict(method="bp", learning_rate=0.01, momentum=0.9, adaptive=True,
                                                init="nguyen-widrow"),
        "bp traingdx, inputs in deg and N (unscaled)": dict(method="bp", learning_rate=0.01, momentum=0.9,
                                                             adaptive=True, input_range=degrees),
        "incremental bp, 100 epochs, lr 0.02": dict(method="online", learning_rate=0.02),
        "Levenberg-Marquardt": dict(method="lm"),
    })
    u_scaled = NARX(**NARX11, method="bp", max_iter=1).fit(Z, U)._scaled(Z, U)[1]
    persistence = float(np.sum((u_scaled[1:] - u_scaled[:-1]) ** 2) / (2 * (len(U) - 1)))
    print(f"\ntraining MSSE (scaled), {args.seeds} initial weight sets, 100 iterations; paper {PAPER_MSSE}; "
          f"persistence u(k) = u(k-1): {persistence:.4f}\n")
    print("| variant | median MSSE | min .. max | vs paper |")
    print("|---|---:|---:|---:|")
    for name, kw in variants.items():
        vals = []
        for seed in range(args.seeds):
            m = NARX(**NARX11, max_iter=100, random_state=seed, **kw).fit(Z, U)
            vals.append(np.nan if m.diverged_ else training_msse(m, Z, U))
        v = np.array(vals)
        print(f"| {name} | {np.nanmedian(v):.4g} | {np.nanmin(v):.4g} .. {np.nanmax(v):.4g} | "
              f"{np.nanmedian(v) / PAPER_MSSE:.1f}x |")
    for name, kw in (("traingdx, min-max", {}), ("traingdx, deg and N", {"input_range": degrees})):
        m = NARX(**NARX11, method="bp", learning_rate=0.01, momentum=0.9, adaptive=True, max_iter=args.long,
                 random_state=0, **kw).fit(Z, U)
        curve = np.array(m.loss_curve_)
        hit = np.flatnonzero(curve <= PAPER_MSSE)
        reach = f"after {hit[0] + 1} iterations" if len(hit) else f"not within {args.long} (MSSE {curve[-1]:.4g})"
        print(f"\n{name}: the paper's MSSE is reached {reach}")


if __name__ == "__main__":
    main()
