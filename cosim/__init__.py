"""Co-simulation of robot dynamics with neural inverse models: the runtime, identification, control, the papers' experiments.

The sub-packages, each allowed to import only those listed after it (checked by import-linter):

- :mod:`cosim.cli`: the ``cosim`` command, argument parsing only;
- :mod:`cosim.experiments`: the papers' scenarios (6-PGK a-c, PAM arm d);
- :mod:`cosim.identification` and :mod:`cosim.control`: estimators, ONNX export, controllers;
- :mod:`cosim.runtime`: blocks, the :class:`System` and its run loop, results, SSP;
- :mod:`cosim.io`: the one CSV / NPZ dialect, output folders, figures.

The names most scripts need are importable from here:

>>> from cosim import System, PythonBlock
>>> src = PythonBlock("src", outfcn=lambda t, x, u, p: [t], outputs=["y"], feedthrough=False)
>>> System([src]).run(t_end=1.0, h=0.5)["src.y"].tolist()
[0.0, 0.5, 1.0]
"""

from cosim.identification.narx import NARX
from cosim.identification.onnx import export_onnx
from cosim.runtime.blocks import FMUBlock, ModelExchangeBlock, OnnxBlock, Port, PythonBlock, TableSource
from cosim.runtime.system import CosimError, System, WiringError

__all__ = ["System", "FMUBlock", "ModelExchangeBlock", "PythonBlock", "OnnxBlock", "TableSource", "Port", "NARX",
           "export_onnx", "CosimError", "WiringError"]
