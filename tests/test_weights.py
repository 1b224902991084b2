"""Instruction weights from the compiled kernels: attribution to blocks, the committed tables, their use."""

import re
import tomllib

import numpy as np
import pyarrow.parquet as pq
import pytest

from accel.builders.trees import TRAVERSAL_KERNELS
from accel.util.errors import InputError, OptionError
from experiments.scene_input import resolve_scene
from simt.options import SimulationOptions
from simt.presets import PRESETS

from traversal import compiled
from traversal.cfg import (LOOPS, SUCCESSOR_COLUMNS, WEIGHTS_DIR, StepWeights, kernel_cfg, regenerate_command,
                           target_cfg, weight_table_path)
from traversal.program import KernelOptions
from traversal.ray_types import DEFAULT_SPP, KERNELS, RAY_TYPES
from traversal.weights import STACK_SIZE, attribute, kernel_counts, split_functions, weight_tables
from frames import simulate
from matrix import matrix_param

# Hand-written GCN: a prologue, an if without an else, a join, a loop whose header
# has code before its marker, and block 3 twice (on the loop's two ways out).
GCN = """\
\t.type\tvx_t,@function
vx_t:
vx_t$local:
; %bb.0:
\ts_mov_b32 s0, 0
\tv_mov_b32_e32 v0, 0                 ; prologue: block 0
\t;;#ASMSTART
\t; vx_block 0
\t;;#ASMEND
\tv_add_f32_e32 v0, v0, v0
\ts_and_saveexec_b64 s[0:1], vcc
\ts_cbranch_execz .LBB0_2
; %bb.1:
\tv_mov_b32_e32 v1, 1                 ; before the marker: block 0, which ran last
\t; vx_block 1
\tv_mul_f32_e32 v1, v1, v1
\tv_mul_f32_e32 v1, v1, v1
.LBB0_2:                                ; join of 0 and 1: the dominator's block, 0
\ts_or_b64 exec, exec, s[0:1]
\tv_readfirstlane_b32 s2, v2
.LBB0_3:                                ; loop header: its predecessor outside the loop, 0
\tv_add_f32_e32 v2, v2, v2
\t; vx_block 2
\tv_add_f32_e32 v2, v2, v2
\ts_cbranch_vccnz .LBB0_5
; %bb.4:
\tv_sub_f32_e32 v2, v2, v2             ; unmarked, after 2: block 2
\t; vx_block 3
\tv_max_f32_e32 v3, v2, v3
\tv_max_f32_e32 v3, v2, v3
\ts_branch .LBB0_3
.LBB0_5:
\t; vx_block 3
\tv_min_f32_e32 v3, v2, v3
\tv_min_f32_e32 v3, v2, v3
\tv_min_f32_e32 v3, v2, v3
\tv_min_f32_e32 v3, v2, v3
\tbuffer_load_dword v4, v[0:1], s[4:7], 0 addr64
\tds_read_b32 v5, v4
\ts_endpgm
.Lfunc_end0:
\t.size\tvx_t, .Lfunc_end0-vx_t
"""

PTX = """\
.visible .entry vx_p(
\t.param .u64 vx_p_param_0
)
{
\t.reg .pred \t%p<2>;

// %bb.0:
\tld.param.u64 \t%rd1, [vx_p_param_0];
\t// begin inline asm
\t; vx_block 0
\t// end inline asm
\tsetp.eq.s32 \t%p1, %r1, 0;
\t@%p1 bra \t$L__BB0_2;
// %bb.1:
\t// begin inline asm
\t; vx_block 1
\t// end inline asm
\tadd.s32 \t%r2, %r1, 1;
\tbra.uni \t$L__BB0_3;
$L__BB0_2:
\t// begin inline asm
\t; vx_block 2
\t// end inline asm
\tmul.lo.s32 \t%r2, %r1, 3;
$L__BB0_3:
\tst.global.u32 \t[%rd1], %r2;
\t// begin inline asm
\t; vx_block 3
\t// end inline asm
\tret;
}
"""


