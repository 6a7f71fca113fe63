"""How far independent engines are from this master on direct feedthrough: one SSP file, three engines.

Two 6-PGK systems with the same feedthrough path (the plant's pose and velocity into the
inverse-dynamics FMU, its motor forces back into the plant) are exported to SSP and run by this
master (Jacobi), Ecos and libcosim, each engine in a subprocess (``cosim ssp run``):

- ``rest``: the platform held at trajectory 5's start pose, the inverse-dynamics FMU cancelling
  gravity (the FMU-only part of ``benchmarks/bench_cosim.py``);
- ``glide``: the platform started at home with 0.02 m/s along X and 0.1 rad/s in yaw, the
  inverse-dynamics FMU demanding zero acceleration, so that the exact motion is uniform.

For each system and signal group the script prints the largest difference between two engines,
and that difference relative to the group's largest value. Run::

    python examples/ssp_engines.py [--t-end 1] [--h 1e-3]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from cosim.experiments.pgk6.wiring import pgk6_fmus, pgk6_ports
from cosim.runtime.blocks import FMUBlock
from cosim.runtime.results import Results
from cosim.runtime.ssp import export_ssp
from cosim.runtime.system import System
from symbolic.conventions import POSE_NAMES
from symbolic.pgk6 import Robot
from symbolic.pgk6.trajectories import paper_trajectories

ENGINES = {"ours": ("cosim", "--method", "jacobi"), "ecos": ("ecos",), "libcosim": ("libcosim",)}
GROUPS = {"pose": "plant.pose", "vel": "plant.vel", "Qm": "invdyn.Qm"}


def _system(plant_path, id_path, start: dict) -> System:
    plant = FMUBlock(plant_path, "plant", ports=pgk6_ports("plant"), parameters=start)
    inv = FMUBlock(id_path, "invdyn", ports=pgk6_ports("inverse_dynamics"))
    return System([plant, inv], [("plant.pose", "invdyn.pose"), ("plant.vel", "invdyn.vel"),
                                 ("invdyn.Qm", "plant.Qm")])


def _run(ssp: Path, engine: tuple, out: Path) -> Results:
    cmd = [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())", "ssp", "run", str(ssp),
           "--engine", *engine, "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, text=True,
                   env={k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"})
    return Results.from_csv(out / "results.csv")


def _group(res: Results, prefix: str) -> np.ndarray:
    return np.column_stack([res[c] for c in res.column_names if c.startswith(prefix + "_")])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=1.0, help="simulated time in s")
    ap.add_argument("--h", type=float, default=1e-3, help="macro step in s")
    args = ap.parse_args(argv)
    robot = Robot.default()
    plant_path, id_path = pgk6_fmus(robot, 2)
    rest = {f"pose_{n}": float(v) for n, v in zip(POSE_NAMES, paper_trajectories(robot)[4].pose[0])}
    glide = {f"pose_{n}": float(v) for n, v in zip(POSE_NAMES, robot.params.home_pose)}
    glide.update(vel_X=0.02, vel_psi=0.1)
    tmp = Path(tempfile.mkdtemp(prefix="ssp_engines_"))
    print(f"h = {args.h:g} s, {args.t_end:g} s simulated: max |a - b| per signal group (m and rad, m/s and rad/s, "
          "N), and in brackets relative to the group's largest value\n")
    print(f"{'system':<7} {'engines':<17} " + " ".join(f"{g:>20}" for g in GROUPS))
    for label, start in (("rest", rest), ("glide", glide)):
        ssp = export_ssp(_system(plant_path, id_path, start), tmp / f"{label}.ssp", stop_time=args.t_end,
                         step_size=args.h)
        res = {name: _run(ssp, engine, tmp / f"{label}_{name}") for name, engine in ENGINES.items()}
        for a, b in (("ours", "ecos"), ("ours", "libcosim"), ("ecos", "libcosim")):
            cells = []
            for prefix in GROUPS.values():
                x, y = _group(res[a], prefix), _group(res[b], prefix)
                diff, scale = np.abs(x - y).max(), np.abs(x).max()
                cells.append(f"{diff:9.1e} ({diff / scale:7.1e})" if scale > 1e-9 else f"{diff:9.1e} (   -   )")
            print(f"{label:<7} {a + ' - ' + b:<17} " + " ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
