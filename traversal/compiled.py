"""The kernels as a GPU compiles them: clang and libclc, for the targets of the study and of the presets.

No GPU is needed: clang's AMDGPU and NVPTX back-ends turn the same OpenCL C
source that PoCL runs into GCN assembly or PTX, and into LLVM IR.  Built with
``VX_MARK`` (:class:`~traversal.program.KernelOptions` ``mark=True``), every
instrumentation point of ``kernels/cfg.toml`` leaves a ``; vx_block N``
comment in that output, so the code of each block can be found there.

The build is the one the device would make: the same source text
(:func:`~traversal.program.kernel_source`), the same options
(:meth:`~traversal.program.KernelOptions.flags`), ``-O2``, and libclc's
built-ins for the target linked in.

The control flow of the compiled kernel (:func:`marker_graphs`) is read
from the optimised LLVM IR of a ``VX_MARK`` build, the code every target's
back-end starts from, and compared with ``kernels/cfg.toml`` at the level of
the markers:

* edges: marker b follows marker a where some path of IR basic blocks leads
  from a to b through no other marker.  A path is a path of the CFG, not of
  the program: the optimiser often merges the ends of several branches into
  one block and re-branches on a phi of flags, and the CFG then has paths
  no execution takes.  The declared graph must contain them all, since a
  SIMT machine reconverges on the CFG it is given, not on the program's
  feasible paths.
* immediate post-dominators: computed over the IR basic blocks (a virtual
  exit joining the ``ret`` blocks), because that is where the lanes of a
  branch are next all guaranteed to meet; post-dominance between markers
  alone would miss the joins the optimiser made in marker-free blocks.  The
  ipdom of a marker is the first marker met walking up the post-dominator
  tree from its block's branch.

The optimiser may copy a block's code (jump threading, tail duplication:
the kd step's two pushes); the copies of a marker are one block of the
graph, and each copy's ipdom is kept, so that a check can demand they agree.

Why optimised IR, not the assembly: the IR's CFG is the one an
immediate-post-dominator stack (the SIMT model of :mod:`simt.warps`)
follows, and it is the same for GCN and PTX.  The back-ends change it in
ways the model does not describe: AMDGPU's StructurizeCFG pass rewrites
every region into single-entry single-exit form with "flow" blocks, and the
EXEC mask is restored at those flow blocks, so the hardware reconverges at
the structurizer's joins.  For a structured if-else or a loop with one exit
(the shapes the kernels keep, a loop's ways out folded into one latch) those
are the IR's ipdoms; for an unstructured region the structurizer may join
later, and may run both sides of a branch under partial masks in an order
of its own.  NVIDIA's ptxas places its own reconvergence barriers.  Those
differences are for the probes (:mod:`traversal.probes`) to measure, not for
this check.
"""

import hashlib
import re
import shutil
import subprocess
import tempfile
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cfg import ipdom_of
from .program import kernel_source

LIBCLC_DIR = Path("/usr/lib/clc")

MARKER = re.compile(r";\s*vx_block\s+(\d+)")
"""A ``VX_MARK`` marker as it appears in the assembly; group 1 is the block id.

In LLVM IR the id is an operand of the inline-assembly call instead (``"; vx_block $0", "i"(i32 N)``).
"""


@dataclass(frozen=True)
class Target:
    """A GPU target of clang.

    Attributes
    ----------
    name : str
        The name used on the command line and in weight tables.
    triple, cpu : str
        clang's ``-target`` and ``-mcpu`` (``-march`` for NVPTX).
    libclc : str
        libclc's bitcode for the target (in :data:`LIBCLC_DIR`).
    isa : {"gcn", "ptx"}
        What the assembly is.
    wave : int
        Lanes of the target's warp or wavefront.
    doc : str
    flags : tuple of str
        clang options the target adds (RDNA's wave size).
    """

    name: str
    triple: str
    cpu: str
    libclc: str
    isa: str
    wave: int
    doc: str
    flags: tuple = ()


