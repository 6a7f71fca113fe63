"""Benchmark of the co-simulation master: us per macro step of scenario c at 1 kHz, against today's master in the same run.

Prints, for each configuration, the median over repeats of the wall time per macro step
(the run loop's share of ``Results.info["wall_time_s"]``: the blocks' set-up, which it includes, is
measured apart and printed beside),
the real-time factor (simulated time / wall time) and the ratio to the same configuration run by
the *baseline tree*: a checkout of another revision (``--baseline``, default the merge-base of
``HEAD`` and ``main``: today's master), run in a
worker process whose runs alternate with the ones of this tree, so that the load of the shared
machine hits both alike. Then the agreement of the target configuration's trajectories with the
baseline's, the per-block breakdown (profiled runs), and the FMU-only part exported to SSP and run
by our master and by independent engines (Ecos through ecospy, libcosim through libcosimpy, each in
a subprocess; an engine that is not installed is reported as such).

The configurations: the FMU-only part (plant and inverse-dynamics FMUs, no Python block); scenario
c's PD alone, with the computed-torque FMU, and with a NARX feedforward and the on-line identifier
every 1 ms (the target) -- the NARX as ONNX (``NarxOnnxBlock``, what users embed) and as its
generated C (``NarxCBlock``); the same with the Python loop (``engine="python"``), and with the
identifier's previous engine (``partial_fit`` in chunks).

Run::

    /work/.venv/bin/python benchmarks/bench_cosim.py [--t-end 5] [--repeats 5] [--baseline REVISION]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FMU_ONLY = "FMU-only part (plant + inverse-dynamics FMU)"
ONNX = "c: PD + NARX (ONNX) + identifier, both every 1 ms"
TARGET = "c: PD + NARX (generated C) + identifier, both every 1 ms"
PY_LOOP = "c: as the ONNX row, in the Python loop (engine='python')"
ONNX64 = "c: as the ONNX row, the network exported as float64 ONNX"
#: the configurations the baseline tree runs too (its blocks: the NARX as ONNX)
COMPARED = (FMU_ONLY, "c: PD alone", "c: PD + computed-torque FMU", ONNX)
#: what the target is compared with: today's master on the same scenario, with the blocks it has
TODAY = ONNX
RECORD = ["plant.pose", "plant.vel", "ctrl.Qm", "ident.y_hat"]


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


def _systems(t_end, h, models, robot, plant_path, id_path):
    """Label -> (make the System, run options). Only API that the baseline tree has is used outside the makers of
    this tree's new blocks, so that the baseline worker builds its configurations with this same function."""
    from cosim.runtime.blocks import FMUBlock
    from cosim.control.pd import design_pd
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

    def narx(rate, kind="onnx", engine="compiled"):
        def make():
            from cosim.identification.blocks import NarxOnnxBlock

            kw = dict(feedback="measured", u0=traj.pose[0], y0=traj.Qm[0], rate=rate)
            if kind in ("onnx", "onnx64"):
                blk = NarxOnnxBlock(models[rate][0 if kind == "onnx" else 2], "narx", **kw)
            else:
                from cosim.identification.blocks import NarxCBlock

                blk = NarxCBlock(models[rate][1], "narx", **kw)
            return closed_loop(plant_block(plant_path, traj, robot.params.payload_mass), gains, ref,
                               ff=(blk, [("ref.pose", "u"), ("ctrl.Qm", "y_meas")], "y_hat"),
                               ident=_identifier(traj, rate, engine))
        return make

    return {
        FMU_ONLY: (fmu_only, {}),
        "c: PD alone": (pd, {}),
        "c: PD + computed-torque FMU": (ct, {}),
        ONNX: (narx(1), {}),
        TARGET: (narx(1, "c"), {}),
        "c: as the target, both every 10 ms (scenario default rate)": (narx(10, "c"), {}),
        "c: as the ONNX row, both every 10 ms": (narx(10), {}),
        PY_LOOP: (narx(1), {"engine": "python"}),
        ONNX64: (narx(1, "onnx64"), {}),
        "c: as the ONNX row, identifier by partial_fit in chunks": (narx(1, engine="partial_fit"), {}),
    }


