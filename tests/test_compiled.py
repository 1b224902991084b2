"""The declared control-flow graph (kernels/cfg.toml) against the kernels as clang compiles them.

Needs clang-19 and libclc-19 (.ci/run installs them); without them these
tests fail, they do not skip: the graph the simulator reconverges on is only
known to be the compiled one while they run.  Every loop variant has its own
graph and builds, and is checked alike.
"""

import os
import re
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import pytest

from accel.builders.trees import TRAVERSAL_KERNELS
from accel.builders.wide_bvh import WIDE_STRUCTURES
from traversal.cfg import LOOPS, kernel_cfg
from traversal.compiled import (FUNCTION_ENTRY, FUNCTION_RETURN, TARGETS, compile_kernel, compile_source,
                                ir_functions, marker_graphs)
from traversal.program import KERNEL_DIR, KernelOptions
from matrix import in_default_run, matrix_param

CFG = kernel_cfg()
STRUCTURES = TRAVERSAL_KERNELS
# (rays, spp, kernels): the primary pass and vx_trace_rays of one build, and
# the secondary pass of each ray type, with a sample loop where it has one.
BUILDS = (("primary", 1, ("vx_primary", "vx_trace_rays")), ("ao", 4, ("vx_secondary",)),
          ("soft", 2, ("vx_secondary",)), ("shadow", 1, ("vx_secondary",)))
ABSENT = {"kd": {"up", "skip"}, "bvh": {"skip"}, "bvh4": {"skip"}, "bvh8": {"skip"}}
"""Blocks a structure's kernels lack: the kd step never finishes a node (it always descends into a side), so
while-while's pop inside the descent is never compiled for it; only the octree step passes empty octants."""


def declared(loop):
    cfg = kernel_cfg(loop)
    return {(a, b) for a in range(len(cfg.names) + 1) for b in range(len(cfg.names) + 1) if cfg.edges[a, b]}


def name(block, loop=LOOPS[0]):
    cfg = kernel_cfg(loop)
    return "<virtual exit>" if block == cfg.exit else cfg.names[block]


@lru_cache(maxsize=None)
def _graphs(structure, rays, spp, target, loop):
    ir = compile_kernel(KernelOptions(structure, rays=rays, spp=spp, mark=True, loop=loop), target, emit="llvm")
    return marker_graphs(ir)


@lru_cache(maxsize=None)
def _compile_default_run():
    # The compiles are clang processes: run side by side (into _graphs' cache), the module takes half the time on
    # two cores.
    builds = sorted({(s, rays, spp, t, loop) for s, rays, spp, _, t, loop in CASES if in_default_run(t, loop)})
    with ThreadPoolExecutor(os.cpu_count() or 1) as pool:
        list(pool.map(lambda b: _graphs(*b), builds))


def graphs(structure, rays, spp, target, loop=LOOPS[0]):
    _compile_default_run()
    return _graphs(structure, rays, spp, target, loop)


def compiled(structure, rays, spp, kernel, target, loop=LOOPS[0]):
    """Edges and ipdoms of one compiled kernel, the function's return as cfg.py's virtual exit."""
    g = graphs(structure, rays, spp, target, loop)[kernel]
    ret = {FUNCTION_RETURN: kernel_cfg(loop).exit}
    edges = {(a, ret.get(b, b)) for a, b in g.edges}
    ipdom = {m: {ret.get(d, d) for d in ds} for m, ds in g.ipdom.items()}
    return g, edges, ipdom


WIDE_BUILDS = ("primary", "ao")
"""The builds checked for the wide BVHs: shadow and soft-shadow builds differ from AO's in their sample block only,
which the other structures' builds check."""
CASES = [(s, rays, spp, k, t, loop) for loop in LOOPS for t in TARGETS for s in STRUCTURES
         for rays, spp, kernels in BUILDS if s not in WIDE_STRUCTURES or rays in WIDE_BUILDS for k in kernels]