def test_gcn_attribution_follows_the_lanes_of_each_machine_block():
    blocks = split_functions(GCN, "gcn")["vx_t"]
    copies, edges = attribute(blocks, "gcn")
    got = [(b, dict(c), dict(br)) for b, c, br in copies]
    assert got == [
        # The prologue (its first marker's machine block) and the join (control equivalent to that block).
        (0, {"valu": 3, "scalar": 4, "total": 7}, {}),
        (1, {"valu": 3, "total": 3}, {}),  # the line before its marker: the same machine block, the same lanes
        (2, {"valu": 2, "scalar": 1, "total": 3}, {}),  # the loop header's line before its marker, too
        (3, {"valu": 3, "scalar": 1, "total": 4}, {}),
        (3, {"valu": 4, "vmem": 1, "lds": 1, "scalar": 1, "total": 7}, {}),
    ]
    assert edges == {}
    counts, edge_counts = kernel_counts(GCN, "gcn", "vx_t", 5)
    assert counts[3][:2] == ({"valu": 3.5, "vmem": 0.5, "lds": 0.5, "scalar": 1.0, "total": 5.5}, 2)
    assert counts[4][:2] == ({"valu": 0.0, "vmem": 0.0, "lds": 0.0, "scalar": 0.0, "total": 0.0}, 0)
    assert edge_counts == {}


# Hand-written GCN: a side without a marker between block 0 and block 1 (the code of edge 0 -> 1), block 2 on
# the other side, and a branch inside block 2 whose side has no marker.
GCN_EDGE = """\
\t.type\tvx_e,@function
vx_e:
; %bb.0:
\t; vx_block 0
\tv_add_f32_e32 v0, v0, v0
\ts_and_saveexec_b64 s[0:1], vcc
\ts_cbranch_execz .LBB1_2
; %bb.1:
\tv_mul_f32_e32 v1, v1, v1
\tv_mul_f32_e32 v1, v1, v1
\ts_branch .LBB1_4
.LBB1_2:
\t; vx_block 2
\tv_min_f32_e32 v1, v1, v1
\ts_and_saveexec_b64 s[2:3], vcc
\ts_cbranch_execz .LBB1_4
; %bb.3:
\tv_sqrt_f32_e32 v1, v1
\tv_mov_b32_e32 v2, v1
.LBB1_4:
\ts_or_b64 exec, exec, s[2:3]
\t; vx_block 1
\tv_max_f32_e32 v1, v1, v1
\ts_endpgm
.Lfunc_end1:
"""


def test_gcn_code_between_two_markers_is_their_edges_and_the_rest_under_a_branch():
    copies, edges = attribute(split_functions(GCN_EDGE, "gcn")["vx_e"], "gcn")
    # Copies in layout order: block 0, block 2, block 1.
    assert [(b, dict(c), dict(br)) for b, c, br in copies] == [
        (0, {"valu": 1, "scalar": 2, "total": 3}, {}),
        # %bb.3: only some of block 2's lanes run it, and no marker says which: under a branch.
        (2, {"valu": 3, "scalar": 2, "total": 5}, {"v_sqrt_f32_e32": 1, "v_mov_b32_e32": 1}),
        (1, {"valu": 1, "scalar": 2, "total": 3}, {}),
    ]
    # %bb.1 lies on every path from block 0 to block 1 that does not pass block 2, and on no other.
    assert {k: dict(c) for k, c in edges.items()} == {(0, 2): {"valu": 2, "scalar": 1, "total": 3}}
    counts, edge_counts = kernel_counts(GCN_EDGE, "gcn", "vx_e", 3)
    assert edge_counts == {(0, 1): {"valu": 2.0, "vmem": 0.0, "lds": 0.0, "scalar": 1.0, "total": 3.0}}
    assert counts[2][2] == {"valu": 2.0, "vmem": 0.0, "lds": 0.0, "scalar": 0.0, "total": 2.0}


