"""Systems of blocks: wiring by named signals, its checks, and the evaluation order from direct feedthrough.

A :class:`System` holds blocks and connections ``("<block>.<output>", "<block>.<input>")``.
:meth:`System.check` lists every wiring problem at once; :meth:`System.evaluation_order` and
:meth:`System.algebraic_loops` come from the direct-feedthrough graph (edge A -> B when an
output of A feeds an input of B on which some output of B depends directly): its strongly
connected components, in topological order, ties kept in the order in which blocks were added.
A component whose *ports* form a cycle is an algebraic loop. :meth:`System.run` hands the
system to the run loop, :func:`cosim.runtime.algorithm.run`.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from cosim.runtime.blocks import Block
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
        """Validate the wiring; raise :class:`WiringError` listing every problem.

        Checked: unknown blocks and ports, an input connected twice, sizes, units, and types (a
        port connects to a port of the same family: any floating-point type to any other, an
        integer type, Boolean, Enumeration, String or Binary only to the same type).
        """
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
            if ps.family != pd.family:
                problems.append(f"type mismatch: {src!r} is {ps.type}, {dst!r} expects {pd.type}")
                continue
            if ps.size != pd.size:
                problems.append(f"size mismatch: {src!r} has size {ps.size}, {dst!r} has size {pd.size}")
            if ps.size == pd.size and _units_clash(ps, pd):
                problems.append(f"unit mismatch: {src!r} is in {_unit_text(ps.unit)}, "
                                f"{dst!r} expects {_unit_text(pd.unit)}")
        problems.extend(self._instantiation_problems())
        if problems:
            raise WiringError(problems)

    def _instantiation_problems(self) -> list[str]:
        """FMUs that may be instantiated only once per process but are used by several blocks."""
        users: dict[str, list[str]] = {}
        for b in self._blocks.values():
            md = getattr(b, "model_description", None)
            kind = getattr(b, "_kind", None)
            if md is not None and getattr(kind, "canBeInstantiatedOnlyOncePerProcess", False):
                users.setdefault(f"{md.modelName} ({md.guid})", []).append(b.name)
        return [f"FMU {fmu} can be instantiated only once per process (canBeInstantiatedOnlyOncePerProcess), "
                f"but blocks {names} all use it; run all but one in an IsolatedBlock"
                for fmu, names in users.items() if len(names) > 1]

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
        """Groups of blocks in evaluation order and the algebraic loops among them.

        The groups are the strongly connected components of the direct-feedthrough graph
        (scipy's ``connected_components(connection="strong")``), sorted topologically with ties
        broken by the order in which blocks were added.
        """
        names = list(self._blocks)
        index = {n: i for i, n in enumerate(names)}
        edges = set()
        for src, dst in self._connections:
            sb, (db, dp) = src.split(".")[0], dst.split(".")
            if any(dp in deps for deps in self._blocks[db].feedthrough.values()):
                edges.add((index[sb], index[db]))
        n_comp, label = connected_components(_adjacency(len(names), edges), directed=True, connection="strong")
        members = [[] for _ in range(n_comp)]
        for i in range(len(names)):
            members[label[i]].append(i)
        # Kahn's algorithm on the condensation, smallest declaration index first
        succ = [set() for _ in range(n_comp)]
        indeg = [0] * n_comp
        for a, b in edges:
            ca, cb = label[a], label[b]
            if ca != cb and cb not in succ[ca]:
                succ[ca].add(cb)
                indeg[cb] += 1
        heap = [(members[c][0], c) for c in range(n_comp) if indeg[c] == 0]
        heapq.heapify(heap)
        groups = []
        while heap:
            _, c = heapq.heappop(heap)
            groups.append([self._blocks[names[i]] for i in members[c]])
            for d in succ[c]:
                indeg[d] -= 1
                if indeg[d] == 0:
                    heapq.heappush(heap, (members[d][0], d))
        loops = [loop for loop in (self._port_cycle(g) for g in groups) if loop]
        return groups, loops

    def _port_cycle(self, group):
        """The signals on one cycle of ports inside a group of blocks, or None.

        Nodes are directed ports, ``(block, port, "in")`` and ``(block, port, "out")``, so an
        input and an output of the same name are different nodes: edges run from an input to
        the outputs that depend on it directly, and from an output to the inputs it feeds. A
        cycle exists when a strongly connected component has several nodes; the one reported
        starts at the component's first node and returns to it by a shortest path.
        """
        members = {b.name for b in group}
        pairs = set()
        for b in group:
            for out, deps in b.feedthrough.items():
                pairs.update(((b.name, i, "in"), (b.name, out, "out")) for i in deps)
        for src, dst in self._connections:
            (sb, sp), (db, dp) = src.split("."), dst.split(".")
            if sb in members and db in members:
                pairs.add(((sb, sp, "out"), (db, dp, "in")))
        nodes = sorted({v for e in pairs for v in e})
        if not nodes:
            return None
        at = {v: i for i, v in enumerate(nodes)}
        graph = _adjacency(len(nodes), {(at[a], at[b]) for a, b in pairs})
        _, label = connected_components(graph, directed=True, connection="strong")
        sizes = np.bincount(label)
        cyclic = [i for i in range(len(nodes)) if sizes[label[i]] > 1]
        if not cyclic:
            return None
        start = cyclic[0]
        inside = label == label[start]
        best = None
        for w in graph.indices[graph.indptr[start]:graph.indptr[start + 1]]:
            if not inside[w]:
                continue
            order, pred = breadth_first_order(graph, w, directed=True, return_predecessors=True)
            path, v = [], start
            while v != w:  # walk back from start to w along the predecessors
                v = pred[v]
                path.append(v)
            cycle = [start] + path[::-1]
            if best is None or len(cycle) < len(best):
                best = cycle
        return [f"{nodes[i][0]}.{nodes[i][1]}" for i in best]

    # -- running ------------------------------------------------------------------------------
    def run(self, t_end: float, h: float, *, t0: float = 0.0, method: str = "gauss-seidel",
            loops: str = "refuse", loop_tol: float = 1e-10, loop_max_iter: int = 100,
            discard_retries: int = 0, record: Sequence[str] | None = None, progress: bool | str = False,
            profile: bool = False, out: str | Path | None = None, engine: str = "auto") -> Results:
        """Simulate from ``t0`` to ``t_end`` with macro step ``h`` (the loop is :func:`cosim.runtime.algorithm.run`).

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
        engine : {"auto", "compiled", "python"}
            Where the macro steps run: the compiled loop (native code calling the blocks' kernels,
            :mod:`cosim.runtime.native`) when the plan allows it (``"auto"``), always, or the Python loop.

        Returns
        -------
        cosim.runtime.results.Results
        """
        from cosim.runtime import algorithm

        return algorithm.run(self, t_end, h, t0=t0, method=method, loops=loops, loop_tol=loop_tol,
                             loop_max_iter=loop_max_iter, discard_retries=discard_retries, record=record,
                             progress=progress, profile=profile, out=out, engine=engine)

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


def _unit_list(port):
    return list(port.unit) if isinstance(port.unit, tuple) else [port.unit] * port.size


def _units_clash(a, b) -> bool:
    return any(x and y and x != y for x, y in zip(_unit_list(a), _unit_list(b)))


def _unit_text(unit) -> str:
    return repr(unit) if isinstance(unit, str) else "(" + ", ".join(unit) + ")"


def _adjacency(n: int, edges) -> csr_matrix:
    """The ``n x n`` adjacency matrix of a set of directed edges ``(from, to)``."""
    rows = [a for a, _ in edges]
    cols = [b for _, b in edges]
    return csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
