"""Block kinds of the co-simulation runtime, one module each: base, python, sources, fmi, model_exchange, onnx, isolated."""

from cosim.runtime.blocks.base import Block, FMUCallError, Port, RollbackError, Status, StepDiscarded
from cosim.runtime.blocks.fmi import FMUBlock, UnsupportedFeature, fmu_ports
from cosim.runtime.blocks.isolated import IsolatedBlock, IsolatedBlockError
from cosim.runtime.blocks.model_exchange import ModelExchangeBlock
from cosim.runtime.blocks.onnx import OnnxBlock
from cosim.runtime.blocks.python import PythonBlock
from cosim.runtime.blocks.sources import TableSource

__all__ = ["Block", "Port", "Status", "StepDiscarded", "RollbackError", "FMUCallError", "PythonBlock",
           "TableSource", "FMUBlock", "ModelExchangeBlock", "OnnxBlock", "IsolatedBlock", "IsolatedBlockError",
           "UnsupportedFeature", "fmu_ports"]