def test_ptx_attribution_counts_every_instruction():
    blocks = split_functions(PTX, "ptx")["vx_p"]
    copies, edges = attribute(blocks, "ptx")
    # The join's store runs before block 3's marker, in its machine block: block 3's.
    assert [dict(c) for _, c, _ in copies] == [{"total": 3}, {"total": 2}, {"total": 1}, {"total": 2}]
    assert not edges
    with pytest.raises(ValueError, match="no kernel 'vx_q'"):
        kernel_counts(PTX, "ptx", "vx_q", 4)


SMALL_KERNELS = """\
#define MARK(n) __asm__ __volatile__("; vx_block %0" ::"i"(n))
__kernel void vx_line(__global float *x)
{
    size_t i = get_global_id(0);
    MARK(0);
    x[i] = x[i] * x[i] + 1.0f;
    MARK(1);
}
__kernel void vx_branch(__global float *x, __global float *y)
{
    size_t i = get_global_id(0);
    MARK(0);
    float a = x[i];
    if (a > 0.0f) {
        MARK(1);
        a = sqrt(a) * 3.0f + y[i];
    } else {
        MARK(2);
        a = a * a * a - 2.0f;
    }
    MARK(3);
    y[i] = a;
}
__kernel void vx_inner(__global float *x, __global float *y)
{
    size_t i = get_global_id(0);
    MARK(0);
    float a = x[i];
    if (a > 0.0f)
        a = sqrt(a) * 3.0f + y[i];
    MARK(1);
    y[i] = a;
}
"""


def _function_text(asm, name):
    return asm[asm.index(f"\n{name}:"):asm.index(".Lfunc_end", asm.index(f"\n{name}:"))]


def _valu_lines(text):
    return len(re.findall(r"^\s+v_", text, re.M))


def _machine_blocks(text):
    """A function's assembly cut at every label and fall-through comment: its machine blocks' lines."""
    return re.split(r"^(?=\.LBB|; %bb)", text, flags=re.M)


def _holding(chunks, block):
    return next(c for c in chunks if f"; vx_block {block}\n" in c)


def test_compiled_gcn_counts_agree_with_reading_the_assembly():
    asm = compiled.compile_source(SMALL_KERNELS, "gfx701", ["-cl-std=CL1.2"])
    # Straight-line code: each marker's VALU instructions are the v_ lines up to the next marker
    # (the prologue belongs to the first).
    line = _function_text(asm, "vx_line")
    parts = re.split(r"; vx_block \d+", line)
    assert [c[0]["valu"] for c in kernel_counts(asm, "gcn", "vx_line", 2)[0]] == [
        _valu_lines(parts[0]) + _valu_lines(parts[1]), _valu_lines(parts[2])]
    # A branch with a marker on each side: each side and the join are the machine blocks of their markers;
    # the rest (the flow blocks between) runs with the lanes of the block that branched.
    chunks = _machine_blocks(_function_text(asm, "vx_branch"))
    side = {k: _valu_lines(_holding(chunks, k)) for k in (1, 2, 3)}
    counts, edges = kernel_counts(asm, "gcn", "vx_branch", 4)
    assert [c["valu"] for c, _, _ in counts] == [_valu_lines("".join(chunks)) - sum(side.values()),
                                                 side[1], side[2], side[3]]
    assert side[1] > side[2] > 0  # sqrt and a load on one side, two multiplies on the other
    assert not edges and not any(b["valu"] for _, _, b in counts)


