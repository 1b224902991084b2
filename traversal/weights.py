"""Instruction weights from the compiled kernels: what a target's utilisation counter counts, per block and edge.

The simulator weighs every issued step of a block by the instructions the
block issues, and the code on the edges its lanes take by the lanes that
take them (:mod:`simt.run`, :class:`traversal.cfg.StepWeights`).  This module reads those numbers off the
kernels clang makes for a target (:mod:`traversal.compiled`), built with
``VX_MARK`` so that every instrumentation point of ``kernels/cfg.toml`` leaves
a ``; vx_block N`` marker in the assembly.

What is counted
---------------
GCN and RDNA (gfx701, gfx90a, gfx1100 in wave32 and wave64)
    ``valu``: vector-ALU instructions, the ``v_*`` mnemonics (``v_readlane``
    and ``v_readfirstlane`` included: the VALU issues them; RDNA 3's dual
    issue ``v_dual_*`` counts once, one instruction issued).  This is what
    GPUPerfAPI's VALUUtilization averages active lanes over, so it is the
    weight.  Beside it: ``vmem``, vector memory (``buffer_``, ``tbuffer_``,
    ``global_``, ``flat_``, ``scratch_``, ``image_``: issued to the texture
    units, not the VALU); ``lds``, local data share (``ds_``, its own unit;
    the kernels use none today); ``scalar``, every ``s_*`` instruction
    (scalar ALU, scalar memory, branches, waits); ``total``, all of them.
PTX (sm_90)
    ``total``: every instruction, the weight.  PTX is a virtual ISA, so this
    approximates the SASS ptxas would make (which no open tool produces).

Attribution
-----------
Each kernel function is split into machine basic blocks: at every label
(``.LBB0_4:``, ``$L__BB0_4:``) and every ``%bb.N:`` comment LLVM prints for
blocks entered by fall-through, and after every branch.  Successors are the
branch targets and, unless the block ends in an unconditional branch or a
return, the next block in layout.  A machine block runs all its code with one
set of lanes (GCN's EXEC; no branch inside it), and the simulator knows, per
step, the lanes of a marker (one ``; vx_block N`` line, a *copy* of a block)
and how many of them go on to each next block.  So each instruction is
charged to the lanes that run it:

1. In a machine block with markers: from a marker to the next, to that
   marker; before its first marker, to that one (same lanes).
2. In a machine block without one, to a marker whose machine block is
   *control equivalent* to it (one dominates the other, the other
   post-dominates it, and no loop holds only one of them): it runs once
   with the same lanes every time that marker does.  The copy in effect at
   its start (that of its predecessors if they agree, else of its immediate
   dominator) if it is one, else the nearest such above it in the dominator
   or post-dominator tree.
3. Else, to an *edge*: where every path into the block comes from one
   marker ``a`` and every path out of it reaches one marker ``b``, every
   path from ``a`` to ``b`` passes it and none comes back to it without a
   marker, it runs with the lanes that go from ``a`` to ``b``.  The table
   weighs the edge, and the simulator charges it per step to the lanes that
   take it (:class:`traversal.cfg.StepWeights`): the code between two
   markers, a branch's side that the trace shows a lane took.
4. Else the instruction runs *under a branch inside a block*, with lanes the
   trace does not show: it is counted with the copy in effect at its block's
   start (charged to all that copy's lanes), and the table records it as
   ``branched``.  So does code after a write that narrows GCN's EXEC inside
   one machine block, and code of a machine block entered without a branch
   from one whose last write of EXEC narrowed it (the compiler leaves out
   the skip of a short side).

The kernels are written so that rule 4 leaves only register copies in the
default loop variant: selects instead of branches inside a block, each
branch that stays either between two markers or with a marker of its own
on each side (``tests/test_weights.py`` checks it for gfx701 and sm_90).
What it leaves: the copies a join's values need on one way into it
(GCN ``v_mov_b32``, PTX ``mov``), and PTX's jumps; in the other loop
variants also a few loads the compiler leaves under a branch and GCN's
atomic optimiser (one lane of the wave adds for all).  The tables give each
block's ``branched`` part.

The ``VX_MARK`` statement has no operands and no memory clobber, so the
compiler may schedule code across it within a machine block: the primary
kernel's camera ray, for one, lands after the ``root`` marker that follows
``sample`` in the same machine block.  That shifts instructions between
blocks that run one after the other with the same lanes, so the weighted
efficiency does not change; only the per-block figures do.

A block may have several copies in one kernel (code duplicated by the
optimiser): its count is the mean over its copies, each copy being one
alternative path that runs the block once; an edge's, the sum over the
copy pairs it joins over the copies of its first block.  Blocks whose marker
the kernel lacks (optimised away, or a block of another structure) count 0,
and the table says so.

Kernels
-------
A table is of one loop variant (:data:`traversal.cfg.LOOPS`): its graph's
blocks, counted in its builds.  Each ray type runs its own build (stack of 8
entries, the study's samples per pixel,
:data:`traversal.ray_types.DEFAULT_SPP`), and the kernel measured for it
(:data:`traversal.ray_types.KERNELS`): ``vx_primary`` for primary rays,
``vx_secondary`` built with the ray type's ``VX_RAYS`` for shadow, soft and
AO rays.  So the table keeps one weight per (structure, ray type, block)
and per (structure, ray type, edge with code), each the count in that ray
type's kernel, and the simulator weighs a frame
by its ray type's.  The builds' traversal blocks are the same code up to
register allocation; they differ in the per-ray blocks: the camera ray and
the result stores of ``vx_primary``, and the sample of each secondary ray
type (a shadow ray to the point light, a point on the area light, a
cosine-weighted AO direction), which with the scheduling across markers
described above also moves instructions between ``entry``, ``sample`` and
``root``.
"""