PARAMS = [matrix_param(*case, target=case[4], loop=case[5], id="-".join((case[5], case[4], *case[:2], case[3])))
          for case in CASES]


@pytest.mark.parametrize("structure, rays, spp, kernel, target, loop", PARAMS)
def test_every_compiled_transition_is_a_declared_edge(structure, rays, spp, kernel, target, loop):
    cfg = kernel_cfg(loop)
    g, edges, _ = compiled(structure, rays, spp, kernel, target, loop)
    expected = {b for b in range(len(cfg.names)) if cfg.names[b] not in ABSENT.get(structure, ())}
    assert set(g.copies) == expected, "every block keeps its code"
    assert {b for a, b in edges if a == FUNCTION_ENTRY} == {cfg.block("entry")}
    inner = {(a, b) for a, b in edges if a != FUNCTION_ENTRY}
    undeclared = sorted(f"{name(a, loop)} -> {name(b, loop)}" for a, b in inner - declared(loop))
    assert not undeclared, f"compiled transitions missing from cfg.toml ({loop}): {undeclared}"


@pytest.mark.parametrize("target, loop", [matrix_param(t, loop, target=t, loop=loop, id=f"{t}-{loop}")
                                          for loop in LOOPS for t in TARGETS])
def test_every_declared_edge_is_compiled(target, loop):
    seen = set()
    for s, rays, spp, k, t, lp in CASES:
        if t == target and lp == loop:
            seen |= compiled(s, rays, spp, k, t, loop)[1]
    unseen = sorted(f"{name(a, loop)} -> {name(b, loop)}" for a, b in declared(loop) - seen)
    assert not unseen, f"declared edges no compiled kernel has ({loop}): {unseen}"


@pytest.mark.parametrize("structure, rays, spp, kernel, target, loop", PARAMS)
def test_compiled_reconvergence_points_are_the_declared_ipdoms(structure, rays, spp, kernel, target, loop):
    cfg = kernel_cfg(loop)
    _, edges, ipdom = compiled(structure, rays, spp, kernel, target, loop)
    declared_ipdom = cfg.ipdom()
    # Where the compiled block has one way on (kd's descent never ends without a leaf, so its "found" always
    # tests one), its lanes never split there and no reconvergence point is used.
    branching = [b for b in range(len(cfg.names))
                 if cfg.edges[b].sum() > 1 and len({t for a, t in edges if a == b}) > 1]
    assert "join" in {cfg.names[b] for b in branching}
    wrong = {cfg.names[b]: (sorted(name(d, loop) for d in ipdom[b]), name(declared_ipdom[b], loop))
             for b in branching if ipdom[b] != {declared_ipdom[b]}}
    assert not wrong, f"block: (compiled ipdoms, declared ipdom): {wrong}"


def test_the_sample_loop_is_compiled_as_a_loop():
    # store -> sample exists only where the secondary pass loops over its samples.
    _, edges, _ = compiled("bvh", "ao", 4, "vx_secondary", "gfx701")
    assert (CFG.block("store"), CFG.block("sample")) in edges
    _, edges, _ = compiled("bvh", "primary", 1, "vx_primary", "gfx701")
    assert (CFG.block("store"), CFG.block("sample")) not in edges


@pytest.mark.parametrize("loop", [lp for lp in LOOPS if "fetch" in kernel_cfg(lp).names])
@pytest.mark.parametrize("rays, spp, kernel", [("ao", 4, "vx_secondary"), ("primary", 1, "vx_primary"),
                                               ("primary", 1, "vx_trace_rays")])