def test_step_weights_are_the_sums_a_step_runs_with_to_the_bit():
    # Per step: its block's weight per active lane plus, per successor column, the edge's weight per lane that
    # takes it; issued, the same per lane slot for every edge some lane takes.  Written out with numpy's
    # arithmetic, which the warps dataset's figures were made with.
    rng = np.random.default_rng(7)
    n_blocks, width, n = 12, 32, 5000
    weights = StepWeights(rng.random(n_blocks) * 40,
                          rng.random((n_blocks + 1, SUCCESSOR_COLUMNS)) * 25 * (rng.random((n_blocks + 1, 1)) > 0.3))
    block = rng.integers(0, n_blocks, n).astype(np.int16)
    successors = rng.integers(0, 9, (n, SUCCESSOR_COLUMNS)).astype(np.int16) * (rng.random((n, SUCCESSOR_COLUMNS)) > 0.4)
    active = successors.sum(axis=1).astype(np.int32)
    edge, lanes = weights.edge[block], successors.astype(np.float64)
    expected = (weights.block[block] * active + (edge * lanes).sum(axis=1),
                (weights.block[block] + (edge * (lanes > 0)).sum(axis=1)) * float(width))
    for got, want in zip(weights.per_step(block, active, successors, width), expected):
        assert got.dtype == np.float64 and np.array_equal(got.view(np.int64), want.view(np.int64))


def _efficiency(weights, steps, width):
    """Weighted efficiency of (block, active lanes, lanes per successor column) steps."""
    block, active, successors = (np.array(x) for x in zip(*steps))
    weighted_active, weighted_issued = weights.per_step(block, active, successors, width)
    return weighted_active.sum() / weighted_issued.sum()


def test_weighted_efficiency_is_a_replay_of_the_machine_blocks_with_their_lanes():
    # k of W lanes take the branch.  Replayed machine block by machine block, each runs its VALU instructions
    # with the lanes that reach it, and is skipped where none do.
    asm = compiled.compile_source(SMALL_KERNELS, "gfx701", ["-cl-std=CL1.2"])
    width, k = 64, 10
    chunks = _machine_blocks(_function_text(asm, "vx_branch"))
    lanes = [k if "; vx_block 1\n" in c else width - k if "; vx_block 2\n" in c else width for c in chunks]
    valu = [_valu_lines(c) for c in chunks]
    replay = sum(v * n for v, n in zip(valu, lanes)) / (sum(valu) * width)
    counts, edges = kernel_counts(asm, "gcn", "vx_branch", 4)
    weights = StepWeights(np.array([c["valu"] for c, _, _ in counts]), np.zeros((4, SUCCESSOR_COLUMNS)))
    # Block 0's step sends k lanes to block 1 and the rest to 2; both go on to 3.
    steps = [(0, width, [k, width - k]), (1, k, [k, 0]), (2, width - k, [width - k, 0]), (3, width, [width, 0])]
    steps = [(b, a, s + [0] * (SUCCESSOR_COLUMNS - len(s))) for b, a, s in steps]
    assert _efficiency(weights, steps, width) == pytest.approx(replay, rel=1e-12)
    # A branch inside a block, without markers: the side's lanes are not in the trace, so the side is
    # charged to all of block 0's lanes, and the table says how much that is.
    chunks = _machine_blocks(_function_text(asm, "vx_inner"))
    holding = {b: _holding(chunks, b) for b in (0, 1)}
    inner = [c for c in chunks if c not in holding.values() and "v_sqrt" in c]
    assert len(inner) == 1 and _valu_lines(inner[0]) >= 3
    counts, edges = kernel_counts(asm, "gcn", "vx_inner", 2)
    assert counts[0][2]["valu"] == _valu_lines(inner[0]) and counts[1][2]["valu"] == 0 and not edges


def test_a_table_per_target_and_loop_variant_and_no_other():
    assert set(WEIGHTS_DIR.glob("*.toml")) == {weight_table_path(t, loop) for t in compiled.TARGETS for loop in LOOPS}


# Placed before the tests below that compile the same kernels: they find them in compiled.py's cache.
@pytest.mark.parametrize("target, loop", [matrix_param(t, loop, target=t, loop=loop, id=f"{t}-{loop}")
                                          for t in compiled.TARGETS for loop in LOOPS])