import os
import re
import subprocess
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from accel.builders.trees import TRAVERSAL_KERNELS

from . import compiled
from .cfg import DEFAULT_LOOP, EDGE_ARROW, EXIT_NAME, check_loop, immediate_dominators, kernel_cfg, loop_doc, \
    regenerate_command, reverse_post_order
from .program import KernelOptions
from .ray_types import DEFAULT_SPP, KERNELS, RAY_TYPES

GCN_CLASSES = (("valu", ("v_",)), ("vmem", ("buffer_", "tbuffer_", "global_", "flat_", "scratch_", "image_")),
               ("lds", ("ds_",)), ("scalar", ("s_",)))
"""GCN mnemonic prefixes of each counted class (``total`` counts every instruction)."""

QUANTITIES = {"gcn": ("valu", "vmem", "lds", "scalar", "total"), "ptx": ("total",)}
"""The counts kept per ISA."""

WEIGHT = {"gcn": "valu", "ptx": "total"}
"""The count each ISA's weights are: what its utilisation counter averages over."""


STACK_SIZE = 8
"""Short-stack entries of the study's build."""

_GCN_SYMBOL = re.compile(r"^([A-Za-z_][\w.$]*):")
_GCN_BLOCK_LABEL = re.compile(r"^(\.LBB\d+_\d+):")
_PTX_BLOCK_LABEL = re.compile(r"^(\$L__BB\d+_\d+):")
_BB_COMMENT = re.compile(r"^\s*(?:;|//)\s*%bb\.\d+:")
_GCN_FUNCTION = re.compile(r"^\s*\.type\s+([A-Za-z_]\w*),\s*@function", re.M)
_PTX_FUNCTION = re.compile(r"^(?:\.visible\s+)?\.(?:entry|func)\s+(?:\([^)]*\)\s*)?([A-Za-z_]\w*)")


@dataclass
class MachineBlock:
    """One machine basic block: its items in order and its successors.

    Attributes
    ----------
    label : str or None
        Its label, None for a block entered by fall-through only.
    items : list of tuple
        ``("marker", block id)`` or ``("insn", mnemonic, exec_effect)``, where
        ``exec_effect`` is what the instruction does to GCN's EXEC
        (:func:`_exec_effect`; 0 for PTX).
    successors : list
        While parsing, ``("fall", None)`` and ``("label", target)`` entries;
        then (:func:`_link`) the indices of the machine blocks control may
        go to next.
    """

    label: str
    items: list
    successors: list


def _instruction(isa, line):
    """(mnemonic, operands, predicated) of an assembly line, or None if it is no instruction."""
    code = line.split(";" if isa == "gcn" else "//", 1)[0].strip()
    if not code or code.startswith((".", "{", "}", ";")) or code.endswith(":"):
        return None
    predicated = code.startswith("@")  # a PTX guard predicate
    if predicated:
        code = code.split(None, 1)[1]
    # PTX ends instructions with ";", also those without operands ("ret;").
    name, _, operands = code.rstrip(";").strip().partition(" ")
    return name, operands.strip(), predicated