def test_persistent_threads_fetch_inside_one_loop_whose_lanes_meet_every_iteration(loop, rays, spp, kernel):
    cfg = kernel_cfg(loop)
    _, edges, ipdom = compiled("bvh", rays, spp, kernel, "gfx90a", loop)
    b = cfg.block
    assert {(b("entry"), b("head")), (b("head"), b("fetch")), (b("fetch"), b("sample")), (b("root"), b("step")),
            (b("step"), b("loop")), (b("next"), b("done")), (b("store"), b("join")), (b("join"), b("head"))} <= edges
    # No sample loop, and no way out but the loop's latch.
    assert not {(b("store"), b("sample")), (b("store"), b("exit")), (b("join"), b("loop"))} & edges
    assert {a for a, t in edges if t == b("exit")} == {b("join")}
    # Lanes that fetch meet the others before the traversal's iteration; all meet at join, also those whose
    # ray ended; those whose queue is empty wait at the work-item's end.
    assert ipdom[b("head")] == {b("step")} and ipdom[b("fetch")] == {b("step")}
    assert ipdom[b("step")] == ipdom[b("next")] == ipdom[b("store")] == {b("join")}
    assert ipdom[b("join")] == {b("exit")}


@pytest.mark.parametrize("loop", [lp for lp in LOOPS if "descend" in kernel_cfg(lp).names])
@pytest.mark.parametrize("structure", STRUCTURES)
def test_while_while_descends_in_an_inner_loop_and_meets_before_the_leaf(structure, loop):
    cfg = kernel_cfg(loop)
    _, edges, ipdom = compiled(structure, "primary", 1, "vx_primary", "gfx90a", loop)
    b = cfg.block
    assert (b("descend"), b("interior")) in edges and (b("found"), b("leaf")) in edges
    assert (b("loop"), b("leaf")) not in edges
    # Lanes that reach a leaf wait at found for the warp's descent; the descent's step joins at descend.
    assert ipdom[b("descend")] == {b("found")} and ipdom[b("interior")] == {b("descend")}


# The extractor itself, on control flow whose answer is known.

SHAPES = r"""
#define M(n) __asm__ __volatile__("; vx_block %0" ::"i"(n))
__kernel void shapes(__global int *a, int n)
{
    M(0);
    int x = a[get_global_id(0)];
    if (x > 0) {
        M(1);
        a[1] = x * 3;
    } else {
        M(2);
        a[2] = x - 7;
    }
    M(3);
    for (int i = 0; i < n; ++i) {
        M(4);
        if (a[i] == 0) {
            M(5);
            break;
        }
        M(6);
    }
    M(7);
    switch (a[3] & 3) {
    case 0:
        M(8);
        break;
    case 1:
        M(9);
        break;
    default:
        M(10);
    }
    M(11);
}
"""


@pytest.mark.parametrize("target", TARGETS)
def test_a_diamond_a_loop_with_a_break_and_a_switch(target):
    g = marker_graphs(compile_source(SHAPES, target, emit="llvm"))["shapes"]
    assert g.edges == {(FUNCTION_ENTRY, 0), (0, 1), (0, 2), (1, 3), (2, 3),
                       (3, 4), (3, 7), (4, 5), (4, 6), (5, 7), (6, 4), (6, 7),
                       (7, 8), (7, 9), (7, 10), (8, 11), (9, 11), (10, 11), (11, FUNCTION_RETURN)}
    ipdom = {m: set(d) for m, d in g.ipdom.items()}
    # The loop's break and its normal exit meet at 7, so the loop head's
    # lanes reconverge there, not at 6.
    assert ipdom == {0: {3}, 1: {3}, 2: {3}, 3: {7}, 4: {7}, 5: {7}, 6: {7},
                     7: {11}, 8: {11}, 9: {11}, 10: {11}, 11: {FUNCTION_RETURN}}


