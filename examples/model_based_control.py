"""Scenario c, the main job: feedforwards identified on excitation data (on-line in the loop and in batch: NARX on
pose lags, and the hybrid physics + NARX residual), still learning while they track, against PD alone and computed
torque with the exact and the nominal payload; nominal, with sensor noise and with a heavier payload.

    python examples/model_based_control.py              # writes out/model-based-control/
"""

from cosim.experiments.pgk6 import CONTROLLERS, model_based_control

summary = model_based_control()
for variant, rms in summary["rms"].items():
    cells = ", ".join(f"{c}: {1e3 * rms[c]['position_m']:.3f} mm / {1e3 * rms[c]['orientation_rad']:.3f} mrad"
                      for c in CONTROLLERS)
    print(f"{variant:8s} {cells}")
for target, check in summary["targets"].items():
    print(f"{target}: {'met' if check.get('met', all(v['met'] for v in check.values())) else 'missed'}")