def _exec_effect(name, operands):
    """What a GCN instruction does to EXEC: -1 may take lanes out of it (a write but an OR), 1 puts lanes back
    (an OR into it, as at a join), 0 leaves it."""
    # exec_lo: EXEC of a wave32 (RDNA).
    if "saveexec" not in name and operands.split(",")[0].strip() not in ("exec", "exec_lo"):
        return 0
    return 1 if name.startswith("s_or") else -1


def _control(isa, name, operands, predicated):
    """(branch target or None, falls through) of an instruction that ends a machine block, else None."""
    if isa == "gcn":
        if name == "s_branch":
            return operands.split()[0], False
        if name.startswith("s_cbranch_"):
            return operands.split()[-1], True
        if name in ("s_endpgm", "s_setpc_b64"):
            return None, False
    elif name.split(".")[0] == "bra":
        return operands.split()[0], predicated
    elif name in ("ret", "exit"):
        return None, predicated
    return None


class _Splitter:
    """The machine blocks of one function, built line by line."""

    def __init__(self):
        self.blocks = []
        self.current = None
        self.ended = True  # the current block ended in a branch that does not fall through

    def start(self, label):
        """Open a new machine block; an empty unlabelled one opened by a branch takes the label instead."""
        cur = self.current
        if cur is not None and not cur.items and cur.label is None and not self.ended:
            cur.label = label
            return
        if cur is not None and not self.ended:
            cur.successors.append(("fall", None))
        self.current = MachineBlock(label, [], [])
        self.blocks.append(self.current)
        self.ended = False

    def add(self, item):
        if self.ended:
            self.start(None)  # code after a return or an unconditional branch, without a label
        self.current.items.append(item)


def split_functions(asm, isa):
    """The functions of an assembly text, each split into machine basic blocks.

    Parameters
    ----------
    asm : str
        GCN assembly or PTX, as :func:`traversal.compiled.compile_kernel` returns it.
    isa : {"gcn", "ptx"}

    Returns
    -------
    dict of str to list of MachineBlock
        Per function name, its machine blocks in layout order (the first is the entry).
    """
    functions, name, body = {}, None, None
    symbols = set(_GCN_FUNCTION.findall(asm))
    for line in asm.splitlines():
        if name is None:
            # GCN: a function runs from its symbol's label to .Lfunc_endN; PTX: from its
            # .entry line's "{" to the "}" in column 0.
            m = _GCN_SYMBOL.match(line) if isa == "gcn" else _PTX_FUNCTION.match(line)
            if m and (isa == "ptx" or m.group(1) in symbols):
                name, body = m.group(1), _Splitter()
                if isa == "gcn":
                    body.start(name)
            continue
        if line.startswith(".Lfunc_end" if isa == "gcn" else "}"):
            functions[name] = _link(body.blocks)
            name = None
            continue
        if isa == "ptx" and not body.blocks:
            if line.startswith("{"):
                body.start(name)
            continue
        marker = compiled.MARKER.search(line)
        label = (_GCN_BLOCK_LABEL if isa == "gcn" else _PTX_BLOCK_LABEL).match(line)
        if marker:
            body.add(("marker", int(marker.group(1))))
        elif label:
            body.start(label.group(1))
        elif _BB_COMMENT.match(line):
            body.start(None)
        else:
            insn = _instruction(isa, line)
            if insn is None:
                continue
            body.add(("insn", insn[0], _exec_effect(*insn[:2]) if isa == "gcn" else 0))
            control = _control(isa, *insn)
            if control is not None:
                target, falls = control
                if target is not None:
                    body.current.successors.append(("label", target))
                if falls:
                    body.start(None)
                else:
                    body.ended = True
    return functions


def _link(blocks):
    """Resolve the successors of machine blocks to indices ('fall' is the next block in layout)."""
    index = {b.label: i for i, b in enumerate(blocks) if b.label is not None}
    for i, b in enumerate(blocks):
        b.successors = sorted({i + 1 if kind == "fall" else index[target] for kind, target in b.successors
                               if kind == "label" or i + 1 < len(blocks)})
    return blocks


def _immediate_dominators(blocks, rpo):
    """Immediate dominator and predecessors of each reachable machine block."""
    preds = {b: [] for b in rpo}
    for b in rpo:
        for s in blocks[b].successors:
            preds[s].append(b)
    return immediate_dominators(rpo, preds), preds


