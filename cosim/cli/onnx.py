"""``cosim onnx info``: the interface of an exported ONNX model (tensors, columns, units, timing, start), from the file."""

from __future__ import annotations

import json
from pathlib import Path

from cosim.cli._common import HelpFormatter

__all__ = ["add_parser"]


def add_parser(subparsers) -> None:
    onnx = subparsers.add_parser("onnx", help="exported ONNX models: print how to call one")
    sub = onnx.add_subparsers(dest="onnx_command", metavar="SUBCOMMAND", required=True)
    info = sub.add_parser(
        "info", formatter_class=HelpFormatter,
        help="print an ONNX file's tensors, column order, units, timing and start (Markdown, or --json)",
        description="Read an ONNX file (a NARX or state-space export of cosim identify, or any ONNX model) and "
                    "print what a controller needs to call it: the input and output tensors, the order and units "
                    "of their columns, what one call means in time and how to start it.")
    info.add_argument("file", type=Path, help="the .onnx file")
    info.add_argument("--json", action="store_true", help="machine-readable output (tensors and decoded metadata)")
    info.set_defaults(func=_info)


def _info(args) -> int:
    from cosim.identification.onnx_interface import describe_onnx, onnx_interface

    if args.json:
        print(json.dumps(onnx_interface(args.file), indent=2))
    else:
        print(describe_onnx(args.file, title=f"{args.file.name}: interface", level=1), end="")
    return 0
