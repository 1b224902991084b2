"""The kernels' control-flow graph (``kernels/cfg.toml``): block ids, edges, weights, post-dominators.

Each loop variant (:data:`LOOPS`, a compile-time option of the kernels) has
its own graph, :func:`kernel_cfg` ``(loop)``: ``cfg.toml`` gives every block
once, with the parts of the variants it belongs to, and every edge once,
shared by all variants, by the variants made of one part, or by those made
of two (``[[joint]]``); a variant's block ids number its own blocks in the
file's order, so the default variant's ids do not depend on the others.

``EXIT`` is a virtual block after the ``exit`` block (id ``len(blocks)``):
a lane whose trace has ended is there.  Immediate post-dominators are
computed on the graph with that virtual exit, by the iterative data-flow
algorithm (Cooper, Harvey & Kennedy 2001) on the reversed graph.

Block weights (instructions per execution) are not part of ``cfg.toml``:
they are counted from the compiled kernels of each GPU target
(:mod:`traversal.weights`) into one table file per target and loop variant,
``kernels/weights/TARGET.toml`` for the default one and
``kernels/weights/TARGET.LOOP.toml`` for the others
(:func:`weight_table_path`, :func:`target_cfg`), with one
``[weights.STRUCTURE.RAYS]`` table per structure and ray type, because each
ray type runs its own build of the kernels.  Any TOML of that shape, or with
``[weights.STRUCTURE]`` tables that weigh every ray type of a structure
alike, can override them (:meth:`ControlFlowGraph.with_weights`).
"""

import math
import tomllib
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numba as nb
import numpy as np

from accel.util.errors import InputError
from accel.builders.trees import TRAVERSAL_KERNELS, TRAVERSALS

from .ray_types import RAY_TYPES

CFG_FILE = Path(__file__).parent / "kernels" / "cfg.toml"
WEIGHTS_DIR = Path(__file__).parent / "kernels" / "weights"

_DATA = tomllib.loads(CFG_FILE.read_text())

LOOPS = tuple(_DATA["loops"])
"""The loop variants of the kernels (``[loops.NAME]`` of ``cfg.toml``), the default first."""

DEFAULT_LOOP = LOOPS[0]


def check_loop(loop):
    """``loop`` if it is one of :data:`LOOPS`, else an :class:`InputError` naming the valid ones."""
    if loop not in LOOPS:
        raise InputError(f"unknown loop variant {loop!r}; choose one of {', '.join(LOOPS)}")
    return loop


def loop_parts(loop):
    """The parts (``[parts.NAME]`` of ``cfg.toml``) loop variant ``loop`` is made of."""
    return tuple(_DATA["loops"][check_loop(loop)]["parts"])


def loop_defines(loop):
    """The preprocessor symbols that select loop variant ``loop``'s code in the kernels."""
    return tuple(_DATA["parts"][p]["define"] for p in loop_parts(loop) if "define" in _DATA["parts"][p])


def loop_doc(loop):
    """One line on loop variant ``loop``."""
    return _DATA["loops"][check_loop(loop)]["doc"]


LOOP_HEADER = "loop"
"""The block heading the traversal loop (:meth:`ControlFlowGraph.loop_blocks`)."""

EDGE_ARROW = " -> "
"""How a weights file names an edge: ``"interior -> push"``."""

EXIT_NAME = "<exit>"
"""The virtual exit's name in an edge of a weights file."""

BUFFERS = ("nodes", "leaves")
"""Buffer ids of memory events: 0 the interior buffer, 1 the leaf buffer."""


