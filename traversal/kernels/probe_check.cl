/* A kernel of known divergence, for checking a probe build on a GPU (traversal/probe_check.py).
 *
 * Built after vx_common.h with one of VX_PROBE_NV / VX_PROBE_AMD / VX_PROBE_BALLOT, it counts
 * the hardware's active lanes at five points whose lanes are a fixed function of the global id
 * g, so the histogram a correct probe gives at native width W is known exactly:
 *
 *   0 entry   every work-item;
 *   1 even    g even;
 *   2 prefix  the first (g / 64) % 65 work-items of each work-group of 64;
 *   3 odd     inside 2, g odd (nested divergence);
 *   4 loop    iteration i of a loop of g % 8 iterations (lanes leave one by one).
 *
 * Built with VX_PROBE_EMU and VX_EMU_WIDTH instead (for a CPU runtime, which has no active
 * mask), every work-item adds one to counts[(block * 8 + visit) * warps + g / VX_EMU_WIDTH]:
 * the lanes of each warp at each visit of each point, as lock-step warps of that width would
 * run them, from which the host forms the same histogram. */

#define VX_CHECK_VISITS 8u

#ifdef VX_PROBE_EMU
#define VX_CHECK_ARG __global uint *counts, uint warps
#define VX_CHECK_EVENT(block, visit) \
    atomic_inc(counts + ((block) * VX_CHECK_VISITS + (visit)) * warps + get_global_id(0) / VX_EMU_WIDTH)
#else
#define VX_CHECK_ARG __global uint *probe_hist
#define VX_CHECK_EVENT(block, visit) vx_probe(probe_hist, (block))
#endif

__kernel void vx_probe_check(VX_CHECK_ARG)
{
    uint g = (uint)get_global_id(0);
    VX_CHECK_EVENT(0u, 0u);
    if ((g & 1u) == 0u)
        VX_CHECK_EVENT(1u, 0u);
    if (g % 64u < (g / 64u) % 65u) {
        VX_CHECK_EVENT(2u, 0u);
        if (g & 1u)
            VX_CHECK_EVENT(3u, 0u);
    }
    for (uint i = 0u; i < g % 8u; i++)
        VX_CHECK_EVENT(4u, i);
}
