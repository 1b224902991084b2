/* KD-tree traversal: intersect the split plane, descend into the near side,
 * push the far node with the current ray maximum (Foley & Sugerman 2005,
 * "kd-restart" with a short stack).
 *
 * A side the ray only touches at one distance (the plane crossed exactly at
 * an end of the interval) is skipped; that is where a voxel touched at a
 * single point can be passed over, one of the documented ties. */
typedef struct {
    uint ref;
    float t0, t1;
} VxEntry;

#include "vx_stack.h"

inline VxHit vx_trace(__global const uint *nodes, __global const ushort *leaves, uint root,
                      float3 root_lo, float3 root_hi, const VxRay *r)
{
    VxHit best = vx_miss();
    VxStack stack;
    vx_stack_init(&stack);
    float tlo = r->tmin;
    int steps = 0;
    for (;;) {
        float2 t = vx_slab(r, root_lo, root_hi);
        VxEntry cur = {root, fmax(t.x, tlo), fmin(t.y, r->tmax)};
        if (cur.t0 >= cur.t1)
            return best;
        for (;;) {
            if (++steps > VX_MAX_STEPS) {
                best.voxel.x = VX_STEP_LIMIT;
                return best;
            }
            if (cur.ref & VX_LEAF_FLAG) {
                vx_leaf_test(leaves, cur.ref, r, &best);
                if (best.voxel.x != VX_MISS)
                    return best;
                tlo = cur.t1;
                if (!vx_pop(&stack, &cur, &best))
                    break;
                continue;
            }
            VX_COUNT(&best, interior, 1);
            int axis = VX_KD_NODE_AXIS(nodes, cur.ref);
            float split = (float)VX_KD_NODE_SPLIT(nodes, cur.ref);
            float o = vx_comp(r->o, axis), d = vx_comp(r->d, axis);
            uint below = VX_KD_NODE_CHILD(nodes, cur.ref, 0), above = VX_KD_NODE_CHILD(nodes, cur.ref, 1);
            if (d == 0.0f && o == split) {
                /* The ray lies in the plane: it touches both closed sides over the whole interval. */
                VxEntry far = {above, cur.t0, cur.t1};
                vx_push(&stack, far, &best);
                cur.ref = below;
                continue;
            }
            if (o == split) {
                /* Starting on the plane: the side behind is touched at t = 0 only. */
                cur.ref = d < 0.0f ? below : above;
                continue;
            }
            uint near = o < split ? below : above, far = o < split ? above : below;
            float ts = (split - o) * vx_comp(r->inv, axis);
            if (ts >= cur.t1 || ts < 0.0f) {
                cur.ref = near;
            } else if (ts <= cur.t0) {
                cur.ref = far;
            } else {
                VxEntry e = {far, ts, cur.t1};
                vx_push(&stack, e, &best);
                cur.ref = near;
                cur.t1 = ts;
            }
        }
        if (!stack.dropped)
            return best;
        /* Entries were lost: everything up to the last leaf's exit is done. */
        vx_stack_init(&stack);
        VX_COUNT(&best, restarts, 1);
    }
}