class _Flow:
    """Dominators, post-dominators and loops of one function's machine blocks (the reachable ones)."""

    def __init__(self, blocks):
        self.rpo = reverse_post_order(0, lambda b: blocks[b].successors)
        self.idom, self.preds = _immediate_dominators(blocks, self.rpo)
        self.position = {b: n for n, b in enumerate(self.rpo)}
        # Post-dominators: dominators of the reversed graph, from a virtual exit after every block that
        # has no successor.
        exit_ = len(blocks)
        into_exit = [b for b in self.rpo if not blocks[b].successors]
        rev_succ = {exit_: into_exit, **{b: self.preds[b] for b in self.rpo}}
        rev_rpo = reverse_post_order(exit_, lambda b: rev_succ[b])
        rev_preds = {b: list(blocks[b].successors) for b in self.rpo}
        rev_preds.update({b: rev_preds[b] + [exit_] for b in into_exit})
        rev_preds[exit_] = []
        self.ipdom = immediate_dominators(rev_rpo, rev_preds)
        # Natural loops: a back edge p -> h (h dominates p) makes h and every block reaching p without h.
        self.loops = {b: set() for b in self.rpo}
        for p in self.rpo:
            for h in blocks[p].successors:
                if self.dominates(h, p):
                    body, stack = {h, p}, [p] if p != h else []
                    while stack:
                        for q in self.preds[stack.pop()]:
                            if q not in body:
                                body.add(q)
                                stack.append(q)
                    for b in body:
                        self.loops[b].add(h)

    @staticmethod
    def _above(tree, a, b):
        """Whether a is b or an ancestor of b in a tree given by parent links (the root its own parent)."""
        while True:
            if b == a:
                return True
            if tree.get(b, b) == b:
                return False
            b = tree[b]

    def dominates(self, a, b):
        return self._above(self.idom, a, b)

    def equivalent(self, a, b):
        """Whether every run of machine block a runs b once with the same lanes, and the other way round.

        Control equivalence: one dominates the other, the other post-dominates
        it, and no loop holds only one of them.
        """
        if self.loops.get(a) != self.loops.get(b):
            return False
        if self.dominates(b, a):
            a, b = b, a
        return self.dominates(a, b) and self._above(self.ipdom, b, a)


EXIT = -1
"""The copy a path reaches where it leaves the kernel without another marker (in :func:`attribute`'s edges)."""

ENTRY = -2
"""Where a path back from a machine block reaches the kernel's start without a marker (:func:`_edge`)."""


def attribute(blocks, isa):
    """Instruction counts of every marker copy, and of every path between two, of one function, by the rules
    of the module docstring.

    Parameters
    ----------
    blocks : list of MachineBlock
        One function, from :func:`split_functions`.
    isa : {"gcn", "ptx"}

    Returns
    -------
    copies : list of (int, collections.Counter, collections.Counter)
        Per marker copy, in layout order: its block id, its counts of
        :data:`QUANTITIES` ``[isa]``, and the mnemonics (with their numbers)
        of those of its instructions that run under a branch inside the block
        (whose lanes are neither a marker's nor an edge's; GCN's scalar
        instructions, which run once a wave whatever its lanes, left out).
    edges : dict of (int, int) to collections.Counter
        Per (copy, copy) pair (copy numbers, :data:`EXIT` for the kernel's
        end): the counts of the code that runs between the two, with the
        lanes that go from the first to the second.
    """
    copies = [item[1] for b in blocks for item in b.items if item[0] == "marker"]
    if not copies:
        return [], {}
    counts = [Counter() for _ in copies]
    branched = [Counter() for _ in copies]
    edges = {}
    copy_of = {}  # (machine block, item index) -> copy number
    for i, b in enumerate(blocks):
        for j, item in enumerate(b.items):
            if item[0] == "marker":
                copy_of[(i, j)] = len(copy_of)
    marked = {}  # machine block -> (its first copy, its last copy)
    for (i, _), k in copy_of.items():
        marked[i] = (marked[i][0], k) if i in marked else (k, k)
    flow = _Flow(blocks)
    at_end = {}
    for b in flow.rpo:
        edge = None
        if b in marked:
            current, known = marked[b][0], True  # one machine block runs all its code with one set of lanes
        elif _enters_narrowed(blocks, flow, b):
            # EXEC narrowed before it without a branch: fewer lanes than the graph shows run it.
            current, known = _owner(flow, b, marked, at_end)[0], False
        else:
            current, known = _owner(flow, b, marked, at_end)
            if not known:
                edge = _edge(blocks, flow, b, marked)
                known = edge is not None
        narrowed = False  # EXEC narrowed inside this machine block, since its start or its last marker
        for j, item in enumerate(blocks[b].items):
            if item[0] == "marker":
                current, known, edge, narrowed = copy_of[(b, j)], True, None, False
                continue
            _, mnemonic, effect = item
            classes = _classes(isa, mnemonic)
            if known and not narrowed and edge is not None:
                edges.setdefault(edge, Counter()).update(classes)
            else:
                counts[current].update(classes)
                if not (known and not narrowed) and _lane_wise(isa, mnemonic):
                    branched[current][mnemonic] += 1
            narrowed = effect < 0 or narrowed and effect == 0
        at_end[b] = current
    return list(zip(copies, counts, branched)), edges