class StepWeights(NamedTuple):
    """The weights a simulated step is charged with: its block's, and those of the code on the edges its lanes
    take.

    A step of block ``a`` with ``n`` active lanes, ``n_b`` of them going on
    to block ``b``, counts ``block[a] * n + sum_b edge[a, c_b] * n_b``
    weighted active lanes and ``(block[a] + sum_{b : n_b > 0} edge[a, c_b]) * W``
    weighted lane slots: the code on an edge runs only if a lane takes it,
    and then with those lanes.  ``c_b`` is ``b``'s successor column
    (:meth:`ControlFlowGraph.successor_columns`).

    Attributes
    ----------
    block : (B,) float64
    edge : (B+1, SUCCESSOR_COLUMNS) float64
    """

    block: np.ndarray
    edge: np.ndarray

    def per_step(self, block, active, successors, width):
        """(weighted active lanes, weighted lane slots) of each step, as (S,) float64 arrays.

        ``block`` (S,) ints, ``active`` (S,) ints, ``successors`` (S, D) lanes per successor column.
        """
        return _per_step(np.asarray(block), np.asarray(active), np.asarray(successors),
                         np.asarray(self.block, np.float64), np.asarray(self.edge, np.float64), float(width))


@nb.njit(cache=True, nogil=True)
def _per_step(block, active, successors, weight, edge, width):
    # One pass: numpy's (S, D) temporaries cost half a batch's warp replay or more.  The edges' sums run column by
    # column, as numpy's reduction of a row adds them.
    n = block.shape[0]
    weighted, issued = np.empty(n), np.empty(n)
    for s in range(n):
        b = block[s]
        on, taken = 0.0, 0.0
        for c in range(successors.shape[1]):
            on += edge[b, c] * np.float64(successors[s, c])
            taken += edge[b, c] * np.float64(successors[s, c] > 0)
        weighted[s] = weight[b] * np.float64(active[s]) + on
        issued[s] = (weight[b] + taken) * width
    return weighted, issued