IR = """
define void @f(i32 %x) {
start:
  call void asm sideeffect "; vx_block $0", "i"(i32 0)
  switch i32 %x, label %other [
    i32 0, label %a
    i32 1, label %"b b"
  ]

a:                                                ; preds = %start
  call void asm sideeffect "; vx_block $0", "i"(i32 1)
  br label %join

"b b":                                            ; preds = %start
  call void asm sideeffect "; vx_block $0", "i"(i32 2)
  br label %join

other:                                            ; preds = %start
  call void asm sideeffect "; vx_block $0", "i"(i32 3)
  unreachable

join:                                             ; preds = %a, %"b b"
  %y = add i32 %x, 1 ; a comment; "quoted"
  br label %last

last:                                             ; preds = %join
  call void asm sideeffect "; vx_block $0", "i"(i32 4)
  call void asm sideeffect "; vx_block $0", "i"(i32 4)
  call void asm sideeffect "; vx_block $0", "i"(i32 5)
  ret void
}

define void @g() {
  ret void
}
"""


def test_ir_blocks_labels_switch_cases_and_unreachable():
    f = ir_functions(IR)
    assert set(f) == {"f", "g"}
    blocks = {b.name: b for b in f["f"]}
    assert list(blocks) == ["start", "a", '"b b"', "other", "join", "last"]
    assert blocks["start"].successors == ("other", "a", '"b b"')
    assert blocks["other"].successors == () and not blocks["other"].returns
    assert blocks["last"].markers == (4, 4, 5) and blocks["last"].returns
    assert blocks["join"].instructions == ("%y = add i32 %x, 1", "br label %last")
    assert f["g"][0].returns and f["g"][0].name == "<entry0>"


def test_markers_joined_in_a_block_without_one_and_a_dead_end():
    g = marker_graphs(IR)
    assert set(g) == {"f"}, "functions without markers have no marker graph"
    g = g["f"]
    assert g.edges == {(FUNCTION_ENTRY, 0), (0, 1), (0, 2), (0, 3), (1, 4), (2, 4), (4, 4), (4, 5),
                       (5, FUNCTION_RETURN)}
    # 1 and 2 meet in "join", which has no marker: the ipdom is the first
    # post-dominator that has one.  "other" never returns; as in LLVM's
    # post-dominator tree it counts as an exit, so 0's lanes meet only there.
    assert g.ipdom == {0: {FUNCTION_RETURN}, 1: {4}, 2: {4}, 3: {FUNCTION_RETURN}, 4: {4, 5}, 5: {FUNCTION_RETURN}}
    assert g.copies == {0: 1, 1: 1, 2: 1, 3: 1, 4: 2, 5: 1}


def test_a_call_to_a_function_with_markers_is_refused():
    caller = IR.replace("define void @g() {\n  ret void", "define void @g() {\n  call void @f(i32 0)\n  ret void")
    with pytest.raises(ValueError, match=r"g calls \['f'\]"):
        marker_graphs(caller)


# Probes: the hit / miss branch must reach the hardware as two branches.

def _probe_stride():
    return int(re.search(r"#define VX_PROBE_STRIDE (\d+)u", (KERNEL_DIR / "vx_common.h").read_text()).group(1))