def _run(make, options, n, h, record=None):
    """One run: seconds per macro step of the run loop, seconds of the blocks' set-up, and the results.

    ``Results.info["wall_time_s"]`` includes the set-up of every block (an FMU is unzipped, loaded and
    instantiated); the run loop's own share is that time minus the set-up, measured around
    ``cosim.runtime.algorithm._setup`` (present in the baseline tree too).
    """
    from cosim.runtime import algorithm

    kw = dict(options)
    if record is not None:
        kw["record"] = record
    spent, original = [], algorithm._setup

    def timed(*args):
        t0 = time.perf_counter()
        try:
            return original(*args)
        finally:
            spent.append(time.perf_counter() - t0)

    algorithm._setup = timed
    try:
        res = make().run(t_end=n * h, h=h, **kw)
    finally:
        algorithm._setup = original
    return (res.info["wall_time_s"] - sum(spent)) / n, sum(spent), res


# The baseline tree's worker: this file's configurations built with the baseline tree's cosim (PYTHONPATH), one run
# per request on stdin, so that its runs alternate with this process's.
WORKER = """
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import bench_cosim as bc
from cosim.experiments.pgk6.wiring import pgk6_fmus
from symbolic.pgk6 import Robot
t_end, h, models, out = float(sys.argv[2]), float(sys.argv[3]), json.loads(sys.argv[4]), sys.argv[5]
robot = Robot.default()
plant_path, id_path = pgk6_fmus(robot, 2)
makers = bc._systems(t_end, h, {int(k): v for k, v in models.items()}, robot, plant_path, id_path)
n = int(round(t_end / h))
print("READY", flush=True)
for line in sys.stdin:
    label = line.strip()
    make, options = makers[label]
    dt, setup, res = bc._run(make, options, n, h, bc.RECORD if label == bc.TODAY else None)
    if label == bc.TODAY:
        np.savez(out, time=res.time, **{s: res[s] for s in bc.RECORD})
    print("RESULT", dt, setup, flush=True)
"""


def _earlier_encoding(path: Path) -> Path:
    """A copy of an ONNX export with the metadata encoding of format 1 (every value JSON), which a baseline tree from
    before format 2 (plain-string ``format``, ``activation`` and ``dtype``) reads; the graph is the same."""
    import onnx

    m = onnx.load(str(path))
    props = {p.key: p.value for p in m.metadata_props}
    del m.metadata_props[:]
    for key, value in props.items():
        if key == "format":
            value = json.dumps(value.rsplit("/", 1)[0] + "/1")
        elif key in ("activation", "dtype"):
            value = json.dumps(value)
        m.metadata_props.add(key=key, value=value)
    out = path.with_name(path.stem + "_format1.onnx")
    out.write_bytes(m.SerializeToString())
    return out


