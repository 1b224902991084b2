/* BVH node step: both children's boxes live in the parent; descend into the
 * nearer child, push the farther.
 *
 * The builder's children are separated by an axis-aligned plane, so the
 * distance intervals of two siblings along any ray are disjoint and
 * front-to-back order is exact: the first leaf with a hit holds the nearest
 * voxel (up to ties at the separating plane). */
#include "vx_plain_entry.h"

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

inline bool vx_interior(__global const uint *nodes, VxEntry *cur, VxStack *stack, const VxRay *r, float tlo,
                        float *last_exit, VxHit *best VX_TRACE_PARAM)
{
    VX_MEMORY_EVENT(VX_BLOCK_INTERIOR, VX_BUFFER_NODES, cur->ref);
    float2 a = vx_bvh_child(nodes, cur->ref, 0, r, tlo);
    float2 b = vx_bvh_child(nodes, cur->ref, 1, r, tlo);
    bool hit_a = a.x < a.y, hit_b = b.x < b.y;
    if (hit_a && hit_b) {
        int axis = VX_BVH_NODE_AXIS(nodes, cur->ref);
        bool b_first = b.x < a.x || (b.x == a.x && vx_comp(r->d, axis) < 0.0f);
        VxEntry ea = {VX_BVH_NODE_CHILD(nodes, cur->ref, 0), a.x, a.y};
        VxEntry eb = {VX_BVH_NODE_CHILD(nodes, cur->ref, 1), b.x, b.y};
        vx_push(stack, b_first ? ea : eb, best VX_TRACE_ARG);
        *cur = b_first ? eb : ea;
        return false;
    }
    if (hit_a || hit_b) {
        cur->ref = VX_BVH_NODE_CHILD(nodes, cur->ref, hit_a ? 0 : 1);
        cur->t0 = hit_a ? a.x : b.x;
        cur->t1 = hit_a ? a.y : b.y;
        return false;
    }
    *last_exit = cur->t1;
    return true;
}
