"""The co-simulation master: a :class:`System` of blocks connected by named signals, stepped at a fixed macro step.

Algorithm of one macro step from ``t_k = t0 + k*h`` to ``t_{k+1}`` (each block steps only
when ``k`` is a multiple of its ``rate``, with step ``rate*h``; its outputs are held otherwise):

1. *Resolve* the communication point ``t_k``: blocks are visited in the evaluation order,
   a topological order of the direct-feedthrough graph (edge A -> B when an output of A
   feeds an input of B on which some output of B depends directly; ties keep the order in
   which blocks were added). Each block copies its connected inputs and, when it has
   feedthrough, refreshes its outputs. A strongly connected group of that graph whose
   ports form a cycle is an *algebraic loop*: it is refused (``loops="refuse"``, the
   error names the loop) or solved by fixed-point iteration (``loops="iterate"``),
   restoring FMU states before every re-evaluation when they support rollback.
2. *Record* every output (and selected inputs) at ``t_k``.
3. *Step*: ``method="jacobi"`` steps every block with the inputs of ``t_k`` held;
   ``method="gauss-seidel"`` steps the blocks in the evaluation order and, before a
   block steps, refreshes the inputs it receives from blocks already stepped whose
   output has no direct feedthrough (so it sees their value at ``t_{k+1}``), except for
   sampling blocks (``Block.samples_inputs``, e.g. the on-line identifier), which always
   use the values of ``t_k``.
   A block of rate ``r`` publishes the outputs of its step from ``t_k`` to ``t_{k+r}`` at
   ``t_{k+r}``: in between, the others see the value of ``t_k`` (zero-order hold).

Faults: a block that raises, or returns ERROR / FATAL, stops the run with a
:class:`CosimError` naming the block, the time and the status; the rows recorded so far are
attached to it (and written to ``out`` when given); every block is closed in all cases.
A DISCARD is retried on 2, 4, 8, ... sub-steps after a rollback when ``discard_retries > 0``
and the block supports rollback.
"""

from __future__ import annotations

import heapq
import time as _time
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from cosim.runtime.blocks import Block, Status
from cosim.runtime.results import Results

__all__ = ["System", "CosimError", "WiringError", "AlgebraicLoopError"]


class WiringError(ValueError):
    """The connections of a system are invalid; ``problems`` lists every problem found."""

    def __init__(self, problems: Sequence[str]):
        self.problems = list(problems)
        super().__init__("invalid wiring:\n  - " + "\n  - ".join(self.problems))


class AlgebraicLoopError(ValueError):
    """The system contains an algebraic loop and ``loops="refuse"``; ``loop`` lists its signals."""

    def __init__(self, loop: Sequence[str]):
        self.loop = list(loop)
        super().__init__("algebraic loop through " + " -> ".join(self.loop + self.loop[:1])
                         + "; break it with a block without direct feedthrough or run with loops='iterate'")


class CosimError(RuntimeError):
    """A run stopped because of a block.

    Attributes
    ----------
    block : str
        Name of the failing block (or of the loop's blocks, comma separated).
    time : float
        Communication point (s) at which the failure happened.
    status : str
        ``"ERROR"``, ``"FATAL"``, ``"DISCARD"`` or ``"EXCEPTION"``.
    results : cosim.runtime.results.Results
        The rows recorded up to the failure.
    """

    def __init__(self, message: str, *, block: str, time: float, status: str, results=None):
        self.block, self.time, self.status, self.results = block, time, status, results
        super().__init__(message)


def _parse_signal(sig) -> tuple[str, str]:
    if not isinstance(sig, str) or sig.count(".") != 1 or sig.startswith(".") or sig.endswith("."):
        raise WiringError([f"signal name must be '<block>.<variable>', got {sig!r}"])
    b, p = sig.split(".")
    return b, p