def _enters_narrowed(blocks, flow, b):
    """Whether machine block ``b`` follows one whose last write of EXEC narrows it and that has no other way on:
    the lanes the write takes out pass through ``b`` without running it, which the graph does not show."""
    for p in flow.preds[b]:
        effects = [item[2] for item in blocks[p].items if item[0] == "insn" and item[2]]
        if blocks[p].successors == [b] and effects and effects[-1] < 0:
            return True
    return False


def _edge(blocks, flow, b, marked):
    """The (copy, copy) pair whose lanes run machine block ``b`` (one without a marker), or None.

    ``b`` runs with the lanes that go from copy ``A`` to copy ``B`` where
    every path into ``b`` comes from ``A`` and every path out of it reaches
    ``B`` (without passing another marker), every path from ``A`` to ``B``
    passes ``b``, and no path from ``b`` comes back to it without a marker.
    """
    def reach(start, step, stop_at):
        """The marker copies (or EXIT) first met from ``start``'s neighbours, not passing ``stop_at``."""
        met, seen, stack = set(), set(), list(step(start))
        while stack:
            m = stack.pop()
            if m == stop_at or m in seen:
                continue
            seen.add(m)
            if m in marked:
                met.add(m)
            elif not step(m):
                met.add(EXIT if step is succ else ENTRY)  # the kernel's end, or its start
            else:
                stack.extend(step(m))
        return met, seen

    def succ(m):
        return blocks[m].successors

    def pred(m):
        return flow.preds[m]

    before, _ = reach(b, pred, None)
    after, seen = reach(b, succ, None)
    if len(before) != 1 or len(after) != 1 or b in seen:
        return None
    a, z = before.pop(), after.pop()
    if a == ENTRY:
        return None
    # Every path from a to z passes b: without b, z is not reached from a.
    around, _ = reach(a, succ, b)
    if z in around:
        return None
    return marked[a][1], (EXIT if z == EXIT else marked[z][0])


def _owner(flow, b, marked, at_end):
    """(copy, exact) for a machine block without a marker: the copy whose lanes run it, or the nearest guess.

    The copy in effect at the block's start (that of its predecessors if
    they agree, else of its immediate dominator) when its marker's machine
    block is control equivalent to this one; else the nearest control
    equivalent marked block above it in the dominator tree (its last copy)
    or in the post-dominator tree (its first copy); else, not exact, the copy
    in effect at its start.
    """
    if b == flow.rpo[0]:
        in_effect = 0  # a kernel's prologue: its first marker
    else:
        earlier = {at_end[p] for p in flow.preds[b] if flow.position[p] < flow.position[b]}
        in_effect = earlier.pop() if len(earlier) == 1 else at_end[flow.idom[b]]
    home = next(m for m, (lo, hi) in marked.items() if lo <= in_effect <= hi)
    if flow.equivalent(home, b):
        return in_effect, True
    for tree, pick in ((flow.idom, 1), (flow.ipdom, 0)):
        a = b
        while tree.get(a, a) != a:
            a = tree[a]
            if a in marked and flow.equivalent(a, b):
                return marked[a][pick], True
    return in_effect, False


def _lane_wise(isa, mnemonic):
    """Whether an instruction's work depends on the lanes that run it: GCN's scalar ones run once a wave."""
    return isa == "ptx" or not mnemonic.startswith("s_")


