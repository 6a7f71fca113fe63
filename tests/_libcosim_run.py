"""Run one FMU in libcosim (the Open Simulation Platform's importer, not built on fmpy) and print JSON.

Usage: python _libcosim_run.py SPEC.json  where SPEC holds
``{"fmu": path, "step": seconds, "steps": n, "initial": {vr: value}, "inputs": [[{vr: value}], ...],
"outputs": [vr, ...]}``; ``inputs[k]`` (optional) is applied before step k. Prints one line
``RESULT {"rows": [[t, y...], ...]}``. Run in a subprocess so that a crash in the importer is a failed
test, not a dead test session.
"""

import json
import sys

from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimManipulator import CosimManipulator
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave


def main(spec_path: str) -> int:
    with open(spec_path) as fh:
        spec = json.load(fh)
    log_output_level(CosimLogLevel.ERROR)
    step_ns = int(round(spec["step"] * 1e9))
    execution = CosimExecution.from_step_size(step_size=step_ns)
    slave = CosimLocalSlave(fmu_path=spec["fmu"], instance_name="dut")
    index = execution.add_local_slave(local_slave=slave)
    if index < 0:
        print("RESULT " + json.dumps({"error": "add_local_slave failed"}))
        return 3
    for vr, value in spec.get("initial", {}).items():
        execution.real_initial_value(index, int(vr), float(value))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    manipulator = CosimManipulator.create_override()
    execution.add_manipulator(manipulator)
    outputs = [int(v) for v in spec["outputs"]]
    inputs = spec.get("inputs", [])
    rows = []
    for k in range(int(spec["steps"])):
        if k < len(inputs) and inputs[k]:
            refs = [int(v) for v in inputs[k]]
            manipulator.slave_real_values(index, refs, [float(inputs[k][str(v)]) for v in refs])
        if not execution.step():
            print("RESULT " + json.dumps({"error": f"step {k} failed", "rows": rows}))
            return 4
        t = execution.status().current_time * 1e-9
        rows.append([t] + list(observer.last_real_values(index, outputs)))
    print("RESULT " + json.dumps({"rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
