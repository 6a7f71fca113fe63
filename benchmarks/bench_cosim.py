"""Benchmark of the co-simulation master: us per macro step and real-time factor of scenario c at 1 kHz.

Prints, for each configuration, the median over repeats of the wall time per macro step, the
real-time factor (simulated time / wall time) and the ratio to the baseline measured in the
same run (the FMU-only part -- plant and inverse-dynamics FMUs -- in our master); then the
per-block breakdown of the scenario c systems (profiled run), and the same FMU-only part
exported to SSP and run by independent engines (Ecos through ecospy, libcosim through
libcosimpy, each in a subprocess; an engine that is not installed is reported as such).
The 1 ms NARX configuration runs twice: with the identifier's default engine (the compiled
per-sample update of ``cosim.identification.online``) and with the previous one (``partial_fit`` in
chunks), so the two engines are compared in the same run.

Run::

    /work/.venv/bin/python benchmarks/bench_cosim.py [--t-end 5] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _identifier(traj, rate, engine):
    """Scenario c's on-line identifier with the given learning engine (see ``cosim.identification.blocks.ENGINES``)."""
    from cosim.identification.blocks import IdentifierBlock
    from cosim.experiments.pgk6.online_identification import IdentificationOptions, identifier_block, signal_ranges

    blk = identifier_block(IdentificationOptions(), traj, rate=rate)
    if engine == blk.engine:
        return blk
    urange, yrange = signal_ranges(traj)
    return IdentifierBlock(blk.name, blk.estimator, input_range=urange, output_range=yrange,
                           input_units=blk.inputs[0].unit, output_units=blk.inputs[1].unit, chunk=blk.chunk,
                           rate=blk.rate, engine=engine)


def _systems(t_end, h, onnx_paths, robot, plant_path, id_path):
    from cosim.runtime.blocks import FMUBlock
    from cosim.control.pd import design_pd
    from cosim.identification.blocks import NarxOnnxBlock
    from cosim.runtime.system import System
    from cosim.experiments.pgk6.wiring import closed_loop, pgk6_ports, plant_block, reference_source
    from symbolic.pgk6.trajectories import paper_trajectories

    traj = paper_trajectories(robot)[4]
    gains = design_pd(robot)
    ref, _ = reference_source(traj, t_end)

    def fmu_only():
        # the inverse-dynamics FMU cancels gravity and Coriolis forces of the plant (zero acceleration
        # demand), so the platform rests at the trajectory's start pose: two coupled FMUs, no Python block
        start = {f"pose_{n}": float(v) for n, v in zip(("X", "Y", "Z", "psi", "phi", "theta"), traj.pose[0])}
        plant = FMUBlock(plant_path, "plant", ports=pgk6_ports("plant"), parameters=start)
        inv = FMUBlock(id_path, "invdyn", ports=pgk6_ports("inverse_dynamics"))
        return System([plant, inv], [("plant.pose", "invdyn.pose"), ("plant.vel", "invdyn.vel"),
                                     ("invdyn.Qm", "plant.Qm")])

    def pd():
        return closed_loop(plant_block(plant_path, traj, robot.params.payload_mass), gains, ref)

    def ct():
        inv = FMUBlock(id_path, "invdyn", ports=pgk6_ports("inverse_dynamics"))
        return closed_loop(plant_block(plant_path, traj, robot.params.payload_mass), gains, ref,
                            ff=(inv, [("ref.pose", "pose"), ("ref.vel", "vel"), ("ref.acc", "acc")], "Qm"))

    def narx(rate, engine="compiled"):
        def make():
            blk = NarxOnnxBlock(onnx_paths[rate], "narx", feedback="measured", u0=traj.pose[0], y0=traj.Qm[0], rate=rate)
            ident = _identifier(traj, rate, engine)
            return closed_loop(plant_block(plant_path, traj, robot.params.payload_mass), gains, ref,
                                ff=(blk, [("ref.pose", "u"), ("ctrl.Qm", "y_meas")], "y_hat"), ident=ident)
        return make

    return {
        "FMU-only part (plant + inverse-dynamics FMU)": fmu_only,
        "c: PD alone": pd,
        "c: PD + computed-torque FMU": ct,
        TARGET: narx(1),
        "c: PD + NARX-ONNX + identifier, both every 10 ms (scenario default)": narx(10),
        "c: as the 1 ms row, identifier by partial_fit in chunks (previous engine)": narx(1, "partial_fit"),
    }


TARGET = "c: PD + NARX-ONNX + identifier, both every 1 ms"


def _raw_fmpy(plant_path, n, h, hold):
    """Lower bound: the plant FMU stepped by a bare loop of fmpy low-level calls (no master), holding still at home."""
    from cosim.runtime.blocks import FMUBlock
    from cosim.experiments.pgk6.wiring import pgk6_ports

    blk = FMUBlock(plant_path, "plant", ports=pgk6_ports("plant"))
    blk.setup(0.0, h, n)
    blk.u[:] = hold
    try:
        c, do = blk._c, blk._do
        t0 = time.perf_counter()
        for k in range(n):
            blk._set_inputs()
            do(c, k * h, h, 1)
            blk._get_outputs()
        return (time.perf_counter() - t0) / n
    finally:
        blk.close()


ECOS = """
import sys, time
from ecospy import EcosSimulation
n = int(sys.argv[3])
with EcosSimulation(ssp_path=sys.argv[1], step_size=float(sys.argv[2])) as sim:
    sim.init(parameter_set="initialValues")
    t0 = time.perf_counter()
    sim.step(n)
    dt = time.perf_counter() - t0
    print("RESULT", dt / n, sim.get_real("plant::pose_Z"))
"""