@pytest.mark.parametrize("structure", STRUCTURES)
def test_the_amd_probe_reads_hit_and_miss_lanes_in_separate_blocks(structure):
    """The active mask of a hit and of a miss is read in two basic blocks, never chosen by a select.

    Each probe's histogram row is a constant offset (block * stride
    uints).  Where the optimiser shares the atomic between the
    two probes, the offset reaches it through a phi from each side; the
    mask read (a ballot of EXEC) must lie on that side, in the block the
    offset comes from or the chain of single predecessors above it, so that
    each side's lanes are counted under their own EXEC mask.
    """
    ir = compile_kernel(KernelOptions(structure, probe="amd"), "gfx90a", emit="llvm")
    stride = _probe_stride()
    for kernel, blocks in ir_functions(ir).items():
        by_name = {b.name: b for b in blocks}
        preds = {b.name: [p.name for p in blocks if b.name in p.successors] for b in blocks}

        def mask_block(block):
            # Up the single-predecessor chain to the block that reads EXEC.
            while not any("llvm.amdgcn.ballot" in i or "read.exec" in i for i in by_name[block].instructions):
                assert len(preds[block]) == 1, f"{kernel}: no EXEC read on the path to {block} alone"
                block = preds[block][0]
            return block

        rows = [{b * stride, 4 * b * stride} for b in (CFG.block("hit"), CFG.block("miss"))]
        for block in blocks:
            for ins in block.instructions:
                if " select " in f" {ins} ":
                    values = {int(v) for v in re.findall(r"\bi(?:32|64) (\d+)\b", ins)}
                    assert not (values & rows[0] and values & rows[1]), \
                        f"{kernel}: one probe for hit and miss, its row a select: {ins}"
        reads = {}
        for side in ("hit", "miss"):
            b = CFG.block(side)
            # The row as bytes anywhere, or as an index of uint where it
            # indexes uint (other blocks' rows in bytes could equal it).
            consts = re.compile(rf"\b{4 * b * stride}\b")
            index = re.compile(rf"getelementptr inbounds i32, .*\bi64 {b * stride}$")
            reads[side] = set()
            for block in blocks:
                for ins in block.instructions:
                    if not (consts.search(ins) or index.search(ins)):
                        continue
                    if ins.split("=", 1)[-1].lstrip().startswith("phi"):
                        sources = [lab for val, lab in re.findall(r"\[ ([^,]+), %([^\s\]]+) \]", ins)
                                   if consts.fullmatch(val.strip())]
                    else:
                        sources = [block.name]
                    reads[side] |= {mask_block(s) for s in sources}
            assert reads[side], f"{kernel}: no {side} probe found"
        assert not reads["hit"] & reads["miss"], f"{kernel}: hit and miss read EXEC in the same block"


# Probes: each build compiled for the target it runs on holds the instructions it is meant to.

PROBE_BUILDS = (("primary", 1, ("vx_primary", "vx_trace_rays")), ("ao", 2, ("vx_secondary",)))


def _split_functions(asm, start):
    """Per kernel, its assembly text: from the line matching ``start`` (group 1 the name) to the next."""
    out, name = {}, None
    for line in asm.splitlines():
        m = re.match(start, line)
        if m:
            name = m.group(1)
            out[name] = []
        elif name:
            out[name].append(line.strip())
    return out


def _blocks_of(structure, rays, spp, target, kernel):
    return len(graphs(structure, rays, spp, target)[kernel].copies)


@pytest.mark.parametrize("rays, spp, kernels", PROBE_BUILDS, ids=[b[0] for b in PROBE_BUILDS])
def test_the_nvidia_probe_reads_activemask_and_laneid_in_ptx(rays, spp, kernels):
    """PTX ISA 6.2+ for sm_70+; at every block: activemask, %laneid, the lowest lane (x & -x, clz), popc."""
    ptx = compile_kernel(KernelOptions("bvh", rays=rays, spp=spp, probe="nv"), "sm_90")
    version = re.search(r"^\.version (\d+)\.(\d+)", ptx, re.M)
    assert version and tuple(map(int, version.groups())) >= (6, 2), "activemask needs PTX ISA 6.2"
    assert re.search(r"^\.target sm_90\b", ptx, re.M)
    functions = _split_functions(ptx, r"^\.visible \.entry (\w+)\(")
    for kernel in kernels:
        code = functions[kernel]
        masks = [m.group(1) for t in code for m in [re.fullmatch(r"activemask\.b32 (%r\d+);", t)] if m]
        lanes = [t for t in code if re.fullmatch(r"mov\.u32 %r\d+, %laneid;", t)]
        assert len(masks) == len(lanes) >= _blocks_of("bvh", rays, spp, "sm_90", kernel), kernel
        text = "\n".join(code)
        for reg in masks:
            # The count of active lanes and the lowest active lane both come from this mask.
            assert re.search(rf"popc\.b32\s+%r\d+, {reg};", text), f"{kernel}: {reg} is never counted"
            assert re.search(rf"neg\.s32\s+%r\d+, {reg};", text), f"{kernel}: no lowest lane of {reg}"
        assert "atom.global" in text and "clz.b32" in text