class _Baseline:
    """The worker process of the baseline tree (``git archive`` of ``revision`` into a temporary folder)."""

    def __init__(self, revision, t_end, h, models, tmp: Path):
        repo = Path(__file__).resolve().parents[1]
        self.tree = tmp / "baseline"
        self.tree.mkdir()
        archive = subprocess.run(["git", "-C", str(repo), "archive", revision], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(self.tree)], input=archive, check=True)
        self.commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", revision], capture_output=True,
                                     text=True, check=True).stdout.strip()
        self.results = tmp / "baseline_target.npz"
        env = dict(os.environ, PYTHONPATH=str(self.tree))
        self.proc = subprocess.Popen([sys.executable, "-c", WORKER, str(Path(__file__).resolve().parent), repr(t_end),
                                      repr(h), json.dumps({str(k): [str(p) for p in v] for k, v in models.items()}),
                                      str(self.results)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     env=env, cwd=str(self.tree))
        self._expect("READY")

    def _expect(self, word):
        for line in self.proc.stdout:
            if line.startswith(word):
                return line.split()[1:]
        raise RuntimeError(f"the baseline worker ended before {word} (exit status {self.proc.wait()})")

    def run(self, label) -> tuple[float, float]:
        """One run of ``label``: seconds per macro step of the loop, seconds of set-up."""
        self.proc.stdin.write(label + "\n")
        self.proc.stdin.flush()
        dt, setup = self._expect("RESULT")
        return float(dt), float(setup)

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def _raw_fmpy(plant_path, n, h, hold):
    """Lower bound: the plant FMU stepped by a bare loop of its native step (no master), holding still at home."""
    from cosim.runtime import native
    from cosim.runtime.blocks import FMUBlock
    from cosim.experiments.pgk6.wiring import pgk6_ports

    blk = FMUBlock(plant_path, "plant", ports=pgk6_ports("plant"))
    blk.setup(0.0, h, n)
    blk.u[:] = hold
    try:
        f, ctx = native.library()[1].cosim_fmu_step, blk._n
        t0 = time.perf_counter()
        for k in range(n):
            f(ctx, k * h, h)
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


def _engine(script, ssp, h, n):
    """Wall time per step of one run of an independent engine in a subprocess, or the reason it did not run."""
    from cosim.runtime.ssp import engine_environment

    try:
        proc = subprocess.run([sys.executable, "-c", script, str(ssp), repr(h), str(n)], capture_output=True,
                              text=True, timeout=600, check=True, env=engine_environment())
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")][-1]
        return float(line.split()[1]), ""
    except (subprocess.CalledProcessError, OSError, ValueError, IndexError) as exc:
        err = getattr(exc, "stderr", "") or ""
        return None, f"did not run: {type(exc).__name__} {err.strip().splitlines()[-1:] if err else ''}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=5.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline", default=None,
                    help="git revision of today's master, the ratios' baseline (default: the merge-base of HEAD and main)")
    args = ap.parse_args(argv)
    h = 1e-3
    n = int(round(args.t_end / h))

    from cosim.control.pd import design_pd
    from cosim.experiments.pgk6.online_identification import IdentificationOptions, identify_in_loop
    from cosim.experiments.pgk6.wiring import pgk6_fmus
    from cosim.identification.onnx import export_onnx
    from symbolic.pgk6 import Robot
    from symbolic.pgk6.trajectories import paper_trajectories

    robot = Robot.default()
    plant_path, id_path = pgk6_fmus(robot, 2)
    tmp = Path(tempfile.mkdtemp(prefix="bench_cosim_"))
    traj = paper_trajectories(robot)[2]
    models = {}
    for rate in (1, 10):  # a NARX model is tied to its sampling period: one short on-line identification pass
        ident, _ = identify_in_loop(plant_path, traj, design_pd(robot), IdentificationOptions(passes=1, rate=rate),
                                    h=h, t_end=args.t_end, payload=robot.params.payload_mass, progress=False)
        model = ident.fitted_model()
        models[rate] = (export_onnx(model, tmp / f"model_{rate}.onnx"), model.save(tmp / f"model_{rate}.json"),
                        export_onnx(model, tmp / f"model64_{rate}.onnx", dtype="float64"))

    makers = _systems(args.t_end, h, models, robot, plant_path, id_path)
    revision = args.baseline or subprocess.run(["git", "merge-base", "HEAD", "main"], capture_output=True, text=True,
                                               check=True, cwd=Path(__file__).resolve().parent).stdout.strip()
    base = _Baseline(revision, args.t_end, h, {r: tuple(_earlier_encoding(p) if p.suffix == ".onnx" else p for p in v)
                                               for r, v in models.items()}, tmp)
    times = {label: [] for label in makers}
    today = {label: [] for label in COMPARED}
    setups = {label: [] for label in makers}
    ours = {}
    try:
        for _ in range(args.repeats):  # interleaved: this tree's run of a configuration, then the baseline's
            for label, (make, options) in makers.items():
                dt, setup, res = _run(make, options, n, h, RECORD if label in (ONNX, TARGET, PY_LOOP, ONNX64) else None)
                times[label].append(dt)
                setups[label].append(setup)
                ours.setdefault(label, res)
                if label in COMPARED:
                    today[label].append(base.run(label))
    finally:
        base.close()
    breakdown = {label: makers[label][0]().run(t_end=n * h, h=h, profile=True, **makers[label][1]).summary()
                 .get("us_per_step_by_block", {}) for label in (FMU_ONLY, ONNX, TARGET)}
    hold = robot.inverse_dynamics(robot.params.home_pose, np.zeros(6), np.zeros(6))
    raw = statistics.median(_raw_fmpy(plant_path, n, h, hold) for _ in range(args.repeats))

    # the FMU-only part through SSP: our master on the imported system, and the independent engines, alternated
    from cosim.runtime.ssp import export_ssp, import_ssp

    ssp = export_ssp(makers[FMU_ONLY][0](), tmp / "fmu_only.ssp", stop_time=args.t_end, step_size=h)
    sys_ssp, _, _ = import_ssp(ssp, extract_to=tmp / "ssp")
    engines = {"our master (Jacobi)": [], "Ecos (ecospy), independent engine": [],
               "libcosim (libcosimpy), independent engine": []}
    notes = {}
    for _ in range(args.repeats):
        engines["our master (Jacobi)"].append(_run(lambda: sys_ssp, {"method": "jacobi"}, n, h)[0])
        for label, script in (("Ecos (ecospy), independent engine", ECOS),
                              ("libcosim (libcosimpy), independent engine", LIBCOSIM)):
            if label in notes:
                continue
            dt, note = _engine(script, ssp, h, n)
            if dt is None:
                notes[label] = note
            else:
                engines[label].append(dt)

    med = {label: statistics.median(v) for label, v in times.items()}
    med_today = {label: statistics.median(dt for dt, _ in v) for label, v in today.items()}
    setup_today = {label: statistics.median(st for _, st in v) for label, v in today.items()}
    print(f"\nco-simulation at 1 kHz, {args.t_end:g} s simulated, median of {args.repeats} runs. us/step: the run "
          f"loop's wall time per macro step, the blocks' set-up excluded (its ms in the last columns); 'today': the "
          f"same configuration run by today's master ({revision[:12]} = {base.commit}), its runs alternated with "
          f"this tree's; 'vs ONNX today': the ratio to today's '{TODAY}'\n")
    print(f"{'configuration':<74} {'us/step':>8} {'RT':>6} {'today':>7} {'vs today':>9} {'vs ONNX today':>14} "
          f"{'set-up ms':>10} {'today':>6}")
    print("-" * 141)
    for label in makers:
        dt = med[label]
        t_same = med_today.get(label)
        same = f"{1e6 * t_same:7.1f} {dt / t_same:9.2f}" if t_same else f"{'':>7} {'':>9}"
        st = f"{1e3 * setup_today[label]:6.1f}" if label in setup_today else ""
        print(f"{label:<74} {1e6 * dt:8.1f} {h / dt:6.1f} {same} {dt / med_today[TODAY]:14.2f} "
              f"{1e3 * statistics.median(setups[label]):10.1f} {st:>6}")
    print(f"{'bare loop of the plant FMU native step (no master)':<74} {1e6 * raw:8.1f} {h / raw:6.1f}")
    print("\nthe FMU-only part from SSP (each engine's stepping only, its initialisation excluded):")
    for label, v in engines.items():
        if label in notes:
            print(f"  {label:<50} {notes[label]}")
        else:
            m = statistics.median(v)
            print(f"  {label:<50} {1e6 * m:8.1f} us/step {h / m:6.1f} x real time "
                  f"{m / statistics.median(engines['our master (Jacobi)']):6.2f} x ours")

    # the results: the target and the ONNX row against today's master on the same scenario
    old = np.load(base.results)
    print("\nagreement with today's master (ONNX NARX, same scenario), max |difference| over the run:")
    for label in (ONNX, TARGET):
        diffs = ", ".join(f"{s} {np.nanmax(np.abs(ours[label][s] - old[s])):.2e}" for s in RECORD)
        print(f"  {label}: {diffs}")
    for a, b, what in ((ONNX, PY_LOOP, "the ONNX row, compiled loop vs Python loop"),
                       (TARGET, ONNX64, "generated-C NARX vs the float64 ONNX export of the same weights")):
        diffs = ", ".join(f"{s} {np.nanmax(np.abs(ours[a][s] - ours[b][s])):.2e}" for s in RECORD)
        print(f"  {what}: {diffs}")
    print("\nper-block wall time (us per macro step, profiled run):")
    for label, parts in breakdown.items():
        print(f"  {label}: " + ", ".join(f"{k} {v:.1f}" for k, v in parts.items()))
    target = med[TARGET]
    print(f"\ntarget <= 0.4 x today's per-step time ({TODAY}): {1e6 * target:.1f} us = "
          f"{target / med_today[TODAY]:.2f} x ({'met' if target <= 0.4 * med_today[TODAY] else 'NOT met'}), "
          f"{h / target:.0f} x real time")
    print(json.dumps({"us_per_step": {label: 1e6 * dt for label, dt in med.items()},
                      "today_us_per_step": {label: 1e6 * dt for label, dt in med_today.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
