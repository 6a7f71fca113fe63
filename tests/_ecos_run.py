"""Run one FMU (FMI 2 or 3) in Ecos (ecospy, a co-simulation engine not built on fmpy) and print JSON.

Usage: python _ecos_run.py SPEC.json  where SPEC holds
``{"fmu": path, "step": seconds, "steps": n, "inputs": [{name: value}, ...], "outputs": [name, ...]}``;
``inputs[k]`` (optional) is set before step k. Prints one line ``RESULT {"rows": [[t, y...], ...]}``.
Run in a subprocess so that a crash in the importer is a failed test, not a dead test session.
"""

import json
import sys

from cosim.runtime.engines import import_ecospy

# no LD_LIBRARY_PATH: import_ecospy loads oneTBB from PyPI's tbb package where the system has none
ecospy = import_ecospy()
EcosSimulation, EcosSimulationStructure = ecospy.EcosSimulation, ecospy.EcosSimulationStructure


def main(spec_path: str) -> int:
    with open(spec_path) as fh:
        spec = json.load(fh)
    structure = EcosSimulationStructure()
    structure.add_model("dut", spec["fmu"])
    rows = []
    inputs = spec.get("inputs", [])
    with EcosSimulation(structure=structure, step_size=float(spec["step"])) as sim:
        sim.init()
        for k in range(int(spec["steps"])):
            for name, value in (inputs[k] if k < len(inputs) else {}).items():
                sim.set_real(f"dut::{name}", float(value))
            sim.step()
            rows.append([sim.get_time()] + [sim.get_real(f"dut::{n}") for n in spec["outputs"]])
        sim.terminate()
    print("RESULT " + json.dumps({"rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
