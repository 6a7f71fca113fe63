"""Blocks that fail the way a faulty third-party FMU does, for the out-of-process tests (importable by a child)."""

import ctypes
import time

from cosim.runtime.blocks import Block, Status


class Faulty(Block):
    """Counts its steps; at ``t >= t_fail`` it segfaults in native code, hangs, or raises, as ``how`` says."""

    def __init__(self, name="faulty", how="segfault", t_fail=0.25):
        super().__init__(name, ["u"], ["n"], feedthrough=False)
        self.how, self.t_fail = how, t_fail

    def setup(self, t0, h, n_steps):
        self.y[:] = 0.0

    def step(self, t, h):
        if t >= self.t_fail - 1e-12:
            if self.how == "segfault":
                ctypes.string_at(0)  # reads address 0: SIGSEGV, as a crashing binary would
            elif self.how == "hang":
                time.sleep(3600)
            else:
                raise ValueError("the model rejected u")
        self.y[:] = self.y + 1.0 + self.u
        return Status.OK
