"""The run loop of a :class:`~cosim.runtime.system.System`: plan once, then resolve and step at every macro step.

Algorithm of one macro step from ``t_k = t0 + k*h`` to ``t_{k+1}`` (each block steps only
when ``k`` is a multiple of its ``rate``, with step ``rate*h``; its outputs are held otherwise):

1. *Resolve* the communication point ``t_k`` (:func:`resolve`): blocks are visited in the
   evaluation order of :meth:`System.evaluation_order`. Each block copies its connected inputs
   and, when it has feedthrough, refreshes its outputs. An algebraic loop is refused
   (``loops="refuse"``, the error names the loop) or solved by fixed-point iteration
   (``loops="iterate"``), restoring FMU states before every re-evaluation when they support
   rollback.
2. *Record* every output (and selected inputs) at ``t_k``.
3. *Step* (:func:`step`): ``method="jacobi"`` steps every block with the inputs of ``t_k`` held;
   ``method="gauss-seidel"`` steps the blocks in the evaluation order and, before a
   block steps, refreshes the inputs it receives from blocks already stepped whose
   output has no direct feedthrough (so it sees their value at ``t_{k+1}``), except for
   sampling blocks (``Block.samples_inputs``, e.g. the on-line identifier), which always
   use the values of ``t_k``.
   A block of rate ``r`` publishes the outputs of its step from ``t_k`` to ``t_{k+r}`` at
   ``t_{k+r}``: in between, the others see the value of ``t_k`` (zero-order hold).

Every copy between blocks is planned once (:func:`plan`): a list of ``(destination buffer,
slice, source buffer, slice)`` per block and phase, adjacent slices fused, so that a macro
step is slice copies and block calls only. By default the plan then runs as native operations
(:class:`_NativeLoop`, ``cosim_run`` of :mod:`cosim.runtime.native`): copies between the flat
buffers, recordings into the result rows and block calls, with no Python per macro step for the
blocks that have a native kernel (FMUs, the table source, the PD law, the NARX and identifier blocks)
and a cffi callback for the others. Whatever a kernel hands back (an FMU's Discard or terminate
request, an error, an exception) is finished by the same Python code as in the Python loop, so both
give the same rows, statuses and errors; iterated groups, Discard retries and String / Binary /
64-bit signals keep the Python loop (``engine`` of :func:`run`, :func:`native_obstacle`).

A block that asks to end the run (:attr:`Status.TERMINATED`, an FMU's terminate request) ends it
cleanly: the run stops after that macro step (at ``t_{k+1}`` when the block reached it, else at
``t_k``), and ``Results.terminated`` names the block, its time and its reason.

Faults: a block that raises, or returns ERROR / FATAL, stops the run with a
:class:`~cosim.runtime.system.CosimError` naming the block, the time and the status; the rows
recorded so far are attached to it (and written to ``out`` when given, without ever hiding the
error that ended the run); every block is closed in all cases. A DISCARD is retried on 2, 4,
8, ... sub-steps after a rollback when ``discard_retries > 0`` and the block supports rollback.

>>> from cosim.runtime.blocks import PythonBlock
>>> from cosim.runtime.system import System
>>> src = PythonBlock("src", outfcn=lambda t, x, u, p: [t], outputs=["y"], feedthrough=False)
>>> run(System([src]), t_end=0.2, h=0.1)["src.y"].tolist()
[0.0, 0.1, 0.2]
"""

from __future__ import annotations

import time as _time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.runtime.blocks import Status
from cosim.runtime.results import Results

__all__ = ["Plan", "plan", "resolve", "step", "run", "native_obstacle", "ENGINES"]

#: How a run executes its plan: in the compiled loop when it can ("auto"), always ("compiled"), or in Python.
ENGINES = ("auto", "compiled", "python")


@dataclass
class Plan:
    """Everything a run needs per macro step, computed once before the first step.

    Attributes
    ----------
    resolve : list
        Per evaluation group, ``(block, copies, has_feedthrough, rate)``; a group that must be
        iterated (a loop, or a block feeding its own feedthrough input) is
        ``(blocks, [copies per block], None, 0)``.
    late : list
        ``(block, copies, rate)``: inputs copied once every group is resolved.
    steps : list
        ``(block, refresh copies, rate, save)`` in stepping order; ``save``: snapshot the block
        before its step (Discard retry).
    columns, object_columns : list of (str, str, int)
        Recorded signals ``(name, unit, size)``, numeric and object-valued (String, Binary, 64-bit
        integers).
    record : list
        ``(source buffer, source slice, column slice, is_object)``.
    """

    resolve: list
    late: list
    steps: list
    columns: list
    object_columns: list
    record: list