@dataclass(frozen=True)
class ControlFlowGraph:
    """Blocks, edges and per-structure weights of the traversal kernels.

    Attributes
    ----------
    names : tuple of str
        Block names; a block's id is its index.
    docs : tuple of str
    memory : (B,) int8
        Buffer id read by each block (:data:`BUFFERS`), -1 for none.
    memory_bytes : dict of str to int
        Bytes read by each memory block, by name, where fixed (interior nodes
        read their layout's size).
    edges : (B+1, B+1) bool
        ``edges[a, b]``: block b may follow block a; the last row and column
        are the virtual exit.
    weights : dict of (str, str) to (B,) float64
        Instructions per execution, per (structure, ray type)
        (:meth:`weights_for`); empty in the graph of :func:`kernel_cfg`,
        filled by :func:`target_cfg` and :meth:`with_weights`.
    edge_weights : dict of (str, str) to dict of (int, int) to float
        Per (structure, ray type), the instructions of the code on an edge
        (block ids): what runs between two blocks with the lanes that go
        from the one to the other (:meth:`edge_weights_for`).
    weight_sources : dict of (str, str) to str
        Per (structure, ray type), what its weights came from: a target
        name or the name of an override file.
    loop : str
        The loop variant (:data:`LOOPS`) whose kernels the graph is of.
    """

    names: tuple
    docs: tuple
    memory: np.ndarray
    memory_bytes: dict
    edges: np.ndarray
    weights: dict = field(default_factory=dict)
    edge_weights: dict = field(default_factory=dict)
    weight_sources: dict = field(default_factory=dict)
    loop: str = DEFAULT_LOOP

    @property
    def exit(self):
        """Id of the virtual exit block."""
        return len(self.names)

    def block(self, name):
        return self.names.index(name)

    def ipdom(self):
        """(B+1,) int64: immediate post-dominator of each block (the virtual exit's is itself)."""
        return ipdom_of(self.edges)

    def opencl_header(self):
        lines = [f"/* Generated by traversal/cfg.py from kernels/cfg.toml: block ids of the trace events"
                 f"{'' if self.loop == DEFAULT_LOOP else ' (loop variant ' + self.loop + ')'}. */"]
        lines += [f"#define VX_BLOCK_{n.upper()} {i}" for i, n in enumerate(self.names)]
        lines += [f"#define VX_BUFFER_{b.upper()} {i}" for i, b in enumerate(BUFFERS)]
        return "\n".join(lines) + "\n"

    def loop_blocks(self, header=LOOP_HEADER):
        """Ids of the blocks of the traversal loop headed by ``header``, sorted.

        They are the blocks on a path from ``header`` back to it that neither
        ends a ray (``done``) nor starts one (``fetch``, ``sample``): the loop body,
        without what comes before or after a ray's traversal.  Where the
        traversal is a loop of its own this is its natural loop (the sample
        loop around it, which also returns to the header, passes through
        ``done`` and ``sample``); with persistent threads, where one loop
        runs a lane's rays one after the other, it is that loop's
        iterations that only traverse.
        """
        n = len(self.names)
        h = self.block(header)
        succ = [set(np.nonzero(self.edges[b, :n])[0]) for b in range(n)]
        pred = [set(np.nonzero(self.edges[:n, b])[0]) for b in range(n)]
        avoid = {self.block(b) for b in ("done", "fetch", "sample") if b in self.names}
        after = set().union(*(_reach(succ, [s], avoid) for s in succ[h]))
        before = set().union(*(_reach(pred, [p], avoid) for p in pred[h]))
        return tuple(sorted(int(b) for b in after & before | {h}))

    def per_ray_blocks(self):
        """Ids of the blocks a lane runs for each ray it traces, sorted: those on a cycle through ``sample``.

        The rest (the entry and the exit) a lane runs once, whatever its rays:
        a run that traces every m-th sample of each pixel
        (:mod:`simt.sampling`) weighs these blocks' steps m times.
        """
        n = len(self.names)
        h = self.block("sample")
        succ = [set(np.nonzero(self.edges[b, :n])[0]) for b in range(n)]
        pred = [set(np.nonzero(self.edges[:n, b])[0]) for b in range(n)]
        after = set().union(*(_reach(succ, [s], set()) for s in succ[h]))
        before = set().union(*(_reach(pred, [p], set()) for p in pred[h]))
        return tuple(sorted(int(b) for b in after & before | {h}))

    def successor_columns(self):
        """(B+1, B+1) int8: per edge ``a -> b``, the column where a step of ``a`` counts the lanes going to ``b``.

        A block's successors take columns ``0, 1, ...`` in block order; -1
        where there is no edge.  Every graph has at most
        :data:`SUCCESSOR_COLUMNS` successors per block.
        """
        column = np.full(self.edges.shape, -1, dtype=np.int8)
        for a in range(self.edges.shape[0]):
            succ = np.flatnonzero(self.edges[a])
            column[a, succ] = np.arange(len(succ))
        return column

    def edge_weights_for(self, structure, rays):
        """(B+1, SUCCESSOR_COLUMNS) float64: the weight of the code on each edge, by the successor columns.

        Row ``a``, column ``successor_columns()[a, b]``: the instructions that
        run between blocks ``a`` and ``b`` with the lanes that take that edge
        (0 where none do, and for graphs without edge weights).
        """
        out = np.zeros((self.edges.shape[0], SUCCESSOR_COLUMNS))
        column = self.successor_columns()
        for (a, b), w in self.edge_weights.get((TRAVERSALS[structure], rays), {}).items():
            out[a, column[a, b]] = w
        return out

    def charged_per_block(self):
        """A copy whose edges' code is charged to their first block, to every one of its lanes: the model in
        which a block's code runs with all its lanes whichever way they go on (``weighing = "per-block"``)."""
        weights = {}
        for key, w in self.weights.items():
            w = np.array(w, dtype=np.float64)
            for (a, _), x in self.edge_weights.get(key, {}).items():
                w[a] += x
            weights[key] = w
        return replace(self, weights=weights, edge_weights={},
                       weight_sources={k: f"{v}, per block" for k, v in self.weight_sources.items()})

    def step_weights(self, structure, rays):
        """The :class:`StepWeights` of a ray type through a structure: block and edge weights together."""
        return StepWeights(self.weights_for(structure, rays), self.edge_weights_for(structure, rays))

    def weight_source(self, structure, rays):
        """What the weights of a ray type through a structure came from (:attr:`weight_sources`)."""
        return self.weight_sources[(TRAVERSALS[structure], rays)]

    def weights_for(self, structure, rays):
        """The weights of the blocks a ray type runs through a structure.

        Parameters
        ----------
        structure : str
            One of :data:`accel.builders.trees.STRUCTURES`, weighed as the kernel that traces it
            (:data:`~accel.builders.trees.TRAVERSALS`).
        rays : str
            One of :data:`traversal.ray_types.RAY_TYPES`.

        Returns
        -------
        (B,) float64
            Instructions per execution of each block in the kernel build of
            that ray type (:data:`weights`).
        """
        return self.weights[(TRAVERSALS[structure], rays)]

    def with_weights(self, path, source=None, complete=False):
        """A copy whose weights of the (structure, ray type) pairs a TOML file gives are replaced.

        The file has, per structure it overrides, either ``[weights.STRUCTURE]``
        (block weights for every ray type) or ``[weights.STRUCTURE.RAYS]``
        tables (block weights for one ray type each); pairs it does not give
        keep their weights.  A table may also weigh the code on edges, as
        ``"a -> b" = w`` (edges it does not name weigh 0).

        Parameters
        ----------
        path : path-like
        source : str, optional
            The name of these weights in :attr:`weight_sources` (default: the file name).
        complete : bool
            Require weights for every structure and ray type.

        Raises
        ------
        InputError
            One line naming the file and the field, if the file is missing,
            is not TOML, or has a table of the wrong shape.
        """
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise InputError(f"{path}: no such weights file") from None
        except tomllib.TOMLDecodeError as err:
            raise InputError(f"{path}: not valid TOML ({err})") from None
        new = _weights(data, self.names, self.edges, path, required=complete)
        return replace(self, weights={**self.weights, **{k: w for k, (w, _) in new.items()}},
                       edge_weights={**self.edge_weights, **{k: e for k, (_, e) in new.items()}},
                       weight_sources={**self.weight_sources, **dict.fromkeys(new, source or Path(path).name)})