TARGETS = {
    # The mesa triple (amdgcn--) because libclc's GCN bitcode is built for it;
    # the code generated for the chip is the same as under amdhsa.
    "gfx701": Target("gfx701", "amdgcn--", "gfx701", "hawaii-amdgcn--.bc", "gcn", 64,
                     "GCN 2 (Hawaii): the AMD FirePro W9100 of the reference study, wave64"),
    "gfx90a": Target("gfx90a", "amdgcn--", "gfx90a", "gfx90a-amdgcn--.bc", "gcn", 64,
                     "CDNA 2 (MI200), wave64"),
    # RDNA 3 runs wave32 unless a kernel is built for wave64; libclc's gfx1100 bitcode serves both.
    "gfx1100": Target("gfx1100", "amdgcn--", "gfx1100", "gfx1100-amdgcn--.bc", "gcn", 32,
                      "RDNA 3 (Navi 31: the Radeon RX 7900 XTX), wave32"),
    "gfx1100-w64": Target("gfx1100-w64", "amdgcn--", "gfx1100", "gfx1100-amdgcn--.bc", "gcn", 64,
                          "RDNA 3 (Navi 31: the Radeon RX 7900 XTX), wave64", ("-mwavefrontsize64",)),
    "sm_90": Target("sm_90", "nvptx64-nvidia-cuda", "sm_90", "nvptx64--nvidiacl.bc", "ptx", 32,
                    "NVIDIA Hopper (H100) PTX: virtual ISA, an approximation of the SASS ptxas makes"),
}


SPIR64 = Target("spir64", "spir64-unknown-unknown", "", "", "spir", 0,
                "SPIR (LLVM IR): what a runtime without a vendor back-end in clang is handed; built-ins stay calls")
"""Not a GPU target of the study (no weights, no assembly): the ballot probe's generic build, as IR."""


class CompilerMissing(RuntimeError):
    """clang or libclc is not installed."""


def clang():
    """Path of clang (``clang-19``, else ``clang``), or :class:`CompilerMissing`."""
    for name in ("clang-19", "clang"):
        path = shutil.which(name)
        if path:
            return path
    raise CompilerMissing("clang-19 is not installed (Debian: apt-get install clang-19 libclc-19)")


def get_target(name):
    from accel.util.errors import InputError

    if name not in TARGETS:
        raise InputError(f"unknown target {name!r}; choose one of {', '.join(TARGETS)}")
    return TARGETS[name]


def compile_kernel(options, target, emit="asm"):
    """Compile the kernel source of ``options`` for a GPU target.

    Parameters
    ----------
    options : traversal.program.KernelOptions
    target : str or Target
    emit : {"asm", "llvm"}
        Target assembly (GCN or PTX) or optimised LLVM IR (text).

    Returns
    -------
    str
        The compiler's output.
    """
    return compile_source(kernel_source(options.structure, options.loop), target, options.flags(), emit, what=options)


def compile_source(source, target, flags=(), emit="asm", what="the source"):
    """Compile OpenCL C source text for a GPU target, as :func:`compile_kernel` does the kernels.

    Parameters
    ----------
    source : str
    target : str or Target
    flags : sequence of str
        Build options (``-D...``, ``-cl-...``).
    emit : {"asm", "llvm"}
    what : object
        What is compiled, for the error message.

    Returns
    -------
    str
        The compiler's output.
    """
    t = get_target(target) if isinstance(target, str) else target
    key = (hashlib.sha256(source.encode()).hexdigest(), t, tuple(flags), emit, clang())
    with _COMPILED_LOCK:
        if key in _COMPILED:
            _COMPILED.move_to_end(key)
            return _COMPILED[key]
    lib = LIBCLC_DIR / t.libclc if t.libclc else None
    if lib is not None and not lib.exists():
        raise CompilerMissing(f"{lib}: libclc's bitcode for {t.name} is missing (Debian: apt-get install libclc-19)")
    if emit not in ("asm", "llvm"):
        raise ValueError(f"emit must be 'asm' or 'llvm', not {emit!r}")
    with tempfile.TemporaryDirectory(prefix="vx-clang-") as tmp:
        src = Path(tmp, "kernel.cl")
        src.write_text(source)
        out = Path(tmp, "kernel.out")
        cpu = [] if not t.cpu else [f"-march={t.cpu}" if t.isa == "ptx" else f"-mcpu={t.cpu}"]
        link = [] if lib is None else ["-Xclang", "-mlink-builtin-bitcode", "-Xclang", str(lib)]
        cmd = [clang(), "-x", "cl", "-target", t.triple, *cpu, "-nogpulib", "-O2", "-S",
               *(["-emit-llvm"] if emit == "llvm" else []),
               *link, "-Wno-linker-warnings", *t.flags, *flags, str(src), "-o", str(out)]
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode:
            raise RuntimeError(f"clang failed for {what} on {t.name}:\n{run.stderr}")
        text = out.read_text()
    with _COMPILED_LOCK:
        _COMPILED[key] = text
        if len(_COMPILED) > _COMPILED_KEPT:
            _COMPILED.popitem(last=False)
    return text


