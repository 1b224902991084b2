/* KD-tree traversal: intersect the split plane, descend into the near side,
 * push the far node with the current ray maximum (Foley & Sugerman 2005,
 * "kd-restart" with a short stack).
 *
 * A side the ray only touches at one distance (the plane crossed exactly at
 * an end of the interval) is skipped; that is where a voxel touched at a
 * single point can be passed over, one of the documented ties.  The loop has
 * the shape of kernels/cfg.toml. */
typedef struct {
    uint ref;
    float t0, t1;
} VxEntry;

#include "vx_stack.h"

inline VxHit vx_trace(__global const uint *nodes, __global const ushort *leaves, uint root,
                      float3 root_lo, float3 root_hi, const VxRay *r VX_TRACE_PARAM)
{
    VxHit best = vx_miss();
    VxStack stack;
    vx_stack_init(&stack);
    float tlo = r->tmin;
    VX_EVENT(VX_BLOCK_ROOT);
    float2 t = vx_slab(r, root_lo, root_hi);
    VxEntry cur = {root, fmax(t.x, tlo), fmin(t.y, r->tmax)};
    if (cur.t0 >= cur.t1)
        return best;
    for (int steps = 0;; ++steps) {
        if (steps >= VX_MAX_STEPS) {
            best.voxel.x = VX_STEP_LIMIT;
            return best;
        }
        VX_EVENT(VX_BLOCK_LOOP);
        bool done = true;
        if (cur.t0 >= cur.t1) {
            /* An empty interval: only the root after a restart beyond its exit. */
        } else if (cur.ref & VX_LEAF_FLAG) {
            vx_leaf_test(leaves, cur.ref, r, &best VX_TRACE_ARG);
            tlo = cur.t1;
        } else {
            VX_MEMORY_EVENT(VX_BLOCK_INTERIOR, VX_BUFFER_NODES, cur.ref * VX_KD_NODE_SIZE);
            VX_COUNT(&best, interior, 1);
            done = false;
            int axis = VX_KD_NODE_AXIS(nodes, cur.ref);
            float split = (float)VX_KD_NODE_SPLIT(nodes, cur.ref);
            float o = vx_comp(r->o, axis), d = vx_comp(r->d, axis);
            uint below = VX_KD_NODE_CHILD(nodes, cur.ref, 0), above = VX_KD_NODE_CHILD(nodes, cur.ref, 1);
            if (o == split) {
                if (d == 0.0f) {
                    /* The ray lies in the plane: it touches both closed sides over the whole interval. */
                    VxEntry far = {above, cur.t0, cur.t1};
                    vx_push(&stack, far, &best VX_TRACE_ARG);
                    cur.ref = below;
                } else {
                    /* Starting on the plane: the side behind is touched at t = 0 only. */
                    cur.ref = d < 0.0f ? below : above;
                }
            } else {
                uint near = o < split ? below : above, far = o < split ? above : below;
                float ts = (split - o) * vx_comp(r->inv, axis);
                if (ts >= cur.t1 || ts < 0.0f) {
                    cur.ref = near;
                } else if (ts <= cur.t0) {
                    cur.ref = far;
                } else {
                    VxEntry e = {far, ts, cur.t1};
                    vx_push(&stack, e, &best VX_TRACE_ARG);
                    cur.ref = near;
                    cur.t1 = ts;
                }
            }
        }
        int next = vx_latch(&stack, &cur, done, &best VX_TRACE_ARG);
        if (next == VX_LATCH_HIT || next == VX_LATCH_MISS)
            return best;
        if (next == VX_LATCH_RESTART) {
            /* Entries were lost: everything up to the last leaf's exit is done. */
            cur.ref = root;
            cur.t0 = fmax(t.x, tlo);
            cur.t1 = fmin(t.y, r->tmax);
        }
    }
}