@dataclass
class _Options:
    loop_tol: float
    loop_max_iter: int
    discard_retries: int
    timers: dict | None
    #: blocks that asked to end the run, with the time they reached (None: unknown)
    terminated: dict | None = None


class _BlockStatus(Exception):
    """A block returned a status that ends the run (translated into a CosimError by :func:`run`)."""

    def __init__(self, block, time, status, why=""):
        self.block, self.time, self.status, self.why = block, time, status, why


class _BlockFailed(Exception):
    """A block raised; carries the block and the phase (translated into a CosimError by :func:`run`)."""

    def __init__(self, block, phase, exc):
        self.block, self.phase, self.exc = block, phase, exc


# -- planning ------------------------------------------------------------------------------------
def plan(system, groups, alg_loops, *, method: str, discard_retries: int, record) -> Plan:
    """The copy plan of ``system`` for its evaluation ``groups`` (from ``System._order``)."""
    blocks = system.blocks
    # pulls: copied while resolving (inputs of feedthrough blocks, from earlier groups);
    # late: copied once every group is resolved (the rest); refresh: Gauss-Seidel updates
    pulls = {n: [] for n in blocks}
    late = {n: [] for n in blocks}
    refresh = {n: [] for n in blocks}
    order_pos = {b.name: i for i, g in enumerate(groups) for b in g}
    for src, dst in system.connections:
        (sb, sp), (db, dp) = src.split("."), dst.split(".")
        s, d = blocks[sb], blocks[db]
        item = (d.in_buffer(dp), d.in_slices[dp], s.out_buffer(sp), s.out_slices[sp])
        if d.has_feedthrough and order_pos[sb] <= order_pos[db]:
            pulls[db].append(item)
        else:
            late[db].append(item)
        # only between single-rate blocks: a slow block's new outputs belong to a later time
        if (not s.feedthrough[sp] and order_pos[sb] < order_pos[db] and s.rate == 1 and d.rate == 1
                and not d.samples_inputs):
            refresh[db].append(item)
    for table in (pulls, late, refresh):
        for key in table:
            table[key] = _merge(table[key])
    in_loops = {n.split(".")[0] for loop in alg_loops for n in loop}
    # a block feeding one of its own feedthrough inputs (no cycle) needs repeated evaluation too
    self_fed = {db for src, dst in system.connections
                for db, dp in [dst.split(".")] if src.split(".")[0] == db
                and any(dp in deps for deps in blocks[db].feedthrough.values())}
    resolve_plan = []
    for g in groups:
        if len(g) == 1 and g[0].name not in in_loops and g[0].name not in self_fed:
            b = g[0]
            resolve_plan.append((b, pulls[b.name], b.has_feedthrough, b.rate))
        else:
            resolve_plan.append((tuple(g), [pulls[b.name] for b in g], None, 0))
    late_plan = [(b, late[b.name], b.rate) for g in groups for b in g if late[b.name]]
    steps = [(b, refresh[b.name] if method == "gauss-seidel" else (), b.rate, discard_retries > 0 and b.can_rollback)
             for g in groups for b in g]
    columns, object_columns, record_plan = _record_plan(system, record)
    return Plan(resolve_plan, late_plan, steps, columns, object_columns, record_plan)


def _merge(items):
    """Fuse copies between the same two buffers whose slices are adjacent (scalar FMU ports) into one."""
    out = []
    for d, ds, s, ss in sorted(items, key=lambda it: (id(it[0]), id(it[2]), it[1].start)):
        if out:
            pd, pds, ps, pss = out[-1]
            if pd is d and ps is s and pds.stop == ds.start and pss.stop == ss.start:
                out[-1] = (d, slice(pds.start, ds.stop), s, slice(pss.start, ss.stop))
                continue
        out.append((d, ds, s, ss))
    return out