def test_committed_tables_are_those_the_compiler_makes_now(target, loop):
    path = weight_table_path(target, loop)
    fresh = weight_tables(target, loop).to_toml()
    # Compared as data: the header's compiler line may name another patch release.
    assert tomllib.loads(fresh) == tomllib.loads(path.read_text()), (
        f"{path} is stale; regenerate it with: {regenerate_command(target, loop)}")


COPIES = {"gcn": re.compile(r"v_mov_b32(_e32|_e64)?$"), "ptx": re.compile(r"(mov|bra)(\.\w+)*$")}
"""What may run under a branch inside a block: register copies (a join's values on one way into it) and PTX's
jumps."""


@pytest.mark.parametrize("target", ["gfx701", "gfx1100", "gfx1100-w64", "sm_90"])
def test_nothing_but_copies_runs_under_a_branch_inside_a_block(target):
    # The default loop's kernels, as the weight tables count them: every other instruction runs with the lanes
    # of a marker or of an edge between two, which the simulator knows.
    t = compiled.get_target(target)
    for structure in TRAVERSAL_KERNELS:
        for rays in RAY_TYPES:
            options = KernelOptions(structure, rays=rays, spp=DEFAULT_SPP[rays], stack_size=STACK_SIZE, mark=True)
            functions = split_functions(compiled.compile_kernel(options, t), t.isa)
            copies, _ = attribute(functions[KERNELS[rays]], t.isa)
            names = kernel_cfg().names
            other = {(names[b], m) for b, _, branched in copies for m in branched if not COPIES[t.isa].match(m)}
            assert not other, f"{structure} {rays}: (block, instruction) under a branch inside a block: {other}"


def test_the_dag_is_weighed_as_the_octree_whose_kernel_traces_it():
    for preset in PRESETS.values():
        cfg = target_cfg(preset.target)
        for rays in RAY_TYPES:
            np.testing.assert_array_equal(cfg.weights_for("svdag", rays), cfg.weights_for("octree", rays))
            np.testing.assert_array_equal(cfg.edge_weights_for("svdag", rays), cfg.edge_weights_for("octree", rays))
            assert cfg.weight_source("svdag", rays) == cfg.weight_source("octree", rays) == preset.target
    assert KernelOptions("svdag", rays="ao", spp=4) == KernelOptions("octree", rays="ao", spp=4)


@pytest.mark.parametrize("loop", LOOPS)
def test_tables_cover_every_block_structure_and_ray_type_and_load_per_target(loop):
    cfg = kernel_cfg(loop)
    for preset in PRESETS.values():
        loaded = target_cfg(preset.target, loop)
        assert loaded.names == cfg.names and loaded.loop == loop
        data = tomllib.loads(weight_table_path(preset.target, loop).read_text())
        assert list(data["weights"]) == list(TRAVERSAL_KERNELS)
        for structure, per_rays in data["weights"].items():
            assert list(per_rays) == list(RAY_TYPES) and list(data["counts"][structure]) == list(RAY_TYPES)
            for rays, table in per_rays.items():
                on_edges = [k for k in table if " -> " in k]
                assert [k for k in table if k not in on_edges] == list(cfg.names)
                np.testing.assert_array_equal(loaded.weights_for(structure, rays), [float(table[n]) for n in cfg.names])
                names = cfg.names + ("<exit>",)
                edge = loaded.step_weights(structure, rays).edge
                column = cfg.successor_columns()
                want = np.zeros_like(edge)
                for key in on_edges:
                    a, b = (names.index(x) for x in key.split(" -> "))
                    want[a, column[a, b]] = table[key]
                np.testing.assert_array_equal(edge, want)
                assert loaded.weight_sources[(structure, rays)] == preset.target
    assert PRESETS["gcn-w9100"].target == "gfx701" and PRESETS["h100-sxm"].target == "sm_90"


