"""Blocks run out of process: a third-party FMU that crashes or hangs in a call cannot take the master down.

:class:`IsolatedBlock` builds a block (an :class:`~cosim.runtime.blocks.FMUBlock`, a
:class:`~cosim.runtime.blocks.ModelExchangeBlock`, or any block class that can be imported by
name) in a child process and forwards every call to it through a pipe. The master sees the same
ports, feedthrough and statuses. A call that does not answer within ``timeout`` seconds, or a
child that dies (a segmentation fault in the FMU's binary, an abort), kills the child and raises
:class:`IsolatedBlockError` naming the block, the call and the cause; the master turns it into
a :class:`~cosim.runtime.system.CosimError` like any other failure and frees the other blocks.

Each call costs a round trip between processes (tens of microseconds), so isolation is for
FMUs one does not trust, not for the toolkit's own.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import traceback
from collections.abc import Mapping

import numpy as np

from cosim.runtime.blocks.base import Block, FMUCallError, Status

__all__ = ["IsolatedBlock", "IsolatedBlockError"]

#: seconds a child process may take to start and build its block (imports included)
_START_TIMEOUT = 120.0


class IsolatedBlockError(RuntimeError):
    """The process of an isolated block died or did not answer in time; ``call`` names what it was doing."""

    def __init__(self, block: str, call: str, cause: str):
        self.block, self.call, self.cause = block, call, cause
        super().__init__(f"block {block!r}: {cause} during {call}; its process was stopped")


def _serve(conn, factory, args, kwargs):
    """The child: build the block, then answer calls until ``close``."""
    try:
        block = factory(*args, **kwargs)
    except BaseException as exc:
        conn.send(("error", type(exc).__name__, str(exc), None))
        return
    conn.send(("ok", None))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            block.close()
            return
        op, payload = msg[0], msg[1:]
        try:
            if op == "close":
                block.close()
                conn.send(("ok", None))
                return
            if op in ("setup", "evaluate", "step"):
                u, u_obj, may_roll_back = payload[-3:]
                block.u[:] = u
                if block.u_obj.size:
                    block.u_obj[:] = u_obj
                block.may_roll_back = may_roll_back
            if op == "setup":
                block.setup(*payload[:3])
                result = None
            elif op == "evaluate":
                block.evaluate(payload[0])
                result = None
            elif op == "step":
                result = int(block.step(*payload[:2]))
            elif op == "save":
                block.save()
                result = None
            elif op == "restore":
                block.restore()
                result = None
            elif op == "set_parameters":
                block.set_parameters(payload[0])
                result = None
            else:
                raise ValueError(f"unknown call {op!r}")
            extra = {k: getattr(block, k) for k in ("terminated_at", "terminate_reason") if hasattr(block, k)}
            conn.send(("ok", (result, block.y.copy(), block.y_obj.copy(), extra, block.last_message()
                              if hasattr(block, "last_message") else "")))
        except BaseException as exc:
            status = getattr(exc, "status", None)
            conn.send(("error", type(exc).__name__, str(exc) + ("" if isinstance(exc, FMUCallError)
                                                                else "\n" + traceback.format_exc(limit=3)),
                       int(status) if status is not None else None))


class IsolatedBlock(Block):
    """A block that lives in a child process.

    Parameters
    ----------
    factory : type or callable
        The block class (or a function returning a block), importable by name in a new process
        (``FMUBlock``, ``ModelExchangeBlock``, a class of your module).
    *args, **kwargs
        Passed to ``factory`` in the child; they must be picklable (paths, names, numbers).
    timeout : float
        Seconds each call may take before the child is killed (s); starting the child and building
        the block there may take up to two minutes (a loaded machine importing numpy and fmpy).

    Examples
    --------
    ``IsolatedBlock(FMUBlock, "vendor.fmu", "plant", parameters={"k": 2.0}, timeout=5.0)`` is wired
    and run like ``FMUBlock("vendor.fmu", "plant", parameters={"k": 2.0})``.

    Notes
    -----
    The ports and the feedthrough are read in this process from a block built by ``factory``
    and never set up (for FMU blocks: the model description only; the FMU's binary is loaded in
    the child alone). Rollback is forwarded when the block supports it.
    """

    def __init__(self, factory, *args, timeout: float = 30.0, **kwargs):
        if not (np.isfinite(timeout) and timeout > 0):
            raise ValueError(f"timeout must be a finite number of seconds > 0, got {timeout!r}")
        probe = factory(*args, **kwargs)
        try:
            super().__init__(probe.name, probe.inputs, probe.outputs, feedthrough=probe.feedthrough, rate=probe.rate)
            self.can_rollback = bool(probe.can_rollback)
            self.samples_inputs = probe.samples_inputs
            self.parameters = dict(getattr(probe, "parameters", {}) or {})
        finally:
            probe.close()
        self.factory, self.args, self.kwargs, self.timeout = factory, args, kwargs, float(timeout)
        self._proc = None
        self._conn = None
        self._last = ""
        self.terminated_at = None
        self.terminate_reason = ""

    # -- the process ------------------------------------------------------------------------------
    def _start(self):
        ctx = mp.get_context("spawn")  # a fresh interpreter: nothing of the master's state is shared
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, self.factory, self.args, self.kwargs), daemon=True,
                                 name=f"cosim-{self.name}")
        self._proc.start()
        child.close()
        self._conn = parent
        # a new interpreter imports numpy, fmpy and the block's module first: not the FMU's time
        self._answer("start", max(self.timeout, _START_TIMEOUT))

    def _stop(self):
        proc, conn, self._proc, self._conn = self._proc, self._conn, None, None
        if conn is not None:
            conn.close()
        if proc is not None:
            proc.join(timeout=1.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5.0)

    def _answer(self, call, timeout=None):
        conn, proc = self._conn, self._proc
        timeout = self.timeout if timeout is None else timeout
        try:
            ready = conn.poll(timeout)
        except (EOFError, OSError):
            ready = True
        if not ready:
            self._stop()
            raise IsolatedBlockError(self.name, call, f"no answer within {timeout:g} s (the FMU hangs)")
        try:
            reply = conn.recv()
        except (EOFError, OSError):
            proc.join(timeout=5.0)
            code = proc.exitcode
            why = f"signal {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
            self._stop()
            raise IsolatedBlockError(self.name, call, f"the process died ({why})") from None
        if reply[0] == "error":
            _, kind, text, status = reply
            if status is not None:
                raise FMUCallError(self.name, f"{call} (isolated)", status, text)
            raise RuntimeError(f"block {self.name!r} ({kind} in its process): {text}")
        return reply[1]

    def _call(self, op, *payload):
        if self._conn is None:
            raise IsolatedBlockError(self.name, op, "the block is not set up")
        try:
            self._conn.send((op, *payload))
        except (BrokenPipeError, OSError):
            self._stop()
            raise IsolatedBlockError(self.name, op, "the process is gone") from None
        result, y, y_obj, extra, last = self._answer(op)
        self.y[:] = y
        if self.y_obj.size:
            self.y_obj[:] = y_obj
        self._last = last
        for k, v in extra.items():
            setattr(self, k, v)
        return result

    # -- the block interface ------------------------------------------------------------------------
    def setup(self, t0, h, n_steps):
        self._stop()
        self._reset_inputs()
        self._start()
        self._call("setup", t0, h, n_steps, self.u.copy(), self.u_obj.copy(), self.may_roll_back)

    def evaluate(self, t):
        self._call("evaluate", t, self.u.copy(), self.u_obj.copy(), self.may_roll_back)

    def step(self, t, h):
        return Status(self._call("step", t, h, self.u.copy(), self.u_obj.copy(), self.may_roll_back))

    def save(self):
        if not self.can_rollback:
            super().save()
        self._call("save")

    def restore(self):
        if not self.can_rollback:
            super().restore()
        self._call("restore")

    def set_parameters(self, values: Mapping) -> None:
        """Forwarded to the block (before :meth:`setup` it is stored for the next set-up)."""
        if self._conn is None:
            self.kwargs = dict(self.kwargs, parameters={**self.kwargs.get("parameters", {}), **values})
            return
        self._call("set_parameters", dict(values))

    def last_message(self) -> str:
        """The child block's last logged FMU message."""
        return self._last

    def close(self):
        if self._conn is not None:
            try:
                self._conn.send(("close",))
                if self._conn.poll(min(self.timeout, 5.0)):
                    self._conn.recv()
            except (EOFError, OSError, BrokenPipeError):
                pass
        self._stop()
