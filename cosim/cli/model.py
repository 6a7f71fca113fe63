"""``cosim model``: write a new robot file, inspect a robot parameter set, write the paper's trajectories and design identification excitation."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from cosim.cli._common import HelpFormatter, output_folder

__all__ = ["add_parser"]

_log = logging.getLogger(__name__)


def add_parser(subparsers) -> None:
    model = subparsers.add_parser("model", help="the 6-PGK robot model: new, info, trajectories and excitation")
    sub = model.add_subparsers(dest="model_command", metavar="SUBCOMMAND", required=True)

    from cosim.experiments.pgk6.model_info import NEW_ROBOT_DEFAULTS as d

    new = sub.add_parser(
        "new", formatter_class=HelpFormatter,
        help="print a robot TOML in the geometry form (cosim model new --tilt 25 --rod 0.5 > my.toml)",
        description="Print a robot parameter file in the geometry form: base and platform circles with paired "
                    "legs, one rail tilt and one rod length, no vectors to compute. The file is validated and its "
                    "home pose checked against the workspace before it is printed. Defaults are PGK-A's.")
    new.add_argument("--name", default=d["name"], help="the robot's name (used in reports and FMU names)")
    new.add_argument("--base-radius", type=float, default=d["base_radius"], help="radius of the base points [m]")
    new.add_argument("--base-pair-angle", type=float, default=d["base_pair_angle_deg"],
                     help="legs 2k+1, 2k+2 of the base at azimuth 120 k -+ this [deg]")
    new.add_argument("--tilt", type=float, default=d["rail_tilt_deg"],
                     help="rail tilt lambda from the vertical, toward the axis [deg]")
    new.add_argument("--platform-radius", type=float, default=d["platform_radius"],
                     help="radius of the platform's cardan centres [m]")
    new.add_argument("--platform-pair-angle", type=float, default=d["platform_pair_angle_deg"],
                     help="legs 2k+1, 2k+2 of the platform at azimuth 120 k -+ this [deg]")
    new.add_argument("--rod", type=float, default=d["rod_length"], help="rod length [m]")
    new.add_argument("--platform-mass", type=float, default=d["platform_mass"], help="m0 [kg]")
    new.add_argument("--payload-mass", type=float, default=d["payload_mass"], help="mp [kg]")
    new.add_argument("--slider-mass", type=float, default=d["slider_mass"], help="mass of each slider [kg]")
    new.add_argument("--stroke", type=float, nargs=2, default=list(d["stroke"]), metavar=("QMIN", "QMAX"),
                     help="slider stroke [m]")
    new.add_argument("--home-z", type=float, default=None,
                     help="home height Z [m] (default: where every slider is at mid-stroke)")
    new.add_argument("--max-condition", type=float, default=d["max_condition"], help="bound on cond(J)")
    new.add_argument("--out", type=Path, default=None, help="write to this file instead of printing (default: print)")
    new.set_defaults(func=_new)

    info = sub.add_parser("info", formatter_class=HelpFormatter,
                          help="print every parameter of a robot (given, default or derived) and its home-pose figures")
    info.add_argument("--robot", type=Path, default=None, help="robot TOML (default: the shipped PGK-A)")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    info.set_defaults(func=_info)

    traj = sub.add_parser(
        "trajectories", formatter_class=HelpFormatter,
        help="write the paper's six trajectories and their motor forces (CSV, NPZ, PNG)",
    )
    traj.add_argument("--robot", type=Path, default=None, help="robot TOML (default: the shipped PGK-A)")
    traj.add_argument("--out", type=Path, default=Path("out") / "trajectories", help="output folder")
    traj.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    traj.set_defaults(func=_trajectories)

    exc = sub.add_parser(
        "excitation",
        help="design identification-grade excitation: Fourier series optimised for the condition number of the "
             "regression, and a random multisine (CSV, NPZ, design, report, PNG)",
        formatter_class=HelpFormatter,
        description="Design two excitation trajectories within the stroke, velocity, acceleration and cond(J) "
                    "limits: Fourier series optimised (SLSQP) for the condition number of the observation matrix of "
                    "the base parameters, and a random multisine (the baseline). They are written in the format of "
                    "the paper's trajectories, so `cosim identify` and the scenarios read them. Designs are kept "
                    "in the build cache by a hash of their settings.",
    )
    exc.add_argument("--robot", type=Path, default=None, help="robot TOML (default: shipped PGK-A)")
    exc.add_argument("--out", type=Path, default=Path("out") / "excitation", help="output folder")
    exc.add_argument("--segments", type=int, default=6, help="periods, each about its own centre")
    exc.add_argument("--period", type=float, default=10.0, help="length of one segment in s")
    exc.add_argument("--harmonics", type=int, default=10, help="harmonics per coordinate (highest: harmonics/period Hz)")
    exc.add_argument("--seed", type=int, default=0, help="seed of the random starts and of the multisine")
    exc.add_argument("--max-iter", type=int, default=15, help="SLSQP iterations per round")
    exc.add_argument("--rounds", type=int, default=2, help="SLSQP rounds per segment")
    exc.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    exc.add_argument("--no-cache", action="store_true", help="design again even if the build cache holds the designs")
    exc.set_defaults(func=_excitation)


def _robot(path):
    from symbolic.pgk6 import Robot

    return Robot.default() if path is None else Robot.from_toml(path)


def _new(args) -> int:
    from cosim.experiments.pgk6.model_info import new_robot_toml
    from cosim.io import atomic_write_bytes

    if args.out is not None and args.out.exists():
        raise FileExistsError(f"--out {str(args.out)!r} exists; choose a new file name (it is never overwritten)")
    text = new_robot_toml(
        name=args.name, base_radius=args.base_radius, base_pair_angle_deg=args.base_pair_angle,
        rail_tilt_deg=args.tilt, platform_radius=args.platform_radius,
        platform_pair_angle_deg=args.platform_pair_angle, rod_length=args.rod, platform_mass=args.platform_mass,
        payload_mass=args.payload_mass, slider_mass=args.slider_mass, stroke=tuple(args.stroke),
        home_z=args.home_z, max_condition=args.max_condition)
    if args.out is None:
        print(text, end="")
    else:
        atomic_write_bytes(args.out, text.encode())
        print(f"wrote {args.out}; check it with: cosim model info --robot {args.out}")
    return 0


def _info(args) -> int:
    from cosim.experiments.pgk6.model_info import robot_info, robot_info_lines

    robot = _robot(args.robot)
    info = robot_info(robot)
    print(json.dumps(info, indent=2) if args.json else "\n".join(robot_info_lines(robot, info)))
    return 0


def _trajectories(args) -> int:
    from cosim.io.trajectories import export_trajectories
    from symbolic.pgk6.trajectories import TRAINING_INDEX, paper_trajectories

    output_folder(args.out)
    robot = _robot(args.robot)
    _log.info(f"model trajectories: the paper's six trajectories of robot {robot.params.label}")
    trajs = paper_trajectories(robot)
    files = export_trajectories(trajs, args.out, plots=not args.no_plots, highlight=TRAINING_INDEX,
                                robot=robot.params)
    print(f"robot {robot.params.name!r} (fingerprint {robot.params.digest()}): {len(trajs)} trajectories x "
          f"{trajs[0].t.size} samples (T = {trajs[0].sampling_time * 1e3:g} ms), training trajectory: "
          f"{trajs[TRAINING_INDEX].name}")
    for tr in trajs:
        print(f"  {tr.name}: Z = {tr.elevation:.3f} m, Qm in [{tr.Qm.min():.2f}, {tr.Qm.max():.2f}] N")
    for f in files:
        print(f"  wrote {f}")
    return 0


def _excitation(args) -> int:
    from cosim.experiments.pgk6.excitation import ExcitationOptions, write_excitation

    output_folder(args.out)
    robot = _robot(args.robot)
    opts = ExcitationOptions(segments=args.segments, period=args.period, harmonics=args.harmonics, seed=args.seed,
                             max_iter=args.max_iter, rounds=args.rounds)
    s = write_excitation(args.out, robot=robot, options=opts, plots=not args.no_plots, cache=not args.no_cache)
    print(f"robot {robot.params.name!r}: {opts.segments} segments of {opts.period:g} s, harmonics up to "
          f"{opts.harmonics / opts.period:g} Hz")
    for method, d in s["designs"].items():
        print(f"  {method}: condition number {d['condition']:.2f} ({d['duration_s']:g} s)")
    print(f"  the paper's trajectories: {min(s['paper_condition'].values()):.1f} .. "
          f"{max(s['paper_condition'].values()):.1f}")
    for name in s["files"] + ["design.json", "report.md"]:
        print(f"  wrote {args.out / name}")
    return 0
