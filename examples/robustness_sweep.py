"""The robustness sweep of scenario c: tracking RMS against the actual payload (0-6 kg) at three sensor-noise levels
for PD, computed torque (exact and nominal payload) and the identified feedforwards, on a local Dask cluster.

    python examples/robustness_sweep.py                 # writes out/robustness/ (rerun it to resume)
"""

from cosim.experiments.pgk6.robustness import robustness_sweep

summary = robustness_sweep()
print(f"tasks computed {summary['tasks']['computed']}, reused {summary['tasks']['reused']}; "
      f"see out/robustness/summary.md and robustness.png")
