/* Octree node step: find the closest non-empty child the ray enters through
 * the interior planes, past the empty octants before it, descend, and push
 * the current node with the rest of its distance interval (not every
 * intersected child), so an entry resumes a node where it was left.  One
 * descent or one finished node per step, as the reference study describes
 * it; the step before this one spent a loop iteration on each empty octant.
 *
 * A node's cell is implicit: the root is the cube [0, 2^L)^3 and a child of
 * the cell at lo with side s sits at lo + s/2 * (octant bits).  A ray crossing
 * two or three mid planes at the same distance moves straight to the diagonal
 * child; the octants it only touches there are the documented ties. */
typedef struct {
    uint ref;
    float t0, t1;
    ushort lo[3];
    uchar level;  /* the cell's side is 2^level */
} VxEntry;

#include "vx_stack.h"

inline VxEntry vx_root_entry(uint root, float t0, float t1, float3 root_lo, float3 root_hi)
{
    VxEntry e = {root, t0, t1, {0, 0, 0}, (uchar)(31 - clz((uint)(root_hi.x - root_lo.x)))};
    return e;
}

/* A leaf holds its voxels relative to its cell's lower corner, so that the
 * sparse voxel DAG, whose merged leaves have no one position, is traced by
 * this same code. */
inline int3 vx_leaf_origin(const VxEntry *e)
{
    return (int3)(e->lo[0], e->lo[1], e->lo[2]);
}

/* Octant of the child holding the ray at distance t0, and the distance where
 * the ray leaves that child (clamped to t1).  Selects, not branches: the
 * compiled code has no branch inside the step's blocks, so every lane of a
 * step runs all of it (traversal/weights.py). */
inline uint vx_octant(const VxRay *r, float3 mid, float t0, float t1, float *exit)
{
    float3 tm = (mid - r->o) * r->inv;
    uint octant = 0;
    float tx = t1;
    for (int a = 0; a < 3; ++a) {
        float d = vx_comp(r->d, a), m = vx_comp(tm, a);
        /* A ray lying in the mid plane (d = 0) is counted in the upper half. */
        bool up = d > 0.0f, down = d < 0.0f;
        bool upper = (up & (m <= t0)) | (down & (m > t0)) | (!up & !down & (vx_comp(r->o, a) >= vx_comp(mid, a)));
        /* Going up and still below the plane, or down and still above it: the ray crosses it later. */
        bool crosses = (up & !upper) | (down & upper);
        tx = crosses ? fmin(tx, m) : tx;
        octant |= (uint)upper << a;
    }
    *exit = tx;
    return octant;
}

inline bool vx_interior(__global const uint *nodes, VxEntry *cur, VxStack *stack, const VxRay *r, float tlo,
                        float *last_exit, VxHit *best VX_TRACE_PARAM)
{
    VX_MEMORY_EVENT(VX_BLOCK_INTERIOR, VX_BUFFER_NODES, cur->ref);
    uint hs = 1u << (cur->level - 1);
    float3 mid = convert_float3((uint3)(cur->lo[0] + hs, cur->lo[1] + hs, cur->lo[2] + hs));
    float enter = cur->t0, exit;
    uint octant = vx_octant(r, mid, enter, cur->t1, &exit);
    uint child = VX_OCTREE_NODE_CHILD(nodes, cur->ref, octant);
    /* The closest non-empty child along the ray, within the step (the reference study's step): the ray
     * crosses each mid plane at most once, so at most three octants follow the first, and each one the
     * loop moves to is entered through a plane the ray has not crossed before.  The tests are & and
     * selects, not && and ifs, so that the step's code has no branch but the loop's and the push's. */
    bool more = (child == VX_EMPTY_CHILD) & (exit < cur->t1);
    for (int k = 0; k < 3 && more; ++k) {
        VX_EVENT(VX_BLOCK_SKIP);
        enter = exit;
        octant = vx_octant(r, mid, enter, cur->t1, &exit);
        child = VX_OCTREE_NODE_CHILD(nodes, cur->ref, octant);
        more = (child == VX_EMPTY_CHILD) & (exit < cur->t1);
    }
    bool finished = child == VX_EMPTY_CHILD;
    *last_exit = finished ? cur->t1 : *last_exit;
    if (!finished & (exit < cur->t1)) {
        VxEntry rest = *cur;
        rest.t0 = exit;
        vx_push(stack, rest, best VX_TRACE_ARG);
    }
    /* A finished node keeps cur as it is. */
    cur->ref = finished ? cur->ref : child;
    cur->t0 = finished ? cur->t0 : enter;
    cur->t1 = finished ? cur->t1 : exit;
    cur->level -= finished ? 0 : 1;
    uint step = finished ? 0u : hs;
    cur->lo[0] += (octant & 1u) ? step : 0u;
    cur->lo[1] += (octant & 2u) ? step : 0u;
    cur->lo[2] += (octant & 4u) ? step : 0u;
    return finished;
}