def _record_plan(system, record):
    from cosim.runtime.system import WiringError, _parse_signal

    blocks = system.blocks
    if record is None:
        sigs = [(b, p.name, False) for b in blocks.values() for p in b.outputs]
    else:
        sigs, problems = [], []
        for sig in record:
            bn, pn = _parse_signal(sig)
            b = blocks.get(bn)
            if b is None:
                problems.append(f"record {sig!r}: no block named {bn!r}")
            elif pn in b.out_slices:
                sigs.append((b, pn, False))
            elif pn in b.in_slices:
                sigs.append((b, pn, True))
            else:
                problems.append(f"record {sig!r}: block {bn!r} has no port {pn!r}")
        if problems:
            raise WiringError(problems)
    columns, object_columns, plan_ = [], [], []
    offset = {False: 0, True: 0}
    for b, pn, is_in in sigs:
        port = b.input_port(pn) if is_in else b.output_port(pn)
        obj = port.is_object
        (object_columns if obj else columns).append((f"{b.name}.{pn}", port.unit, port.size))
        buf = (b.in_buffer if is_in else b.out_buffer)(pn)
        src = (b.in_slices if is_in else b.out_slices)[pn]
        off = offset[obj]
        last = next((i for i in range(len(plan_) - 1, -1, -1) if plan_[i][3] == obj), None)
        if last is not None and plan_[last][0] is buf and plan_[last][1].stop == src.start \
                and plan_[last][2].stop == off:
            # adjacent ports of one buffer: one copy
            pb, ps, pc, _ = plan_[last]
            plan_[last] = (buf, slice(ps.start, src.stop), slice(pc.start, off + port.size), obj)
        else:
            plan_.append((buf, src, slice(off, off + port.size), obj))
        offset[obj] = off + port.size
    return columns, object_columns, plan_


# -- one macro step --------------------------------------------------------------------------------
def resolve(p: Plan, t: float, k: int, opts: _Options, pending: dict, skip=()) -> None:
    """Resolve the communication point ``t_k``: copy inputs and refresh feedthrough outputs, group by group.

    Blocks in ``skip`` (those that ended the run) keep the outputs they have.
    """
    timers = opts.timers
    for b, pl, ft, rate in p.resolve:
        if skip and (b in skip if ft is not None else any(x in skip for x in b)):
            continue
        if ft is None:
            _solve_loop(b, pl, t, k, opts, pending)
            continue
        if rate != 1:
            if k % rate:
                continue
            if b.name in pending:
                b.y[:] = pending.pop(b.name)
        for d, ds, s, ss in pl:
            d[ds] = s[ss]
        if ft:
            try:
                if timers is None:
                    b.evaluate(t)
                else:
                    c0 = _time.perf_counter()
                    b.evaluate(t)
                    timers[b.name] += _time.perf_counter() - c0
            except Exception as exc:
                raise _BlockFailed(b, "resolve", exc) from exc
    for _, pl, rate in p.late:
        if rate == 1 or k % rate == 0:
            for d, ds, s, ss in pl:
                d[ds] = s[ss]


def step(p: Plan, t0: float, k: int, h: float, opts: _Options, pending: dict) -> int:
    """Step every block due at ``t_k = t0 + k*h`` (in the plan's order); return the number of WARNING statuses.

    A block of rate ``r`` steps from ``t_k`` by ``t_{k+r} - t_k``, both computed from ``k``, so that
    it lands on the grid exactly (an FMU compares its communication points with ours).
    """
    timers = opts.timers
    t = t0 + k * h
    warnings = 0
    for b, rf, rate, save in p.steps:
        if rate != 1 and k % rate:
            continue
        for d, ds, s, ss in rf:
            d[ds] = s[ss]
        hb = (t0 + (k + rate) * h) - t
        try:
            if save:
                b.save()
            if rate != 1:
                hold = b.y.copy()
            if timers is None:
                st = b.step(t, hb)
            else:
                c0 = _time.perf_counter()
                st = b.step(t, hb)
                timers[b.name] += _time.perf_counter() - c0
            if st:
                warnings += _after_step(b, st, t, hb, save, opts)
        except (_BlockStatus, _BlockFailed):
            raise
        except Exception as exc:
            raise _BlockFailed(b, "step", exc) from exc
        if rate != 1:
            # a slow block publishes its new outputs at its next communication point
            pending[b.name] = b.y.copy()
            b.y[:] = hold
    return warnings


def _after_step(b, st, t, hb, save, opts: _Options) -> int:
    """What a step status other than OK means for the run; 1 for a WARNING (counted), else 0 or an error."""
    if st == Status.WARNING:
        return 1
    if st == Status.DISCARD and save:
        if _retry(b, t, hb, opts.discard_retries) == Status.TERMINATED:
            _note_termination(b, opts)
    elif st == Status.TERMINATED:
        _note_termination(b, opts)
    else:
        why = ("it cannot roll back" if not b.can_rollback else "discard_retries=0") if st == Status.DISCARD else ""
        raise _BlockStatus(b.name, t, Status(st).name if st in range(5) else str(st), why)
    return 0


def _note_termination(b, opts: _Options) -> None:
    """Block ``b`` asked to end the run (an FMU's terminate request): the run stops after this step."""
    if opts.terminated is None:
        opts.terminated = {}
    opts.terminated[b] = (getattr(b, "terminated_at", None), getattr(b, "terminate_reason", "") or "terminate request")


