"""Scenario a: the paper's motor forces through the PGK6_InverseDynamics FMU.

    python examples/inverse_dynamics_data.py            # writes out/inverse-dynamics-data/
"""

from cosim.experiments.pgk6 import inverse_dynamics_data

summary = inverse_dynamics_data()  # builds (or reuses) the FMUs, runs the six trajectories
for name, tr in summary["trajectories"].items():
    print(f"{name}: max |Qm_FMU - Qm_python| = {tr['max_abs_error_vs_python_N']:.2e} N")