class System:
    """Blocks connected by named signals ``"<block>.<port>"``.

    Parameters
    ----------
    blocks : iterable of Block, optional
    connections : iterable of (str, str), optional
        Pairs ``(source output, destination input)``.

    Examples
    --------
    >>> from cosim.runtime.blocks import PythonBlock, Port
    >>> src = PythonBlock("src", outfcn=lambda t, x, u, p: [2.0 * t], outputs=["y"], feedthrough=False)
    >>> gain = PythonBlock("gain", outfcn=lambda t, x, u, p: 3.0 * u, inputs=["u"], outputs=["y"])
    >>> res = System([src, gain], [("src.y", "gain.u")]).run(t_end=1.0, h=0.5)
    >>> res["gain.y"].tolist()
    [0.0, 3.0, 6.0]
    """

    def __init__(self, blocks: Iterable[Block] = (), connections: Iterable[tuple[str, str]] = ()):
        self._blocks: dict[str, Block] = {}
        self._connections: list[tuple[str, str]] = []
        for b in blocks:
            self.add(b)
        for src, dst in connections:
            self.connect(src, dst)

    # -- description --------------------------------------------------------------------------
    @property
    def blocks(self) -> dict[str, Block]:
        """Blocks by name, in the order they were added."""
        return dict(self._blocks)

    @property
    def connections(self) -> list[tuple[str, str]]:
        """The ``(source, destination)`` signal pairs."""
        return list(self._connections)

    def add(self, *blocks: Block) -> System:
        """Add blocks; returns the system."""
        for b in blocks:
            if not isinstance(b, Block):
                raise WiringError([f"expected a Block, got {type(b).__name__} {b!r}"])
            if b.name in self._blocks:
                raise WiringError([f"duplicate block name {b.name!r}"])
            self._blocks[b.name] = b
        return self

    def connect(self, src: str, dst: str) -> System:
        """Connect output signal ``src`` to input signal ``dst`` (validated by :meth:`check`)."""
        _parse_signal(src)
        _parse_signal(dst)
        self._connections.append((src, dst))
        return self

    def check(self) -> None:
        """Validate the wiring; raise :class:`WiringError` listing every problem."""
        problems = []
        seen_dst = {}
        for src, dst in self._connections:
            (sb, sp), (db, dp) = _parse_signal(src), _parse_signal(dst)
            ps = self._port(sb, sp, "output", src, problems)
            pd = self._port(db, dp, "input", dst, problems)
            if dst in seen_dst:
                problems.append(f"input {dst!r} is connected twice (from {seen_dst[dst]!r} and {src!r})")
            seen_dst[dst] = src
            if ps is None or pd is None:
                continue
            if ps.size != pd.size:
                problems.append(f"size mismatch: {src!r} has size {ps.size}, {dst!r} has size {pd.size}")
            if ps.size == pd.size and _units_clash(ps, pd):
                problems.append(f"unit mismatch: {src!r} is in {_unit_text(ps.unit)}, "
                                f"{dst!r} expects {_unit_text(pd.unit)}")
        if problems:
            raise WiringError(problems)

    def _port(self, b, p, kind, sig, problems):
        blk = self._blocks.get(b)
        if blk is None:
            problems.append(f"signal {sig!r}: no block named {b!r}; blocks are {list(self._blocks)}")
            return None
        ports = blk.outputs if kind == "output" else blk.inputs
        for port in ports:
            if port.name == p:
                return port
        other = blk.inputs if kind == "output" else blk.outputs
        if any(port.name == p for port in other):
            problems.append(f"signal {sig!r} is an {'input' if kind == 'output' else 'output'} of {b!r}, "
                            f"it cannot be a connection {'source' if kind == 'output' else 'destination'}")
        else:
            problems.append(f"signal {sig!r}: block {b!r} has no {kind} {p!r}; its {kind}s are "
                            f"{[q.name for q in ports]}")
        return None

    # -- ordering -----------------------------------------------------------------------------
    def evaluation_order(self) -> list[list[str]]:
        """Groups of block names in evaluation order; a group of several blocks is a cycle.

        Raises :class:`WiringError` for invalid wiring.
        """
        self.check()
        groups, _ = self._order()
        return [[b.name for b in g] for g in groups]

    def algebraic_loops(self) -> list[list[str]]:
        """Every algebraic loop, each as the list of signals on one cycle."""
        self.check()
        return self._order()[1]

    def _order(self):
        names = list(self._blocks)
        index = {n: i for i, n in enumerate(names)}
        succ = {n: set() for n in names}
        for src, dst in self._connections:
            sb, (db, dp) = src.split(".")[0], dst.split(".")
            blk = self._blocks[db]
            if any(dp in deps for deps in blk.feedthrough.values()):
                succ[sb].add(db)
        sccs = _tarjan(names, succ)
        comp = {n: i for i, c in enumerate(sccs) for n in c}
        # Kahn's algorithm on the condensation, smallest declaration index first
        csucc = {i: set() for i in range(len(sccs))}
        indeg = {i: 0 for i in range(len(sccs))}
        for a in names:
            for b in succ[a]:
                ca, cb = comp[a], comp[b]
                if ca != cb and cb not in csucc[ca]:
                    csucc[ca].add(cb)
                    indeg[cb] += 1
        heap = [(min(index[n] for n in c), i) for i, c in enumerate(sccs) if indeg[i] == 0]
        heapq.heapify(heap)
        groups = []
        while heap:
            _, i = heapq.heappop(heap)
            groups.append(sorted((self._blocks[n] for n in sccs[i]), key=lambda b: index[b.name]))
            for j in csucc[i]:
                indeg[j] -= 1
                if indeg[j] == 0:
                    heapq.heappush(heap, (min(index[n] for n in sccs[j]), j))
        loops = []
        for g in groups:
            loop = self._port_cycle(g)
            if loop:
                loops.append(loop)
        return groups, loops

    def _port_cycle(self, group):
        """A cycle of ports inside a group of blocks, or None.

        Nodes are directed ports, ``(block, port, "in")`` and ``(block, port, "out")``, so an
        input and an output of the same name are different nodes: edges run from an input to
        the outputs that depend on it directly, and from an output to the inputs it feeds.
        """
        members = {b.name for b in group}
        edges: dict[tuple, list[tuple]] = {}
        for b in group:
            for out, deps in b.feedthrough.items():
                for i in deps:
                    edges.setdefault((b.name, i, "in"), []).append((b.name, out, "out"))
        for src, dst in self._connections:
            (sb, sp), (db, dp) = src.split("."), dst.split(".")
            if sb in members and db in members:
                edges.setdefault((sb, sp, "out"), []).append((db, dp, "in"))
        color: dict[tuple, int] = {}
        stack: list[tuple] = []

        def dfs(v):
            color[v] = 1
            stack.append(v)
            for w in edges.get(v, ()):
                if color.get(w, 0) == 1:
                    return stack[stack.index(w):]
                if color.get(w, 0) == 0:
                    found = dfs(w)
                    if found:
                        return found
            color[v] = 2
            stack.pop()
            return None

        for v in sorted(edges):
            if color.get(v, 0) == 0:
                found = dfs(v)
                if found:
                    return [f"{b}.{p}" for b, p, _ in found]
        return None

    # -- running ------------------------------------------------------------------------------
    def run(self, t_end: float, h: float, *, t0: float = 0.0, method: str = "gauss-seidel",
            loops: str = "refuse", loop_tol: float = 1e-10, loop_max_iter: int = 100,
            discard_retries: int = 0, record: Sequence[str] | None = None, progress: bool | str = False,
            profile: bool = False, out: str | Path | None = None) -> Results:
        """Simulate from ``t0`` to ``t_end`` with macro step ``h``.

        Parameters
        ----------
        t_end, h, t0 : float
            End time, base macro step and start time (s); ``(t_end - t0)/h`` must be an integer.
        method : {"gauss-seidel", "jacobi"}
        loops : {"refuse", "iterate"}
            What to do with algebraic loops.
        loop_tol : float
            Convergence of the loop iteration: max change of the loop's outputs
            ``<= loop_tol * (1 + max|y|)``.
        loop_max_iter : int
            Iterations before the loop is declared divergent.
        discard_retries : int
            Halvings tried after a DISCARD (0: a DISCARD is an error).
        record : sequence of str, optional
            Signals to record (outputs or inputs); default every output of every block.
        progress : bool or str
            Show a tqdm progress bar (a string is its label).
        profile : bool
            Measure the wall time spent in each block (adds a little overhead).
        out : path-like, optional
            CSV file for the results when the run fails (partial results are always attached
            to the :class:`CosimError`).

        Returns
        -------
        cosim.runtime.results.Results
        """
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
        if not self._blocks:
            raise WiringError(["the system has no blocks"])
        self.check()
        groups, alg_loops = self._order()
        if alg_loops and loops == "refuse":
            raise AlgebraicLoopError(alg_loops[0])
        blocks = list(self._blocks.values())

        # incoming connections per block, as (dst array, dst slice, src block, src slice)
        # pulls: copied while resolving (inputs of feedthrough blocks, from earlier groups);
        # late: copied once every group is resolved (the rest); refresh: Gauss-Seidel updates
        pulls = {b.name: [] for b in blocks}
        late = {b.name: [] for b in blocks}
        refresh = {b.name: [] for b in blocks}
        order_pos = {b.name: i for i, g in enumerate(groups) for b in g}
        for src, dst in self._connections:
            (sb, sp), (db, dp) = src.split("."), dst.split(".")
            s, d = self._blocks[sb], self._blocks[db]
            item = (d, d.in_slices[dp], s, s.out_slices[sp])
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
        late_plan = [(b, late[b.name], b.rate) for g in groups for b in g if late[b.name]]

        columns, col_plan = self._record_plan(record)
        data = np.full((n_steps + 1, sum(n for _, _, n in columns)), np.nan)
        timers = {b.name: 0.0 for b in blocks} if profile else None
        res_info = dict(t0=t0, h=h, n_steps=n_steps, method=method)
        k = 0
        current = None
        phase = "setup"
        t = t0
        bar = None
        warnings = 0
        pending: dict[str, np.ndarray] = {}
        wall0 = _time.perf_counter()
        try:
            for b in blocks:
                current = b
                b.setup(t0, h, n_steps)
            current = None
            phase = "resolve"
            if progress:
                from tqdm import tqdm

                desc = progress if isinstance(progress, str) else "co-simulation"
                bar = tqdm(total=n_steps, unit="step", desc=desc, mininterval=0.5)
            # after setup the blocks' y are valid at t0; all inputs are pulled in the first resolve
            plan = []
            in_loops = {n.split(".")[0] for loop in alg_loops for n in loop}
            # a block feeding one of its own feedthrough inputs (no cycle) needs repeated evaluation too
            self_fed = {db for src, dst in self._connections
                        for db, dp in [dst.split(".")] if src.split(".")[0] == db
                        and any(dp in deps for deps in self._blocks[db].feedthrough.values())}
            for g in groups:
                if len(g) == 1 and g[0].name not in in_loops and g[0].name not in self_fed:
                    b = g[0]
                    plan.append((b, pulls[b.name], b.has_feedthrough, b.rate))
                else:
                    plan.append((tuple(g), [pulls[b.name] for b in g], None, 0))
            step_plan = [(b, refresh[b.name] if method == "gauss-seidel" else (), b.rate,
                          discard_retries > 0 and b.can_rollback) for g in groups for b in g]
            for b, _, _, save in step_plan:
                # a block that may be restored to the start of its step must not be told otherwise
                # (FMI's noSetFMUStatePriorToCurrentPoint)
                b.may_roll_back = save
            bar_every = max(1, n_steps // 200)
            for k in range(n_steps + 1):
                t = t0 + k * h
                # 1. resolve the communication point t_k
                for b, pl, ft, rate in plan:
                    if ft is None:
                        self._solve_loop(b, pl, t, k, loop_tol, loop_max_iter, timers, pending)
                        continue
                    if rate != 1:
                        if k % rate:
                            continue
                        if b.name in pending:
                            b.y[:] = pending.pop(b.name)
                    current = b
                    for d, ds, s, ss in pl:
                        d.u[ds] = s.y[ss]
                    if ft:
                        if timers is None:
                            b.evaluate(t)
                        else:
                            c0 = _time.perf_counter()
                            b.evaluate(t)
                            timers[b.name] += _time.perf_counter() - c0
                for _, pl, rate in late_plan:
                    if rate == 1 or k % rate == 0:
                        for d, ds, s, ss in pl:
                            d.u[ds] = s.y[ss]
                # 2. record
                row = data[k]
                for arr_owner, sl_src, sl_dst, is_in in col_plan:
                    row[sl_dst] = (arr_owner.u if is_in else arr_owner.y)[sl_src]
                if k == n_steps:
                    break
                # 3. step
                phase = "step"
                for b, rf, rate, save in step_plan:
                    if rate != 1 and k % rate:
                        continue
                    current = b
                    for d, ds, s, ss in rf:
                        d.u[ds] = s.y[ss]
                    hb = rate * h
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
                        if st == Status.WARNING:
                            warnings += 1
                        elif st == Status.DISCARD and save:
                            self._retry(b, t, hb, discard_retries)
                        else:
                            why = ("it cannot roll back" if not b.can_rollback else "discard_retries=0") \
                                if st == Status.DISCARD else ""
                            raise _BlockStatus(b.name, t, Status(st).name if st in range(5) else str(st), why)
                    if rate != 1:
                        # a slow block publishes its new outputs at its next communication point
                        pending[b.name] = b.y.copy()
                        b.y[:] = hold
                current = None
                phase = "resolve"
                if bar is not None and k % bar_every == 0:
                    bar.update(bar_every)
            wall = _time.perf_counter() - wall0
            return Results(t0 + h * np.arange(n_steps + 1), data, columns,
                           info=dict(res_info, wall_time_s=wall, warnings=warnings,
                                     block_time_s=timers, completed=True))
        except Exception as exc:
            wall = _time.perf_counter() - wall0
            partial = Results(t0 + h * np.arange(k + 1), data[: k + 1], columns,
                              info=dict(res_info, wall_time_s=wall, warnings=warnings,
                                        block_time_s=timers, completed=False))
            if out is not None:
                partial.to_csv(out)
            if isinstance(exc, _BlockStatus):
                msg = f"block {exc.block!r} returned status {exc.status} at t = {exc.time:.6g} s"
                if exc.why:
                    msg += f" ({exc.why})"
                blk = self._blocks.get(exc.block)
                last = blk.last_message() if hasattr(blk, "last_message") else ""
                if last:
                    msg += f"; FMU log: {last}"
                err = CosimError(msg, block=exc.block, time=exc.time, status=exc.status, results=partial)
                raise err from None
            if isinstance(exc, CosimError):
                exc.results = partial
                raise
            name = current.name if current is not None else "<master>"
            status = getattr(exc, "status", None)
            label = status.name if isinstance(status, Status) else "EXCEPTION"
            where = {"setup": "during setup", "resolve": "while evaluating outputs",
                     "step": f"in the step from t = {t:.6g} s to {t + (current.rate if current else 1) * h:.6g} s"}[phase]
            raise CosimError(f"block {name!r} failed at t = {t:.6g} s ({where}) with status {label}: "
                             f"{type(exc).__name__}: {exc}",
                             block=name, time=t, status=label, results=partial) from exc
        finally:
            if bar is not None:
                bar.close()
            errors = []
            for b in blocks:
                try:
                    b.close()
                except Exception as e:  # closing must reach every block
                    errors.append(f"{b.name}: {e}")
            if errors and not _in_exception():
                raise RuntimeError("closing blocks failed: " + "; ".join(errors))

    def _record_plan(self, record):
        columns, plan, off = [], [], 0
        if record is None:
            sigs = [(b, p.name, False) for b in self._blocks.values() for p in b.outputs]
        else:
            sigs, problems = [], []
            for sig in record:
                bn, pn = _parse_signal(sig)
                b = self._blocks.get(bn)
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
        for b, pn, is_in in sigs:
            port = b.input_port(pn) if is_in else b.output_port(pn)
            columns.append((f"{b.name}.{pn}", port.unit, port.size))
            src = (b.in_slices if is_in else b.out_slices)[pn]
            if plan and plan[-1][0] is b and plan[-1][3] == is_in and plan[-1][1].stop == src.start:
                # adjacent ports of one block: one copy
                last = plan[-1]
                plan[-1] = (b, slice(last[1].start, src.stop), slice(last[2].start, off + port.size), is_in)
            else:
                plan.append((b, src, slice(off, off + port.size), is_in))
            off += port.size
        return columns, plan

    def _solve_loop(self, group, pulls, t, k, tol, max_iter, timers, pending):
        active = [(b, pl) for b, pl in zip(group, pulls) if b.rate == 1 or k % b.rate == 0]
        if not active:
            return
        for b, _ in active:
            if b.name in pending:
                b.y[:] = pending.pop(b.name)
        roll = [b for b, _ in active if b.can_rollback and hasattr(b, "model_description")]
        for b in roll:
            b.save()
        change = np.inf
        for it in range(max_iter):
            old = np.concatenate([b.y for b, _ in active])
            for b, pl in active:
                if it and b in roll:
                    b.restore()
                for d, ds, s, ss in pl:
                    d.u[ds] = s.y[ss]
                c0 = _time.perf_counter()
                b.evaluate(t)
                if timers is not None:
                    timers[b.name] += _time.perf_counter() - c0
            new = np.concatenate([b.y for b, _ in active])
            change = float(np.max(np.abs(new - old))) if new.size else 0.0
            if not np.isfinite(change):
                break
            if change <= tol * (1.0 + float(np.max(np.abs(new)))):
                return
        names = ", ".join(b.name for b, _ in active)
        raise CosimError(f"algebraic loop of blocks [{names}] did not converge at t = {t:.6g} s: "
                         f"output change {change:.3g} after {max_iter} fixed-point iterations "
                         f"(tolerance {tol:g})", block=names, time=t, status="LOOP_DIVERGED")

    def _retry(self, b, t, hb, retries):
        for level in range(1, retries + 1):
            b.restore()
            n = 2 ** level
            ok = True
            for j in range(n):
                st = b.step(t + j * hb / n, hb / n)
                if st == Status.DISCARD:
                    ok = False
                    break
                if st > Status.DISCARD:
                    raise _BlockStatus(b.name, t + j * hb / n, Status(st).name, f"during retry with {n} sub-steps")
            if ok:
                return
        raise _BlockStatus(b.name, t, "DISCARD", f"still discarded after {retries} halvings "
                                                 f"(sub-step {hb / 2 ** retries:.3g} s)")

    def close(self) -> None:
        """Close every block (:meth:`run` already does so after each run; this is for blocks set up by hand)."""
        errors = []
        for b in self._blocks.values():
            try:
                b.close()
            except Exception as e:  # closing must reach every block
                errors.append(f"{b.name}: {e}")
        if errors:
            raise RuntimeError("closing blocks failed: " + "; ".join(errors))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self):
        return f"System(blocks={list(self._blocks)}, connections={len(self._connections)})"