def _solve_loop(group, pulls, t, k, opts: _Options, pending):
    from cosim.runtime.system import CosimError

    active = [(b, pl) for b, pl in zip(group, pulls) if b.rate == 1 or k % b.rate == 0]
    if not active:
        return
    for b, _ in active:
        if b.name in pending:
            b.y[:] = pending.pop(b.name)
    roll = [b for b, _ in active if b.can_rollback and hasattr(b, "model_description")]
    for b in roll:
        try:
            b.save()
        except Exception as exc:
            raise _BlockFailed(b, "resolve", exc) from exc
    change = np.inf
    timers = opts.timers
    for it in range(opts.loop_max_iter):
        old = np.concatenate([b.y for b, _ in active])
        for b, pl in active:
            try:
                if it and b in roll:
                    b.restore()
                for d, ds, s, ss in pl:
                    d[ds] = s[ss]
                c0 = _time.perf_counter()
                b.evaluate(t)
                if timers is not None:
                    timers[b.name] += _time.perf_counter() - c0
            except Exception as exc:
                raise _BlockFailed(b, "resolve", exc) from exc
        new = np.concatenate([b.y for b, _ in active])
        change = float(np.max(np.abs(new - old))) if new.size else 0.0
        if not np.isfinite(change):
            break
        if change <= opts.loop_tol * (1.0 + float(np.max(np.abs(new)))):
            return
    names = ", ".join(b.name for b, _ in active)
    raise CosimError(f"algebraic loop of blocks [{names}] did not converge at t = {t:.6g} s: "
                     f"output change {change:.3g} after {opts.loop_max_iter} fixed-point iterations "
                     f"(tolerance {opts.loop_tol:g})", block=names, time=t, status="LOOP_DIVERGED")


def _retry(b, t, hb, retries):
    for level in range(1, retries + 1):
        b.restore()
        n = 2 ** level
        ok = True
        for j in range(n):
            st = b.step(t + j * hb / n, hb / n)
            if st == Status.DISCARD:
                ok = False
                break
            if st == Status.TERMINATED:
                return st
            if st > Status.DISCARD:
                raise _BlockStatus(b.name, t + j * hb / n, Status(st).name, f"during retry with {n} sub-steps")
        if ok:
            return Status.OK
    raise _BlockStatus(b.name, t, "DISCARD", f"still discarded after {retries} halvings "
                                             f"(sub-step {hb / 2 ** retries:.3g} s)")


# -- the compiled loop ---------------------------------------------------------------------------------
def native_obstacle(p: Plan) -> str | None:
    """Why the plan ``p`` cannot run in the compiled loop, or None when it can.

    The compiled loop runs the plan's copies, recordings and block calls as native operations
    (``cosim_run`` of :mod:`cosim.runtime.native`); it leaves to Python what it does not do:
    iterated groups (algebraic loops, self-fed blocks), Discard retries (rollback) and signals a
    double cannot hold (String, Binary, 64-bit integers).
    """
    if any(ft is None for _, _, ft, _ in p.resolve):
        return "an algebraic loop or a block feeding its own feedthrough input is iterated"
    if any(save for *_, save in p.steps):
        return "blocks are saved before their steps for Discard retries"
    if any(obj for *_, obj in p.record):
        return "String, Binary or 64-bit integer signals are recorded"
    copies = [c for _, pl, _, _ in p.resolve for c in pl] + [c for _, pl, _ in p.late for c in pl] + \
             [c for _, rf, _, _ in p.steps for c in rf]
    buffers = [d for d, _, s_, _ in copies] + [s_ for d, _, s_, _ in copies] + [buf for buf, *_ in p.record]
    if any(not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1 and a.flags.c_contiguous)
           for a in buffers):
        return "some signal buffers are not flat float64 arrays (String, Binary or 64-bit integer ports)"
    return None