def test_the_nvidia_probe_assembles_with_ptxas_for_sm_90():
    """Where the nvidia-cuda-nvcc wheel (or a CUDA toolkit) brings ptxas, the probe's PTX assembles to SASS."""
    from traversal.cuda import PtxasMissing, assemble

    ptx = compile_kernel(KernelOptions("bvh", probe="nv"), "sm_90")
    try:
        cubin = assemble(ptx, "sm_90")
    except PtxasMissing as err:
        pytest.skip(str(err))
    assert cubin[:4] == b"\x7fELF"


@pytest.mark.parametrize("target", ["gfx701", "gfx90a"])
@pytest.mark.parametrize("rays, spp, kernels", PROBE_BUILDS, ids=[b[0] for b in PROBE_BUILDS])
def test_the_amd_probe_reads_exec_and_counts_it(rays, spp, kernels, target):
    """At every block: EXEC copied to an SGPR pair, counted (s_bcnt1), its lowest lane found (s_flbit) and
    compared with the lane id from v_mbcnt_lo / v_mbcnt_hi."""
    asm = compile_kernel(KernelOptions("bvh", rays=rays, spp=spp, probe="amd"), target)
    functions = _split_functions(asm, r"^(\w+):\s*(?:;.*)?$")
    for kernel in kernels:
        code = functions[kernel]
        n = _blocks_of("bvh", rays, spp, target, kernel)
        # One EXEC read per probe at least (the atomic optimiser adds reads of its own).
        reads = [m.group(1) for t in code for m in [re.fullmatch(r"s_mov_b64 (s\[\d+:\d+\]), exec", t)] if m]
        counted = {m.group(1) for t in code for m in [re.fullmatch(r"s_bcnt1_i32_b64 s\d+, (s\[\d+:\d+\])", t)]
                   if m}
        assert len(reads) >= n, (kernel, len(reads), n)
        assert set(reads) & counted, f"{kernel}: EXEC is never counted"
        # The lowest active lane of each read ...
        assert sum(t.startswith("s_flbit_i32_b64") for t in code) >= n
        # ... against the lane id, which does not change in a kernel: the optimiser computes it once.
        assert any(re.fullmatch(r"v_mbcnt_lo_u32_b32(?:_e32|_e64)? v\d+, -1, 0", t) for t in code)
        assert any(re.fullmatch(r"v_mbcnt_hi_u32_b32(?:_e32|_e64)? v\d+, -1, v\d+", t) for t in code)
        assert any("atomic" in t for t in code)


def test_the_ballot_probe_calls_the_sub_group_built_ins():
    """Compiled for SPIR (what a runtime with its own back-end gets): the ballot, its bit count, the
    lowest set bit and the sub-group lane id are calls the runtime's compiler implements."""
    from traversal.compiled import SPIR64

    ir = compile_kernel(KernelOptions("bvh", probe="ballot"), SPIR64, emit="llvm")
    for kernel, blocks in ir_functions(ir).items():
        calls = [c for b in blocks for c in b.calls]
        n = _blocks_of("bvh", "primary", 1, "gfx90a", kernel)
        sites = {b: sum(bool(re.fullmatch(rf"_Z\d+{b}\w*", c)) for c in calls)
                 for b in ("sub_group_ballot", "sub_group_ballot_bit_count", "sub_group_ballot_find_lsb",
                           "get_sub_group_local_id")}
        # A ballot per probe; what is computed from it may be shared (the optimiser merges the
        # leaders' atomics), the lane id computed once.
        assert sites["sub_group_ballot"] >= n, (kernel, sites, n)
        assert min(sites.values()) >= 1, (kernel, sites)