class _BlockStatus(Exception):
    def __init__(self, block, time, status, why=""):
        self.block, self.time, self.status, self.why = block, time, status, why


def _merge(items):
    """Fuse copies between the same two blocks whose slices are adjacent (scalar FMU ports) into one."""
    out = []
    for d, ds, s, ss in sorted(items, key=lambda it: (id(it[0]), id(it[2]), it[1].start)):
        if out:
            pd, pds, ps, pss = out[-1]
            if pd is d and ps is s and pds.stop == ds.start and pss.stop == ss.start:
                out[-1] = (d, slice(pds.start, ds.stop), s, slice(pss.start, ss.stop))
                continue
        out.append((d, ds, s, ss))
    return out


def _unit_list(port):
    return list(port.unit) if isinstance(port.unit, tuple) else [port.unit] * port.size


def _units_clash(a, b) -> bool:
    return any(x and y and x != y for x, y in zip(_unit_list(a), _unit_list(b)))


def _unit_text(unit) -> str:
    return repr(unit) if isinstance(unit, str) else "(" + ", ".join(unit) + ")"


def _in_exception() -> bool:
    import sys

    return sys.exc_info()[0] is not None


def _tarjan(nodes, succ):
    """Strongly connected components (iterative Tarjan)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(sorted(succ[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            advanced = False
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(succ[w]))))
                    advanced = True
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                out.append(comp)
    return out
