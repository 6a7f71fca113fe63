"""The spread over PRBS seeds of the PAM identification, and what the excitation costs the feedforward (figures of the README).

Run: ``python examples/pam_seed_spread.py`` (about 5 s). Prints, for PRBS seeds 0-4 with the
default experiment (sensor noise on), the validation figures of the inverse NARX11 model trained
by back-propagation (the paper's method) and by Levenberg-Marquardt; then, on scenario d's
reference, the RMS voltage error of the feedforward of a model trained on the two-level PRBS and
on the APRBS, and the RMS angle error of the arm left at the neutral 5 V.
"""

from __future__ import annotations

import numpy as np

from cosim.experiments import pam


def _span(values) -> str:
    return f"{np.min(values):.3g}-{np.max(values):.3g}"


def main() -> None:
    bp, lm = [], []
    for seed in range(5):
        res = pam.identify(pam.run_experiment(seed=seed), compare=True)
        v = res.scores["validation"]
        bp.append([*v["one_step"].snr_db, *v["free_run"].snr_db, res.msse_scaled["validation"]["one_step"]])
        c = res.comparison["lm"]
        lm.append([c["training_msse_scaled"], *c["validation_snr_db_one_step"], *c["validation_max_error_V_one_step"]])
    bp, lm = np.array(bp), np.array(lm)
    print("| method (PRBS seeds 0-4) | SNR one-step u1 / u2 [dB] | SNR free-run u1 / u2 [dB] | scaled MSSE one-step |")
    print("|---|---|---|---|")
    print(f"| back-propagation | {_span(bp[:, 0])} / {_span(bp[:, 1])} | {_span(bp[:, 2])} / {_span(bp[:, 3])} "
          f"| {_span(bp[:, 4])} |")
    print(f"\nLevenberg-Marquardt: training MSSE (scaled) {_span(lm[:, 0])}, validation SNR one-step "
          f"{_span(lm[:, 1])} dB (u1) / {_span(lm[:, 2])} dB (u2), max error one-step {_span(lm[:, 3])} V (u1) / "
          f"{_span(lm[:, 4])} V (u2)")
    ref = pam.pam_reference()
    for amplitude, name in (("binary", "PRBS"), ("uniform", "APRBS")):
        model = pam.identify(pam.run_experiment(amplitude=amplitude), compare=False).model
        err = np.sqrt(np.mean((pam.feedforward(model, ref) - ref.u_ideal) ** 2, axis=0))
        print(f"feedforward of the {name}-trained model: RMS voltage error {err[0]:.3f} / {err[1]:.3f} V (u1 / u2)")
    arm = pam.scenario_d().arm
    y = arm.simulate(np.full_like(ref.u_ideal, 5.0), ref.dt, substeps=20).y[:, :2]
    rms = np.sqrt(np.mean((y - ref.y_ref[:, :2]) ** 2, axis=0))
    print(f"no control (5 V held): RMS angle error {rms[0]:.4f} / {rms[1]:.4f} rad (joint 1 / 2)")


if __name__ == "__main__":
    main()