class _NativeLoop:
    """The plan of a run as native operations (``cosim_op``), executed by ``cosim_run`` macro step after macro step.

    A block with a :class:`~cosim.runtime.native.NativeKernel` is called in C; any other block
    through a cffi callback of its Python methods. Whatever a kernel hands back (a code >= 2: an
    FMU's Discard, event or terminate request, a failure, an exception of a Python block) is
    finished here exactly as :func:`resolve` and :func:`step` would, and the loop goes on.
    """

    def __init__(self, p: Plan, blocks, data: np.ndarray, t0: float, h: float, profile: bool):
        from cosim.runtime import native

        ffi, lib = native.library()
        self._lib, self.t0, self.h = lib, t0, h
        self.blocks = list(blocks)
        index = {id(b): i for i, b in enumerate(self.blocks)}
        self.kernels = [b.native_kernel() for b in self.blocks]
        n = len(self.blocks)
        self._pending = [np.zeros(b.n_y) if b.rate != 1 else None for b in self.blocks]
        self._hold = [np.zeros(b.n_y) if b.rate != 1 else None for b in self.blocks]
        ops, self.info = [], []  # info per op: (kind, block, rate) for what Python finishes

        def add(kind, b, rate, **fields):
            ops.append(dict(kind=kind, rate=rate, block=index[id(b)], **fields))
            self.info.append((kind, b, rate))

        def copies(items, b, rate):
            for d, ds, s_, ss in items:
                add(lib.COSIM_OP_COPY, b, rate, n=ds.stop - ds.start, dst=native.pointer(d, ds.start),
                    src=native.pointer(s_, ss.start))

        def call(kind, b, rate):
            kern = self.kernels[index[id(b)]]
            fn = None if kern is None else (kern.evaluate if kind == lib.COSIM_OP_EVALUATE else kern.step)
            slot = "evaluate" if kind == lib.COSIM_OP_EVALUATE else "step"
            add(kind, b, rate, **({slot: fn, "ctx": kern.ctx} if fn is not None else {}))

        for b, pl, ft, rate in p.resolve:
            if rate != 1:
                i = index[id(b)]
                add(lib.COSIM_OP_LOAD_PENDING, b, rate, n=b.n_y, dst=native.pointer(b.y),
                    src=native.pointer(self._pending[i]))
            copies(pl, b, rate)
            if ft:
                call(lib.COSIM_OP_EVALUATE, b, rate)
        for b, pl, rate in p.late:
            copies(pl, b, rate)
        for buf, sl_src, sl_dst, _ in p.record:
            ops.append(dict(kind=lib.COSIM_OP_RECORD, rate=1, block=0, n=sl_src.stop - sl_src.start,
                            src=native.pointer(buf, sl_src.start), offset=sl_dst.start))
            self.info.append((lib.COSIM_OP_RECORD, None, 1))
        self.step_begin = len(ops)
        for b, rf, rate, _ in p.steps:
            copies(rf, b, rate)
            i = index[id(b)]
            if rate != 1:
                add(lib.COSIM_OP_HOLD, b, rate, n=b.n_y, dst=native.pointer(self._hold[i]), src=native.pointer(b.y))
            call(lib.COSIM_OP_STEP, b, rate)
            if rate != 1:
                add(lib.COSIM_OP_STORE_PENDING, b, rate, n=b.n_y, dst=native.pointer(b.y),
                    src=native.pointer(self._hold[i]), aux=native.pointer(self._pending[i]))
        self._ops = ffi.new("cosim_op[]", max(len(ops), 1))
        for i, fields in enumerate(ops):
            for key, value in fields.items():
                setattr(self._ops[i], key, value)
        self.timers = np.zeros(n) if profile else None
        self._flags = ffi.new("char[]", max(n, 1))
        self._callback = ffi.callback("cosim_callback_fn", self._python_block)
        self.plan = ffi.new("cosim_plan *", {
            "ops": self._ops, "n_ops": len(ops), "t0": t0, "h": h, "data": native.pointer(data),
            "width": data.shape[1], "k": 0, "op": 0, "timers": native.pointer(self.timers) if profile else ffi.NULL,
            "pending": self._flags, "callback": self._callback})
        self._evaluate = [b.evaluate for b in self.blocks]
        self._step = [b.step for b in self.blocks]
        self._raised = None
        self._status = 0
        self.warnings = 0
        self._keep = (data, ops)

    @property
    def k(self) -> int:
        return int(self.plan.k)

    @property
    def phase(self) -> str:
        return "step" if self.plan.op >= self.step_begin else "resolve"

    def _python_block(self, i, phase, t, h):
        """The cffi callback that runs a block without a kernel: 0, 1 (Warning) or 2 (look at what it left)."""
        try:
            if phase == 0:
                self._evaluate[i](t)
                return 0
            st = self._step[i](t, h)
            if st == 0 or st == 1:
                return int(st)
            self._status = st
        except BaseException as exc:  # nothing may cross the C frames: finished by _finish
            self._raised = exc
        return 2

    def advance(self, k_stop: int, op_stop: int, opts: _Options) -> None:
        """Run up to (not including) op ``op_stop`` of macro step ``k_stop``, finishing what the kernels hand back.

        A block that asks to end the run brings the stop forward to the end of its macro step.
        """
        plan = self.plan
        plan.k_stop, plan.op_stop = k_stop, op_stop
        run = self._lib.cosim_run
        while True:
            code = run(plan)
            if not code:
                return
            self._finish(code, opts)
            plan.op += 1
            if opts.terminated and (plan.k_stop, plan.op_stop) > (plan.k + 1, 0):
                plan.k_stop, plan.op_stop = plan.k + 1, 0

    def _finish(self, code: int, opts: _Options) -> None:
        plan = self.plan
        kind, b, rate = self.info[plan.op]
        k = int(plan.k)
        t = self.t0 + k * self.h
        i = self.blocks.index(b)
        kern = self.kernels[i]
        python = kern is None or (kern.evaluate if kind == self._lib.COSIM_OP_EVALUATE else kern.step) is None
        c0 = _time.perf_counter()
        if kind == self._lib.COSIM_OP_EVALUATE:
            try:
                self._python_result() if python else kern.finish("evaluate", code, t, 0.0)
            except Exception as exc:
                raise _BlockFailed(b, "resolve", exc) from exc
        else:
            hb = (self.t0 + (k + rate) * self.h) - t
            try:
                st = self._python_result() if python else kern.finish("step", code, t, hb)
                if st:
                    self.warnings += _after_step(b, st, t, hb, False, opts)
            except (_BlockStatus, _BlockFailed):
                raise
            except Exception as exc:
                raise _BlockFailed(b, "step", exc) from exc
        if self.timers is not None:
            self.timers[i] += _time.perf_counter() - c0

    def _python_result(self):
        """What the callback left: the exception of a Python block, raised, or the status of its step."""
        exc, st = self._raised, self._status
        self._raised, self._status = None, 0
        if exc is not None:
            raise exc
        return st

    def pending_outputs(self, pending: dict) -> None:
        """Hand the slow blocks' waiting outputs to the Python loop's ``pending`` (a run that ends early)."""
        for i, b in enumerate(self.blocks):
            if self._pending[i] is not None and self._flags[i] != b"\x00":
                pending[b.name] = self._pending[i].copy()
                self._flags[i] = b"\x00"

    def collect(self, opts: _Options) -> int:
        """Add the kernels' wall time to ``opts.timers``; return the WARNING statuses counted so far."""
        if self.timers is not None and opts.timers is not None:
            for b, sec in zip(self.blocks, self.timers):
                opts.timers[b.name] += float(sec)
            self.timers[:] = 0.0
        return int(self.plan.warnings) + self.warnings


