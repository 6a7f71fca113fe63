"""``cosim fmu``: build the standard FMUs (FMI 2.0 / 3.0, CS + ME) of a robot and check them."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

from cosim.cli._common import HelpFormatter, output_folder

__all__ = ["add_parser"]


def add_parser(subparsers) -> None:
    fmu = subparsers.add_parser("fmu", help="standard FMUs of the 6-PGK models: build and validate")
    sub = fmu.add_subparsers(dest="fmu_command", metavar="SUBCOMMAND", required=True)

    build = sub.add_parser(
        "build",
        help="build PGK6_Plant_<robot> and PGK6_InverseDynamics_<robot> FMUs, each with its golden reference CSV",
        formatter_class=HelpFormatter,
    )
    build.add_argument("--robot", type=Path, default=None, help="robot TOML (default: the shipped PGK-A)")
    build.add_argument("--fmi", type=int, nargs="+", choices=(2, 3), default=[2, 3], help="FMI major versions")
    build.add_argument("--out", type=Path, default=Path("dist"), help="output folder")
    build.add_argument("--win64", choices=("auto", "yes", "no"), default="auto",
                       help="also ship a Windows binary cross-compiled by mingw-w64 (x86_64-w64-mingw32-gcc): "
                            "auto = when that compiler is installed")
    build.add_argument("--no-validate", action="store_true", help="skip fmpy.validation.validate_fmu")
    build.add_argument("--json", action="store_true", help="print the built paths as JSON")
    build.set_defaults(func=_build)

    check = sub.add_parser("validate", help="validate FMU files with fmpy.validation.validate_fmu")
    check.add_argument("fmus", type=Path, nargs="+", help=".fmu files")
    check.set_defaults(func=_validate)


def _build(args) -> int:
    from fmus.codegen import cross_compiler

    robot_file = getattr(args, "robot", None)
    if robot_file is not None and not robot_file.is_file():
        raise FileNotFoundError(f"--robot: no such file {robot_file}")
    out = output_folder(args.out)            # before any long work
    if args.win64 == "yes" and cross_compiler("win64") is None:
        raise RuntimeError("--win64 yes: the mingw-w64 cross compiler x86_64-w64-mingw32-gcc is not installed "
                           "(Debian package gcc-mingw-w64-x86-64)")
    win64 = args.win64 == "yes" or (args.win64 == "auto" and cross_compiler("win64") is not None)

    from cosim.io import atomic_output_dir, relocate
    from fmus.models.pgk6 import build_pgk6_fmus
    from symbolic.pgk6 import Robot

    robot = Robot.default() if robot_file is None else Robot.from_toml(robot_file)
    with atomic_output_dir(out, merge=True) as tmp:  # all FMUs or none; other files in the folder stay
        built = build_pgk6_fmus(robot=robot, fmi_versions=tuple(dict.fromkeys(args.fmi)), out_dir=tmp, win64=win64)
    paths = dict(zip(built, relocate(built.values(), tmp, out)))
    problems = {} if args.no_validate else _problems(paths.values())
    if args.json:
        print(json.dumps({"fmus": {k: str(v) for k, v in paths.items()},
                          "problems": {str(k): v for k, v in problems.items()}}, indent=2))
    else:
        print(f"robot {robot.params.name!r}: {len(paths)} FMUs in {out}"
              + (" (with win64 binaries)" if win64 else ""))
        for key, path in paths.items():
            ref = path.with_name(path.stem + "_ref.csv")
            status = "validation skipped" if args.no_validate else (
                "valid" if not problems.get(path) else f"{len(problems[path])} problems")
            print(f"  {key:30s} {path.name}  (+ {ref.name})  {status}")
        for path, found in problems.items():
            for p in found:
                print(f"  {path.name}: {p}")
    return 1 if any(problems.values()) else 0


def _problems(paths) -> dict:
    from fmus.package import check_fmu

    return {Path(p): check_fmu(p) for p in paths}


def _validate(args) -> int:
    missing = [p for p in args.fmus if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"no such FMU file: {', '.join(map(str, missing))}")
    not_zip = [p for p in args.fmus if not zipfile.is_zipfile(p)]
    if not_zip:
        raise ValueError(f"not an FMU (an FMU is a zip archive): {', '.join(map(str, not_zip))}")
    problems = _problems(args.fmus)
    for path, found in problems.items():
        print(f"{path}: {'valid' if not found else f'{len(found)} problems'}")
        for p in found:
            print(f"  {p}")
    return 1 if any(problems.values()) else 0