_COMPILED = OrderedDict()
"""The process's latest compiles by (source digest, target, flags, emit): the weight tables and the checks of
the compiled code build the same kernels (a test session builds each several times)."""
_COMPILED_KEPT = 512
_COMPILED_LOCK = threading.Lock()  # weight_tables compiles from a thread pool


FUNCTION_ENTRY = -1
"""Marker-graph node of a function's start (the predecessor of its first markers)."""
FUNCTION_RETURN = -2
"""Marker-graph node of a function's return (the successor of its last markers); cfg.py's virtual exit."""

_IR_MARKER = re.compile(r'asm sideeffect "; vx_block \$0", "i"\(i32 (\d+)\)')
_IR_NAME = r'(?:[-\w.$]+|"[^"]*")'
_IR_DEFINE = re.compile(r"^define\b[^@]*@(" + _IR_NAME + r")\(")
_IR_LABEL_DEF = re.compile(r"^(" + _IR_NAME + r"):")
_IR_LABEL_REF = re.compile(r"\blabel %(" + _IR_NAME + r")")
_IR_CALL = re.compile(r"\bcall\b[^@]*@(" + _IR_NAME + r")\(")
# Instructions that end a basic block; LLVM prints each one first on its line
# (after an optional "%x = ", for callbr and invoke).
_IR_TERMINATOR = re.compile(r"^(?:%" + _IR_NAME + r" = )?(br|switch|ret|unreachable|indirectbr|callbr|invoke|resume)\b")


@dataclass(frozen=True)
class IRBlock:
    """One basic block of an LLVM IR function.

    Attributes
    ----------
    name : str
        Its label (``%`` left off).
    markers : tuple of int
        The ``VX_MARK`` block ids of its marker calls, in order.
    successors : tuple of str
        Labels its terminator may branch to.
    returns : bool
        It ends in ``ret``.
    calls : tuple of str
        Functions it calls (intrinsics included).
    instructions : tuple of str
        Its instructions, comments left off (a switch's case lines apart).
    """

    name: str
    markers: tuple
    successors: tuple
    returns: bool
    calls: tuple
    instructions: tuple


def ir_functions(ir):
    """The functions defined in an LLVM IR module, as basic blocks.

    Parameters
    ----------
    ir : str
        LLVM IR text (``compile_kernel(..., emit="llvm")``).

    Returns
    -------
    dict of str to list of IRBlock
        Per function name, its blocks, the entry block first.
    """
    functions, blocks, name, current = {}, None, None, None
    for line in ir.splitlines():
        code = _strip_comment(line)
        if blocks is None:
            m = _IR_DEFINE.match(line)
            if m and line.rstrip().endswith("{"):
                name, blocks, current = m.group(1), [], {"name": None, "lines": []}
            continue
        if code == "}":
            blocks.append(current)
            functions[name] = [_ir_block(b, i) for i, b in enumerate(blocks)]
            blocks = None
            continue
        label = _IR_LABEL_DEF.match(line)
        if label:
            # The entry block has no label line unless it is named.
            if current["name"] is not None or current["lines"]:
                blocks.append(current)
            current = {"name": label.group(1), "lines": []}
        elif code:
            current["lines"].append(code)
    return functions


def _strip_comment(line):
    # A ";" starts a comment only outside a quoted string: inline-assembly
    # strings (the markers among them) hold ";" too.
    quoted = False
    for i, c in enumerate(line):
        if c == '"':
            quoted = not quoted
        elif c == ";" and not quoted:
            return line[:i].strip()
    return line.strip()


def _ir_block(raw, index):
    lines = raw["lines"]
    # A switch's case list runs over several lines after its opcode: the
    # terminator is everything from the opcode line on.
    start = next((i for i, t in enumerate(lines) if _IR_TERMINATOR.match(t)), None)
    if start is None:
        raise ValueError(f"basic block {raw['name'] or index} has no terminator")
    term = " ".join(lines[start:])
    opcode = _IR_TERMINATOR.match(lines[start]).group(1)
    if opcode in ("invoke", "resume"):
        raise ValueError(f"unexpected {opcode} in a kernel (no exceptions in OpenCL C)")
    return IRBlock(
        name=raw["name"] if raw["name"] is not None else f"<entry{index}>",
        markers=tuple(int(m.group(1)) for t in lines for m in [_IR_MARKER.search(t)] if m),
        successors=tuple(dict.fromkeys(_IR_LABEL_REF.findall(term))),
        returns=opcode == "ret",
        calls=tuple(c for t in lines[:start + 1] for c in _IR_CALL.findall(t)),
        instructions=tuple(lines),
    )


