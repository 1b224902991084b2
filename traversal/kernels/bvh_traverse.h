/* BVH traversal: both children's boxes live in the parent; descend into the
 * nearer child, push the farther.
 *
 * The builder's children are separated by an axis-aligned plane, so the
 * distance intervals of two siblings along any ray are disjoint and
 * front-to-back order is exact: the first leaf with a hit holds the nearest
 * voxel (up to ties at the separating plane).  The loop has the shape of
 * kernels/cfg.toml (loop, interior | leaf, next, cont). */
typedef struct {
    uint ref;
    float t0, t1;
} VxEntry;

#include "vx_stack.h"

inline float2 vx_bvh_child(__global const uint *nodes, uint node, int c, const VxRay *r, float tlo)
{
    float3 lo = convert_float3((uint3)(VX_BVH_NODE_BOX(nodes, node, 6 * c), VX_BVH_NODE_BOX(nodes, node, 6 * c + 1),
                                       VX_BVH_NODE_BOX(nodes, node, 6 * c + 2)));
    float3 hi = convert_float3((uint3)(VX_BVH_NODE_BOX(nodes, node, 6 * c + 3), VX_BVH_NODE_BOX(nodes, node, 6 * c + 4),
                                       VX_BVH_NODE_BOX(nodes, node, 6 * c + 5)));
    /* Boxes hold inclusive voxel bounds. */
    float2 t = vx_slab(r, lo, hi + 1.0f);
    return (float2)(fmax(t.x, tlo), fmin(t.y, r->tmax));
}

inline VxHit vx_trace(__global const uint *nodes, __global const ushort *leaves, uint root,
                      float3 root_lo, float3 root_hi, const VxRay *r VX_TRACE_PARAM)
{
    VxHit best = vx_miss();
    VxStack stack;
    vx_stack_init(&stack);
    float tlo = r->tmin, last_exit = r->tmin;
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
            last_exit = cur.t1;
        } else {
            VX_MEMORY_EVENT(VX_BLOCK_INTERIOR, VX_BUFFER_NODES, cur.ref * VX_BVH_NODE_SIZE);
            VX_COUNT(&best, interior, 1);
            float2 a = vx_bvh_child(nodes, cur.ref, 0, r, tlo);
            float2 b = vx_bvh_child(nodes, cur.ref, 1, r, tlo);
            bool hit_a = a.x < a.y, hit_b = b.x < b.y;
            if (hit_a && hit_b) {
                int axis = VX_BVH_NODE_AXIS(nodes, cur.ref);
                bool b_first = b.x < a.x || (b.x == a.x && vx_comp(r->d, axis) < 0.0f);
                VxEntry ea = {VX_BVH_NODE_CHILD(nodes, cur.ref, 0), a.x, a.y};
                VxEntry eb = {VX_BVH_NODE_CHILD(nodes, cur.ref, 1), b.x, b.y};
                vx_push(&stack, b_first ? ea : eb, &best VX_TRACE_ARG);
                cur = b_first ? eb : ea;
                done = false;
            } else if (hit_a || hit_b) {
                cur.ref = VX_BVH_NODE_CHILD(nodes, cur.ref, hit_a ? 0 : 1);
                cur.t0 = hit_a ? a.x : b.x;
                cur.t1 = hit_a ? a.y : b.y;
                done = false;
            } else {
                last_exit = cur.t1;
            }
        }
        int next = vx_latch(&stack, &cur, done, &best VX_TRACE_ARG);
        if (next == VX_LATCH_HIT || next == VX_LATCH_MISS)
            return best;
        if (next == VX_LATCH_RESTART) {
            /* Entries were lost: everything up to last_exit is done, so start over from there
             * (a node that ends at last_exit now has an empty interval). */
            tlo = last_exit;
            cur.ref = root;
            cur.t0 = fmax(t.x, tlo);
            cur.t1 = fmin(t.y, r->tmax);
        }
    }
}