def _run_native(loop: _NativeLoop, p: Plan, t0, h, n_steps, opts: _Options, pending, data, objects, info, bar,
                bar_every) -> tuple[int, bool]:
    """The macro steps of a run in the compiled loop; returns the last recorded row and whether the run completed."""
    chunk = bar_every if bar is not None else 4096  # back in Python now and then: progress, Ctrl-C
    while True:
        k_start = loop.k
        k_end = min(k_start + chunk, n_steps)
        loop.advance(k_end, loop.step_begin if k_end == n_steps else 0, opts)
        if opts.terminated:
            loop.pending_outputs(pending)
            return _terminate(p, t0, h, loop.k - 1, opts, pending, data, objects, info), False
        if bar is not None:
            bar.update(k_end - k_start)
        if k_end == n_steps:
            return n_steps, True


# -- the run -----------------------------------------------------------------------------------------
def run(system, t_end: float, h: float, *, t0: float = 0.0, method: str = "gauss-seidel", loops: str = "refuse",
        loop_tol: float = 1e-10, loop_max_iter: int = 100, discard_retries: int = 0,
        record: Sequence[str] | None = None, progress: bool | str = False, profile: bool = False,
        out: str | Path | None = None, engine: str = "auto") -> Results:
    """Simulate ``system`` from ``t0`` to ``t_end`` with macro step ``h`` (see :meth:`System.run`).

    ``engine`` ``"compiled"`` runs the plan in the compiled loop (:class:`_NativeLoop`), ``"python"``
    in the Python loop below, ``"auto"`` (default) in the compiled loop whenever the plan allows it
    (:func:`native_obstacle`); both give the same results. ``Results.info["engine"]`` says which ran.
    """
    from cosim.runtime.system import AlgebraicLoopError, WiringError

    n_steps = _check_arguments(t_end, h, t0, method, loops, discard_retries, loop_max_iter)
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {list(ENGINES)}, got {engine!r}")
    blocks = list(system.blocks.values())
    if not blocks:
        raise WiringError(["the system has no blocks"])
    system.check()
    groups, alg_loops = system._order()
    if alg_loops and loops == "refuse":
        raise AlgebraicLoopError(alg_loops[0])
    fixed = [b.name for b in blocks if discard_retries and b.can_rollback
             and getattr(getattr(b, "_kind", None), "canHandleVariableCommunicationStepSize", True) is False]
    if fixed:
        raise ValueError(f"blocks {fixed}: their FMUs cannot handle variable communication step sizes "
                         "(canHandleVariableCommunicationStepSize = false), which the Discard retry needs; "
                         "run with discard_retries=0")
    p = plan(system, groups, alg_loops, method=method, discard_retries=discard_retries, record=record)
    opts = _Options(loop_tol, loop_max_iter, discard_retries, {b.name: 0.0 for b in blocks} if profile else None)
    for b, _, _, save in p.steps:
        # a block that may be restored to the start of its step must not be told otherwise
        # (FMI's noSetFMUStatePriorToCurrentPoint)
        b.may_roll_back = save
    data = np.full((n_steps + 1, sum(n for _, _, n in p.columns)), np.nan)
    objects = np.full((n_steps + 1, sum(n for _, _, n in p.object_columns)), None, dtype=object)
    obstacle = None if engine == "python" else native_obstacle(p)
    if engine == "compiled" and obstacle is not None:
        raise ValueError(f"engine='compiled' cannot run this system: {obstacle}; use engine='auto' or 'python'")
    info = dict(t0=t0, h=h, n_steps=n_steps, method=method,
                engine="python" if engine == "python" or obstacle is not None else "compiled")
    k, t, warnings, phase = 0, t0, 0, "setup"
    bar = loop = None
    pending: dict[str, np.ndarray] = {}
    wall0 = _time.perf_counter()
    try:
        _setup(blocks, t0, h, n_steps)
        phase = "resolve"
        bar = _progress_bar(progress, n_steps)
        bar_every = max(1, n_steps // 200)
        if info["engine"] == "compiled":
            loop = _NativeLoop(p, blocks, data, t0, h, profile)
            k, completed = _run_native(loop, p, t0, h, n_steps, opts, pending, data, objects, info, bar, bar_every)
            warnings = loop.collect(opts)
            return _results(t0, h, k, data[: k + 1], objects[: k + 1], p, info, wall0, warnings, opts.timers,
                            completed=completed)
        for k in range(n_steps + 1):
            t = t0 + k * h
            resolve(p, t, k, opts, pending)
            _record(p, data[k], objects[k])
            if k == n_steps:
                break
            phase = "step"
            warnings += step(p, t0, k, h, opts, pending)
            phase = "resolve"
            if opts.terminated:
                k = _terminate(p, t0, h, k, opts, pending, data, objects, info)
                return _results(t0, h, k, data[: k + 1], objects[: k + 1], p, info, wall0, warnings, opts.timers,
                                completed=False)
            if bar is not None and k % bar_every == 0:
                bar.update(bar_every)
        return _results(t0, h, n_steps, data, objects, p, info, wall0, warnings, opts.timers, completed=True)
    except Exception as exc:
        if loop is not None:
            k, phase = loop.k, loop.phase
            t = t0 + k * h
            warnings = loop.collect(opts)
        partial = _results(t0, h, k, data[: k + 1], objects[: k + 1], p, info, wall0, warnings, opts.timers,
                           completed=False)
        error = _translate(exc, system, t, h, phase, partial)
        if out is not None:
            _save_partial(partial, out, error)
        if error is exc:
            raise
        raise error from (None if isinstance(exc, _BlockStatus) else _cause(exc))
    finally:
        if bar is not None:
            bar.close()
        _close(blocks)


def _terminate(p: Plan, t0, h, k, opts: _Options, pending, data, objects, info) -> int:
    """End a run that a block asked to end during the step from ``t_k``; return the index of the last row.

    When every block that asked reached ``t_{k+1}``, the communication point ``t_{k+1}`` is
    resolved (those blocks keep their last outputs) and recorded; otherwise the run ends at ``t_k``.
    The block, the time it reached and its reason go to ``info["terminated"]``.
    """
    t_next = t0 + (k + 1) * h
    tol = 1e-9 * max(1.0, abs(t_next), h)
    first = min(opts.terminated.items(), key=lambda kv: kv[1][0] if kv[1][0] is not None else t_next)
    b, (t_reached, reason) = first
    complete = all(tr is None or tr >= t_next - tol for tr, _ in opts.terminated.values())
    info["terminated"] = {"block": b.name, "time": float(t_reached if t_reached is not None else t_next),
                          "reason": reason, "blocks": sorted(x.name for x in opts.terminated)}
    if not complete:
        return k
    resolve(p, t_next, k + 1, opts, pending, skip=set(opts.terminated))
    _record(p, data[k + 1], objects[k + 1])
    return k + 1


def _check_arguments(t_end, h, t0, method, loops, discard_retries, loop_max_iter) -> int:
    """Validate the run arguments; return the number of macro steps."""
    for key, val, ok in (("method", method, ("gauss-seidel", "jacobi")), ("loops", loops, ("refuse", "iterate"))):
        if val not in ok:
            raise ValueError(f"{key} must be one of {list(ok)}, got {val!r}")
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"macro step h must be a finite number > 0 s, got {h!r}")
    if not (np.isfinite(t_end) and np.isfinite(t0) and t_end > t0):
        raise ValueError(f"t_end must be finite and > t0 = {t0!r} s, got {t_end!r}")
    n_f = (t_end - t0) / h
    n_steps = int(round(n_f))
    if abs(n_f - n_steps) > 1e-9 * max(1.0, n_f):
        raise ValueError(f"(t_end - t0)/h must be an integer, got ({t_end} - {t0})/{h} = {n_f}")
    if not isinstance(discard_retries, int) or discard_retries < 0:
        raise ValueError(f"discard_retries must be an integer >= 0, got {discard_retries!r}")
    if not isinstance(loop_max_iter, int) or loop_max_iter < 1:
        raise ValueError(f"loop_max_iter must be an integer >= 1, got {loop_max_iter!r}")
    return n_steps