def weight_table_path(target, loop=DEFAULT_LOOP):
    """The committed weight table of a GPU target (:data:`traversal.compiled.TARGETS`) and loop variant."""
    return WEIGHTS_DIR / (f"{target}.toml" if check_loop(loop) == DEFAULT_LOOP else f"{target}.{loop}.toml")


def regenerate_command(target, loop=DEFAULT_LOOP):
    """The command (run in the repository's root) that writes :func:`weight_table_path` of ``target``, ``loop``."""
    option = "" if loop == DEFAULT_LOOP else f" --loop {loop}"
    return (f"voxtrace weights --target {target}{option} -o "
            f"{weight_table_path(target, loop).relative_to(CFG_FILE.parents[2])}")


@lru_cache(maxsize=None)
def target_cfg(target, loop=DEFAULT_LOOP):
    """The graph of a loop variant with the weights of a target's committed table (every structure and ray
    type), named by the target.

    Raises :class:`InputError`, naming the command that makes the table, if
    the table is missing or does not fit the variant's blocks.
    """
    try:
        return kernel_cfg(loop).with_weights(weight_table_path(target, loop), source=target, complete=True)
    except InputError as err:
        raise InputError(f"{err} (make the table with: {regenerate_command(target, loop)})") from None


def _reach(succ, starts, avoid):
    """Blocks reachable from ``starts`` without entering ``avoid``."""
    seen = set(starts) - avoid
    todo = list(seen)
    while todo:
        for s in succ[todo.pop()]:
            if s not in seen and s not in avoid:
                seen.add(s)
                todo.append(s)
    return seen


