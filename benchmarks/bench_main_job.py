"""The time of the main job: the excitation design (cold, then from the build cache) and ``cosim run
model-based-control`` on its defaults, wall and CPU time of each, with the FMUs already built.

    python benchmarks/bench_main_job.py [--repeats 1] [--out /tmp/bench-main]

Prints one row per measurement: the median wall time, the CPU time of this process (the ratio shows how much of the
wall time the machine gave the run: on a shared machine it is well below 1), and the ratio to the first row.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def _timed(fn, repeats: int):
    walls, cpus = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    os.environ.setdefault("MPLBACKEND", "Agg")
    from cosim.experiments.pgk6 import ExcitationOptions, model_based_control
    from cosim.experiments.pgk6.excitation import excitation_designs
    from cosim.experiments.pgk6.wiring import pgk6_fmus
    from symbolic.pgk6 import Robot

    robot = Robot.default()
    pgk6_fmus(robot, 2)  # the one-time FMU build is not what is measured
    out = args.out or Path(tempfile.mkdtemp()) / "model-based-control"
    opts = ExcitationOptions()
    rows = [("excitation design, both methods, no cache", *_timed(lambda: excitation_designs(robot, opts, cache=False),
                                                                  args.repeats))]
    excitation_designs(robot, opts)  # fill the cache for the scenario
    rows.append(("excitation design, from the build cache", *_timed(lambda: excitation_designs(robot, opts),
                                                                    args.repeats)))
    rows.append(("cosim run model-based-control (defaults, warm cache)",
                 *_timed(lambda: model_based_control(out, progress=False), args.repeats)))
    base = rows[0][1]
    print(f"{'measurement':58s} {'wall [s]':>9s} {'CPU [s]':>9s} {'CPU/wall':>9s} {'vs first':>9s}")
    for name, wall, cpu in rows:
        print(f"{name:58s} {wall:9.1f} {cpu:9.1f} {cpu / wall:9.2f} {wall / base:8.2f}x")


if __name__ == "__main__":
    main()
