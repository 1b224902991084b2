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
    /* Flags made with & and |, and selects: the step's only branch is the push's (traversal/weights.py). */
    bool on = o == split;
    /* On the plane and lying in it: it touches both closed sides over the whole interval (push above,
     * descend below); on the plane and leaving it: the side behind is touched at t = 0 only. */
    bool lies = on & (d == 0.0f);
    uint near = o < split ? below : above, far = o < split ? above : below;
    float ts = (split - o) * vx_comp(r->inv, axis);
    bool only_near = (ts >= cur->t1) | (ts < 0.0f);
    bool only_far = !only_near & (ts <= cur->t0);
    bool both = !on & !only_near & !only_far;
    VxEntry e = {lies ? above : far, lies ? cur->t0 : ts, cur->t1};
    if (lies | both)
        vx_push(stack, e, best VX_TRACE_ARG);
    cur->ref = on ? ((lies | (d < 0.0f)) ? below : above) : only_far ? far : near;
    cur->t1 = both ? ts : cur->t1;
    return false;
}