def test_rdna_builds_run_wave32_or_wave64_as_their_presets_say(room):
    # A wave32 kernel masks lanes with exec_lo, a wave64 one with the whole exec.
    options = KernelOptions("bvh", rays="primary", spp=1, stack_size=STACK_SIZE, mark=True)
    for target, preset in (("gfx1100", "rx7900xtx"), ("gfx1100-w64", "rx7900xtx-w64")):
        t = compiled.get_target(target)
        asm = compiled.compile_kernel(options, t)
        assert ("exec_lo" in asm) == (t.wave == 32) and PRESETS[preset].width == t.wave
        assert PRESETS[preset].target == target
        row = simulate(room, "bvh", "primary", [t.wave], preset=preset, image=(16, 8))[0]
        assert row["weights"] == target and 0 < row["efficiency"] <= 1


def test_the_default_loop_keeps_its_table_names_and_command():
    assert weight_table_path("gfx701") == WEIGHTS_DIR / "gfx701.toml"
    assert regenerate_command("gfx701") == "voxtrace weights --target gfx701 -o traversal/kernels/weights/gfx701.toml"
    assert regenerate_command("gfx701", "while-while") == (
        "voxtrace weights --target gfx701 --loop while-while -o traversal/kernels/weights/gfx701.while-while.toml")
    with pytest.raises(InputError, match="unknown loop variant 'whilst'; choose one of if-if, while-while"):
        target_cfg("gfx701", "whilst")


@pytest.mark.parametrize("variant", LOOPS)
def test_the_traversal_loop_is_the_natural_loop_of_its_header(variant):
    cfg = kernel_cfg(variant)
    loop = {cfg.names[b] for b in cfg.loop_blocks()}
    assert {"loop", "interior", "leaf", "voxel", "push", "pop", "next"} <= loop
    assert not loop & {"entry", "fetch", "sample", "root", "done", "hit", "miss", "store", "exit"}
    # while-while's descent is an inner loop of the traversal loop.
    assert ({"up", "descend", "found"} <= loop) == ("descend" in cfg.names)


@pytest.fixture(scope="module")
def room():
    return resolve_scene("builtin:room", 32)


def test_simulate_uses_the_presets_table_and_the_loop_efficiency_is_the_loop_steps(room, tmp_path):
    row = simulate(room, "kd", "primary", [32], preset="h100-sxm", out=tmp_path, image=(16, 8),
                         step_datasets=True)[0]
    assert row["weights"] == "sm_90"
    block, active, successors = _step_columns(tmp_path)
    cfg = target_cfg("sm_90")
    weights = cfg.step_weights("kd", "primary")
    assert weights.edge.any()
    weighted, issued = weights.per_step(block, active, successors, 32)
    inside = np.isin(block, cfg.loop_blocks())
    assert inside.any() and not inside.all()
    assert row["efficiency_loop"] == pytest.approx(weighted[inside].sum() / issued[inside].sum())
    assert row["efficiency"] == pytest.approx(weighted.sum() / issued.sum())


def _step_columns(out):
    """(block, active, successors) of a run's warp_steps dataset."""
    steps = pq.read_table(out / "warp_steps", columns=["block", "active", "successors"])
    successors = np.array(steps.column("successors").to_pylist())
    return steps.column("block").to_numpy(), steps.column("active").to_numpy(), successors


