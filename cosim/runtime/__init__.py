"""The co-simulation runtime: blocks, the :class:`System` of connected blocks and its run loop, results, SSP."""

from cosim.runtime.blocks import (Block, FMUBlock, FMUCallError, IsolatedBlock, IsolatedBlockError, ModelExchangeBlock,
                                  OnnxBlock, Port, PythonBlock, RollbackError, Status, StepDiscarded, TableSource,
                                  UnsupportedFeature)
from cosim.runtime.results import Results
from cosim.runtime.system import AlgebraicLoopError, CosimError, System, WiringError

__all__ = ["System", "Results", "Block", "Port", "Status", "PythonBlock", "TableSource", "FMUBlock",
           "ModelExchangeBlock", "OnnxBlock", "StepDiscarded", "RollbackError", "FMUCallError", "CosimError",
           "WiringError", "AlgebraicLoopError", "IsolatedBlock", "IsolatedBlockError", "UnsupportedFeature"]
