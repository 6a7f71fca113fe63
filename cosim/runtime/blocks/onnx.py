"""ONNX model blocks: an ``.onnx`` file evaluated by onnxruntime with bound input and output buffers."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from cosim.runtime.blocks.base import Block, Port, Status

__all__ = ["OnnxBlock"]


class OnnxBlock(Block):
    """An ONNX model evaluated by onnxruntime at every communication point (direct feedthrough).

    Parameters
    ----------
    path : path-like
        The ``.onnx`` file.
    name : str
    units : mapping of str to str, optional
        Port name -> unit (ports are the model's float inputs / outputs, sized by their shape
        without the batch dimension of size 1).

    Notes
    -----
    Inputs and outputs are bound once (``IOBinding``) to numpy buffers that share memory with
    ``u`` and ``y``, so one evaluation is one ``run_with_iobinding`` call.
    """

    def __init__(self, path, name: str, *, units: Mapping[str, str] | None = None, rate: int = 1):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"ONNX file {str(self.path)!r} does not exist")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        self._session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        units = dict(units or {})

        def ports(items):
            out, shapes = [], []
            for it in items:
                if it.type != "tensor(float)" and it.type != "tensor(double)":
                    raise ValueError(f"ONNX model {str(self.path)!r}: {it.name} has type {it.type}, expected float tensors")
                shape = [d if isinstance(d, int) else 1 for d in it.shape]
                out.append(Port(it.name, int(np.prod(shape)) or 1, units.pop(it.name, "")))
                shapes.append((shape, np.float32 if it.type == "tensor(float)" else np.float64))
            return out, shapes

        ins, self._in_shapes = ports(self._session.get_inputs())
        outs, self._out_shapes = ports(self._session.get_outputs())
        if units:
            raise ValueError(f"block {name!r}: units given for unknown ONNX inputs/outputs {sorted(units)}")
        super().__init__(name, ins, outs, feedthrough=True, rate=rate)
        self._bind()

    def _bind(self):
        import onnxruntime as ort

        # OrtValues made from numpy arrays share their memory, so the bound buffers are
        # filled and read in place.
        self._binding = self._session.io_binding()
        self._in_bufs, self._out_bufs = [], []
        for p, (shape, dt) in zip(self.inputs, self._in_shapes):
            buf = np.zeros(shape, dtype=dt)
            self._in_bufs.append((self.in_slices[p.name], buf.reshape(-1)))
            self._binding.bind_ortvalue_input(p.name, ort.OrtValue.ortvalue_from_numpy(buf))
        for p, (shape, dt) in zip(self.outputs, self._out_shapes):
            buf = np.zeros(shape, dtype=dt)
            self._out_bufs.append((self.out_slices[p.name], buf.reshape(-1)))
            self._binding.bind_ortvalue_output(p.name, ort.OrtValue.ortvalue_from_numpy(buf))

    def setup(self, t0, h, n_steps):
        self._reset_inputs()
        self.evaluate(t0)

    def evaluate(self, t):
        u, y = self.u, self.y
        for sl, buf in self._in_bufs:
            buf[:] = u[sl]
        self._session.run_with_iobinding(self._binding)
        for sl, buf in self._out_bufs:
            y[sl] = buf

    def step(self, t, h):
        return Status.OK