def _weights(data, names, edges, path, required=True):
    """The block weights of a TOML document, per (structure, ray type) it gives.

    Parameters
    ----------
    data : dict
        The parsed document: ``[weights.STRUCTURE]`` tables of block weights,
        or of ``RAYS`` sub-tables of block weights (see :meth:`ControlFlowGraph.with_weights`).
    names : tuple of str
        Block names.
    edges : (B+1, B+1) bool
        The graph's edges (the weighed ones must be among them).
    path : path-like
        The file, for error messages.
    required : bool
        Require every structure and ray type.

    Returns
    -------
    dict of (str, str) to ((B,) float64, dict of (int, int) to float)
        Block weights and edge weights.
    """
    unknown = sorted(set(data) - {"weights", "counts"})
    if unknown:
        raise InputError(f"{path}: {unknown[0]}: not a table of a weights file; it has [weights.STRUCTURE] or "
                         "[weights.STRUCTURE.RAYS] tables")
    if not isinstance(data.get("weights"), dict) or not data["weights"]:
        raise InputError(f"{path}: no [weights.STRUCTURE] or [weights.STRUCTURE.RAYS] table: the file weighs "
                         "nothing")
    out = {}
    for structure, table in data["weights"].items():
        field_ = f"weights.{structure}"
        if structure not in TRAVERSAL_KERNELS:
            what = (f"{structure} is traced, and weighed, as {TRAVERSALS[structure]}" if structure in TRAVERSALS
                    else "unknown structure")
            raise InputError(f"{path}: {field_}: {what}; use {', '.join(TRAVERSAL_KERNELS)}")
        if not isinstance(table, dict):
            raise InputError(f"{path}: {field_}: expected a table of block weights or of ray types")
        per_rays = {k: v for k, v in table.items() if isinstance(v, dict)}
        if not per_rays:
            out.update(dict.fromkeys([(structure, r) for r in RAY_TYPES],
                                     _block_weights(table, names, edges, path, field_)))
            continue
        flat = [k for k in table if k not in per_rays]
        if flat:
            raise InputError(f"{path}: {field_}.{flat[0]}: a block weight beside per-ray-type tables "
                             f"({', '.join(per_rays)}); give one or the other")
        for rays, sub in per_rays.items():
            if rays not in RAY_TYPES:
                raise InputError(f"{path}: {field_}.{rays}: unknown ray type; use {', '.join(RAY_TYPES)}")
            out[(structure, rays)] = _block_weights(sub, names, edges, path, f"{field_}.{rays}")
    missing = [f"{s}.{r}" for s in TRAVERSAL_KERNELS for r in RAY_TYPES if (s, r) not in out]
    if required and missing:
        raise InputError(f"{path}: [weights.STRUCTURE.RAYS] tables needed for every structure and ray type; "
                         f"missing weights.{', weights.'.join(missing)}")
    return out


def _block_weights(table, names, edges, path, field_):
    """(B,) float64 of a table with a number >= 0 for every block, and the ``"a -> b"`` edge weights it gives;
    else an :class:`InputError` naming ``field_``."""
    bad = [k for k, v in table.items()
           if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0]
    if bad:
        raise InputError(f"{path}: {field_}.{bad[0]}: expected a finite number >= 0, got {table[bad[0]]!r}")
    on_edges = {k: v for k, v in table.items() if EDGE_ARROW in k}
    blocks = {k: v for k, v in table.items() if k not in on_edges}
    unknown = set(blocks) - set(names)
    if unknown:
        raise InputError(f"{path}: {field_}: unknown blocks {sorted(unknown)}; blocks are {names}")
    missing = set(names) - set(blocks)
    if missing:
        raise InputError(f"{path}: {field_}: missing blocks {sorted(missing)}")
    edge_weights = {}
    for key, w in on_edges.items():
        a, _, b = (x.strip() for x in key.partition(EDGE_ARROW))
        ends = [names.index(x) if x in names else len(names) if x == EXIT_NAME else None for x in (a, b)]
        if None in ends or not edges[ends[0], ends[1]]:
            raise InputError(f"{path}: {field_}.\"{key}\": not an edge of the graph; an edge is "
                             f"\"BLOCK{EDGE_ARROW}BLOCK\" (or {EXIT_NAME} after it) with blocks {names}")
        if w:
            edge_weights[tuple(ends)] = float(w)
    if not any(blocks.values()) and not edge_weights:
        raise InputError(f"{path}: {field_}: every block and edge weighs 0, so every weighted efficiency would be "
                         "0 / 0; give the blocks their instruction counts (or weigh one block 1)")
    return np.array([float(blocks[n]) for n in names]), edge_weights


