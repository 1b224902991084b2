/* Octree traversal: find the child entered through the interior planes,
 * descend, and push the current node with the rest of its distance interval
 * (not every intersected child), so an entry resumes a node where it was left.
 *
 * A node's cell is implicit: the root is the cube [0, 2^L)^3 and a child of
 * the cell at lo with side s sits at lo + s/2 * (octant bits).  A ray crossing
 * two or three mid planes at the same distance moves straight to the diagonal
 * child; the octants it only touches there are the documented ties.  The loop
 * has the shape of kernels/cfg.toml. */
typedef struct {
    uint ref;
    float t0, t1;
    ushort lo[3];
    uchar level;  /* the cell's side is 2^level */
} VxEntry;

#include "vx_stack.h"

/* Octant of the child holding the ray at distance t0, and the distance where
 * the ray leaves that child (clamped to t1). */
inline uint vx_octant(const VxRay *r, float3 mid, float t0, float t1, float *exit)
{
    float3 tm = (mid - r->o) * r->inv;
    uint octant = 0;
    float tx = t1;
    for (int a = 0; a < 3; ++a) {
        float d = vx_comp(r->d, a), m = vx_comp(tm, a);
        bool upper;
        if (d > 0.0f) {
            upper = m <= t0;
            if (!upper)
                tx = fmin(tx, m);
        } else if (d < 0.0f) {
            upper = m > t0;
            if (upper)
                tx = fmin(tx, m);
        } else {
            /* Parallel: a ray lying in the mid plane is counted in the upper half. */
            upper = vx_comp(r->o, a) >= vx_comp(mid, a);
        }
        octant |= (uint)upper << a;
    }
    *exit = tx;
    return octant;
}

inline VxHit vx_trace(__global const uint *nodes, __global const ushort *leaves, uint root,
                      float3 root_lo, float3 root_hi, const VxRay *r VX_TRACE_PARAM)
{
    VxHit best = vx_miss();
    VxStack stack;
    vx_stack_init(&stack);
    float tlo = r->tmin;
    uchar levels = (uchar)(31 - clz((uint)(root_hi.x - root_lo.x)));
    VX_EVENT(VX_BLOCK_ROOT);
    float2 t = vx_slab(r, root_lo, root_hi);
    VxEntry cur = {root, fmax(t.x, tlo), fmin(t.y, r->tmax), {0, 0, 0}, levels};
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
            VX_MEMORY_EVENT(VX_BLOCK_INTERIOR, VX_BUFFER_NODES, cur.ref * VX_OCTREE_NODE_SIZE);
            VX_COUNT(&best, interior, 1);
            uint hs = 1u << (cur.level - 1);
            float3 mid = convert_float3((uint3)(cur.lo[0] + hs, cur.lo[1] + hs, cur.lo[2] + hs));
            float exit;
            uint octant = vx_octant(r, mid, cur.t0, cur.t1, &exit);
            uint child = VX_OCTREE_NODE_CHILD(nodes, cur.ref, octant);
            if (child == VX_EMPTY_CHILD) {
                /* Move on to the next octant of this node, if the ray has one. */
                if (exit < cur.t1) {
                    cur.t0 = exit;
                    done = false;
                } else {
                    tlo = cur.t1;
                }
            } else {
                if (exit < cur.t1) {
                    VxEntry rest = cur;
                    rest.t0 = exit;
                    vx_push(&stack, rest, &best VX_TRACE_ARG);
                }
                cur.ref = child;
                cur.t1 = exit;
                cur.level -= 1;
                cur.lo[0] += (octant & 1u) ? hs : 0u;
                cur.lo[1] += (octant & 2u) ? hs : 0u;
                cur.lo[2] += (octant & 4u) ? hs : 0u;
                done = false;
            }
        }
        int next = vx_latch(&stack, &cur, done, &best VX_TRACE_ARG);
        if (next == VX_LATCH_HIT || next == VX_LATCH_MISS)
            return best;
        if (next == VX_LATCH_RESTART) {
            VxEntry start = {root, fmax(t.x, tlo), fmin(t.y, r->tmax), {0, 0, 0}, levels};
            cur = start;
        }
    }
}