def _classes(isa, mnemonic):
    """The counted classes an instruction falls in."""
    if isa == "ptx":
        return ("total",)
    return tuple(c for c, prefixes in GCN_CLASSES if mnemonic.startswith(prefixes)) + ("total",)


def kernel_counts(asm, isa, kernel, n_blocks):
    """Mean counts of each block's copies, and of each edge's code, in one kernel of an assembly text.

    Returns
    -------
    blocks : list of (dict of str to float, int, dict of str to float)
        Per block id: its counts of :data:`QUANTITIES` ``[isa]`` (zeros where
        the kernel has no copy), its number of copies, and the part of its
        counts under a branch inside the block (:func:`attribute`).
    edges : dict of (int, int) to dict of str to float
        Per edge with code (block ids, ``n_blocks`` the virtual exit): the
        counts of its code, summed over the copy pairs it joins and divided
        by the copies of its first block.
    """
    functions = split_functions(asm, isa)
    if kernel not in functions:
        raise ValueError(f"no kernel {kernel!r} in the assembly (functions: {', '.join(functions)})")
    per_copy, per_edge = attribute(functions[kernel], isa)
    per_block = [[] for _ in range(n_blocks)]
    for block, counts, branched in per_copy:
        classes = Counter()
        for mnemonic, n in branched.items():
            classes.update(dict.fromkeys(_classes(isa, mnemonic), n))
        per_block[block].append((counts, classes))
    blocks = []
    for copies in per_block:
        n = len(copies) or 1
        mean = [{q: sum(c[part][q] for c in copies) / n for q in QUANTITIES[isa]} for part in (0, 1)]
        blocks.append((mean[0], len(copies), mean[1]))
    edges = {}
    for (a, z), counts in sorted(per_edge.items()):
        key = (per_copy[a][0], n_blocks if z == EXIT else per_copy[z][0])
        total = edges.setdefault(key, dict.fromkeys(QUANTITIES[isa], 0.0))
        for q in QUANTITIES[isa]:
            total[q] += counts[q] / len(per_block[key[0]])
    return blocks, edges


