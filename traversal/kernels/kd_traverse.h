/* KD-tree node step: intersect the split plane, descend into the near side,
 * push the far node with the current ray maximum (Foley & Sugerman 2005,
 * "kd-restart" with a short stack).
 *
 * A side the ray only touches at one distance (the plane crossed exactly at
 * an end of the interval) is skipped; that is where a voxel touched at a
 * single point can be passed over, one of the documented ties. */
#include "vx_plain_entry.h"

inline bool vx_interior(__global const uint *nodes, VxEntry *cur, VxStack *stack, const VxRay *r, float tlo,
                        float *last_exit, VxHit *best VX_TRACE_PARAM)
{
    VX_MEMORY_EVENT(VX_BLOCK_INTERIOR, VX_BUFFER_NODES, cur->ref);
    int axis = VX_KD_NODE_AXIS(nodes, cur->ref);
    float split = (float)VX_KD_NODE_SPLIT(nodes, cur->ref);
    float o = vx_comp(r->o, axis), d = vx_comp(r->d, axis);
    uint below = VX_KD_NODE_CHILD(nodes, cur->ref, 0), above = VX_KD_NODE_CHILD(nodes, cur->ref, 1);
    if (o == split) {
        if (d == 0.0f) {
            /* The ray lies in the plane: it touches both closed sides over the whole interval. */
            VxEntry far = {above, cur->t0, cur->t1};
            vx_push(stack, far, best VX_TRACE_ARG);
            cur->ref = below;
        } else {
            /* Starting on the plane: the side behind is touched at t = 0 only. */
            cur->ref = d < 0.0f ? below : above;
        }
        return false;
    }
    uint near = o < split ? below : above, far = o < split ? above : below;
    float ts = (split - o) * vx_comp(r->inv, axis);
    if (ts >= cur->t1 || ts < 0.0f) {
        cur->ref = near;
    } else if (ts <= cur->t0) {
        cur->ref = far;
    } else {
        VxEntry e = {far, ts, cur->t1};
        vx_push(stack, e, best VX_TRACE_ARG);
        cur->ref = near;
        cur->t1 = ts;
    }
    return false;
}
