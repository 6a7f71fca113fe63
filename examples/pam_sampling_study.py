"""Why the PAM experiment samples at 0.1 s (cosim/experiments/pam/experiment.py): the figures quoted in the README.

Run: ``python examples/pam_sampling_study.py`` (about 10 s). For each sampling period it prints
how far joint 1 moves within one sample after a 1.2 V PRBS step, and the validation MSSE of the
inverse NARX11 model (back-propagation, default sensor noise) over four PRBS seeds.
"""

from __future__ import annotations

import numpy as np

from cosim.experiments import pam
from symbolic.pam2 import PAMArm


def one_sample_response(arm: PAMArm, dt: float) -> float:
    """Joint-1 displacement [rad] one sample after u1 steps 4.4 -> 5.6 V from steady state."""
    n, m = int(round(20 / dt)), int(round(10 / dt))
    u = np.tile([4.4, 4.5], (n, 1))
    u[m:, 0] = 5.6
    y = arm.simulate(u, dt, substeps=max(1, int(round(dt / 0.005)))).y
    return float(y[m + 1, 0] - y[m, 0])


def main() -> None:
    arm = PAMArm.default()
    print("| h [s] | joint-1 move in one sample [mrad] | validation MSSE one-step [V^2] | free-run [V^2] |")
    print("|---|---|---|---|")
    for dt in (0.02, 0.05, 0.1):
        move = one_sample_response(arm, dt)
        scores = []
        for seed in range(4):
            exp = pam.run_experiment(arm, seed=seed, dt=dt, substeps=max(1, int(round(dt / 0.005))))
            res = pam.identify(exp, restarts=1, seed=seed, compare=False)
            scores.append((res.scores["validation"]["one_step"].msse, res.scores["validation"]["free_run"].msse))
        s = np.array(scores)
        print(f"| {dt:g} | {1e3 * move:.2f} | {s[:, 0].min():.3g}-{s[:, 0].max():.3g} "
              f"| {s[:, 1].min():.3g}-{s[:, 1].max():.3g} |")


if __name__ == "__main__":
    main()