@dataclass(frozen=True)
class WeightTables:
    """The counts of every (structure, ray type, block) for one target, and the weights made of them.

    Attributes
    ----------
    target : traversal.compiled.Target
    names : tuple of str
        Block names (``kernels/cfg.toml``, the loop variant's).
    counts : dict of (str, str) to (list of (dict, int, dict), dict)
        Per (structure, ray type): :func:`kernel_counts` of the kernel the
        ray type runs (:data:`traversal.ray_types.KERNELS`) in its build.
    edges : (B+1, B+1) bool
        The loop variant's edges: code :func:`kernel_counts` finds on a path
        the graph does not have is counted with its first block, as under a
        branch.
    clang : str
        The compiler's version line.
    loop : str
        The loop variant.
    """

    target: compiled.Target
    names: tuple
    counts: dict
    clang: str
    edges: np.ndarray
    loop: str = DEFAULT_LOOP

    def rows(self, structure, rays):
        """Per block: (counts, copies, branched), with the code on edges the graph lacks added to its first
        block's counts and branched part."""
        blocks, edges = self.counts[(structure, rays)]
        rows = [(dict(c), n, dict(b)) for c, n, b in blocks]
        for (a, z), c in edges.items():
            if not self.edges[a, z]:
                for q, x in c.items():
                    rows[a][0][q] += x
                    rows[a][2][q] += x
        return rows

    def edge_counts(self, structure, rays):
        """Per edge of the graph with code, (block id, block id) to its counts."""
        return {k: c for k, c in self.counts[(structure, rays)][1].items() if self.edges[k]}

    def weights(self, structure, rays):
        """The weight of each block for a ray type: the counted quantity in the kernel it runs."""
        q = WEIGHT[self.target.isa]
        return [c[q] for c, _, _ in self.rows(structure, rays)]

    def to_toml(self):
        """The table file: a header, ``[weights.STRUCTURE.RAYS]``, then ``[counts.STRUCTURE.RAYS]``."""
        t = self.target
        q = WEIGHT[t.isa]
        what = "vector-ALU instructions" if q == "valu" else "PTX instructions"
        lines = [f"# Instruction weights of the traversal kernels for {t.name} ({t.doc})."]
        if self.loop != DEFAULT_LOOP:
            lines.append(f"# Loop variant {self.loop}: {loop_doc(self.loop)}.")
        lines += [
            "# Generated; do not edit. Regenerate with:",
            f"#   {regenerate_command(t.name, self.loop)}",
            f"# Compiler: {self.clang}; -O2 with libclc's {t.libclc} (traversal/compiled.py).",
            "# The kernel each ray type runs, and the options of its build:",
        ]
        lines += [f"#   {r}: {KERNELS[r]} of " + " ".join(_options("bvh", r, self.loop).flags())
                  .replace("VX_STRUCTURE_BVH", "VX_STRUCTURE_{" + ",".join(s.upper() for s in TRAVERSAL_KERNELS) + "}")
                  for r in RAY_TYPES]
        lines += [
            f"# [weights.STRUCTURE.RAYS]: per block, the {q} count ({what}) in the kernel that ray type",
            "# runs, and per edge (\"a -> b\") that of the code between the two, run by the lanes that go",
            "# from a to b; [counts.STRUCTURE.RAYS]: all of that kernel's counts per block (mean over the",
            "# block's copies in the kernel), its number of copies, the part of its weight whose lanes are",
            "# not known (branched: code under a branch inside the block, charged to the whole block), and",
            "# the counts per edge.  Attribution of instructions to blocks and edges: traversal/weights.py.",
        ]
        missing = sorted({f"{self.names[b]} ({s}, {r})" for (s, r) in self.counts
                          for b, (_, n, _) in enumerate(self.rows(s, r)) if n == 0})
        if missing:
            lines.append(f"# Blocks without a marker in a kernel (counted 0 there): {', '.join(missing)}.")
        names = self.names + (EXIT_NAME,)
        for s in TRAVERSAL_KERNELS:
            for r in RAY_TYPES:
                lines += ["", f"[weights.{s}.{r}]"]
                lines += [f"{n} = {_number(w)}" for n, w in zip(self.names, self.weights(s, r))]
                lines += [f'"{names[a]}{EDGE_ARROW}{names[z]}" = {_number(c[q])}'
                          for (a, z), c in self.edge_counts(s, r).items() if c[q]]
        for s in TRAVERSAL_KERNELS:
            for r in RAY_TYPES:
                lines += ["", f"[counts.{s}.{r}]"]
                for n, (c, copies, branched) in zip(self.names, self.rows(s, r)):
                    fields = ", ".join(f"{x} = {_number(c[x])}" for x in QUANTITIES[t.isa])
                    lines.append(f"{n} = {{ {fields}, copies = {copies}, branched = {_number(branched[q])} }}")
                for (a, z), c in self.edge_counts(s, r).items():
                    fields = ", ".join(f"{x} = {_number(c[x])}" for x in QUANTITIES[t.isa])
                    lines.append(f'"{names[a]}{EDGE_ARROW}{names[z]}" = {{ {fields} }}')
        return "\n".join(lines) + "\n"


def _number(x):
    """A count as TOML: an integer where it is one, else at most two decimals."""
    x = float(x)
    return str(int(x)) if x.is_integer() else f"{x:.2f}".rstrip("0")


def _options(structure, rays, loop=DEFAULT_LOOP):
    """The build of a ray type's kernel that the weights are read from (the study's samples per pixel)."""
    return KernelOptions(structure, rays=rays, spp=DEFAULT_SPP[rays], stack_size=STACK_SIZE, mark=True, loop=loop)


def weight_tables(target, loop=DEFAULT_LOOP):
    """Compile the study's kernels of loop variant ``loop`` for ``target`` and count them (:class:`WeightTables`).

    Raises :class:`~accel.util.errors.InputError` for an unknown target or
    loop variant and :class:`~traversal.compiled.CompilerMissing` without
    clang or libclc.
    """
    t = compiled.get_target(target)
    names = kernel_cfg(check_loop(loop)).names
    builds = [(s, rays) for s in TRAVERSAL_KERNELS for rays in RAY_TYPES]
    # The compiles are clang processes: run them side by side.
    with ThreadPoolExecutor(os.cpu_count() or 1) as pool:
        asm = list(pool.map(lambda b: compiled.compile_kernel(_options(*b, loop), t), builds))
    counts = {b: kernel_counts(a, t.isa, KERNELS[b[1]], len(names)) for b, a in zip(builds, asm)}
    version = subprocess.run([compiled.clang(), "--version"], capture_output=True, text=True).stdout
    return WeightTables(t, names, counts, version.splitlines()[0].strip(), kernel_cfg(loop).edges, loop)