def test_the_lanes_going_on_from_each_step_are_the_lanes_next_steps(room, tmp_path):
    # Conservation: over a frame, the lanes a block's steps send along an edge are the lane transitions
    # along that edge in the traces (each lane's last event going on to the virtual exit).
    simulate(room, "octree", "ao", [16], out=tmp_path, spp=2, image=(16, 8), step_datasets=True)
    block, active, successors = _step_columns(tmp_path)
    np.testing.assert_array_equal(successors.sum(axis=1), active)
    cfg = kernel_cfg()
    column = cfg.successor_columns()
    sent = np.zeros(cfg.edges.shape, np.int64)
    for a, b in zip(*np.nonzero(cfg.edges)):
        sent[a, b] = successors[block == a, column[a, b]].sum()
    assert sent[cfg.block("interior"), cfg.block("skip")] > 0  # the octree's step passes empty octants
    lanes = pq.read_table(tmp_path / "lanes", columns=["events"]).column("events").to_numpy()
    assert sent.sum() == lanes.sum() and sent[:, cfg.exit].sum() == (lanes > 0).sum()
    assert (sent[~cfg.edges] == 0).all()


def test_per_block_weighing_charges_an_edge_to_every_lane_of_the_block_it_leaves(room, tmp_path):
    row = simulate(room, "octree", "ao", [32], out=tmp_path, spp=2, image=(16, 8), step_datasets=True,
                   weighing="per-block")[0]
    assert row["weights"] == "gfx701, per block"
    block, active, _ = _step_columns(tmp_path)
    cfg = target_cfg("gfx701")
    edge = cfg.step_weights("octree", "ao").edge
    assert edge.any()
    w = (cfg.weights_for("octree", "ao") + edge.sum(axis=1)[:-1])[block]
    assert row["efficiency"] == pytest.approx((w * active).sum() / (w.sum() * 32))
    with pytest.raises(OptionError, match="weighing 'whole': use one of per-branch, per-block"):
        SimulationOptions(weighing="whole")


def _counts(target, structure, rays):
    """A ray type's weighed counts (valu: GCN targets only) in a committed table, per block."""
    table = tomllib.loads(weight_table_path(target).read_text())["counts"][structure][rays]
    return np.array([float(table[n]["valu"]) for n in kernel_cfg().names])


def test_each_ray_type_is_weighed_by_the_kernel_it_runs(room, tmp_path):
    cfg = kernel_cfg()
    primary, ao = _counts("gfx701", "bvh", "primary"), _counts("gfx701", "bvh", "ao")
    per_ray = [cfg.block(n) for n in ("entry", "sample", "root")]
    assert (primary[per_ray] != ao[per_ray]).all()  # else the check below could not tell the kernels apart
    for rays, counts in (("primary", primary), ("ao", ao)):
        out = tmp_path / rays
        row = simulate(room, "bvh", rays, [32], preset="gcn-w9100", out=out, spp=4, image=(16, 8),
                             step_datasets=True)[0]
        assert row["weights"] == "gfx701"
        for dataset in ("cfg", "blocks"):
            np.testing.assert_array_equal(pq.read_table(out / dataset).column("weight").to_numpy(), counts)
        weighted, issued = target_cfg("gfx701").step_weights("bvh", rays).per_step(*_step_columns(out), 32)
        assert row["efficiency"] == pytest.approx(weighted.sum() / issued.sum())
    # The table's counts are those of vx_primary and of the AO build of vx_secondary.
    assert KERNELS["primary"] == "vx_primary" and KERNELS["ao"] == "vx_secondary"
    for rays, counts in (("primary", primary), ("ao", ao)):
        options = KernelOptions("bvh", rays=rays, spp=DEFAULT_SPP[rays], stack_size=STACK_SIZE, mark=True)
        asm = compiled.compile_kernel(options, compiled.get_target("gfx701"))
        got = [c["valu"] for c, _, _ in kernel_counts(asm, "gcn", KERNELS[rays], len(cfg.names))[0]]
        np.testing.assert_array_equal(got, counts)


def _blocks(value=1):
    """TOML lines giving every block the weight ``value``."""
    return "".join(f"{n} = {value}\n" for n in kernel_cfg().names)