def _setup(blocks, t0, h, n_steps):
    """Instantiate and initialise every block; afterwards their outputs are valid at ``t0``."""
    for b in blocks:
        try:
            b.setup(t0, h, n_steps)
        except Exception as exc:
            raise _BlockFailed(b, "setup", exc) from exc


def _record(p: Plan, row, object_row) -> None:
    for buf, sl_src, sl_dst, obj in p.record:
        (object_row if obj else row)[sl_dst] = buf[sl_src]


def _progress_bar(progress, n_steps):
    """A tqdm bar when ``progress`` asks for one (a string is its label), else None."""
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=n_steps, unit="step", desc=progress if isinstance(progress, str) else "co-simulation",
                mininterval=0.5)


def _results(t0, h, k, data, objects, p: Plan, info, wall0, warnings, timers, *, completed) -> Results:
    """The rows ``0..k`` as :class:`Results`, with the run information."""
    wall = _time.perf_counter() - wall0
    return Results(t0 + h * np.arange(k + 1), data, p.columns,
                   info=dict(info, wall_time_s=wall, warnings=warnings, block_time_s=timers, completed=completed),
                   objects=(objects, p.object_columns))


def _translate(exc, system, t, h, phase, partial):
    """The :class:`CosimError` that reports ``exc``, naming the block whose call failed."""
    from cosim.runtime.system import CosimError

    if isinstance(exc, _BlockStatus):
        msg = f"block {exc.block!r} returned status {exc.status} at t = {exc.time:.6g} s"
        if exc.why:
            msg += f" ({exc.why})"
        blk = system.blocks.get(exc.block)
        last = blk.last_message() if hasattr(blk, "last_message") else ""
        if last:
            msg += f"; FMU log: {last}"
        return CosimError(msg, block=exc.block, time=exc.time, status=exc.status, results=partial)
    if isinstance(exc, CosimError):
        exc.results = partial
        return exc
    if isinstance(exc, _BlockFailed):
        block, phase, inner = exc.block, exc.phase, exc.exc
        # an FMU call error names the block that made the call: it is the authority
        name = getattr(inner, "block", None) if isinstance(getattr(inner, "block", None), str) else block.name
        rate = block.rate
    else:
        name, inner, rate = "<master>", exc, 1
    status = getattr(inner, "status", None)
    label = status.name if isinstance(status, Status) else "EXCEPTION"
    where = {"setup": "during setup", "resolve": "while evaluating outputs",
             "step": f"in the step from t = {t:.6g} s to {t + rate * h:.6g} s"}[phase]
    return CosimError(f"block {name!r} failed at t = {t:.6g} s ({where}) with status {label}: "
                      f"{type(inner).__name__}: {inner}", block=name, time=t, status=label, results=partial)


def _cause(exc):
    return exc.exc if isinstance(exc, _BlockFailed) else exc


def _save_partial(partial: Results, out, error: BaseException) -> None:
    """Write the partial results to ``out``; a failure to write is noted on ``error``, never raised instead of it."""
    try:
        partial.to_csv(out)
    except Exception as exc:  # the run's own error is the one to report
        error.add_note(f"the partial results could not be written to {str(out)!r}: {type(exc).__name__}: {exc}")


def _close(blocks) -> None:
    """Close every block, even when one fails; a failure to close is raised only when no other error is."""
    import sys

    errors = []
    for b in blocks:
        try:
            b.close()
        except Exception as e:  # closing must reach every block
            errors.append(f"{b.name}: {e}")
    if errors and sys.exc_info()[0] is None:
        raise RuntimeError("closing blocks failed: " + "; ".join(errors))