LIBCOSIM = """
import sys, time
from libcosimpy.CosimExecution import CosimExecution
h, n = float(sys.argv[2]), int(sys.argv[3])
ex = CosimExecution.from_ssp_file(sys.argv[1], step_size=int(round(h * 1e9)))  # libcosim counts in ns
t0 = time.perf_counter()
ex.step(n)
print("RESULT", (time.perf_counter() - t0) / n)
"""


def _engine(script, ssp, h, n, repeats):
    from cosim.runtime.ssp import engine_environment

    """Median wall time per step of an independent engine run in a subprocess, or the reason it did not run."""
    times = []
    for _ in range(repeats):
        try:
            proc = subprocess.run([sys.executable, "-c", script, str(ssp), repr(h), str(n)], capture_output=True,
                                  text=True, timeout=600, check=True, env=engine_environment())
            line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")][-1]
            times.append(float(line.split()[1]))
        except (subprocess.CalledProcessError, OSError, ValueError, IndexError) as exc:
            err = getattr(exc, "stderr", "") or ""
            return None, f"did not run: {type(exc).__name__} {err.strip().splitlines()[-1:] if err else ''}"
    return statistics.median(times), ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=5.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    h = 1e-3
    n = int(round(args.t_end / h))

    from cosim.identification.onnx import export_onnx
    from cosim.experiments.pgk6.wiring import pgk6_fmus
    from symbolic.pgk6 import Robot

    robot = Robot.default()
    plant_path, id_path = pgk6_fmus(robot, 2)
    tmp = Path(tempfile.mkdtemp(prefix="bench_cosim_"))
    # a model to evaluate: one short on-line identification pass
    from cosim.control.pd import design_pd
    from cosim.experiments.pgk6.online_identification import IdentificationOptions, identify_in_loop
    from symbolic.pgk6.trajectories import paper_trajectories

    traj = paper_trajectories(robot)[2]
    onnx_paths = {}
    for rate in (1, 10):  # a NARX model is tied to its sampling period
        ident, _ = identify_in_loop(plant_path, traj, design_pd(robot), IdentificationOptions(passes=1, rate=rate),
                             h=h, t_end=args.t_end, payload=robot.params.payload_mass, progress=False)
        onnx_paths[rate] = export_onnx(ident.fitted_model(), tmp / f"model_{rate}.onnx")

    makers = _systems(args.t_end, h, onnx_paths, robot, plant_path, id_path)
    rows, breakdown = [], {}
    for label, make in makers.items():
        times = []
        for _ in range(args.repeats):
            res = make().run(t_end=n * h, h=h)
            times.append(res.info["wall_time_s"] / n)
        prof = make().run(t_end=n * h, h=h, profile=True).summary()
        breakdown[label] = prof.get("us_per_step_by_block", {})
        rows.append((label, statistics.median(times)))
    hold = robot.inverse_dynamics(robot.params.home_pose, np.zeros(6), np.zeros(6))
    raw = statistics.median(_raw_fmpy(plant_path, n, h, hold) for _ in range(args.repeats))

    # the FMU-only part through SSP: our master on the imported system, and Ecos
    from cosim.runtime.ssp import export_ssp, import_ssp

    ssp = export_ssp(makers["FMU-only part (plant + inverse-dynamics FMU)"](), tmp / "fmu_only.ssp",
                     stop_time=args.t_end, step_size=h)
    sys_ssp, _, _ = import_ssp(ssp, extract_to=tmp / "ssp")
    ssp_times = [sys_ssp.run(t_end=n * h, h=h, method="jacobi").info["wall_time_s"] / n for _ in range(args.repeats)]
    ecos, ecos_note = _engine(ECOS, ssp, h, n, args.repeats)
    libcosim, libcosim_note = _engine(LIBCOSIM, ssp, h, n, args.repeats)

    base = rows[0][1]
    print(f"\nco-simulation at 1 kHz, {args.t_end:g} s simulated, median of {args.repeats} runs\n")
    print(f"{'configuration':<72} {'us/step':>9} {'RT factor':>10} {'vs base':>8}")
    print("-" * 102)
    for label, dt in rows:
        print(f"{label:<72} {1e6 * dt:9.1f} {h / dt:10.1f} {dt / base:8.2f}")
    print(f"{'bare fmpy low-level loop, plant FMU only (no master)':<72} {1e6 * raw:9.1f} {h / raw:10.1f} "
          f"{raw / base:8.2f}")
    ours = statistics.median(ssp_times)
    print(f"{'FMU-only part from SSP, our master (Jacobi)':<72} {1e6 * ours:9.1f} {h / ours:10.1f} {ours / base:8.2f}")
    for label, dt, note in (("Ecos (ecospy)", ecos, ecos_note), ("libcosim (libcosimpy)", libcosim, libcosim_note)):
        label = f"FMU-only part from SSP, {label}, independent engine"
        if dt is None:
            print(f"{label:<72} {note}")
        else:
            print(f"{label:<72} {1e6 * dt:9.1f} {h / dt:10.1f} {dt / base:8.2f}")
    print("\nper-block wall time (us per macro step, profiled run):")
    for label, parts in breakdown.items():
        print(f"  {label}: " + ", ".join(f"{k} {v:.1f}" for k, v in parts.items()))
    target = dict(rows)[TARGET]
    print(f"\ntarget <= 50 us/step with the ONNX call and the identifier update every step: "
          f"{1e6 * target:.1f} us ({'met' if target <= 50e-6 else 'NOT met'})")
    print(json.dumps({"us_per_step": {label: 1e6 * dt for label, dt in rows}}, indent=None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