def test_an_override_file_names_itself_for_the_structures_it_has(room, tmp_path):
    ones = tmp_path / "ones.toml"
    ones.write_text("[weights.kd]\n" + _blocks())
    row = simulate(room, "kd", "primary", [32], weights=ones, image=(16, 8))[0]
    assert row["weights"] == "ones.toml"
    assert row["efficiency"] == pytest.approx(row["efficiency_unweighted"])
    cfg = target_cfg("gfx701").with_weights(ones)
    assert all(cfg.weight_sources[("kd", r)] == "ones.toml" for r in RAY_TYPES)
    assert cfg.weight_sources[("bvh", "primary")] == "gfx701"


def test_an_override_file_may_weigh_one_ray_type(room, tmp_path):
    ones = tmp_path / "ones.toml"
    ones.write_text("[weights.kd.ao]\n" + _blocks())
    row = simulate(room, "kd", "ao", [32], weights=ones, spp=4, image=(16, 8))[0]
    assert row["weights"] == "ones.toml"
    assert row["efficiency"] == pytest.approx(row["efficiency_unweighted"])
    cfg = target_cfg("gfx701").with_weights(ones)
    np.testing.assert_array_equal(cfg.weights_for("kd", "ao"), np.ones(len(cfg.names)))
    for rays in ("primary", "shadow", "soft"):
        assert cfg.weight_sources[("kd", rays)] == "gfx701"
        np.testing.assert_array_equal(cfg.weights_for("kd", rays), _counts("gfx701", "kd", rays))


@pytest.mark.parametrize("text, message", [
    ("[weights.kd.aoo]\n" + _blocks(), "weights.kd.aoo: unknown ray type; use primary, shadow, soft, ao"),
    ("[weights.kd]\nentry = 1\n[weights.kd.ao]\n" + _blocks(),
     "weights.kd.entry: a block weight beside per-ray-type tables (ao); give one or the other"),
    ("[weights.kd.soft]\nentry = 1\n", "weights.kd.soft: missing blocks ["),
    ("[weights.kd.soft]\n" + _blocks(-1), "weights.kd.soft.entry: expected a finite number >= 0, got -1"),
    # TOML has nan and inf: a NaN compares false with 0 and had passed, making every figure NaN.
    ("[weights.kd.soft]\n" + _blocks("nan"), "weights.kd.soft.entry: expected a finite number >= 0, got nan"),
    ("[weights.kd.soft]\n" + _blocks("inf"), "weights.kd.soft.entry: expected a finite number >= 0, got inf"),
    # A table of zeros had weighed every step 0: a frame whose weighted efficiencies were all nan, at status 0.
    ("[weights.kd.soft]\n" + _blocks(0), "weights.kd.soft: every block and edge weighs 0, so every weighted "
                                        "efficiency would be 0 / 0"),
    # A table the file format does not have (a typo, another tool's file) had been ignored: no weight replaced.
    ("[blocks]\nloop = 1\n", "blocks: not a table of a weights file"),
    ("[weight.kd.ao]\n" + _blocks(), "weight: not a table of a weights file"),
    ("weights = 3\n", "no [weights.STRUCTURE] or [weights.STRUCTURE.RAYS] table"),
    ("# nothing\n", "no [weights.STRUCTURE] or [weights.STRUCTURE.RAYS] table"),
    ("[weights.tree.ao]\n" + _blocks(), "weights.tree: unknown structure; use bvh, kd, octree"),
    ("[weights.svdag.ao]\n" + _blocks(), "weights.svdag: svdag is traced, and weighed, as octree; use bvh, kd, octree"),
    ("[weights.bvh]\n" + _blocks() + "[weights.kd.ao]\n" + _blocks(),
     "[weights.STRUCTURE.RAYS] tables needed for every structure and ray type; missing weights.kd.primary, "),
])
def test_a_bad_weights_file_is_one_line_naming_file_and_field(tmp_path, text, message):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(InputError) as err:
        kernel_cfg().with_weights(bad, complete=True)
    assert str(err.value).startswith(f"{bad}: {message}") and "\n" not in str(err.value)
