"""Benchmark: the in-process 6-PGK library compiled with several flag sets, timed in interleaved rounds.

    python benchmarks/bench_build_flags.py [--n 20000] [--rounds 21]

The same generated C (the Functions of ``Robot.evaluators``) is compiled once per flag set: the flags
used before the build targets existed (the baseline of the ratios), the portable FMU target, the
native target of :mod:`fmus.codegen`, and the variant without FMA contraction. No ``-ffast-math``
family row: linking a library with one adds ``crtfastmath.o``, which switches this whole process to
flush-to-zero on load (and would skew every later row). Each round times one batch of inverse and forward dynamics per library,
so that a change in the machine's load hits every row alike; the table holds the medians, the
ratio to the baseline, the largest deviation from CasADi's interpreter (relative to the largest
value) and whether NaN and inf still come out of the C (an unreachable pose, a NaN pose, inf forces).
"""

from __future__ import annotations

import argparse
import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from fmus.codegen import CompiledFunction, c_compiler, generate_sources, target_flags
from symbolic.pgk6 import Robot

_HIDDEN = ("-fvisibility=hidden", "-DCASADI_SYMBOL_EXPORT=")
_NATIVE_CORE = ("-O3", "-march=native", "-fno-semantic-interposition") + _HIDDEN
FLAG_SETS = {
    "before: -O2 -fno-math-errno (baseline)": ("-O2", "-fno-math-errno"),
    "portable target (FMU binaries)": target_flags("portable") + _HIDDEN,
    "native target (in-process, chosen)": target_flags("native") + ("-DCASADI_SYMBOL_EXPORT=",),
    "native, -ffp-contract=off": _NATIVE_CORE + ("-fno-math-errno", "-ffp-contract=off"),
}


def _states(robot, n, seed=1):
    rng = np.random.default_rng(seed)
    box = np.array([0.04, 0.04, 0.03, 0.12, 0.08, 0.08])
    pose = robot.params.home_pose + rng.uniform(-1, 1, (n, 6)) * box
    vel = rng.uniform(-1, 1, (n, 6)) * np.array([0.2, 0.2, 0.2, 0.8, 0.8, 0.8])
    acc = rng.uniform(-1, 1, (n, 6)) * np.array([2.0, 2.0, 2.0, 6.0, 6.0, 6.0])
    qm = 20 + 5 * rng.standard_normal((n, 6))
    return pose, vel, acc, qm


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20000, help="samples per batch")
    parser.add_argument("--rounds", type=int, default=21, help="interleaved rounds (median)")
    args = parser.parse_args(argv)
    robot = Robot.default()
    names = ("ik", "inverse_dynamics", "forward_dynamics")
    fns = {k: robot.functions[k] for k in names}
    prm = (np.array([robot.params.payload_mass]), robot.params.viscous, robot.params.coulomb)
    pose, vel, acc, qm = _states(robot, args.n)
    idx = np.arange(0, args.n, max(1, args.n // 50))
    ref = {k: np.array([np.array(fns[k](pose[i], vel[i], third[i], *prm)).ravel() for i in idx])
           for k, third in (("inverse_dynamics", acc), ("forward_dynamics", qm))}
    thirds = {"inverse_dynamics": acc, "forward_dynamics": qm}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for fname, text in generate_sources(list(fns.values()), "bench").items():
            (tmp / fname).write_text(text)
        libs = {}
        for i, (label, flags) in enumerate(FLAG_SETS.items()):
            out = tmp / f"lib{i}.so"
            subprocess.run([c_compiler(), *flags, "-fPIC", "-shared", f"-I{tmp}", str(tmp / "bench.c"), "-o",
                            str(out), "-lm"], check=True)
            library = ctypes.CDLL(str(out))
            libs[label] = {k: CompiledFunction(library, f) for k, f in fns.items()}
        times = {(label, k): [] for label in libs for k in thirds}
        for _ in range(args.rounds):
            for label, ev in libs.items():
                for k, third in thirds.items():
                    t0 = time.perf_counter()
                    ev[k](pose, vel, third, *prm, n=args.n)
                    times[(label, k)].append(time.perf_counter() - t0)
        base = next(iter(libs))
        med = {key: float(np.median(v)) / args.n * 1e6 for key, v in times.items()}
        print(f"6-PGK in-process library, robot {robot.params.name!r}, N = {args.n}, median of {args.rounds} "
              f"interleaved rounds, compiler {c_compiler()}")
        print("| flags | inverse dyn. us | ratio | forward dyn. us | ratio | max dev. ID | max dev. FD "
              "| NaN/inf reach the output |")
        print("|---|---:|---:|---:|---:|---:|---:|---|")
        z = np.zeros(6)
        far = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
        nan_pose = robot.params.home_pose.copy()
        nan_pose[3] = np.nan
        for label, ev in libs.items():
            dev = {}
            for k, third in thirds.items():
                got = ev[k](pose, vel, third, *prm, n=args.n)[0][idx]
                dev[k] = np.abs(got - ref[k]).max() / np.abs(ref[k]).max()
            fires = (np.isnan(ev["ik"].call1(far)[0]).all()
                     and not np.isfinite(ev["inverse_dynamics"].call1(nan_pose, z, z, *prm)[0]).any()
                     and not np.isfinite(ev["forward_dynamics"].call1(robot.params.home_pose, z, np.full(6, np.inf),
                                                                      *prm)[0]).all())
            print(f"| {label} | {med[(label, 'inverse_dynamics')]:.3f} | "
                  f"{med[(label, 'inverse_dynamics')] / med[(base, 'inverse_dynamics')]:.2f} | "
                  f"{med[(label, 'forward_dynamics')]:.3f} | "
                  f"{med[(label, 'forward_dynamics')] / med[(base, 'forward_dynamics')]:.2f} | "
                  f"{dev['inverse_dynamics']:.1e} | {dev['forward_dynamics']:.1e} | {'yes' if fires else 'NO'} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
