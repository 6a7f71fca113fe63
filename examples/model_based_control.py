"""Scenario c: PD + NARX-ONNX feedforward vs PD + computed-torque FMU vs PD alone.

    python examples/model_based_control.py              # writes out/model-based-control/
"""

from cosim.experiments.pgk6 import CONTROLLERS, model_based_control

summary = model_based_control()
for variant, rms in summary["rms"].items():
    cells = ", ".join(f"{c}: {1e3 * rms[c]['position_m']:.3f} mm" for c in CONTROLLERS)
    print(f"{variant:8s} {cells}")