@dataclass(frozen=True)
class MarkerGraph:
    """The control flow of one compiled function between its ``VX_MARK`` markers.

    Nodes are block ids of ``kernels/cfg.toml``, :data:`FUNCTION_ENTRY` and
    :data:`FUNCTION_RETURN`; every IR copy of a marker (the optimiser
    duplicates code, e.g. the push of the kd step) is the same node.

    Attributes
    ----------
    function : str
    edges : frozenset of (int, int)
        (a, b): marker b can follow marker a with no marker in between.
    ipdom : dict of int to frozenset of int
        Per marker, its immediate post-dominator at marker level, one per
        IR copy of the marker (a set of one where the copies agree).
    copies : dict of int to int
        IR basic blocks holding each marker.
    """

    function: str
    edges: frozenset
    ipdom: dict
    copies: dict

    def successors(self, marker):
        """The markers that can follow ``marker``."""
        return {b for a, b in self.edges if a == marker}


def marker_graph(name, blocks):
    """The :class:`MarkerGraph` of one function's basic blocks (:func:`ir_functions`)."""
    index = {b.name: i for i, b in enumerate(blocks)}

    def first_markers(start):
        # The first markers on the paths from the start of block `start`:
        # search on through marker-free blocks, which only pass control on.
        found, seen, todo = set(), set(), [start]
        while todo:
            i = todo.pop()
            if i in seen:
                continue
            seen.add(i)
            b = blocks[i]
            if b.markers:
                found.add(b.markers[0])
                continue
            if b.returns:
                found.add(FUNCTION_RETURN)
            todo.extend(index[s] for s in b.successors)
        return found

    edges = {(FUNCTION_ENTRY, m) for m in first_markers(0)}
    for b in blocks:
        if not b.markers:
            continue
        edges.update(zip(b.markers, b.markers[1:]))
        after = {FUNCTION_RETURN} if b.returns else set()
        for s in b.successors:
            after |= first_markers(index[s])
        edges.update((b.markers[-1], m) for m in after)

    # Post-dominators over the IR blocks; node n is the virtual exit.  A
    # block ending in unreachable gets an edge to it too, as in LLVM's
    # post-dominator tree, so that every block has an ipdom.
    n = len(blocks)
    succ = np.zeros((n + 1, n + 1), dtype=bool)
    for i, b in enumerate(blocks):
        for s in b.successors:
            succ[i, index[s]] = True
        if b.returns or not b.successors:
            succ[i, n] = True
    ipdom_block = ipdom_of(succ)
    ipdom, copies = {}, {}
    for i, b in enumerate(blocks):
        for m in b.markers:
            copies[m] = copies.get(m, 0) + 1
        # Markers but the last are followed by the next one of their block.
        for a, c in zip(b.markers, b.markers[1:]):
            ipdom.setdefault(a, set()).add(c)
        if b.markers:
            # The lanes of the last marker's branch all meet next at the
            # nearest post-dominator holding a marker; they enter it at its
            # top, so at its first marker.
            d = ipdom_block[i]
            while d != n and not blocks[d].markers:
                d = ipdom_block[d]
            ipdom.setdefault(b.markers[-1], set()).add(FUNCTION_RETURN if d == n else blocks[d].markers[0])
    return MarkerGraph(name, frozenset(edges), {m: frozenset(v) for m, v in ipdom.items()}, copies)


def marker_graphs(ir):
    """The :class:`MarkerGraph` of every function with markers in an LLVM IR module.

    Parameters
    ----------
    ir : str
        Optimised LLVM IR of a ``VX_MARK`` build (``compile_kernel(options,
        target, emit="llvm")`` with ``options.mark``).

    Returns
    -------
    dict of str to MarkerGraph
        Per kernel function name.
    """
    functions = ir_functions(ir)
    marked = {name for name, blocks in functions.items() if any(b.markers for b in blocks)}
    for name, blocks in functions.items():
        called = marked & {c for b in blocks for c in b.calls}
        if called:
            # A call would hide the callee's markers from the caller's graph;
            # at -O2 the kernels' inline helpers are all inlined.
            raise ValueError(f"{name} calls {sorted(called)}, which hold markers: marker graphs need them inlined")
    return {name: marker_graph(name, functions[name]) for name in marked}
