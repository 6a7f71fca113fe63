"""Wire your own FMU into a system in a few lines: a PI controller (Python) closing the loop around an FMU.

    python examples/own_fmu.py [path/to/your.fmu]

Without an argument a small first-order FMU (x' = a x + b u, y = x) is built with the
toolkit's FMU pipeline. Wiring mistakes (unknown signal, wrong size, unit mismatch, an input
connected twice) are refused before the run with every problem listed.
"""

import sys

import numpy as np

from cosim.io import atomic_output_dir
from cosim.runtime.blocks import FMUBlock, Port, PythonBlock
from cosim.runtime.system import System, WiringError


def demo_fmu():
    import casadi as ca

    from fmus.build import build_fmu
    from fmus.model import FmuModel
    from fmus.variables import Signal

    x, u, p = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 2)
    return build_fmu(FmuModel(
        name="FirstOrder", f=ca.Function("f", [x, u, p], [p[0] * x + p[1] * u]), g=ca.Function("g", [x, u, p], [x]),
        states=(Signal("x", "m", start=0.0),), inputs=(Signal("u", "m", min=-100, max=100),),
        parameters=(Signal("a", "1/s", start=-1.0, min=-100, max=100), Signal("b", "1/s", start=2.0, min=-100, max=100)),
        outputs=(Signal("y", "m"),)), 2)


path = sys.argv[1] if len(sys.argv) > 1 else demo_fmu()
plant = FMUBlock(path, "plant")                       # ports, units and feedthrough come from the FMU
print(plant)

# a PI controller tracking y_ref = 1 m: state = integral of the error
pi = PythonBlock("pi", updfcn=lambda t, x, u, p: np.array([1.0 - u[0]]),
                 outfcn=lambda t, x, u, p: [p["kp"] * (1.0 - u[0]) + p["ki"] * x[0]],
                 inputs=[Port("y", 1, "m")], outputs=[Port("u", 1, "m")], x0=[0.0], params={"kp": 2.0, "ki": 5.0})

system = System([plant, pi], [("plant.y", "pi.y"), ("pi.u", "plant.u")])
results = system.run(t_end=5.0, h=0.01)
print(f"y(5 s) = {results['plant.y'][-1]:.4f} m")
with atomic_output_dir("out/own_fmu") as out:              # both files, or neither if a write fails
    results.to_csv(out / "results.csv")
    results.plot(out / "results.png", ["plant.y", "pi.u"])

try:
    System([plant, pi], [("plant.y", "pi.y"), ("pi.u", "plant.w")]).run(t_end=1.0, h=0.01)
except WiringError as exc:
    print(exc)