def reverse_post_order(root, successors):
    """The nodes reachable from ``root`` in reverse post-order of a depth-first search.

    ``successors(b)`` gives the successors of node ``b`` in the order to visit them.
    """
    order, seen, stack = [], {root}, [(root, iter(successors(root)))]
    while stack:
        node, it = stack[-1]
        nxt = next(it, None)
        if nxt is None:
            order.append(node)
            stack.pop()
        elif nxt not in seen:
            seen.add(nxt)
            stack.append((nxt, iter(successors(nxt))))
    return order[::-1]


def immediate_dominators(rpo, preds):
    """Immediate dominators by the iterative data-flow algorithm (Cooper, Harvey & Kennedy 2001).

    Parameters
    ----------
    rpo : sequence
        The nodes reachable from the root in reverse post-order; ``rpo[0]`` is the root.
    preds : mapping or sequence
        ``preds[b]``: the predecessors of node ``b`` (unreachable ones are ignored).

    Returns
    -------
    dict
        Immediate dominator of each node of ``rpo`` (the root's is itself).
    """
    index = {b: i for i, b in enumerate(rpo)}
    idom = {rpo[0]: rpo[0]}

    def intersect(a, b):
        while a != b:
            while index[a] > index[b]:
                a = idom[a]
            while index[b] > index[a]:
                b = idom[b]
        return a

    changed = True
    while changed:
        changed = False
        for b in rpo[1:]:
            done = [p for p in preds[b] if p in idom]
            new = done[0]
            for p in done[1:]:
                new = intersect(p, new)
            if idom.get(b) != new:
                idom[b] = new
                changed = True
    return idom


def ipdom_of(edges):
    """(n,) int64: immediate post-dominator of each node of a graph whose last node is its exit.

    ``edges`` (n, n) bool is the adjacency matrix; post-dominators are the
    dominators of the reversed graph rooted at the exit.
    """
    n = edges.shape[0]
    exit_ = n - 1
    succ = [np.nonzero(edges[i])[0].tolist() for i in range(n)]
    # The reversed graph, from the exit: its successors are the original predecessors, and its predecessors
    # the original successors.
    rpo = reverse_post_order(exit_, lambda b: [j for j in range(n) if edges[j, b] and j != b])
    idom = immediate_dominators(rpo, succ)
    out = np.full(n, -1, dtype=np.int64)
    for b, d in idom.items():
        out[b] = d
    if np.any(out < 0):
        raise ValueError("some blocks can not reach the exit")
    return out


@lru_cache(maxsize=None)
def kernel_cfg(loop=DEFAULT_LOOP):
    """The :class:`ControlFlowGraph` of the kernels of loop variant ``loop``, without weights (see :func:`target_cfg`).

    Its blocks are those of ``cfg.toml`` that name no part or one of the
    variant's, in the file's order; its edges those every variant has, those
    of its parts and those of the ``[[joint]]`` entries whose parts it has
    all of.
    """
    parts = set(loop_parts(loop))
    blocks = [b for b in _DATA["blocks"] if "parts" not in b or parts & set(b["parts"])]
    names = tuple(b["name"] for b in blocks)
    n = len(names)
    edges = np.zeros((n + 1, n + 1), dtype=bool)
    joint = [e for j in _DATA.get("joint", []) if parts >= set(j["parts"]) for e in j["edges"]]
    for a, b in _DATA["edges"] + [e for p in loop_parts(loop) for e in _DATA["parts"][p]["edges"]] + joint:
        edges[names.index(a), names.index(b)] = True
    edges[names.index("exit"), n] = True
    memory = np.array([BUFFERS.index(b["memory"]) if "memory" in b else -1 for b in blocks], dtype=np.int8)
    memory_bytes = {b["name"]: b["bytes"] for b in blocks if "bytes" in b}
    return ControlFlowGraph(names, tuple(b["doc"] for b in blocks), memory, memory_bytes, edges, loop=loop)


SUCCESSOR_COLUMNS = max(int(kernel_cfg(loop).edges.sum(axis=1).max()) for loop in LOOPS)
"""The most successors a block has in any loop variant's graph: the columns a replay's step counts lanes in."""
