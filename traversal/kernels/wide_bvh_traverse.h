/* Wide BVH node step (BVH4 with VX_STRUCTURE_BVH4, BVH8 with VX_STRUCTURE_BVH8): test every child's
 * quantised box, order the children hit front to back, descend into the first not yet done, and push the
 * others on the short stack.
 *
 * Quantised boxes hold their voxels but may overlap their siblings (accel/builders/wide_bvh.py), so the first
 * leaf hit need not be the nearest, and a distance does not tell what is done: this step keeps the nearest
 * hit (a child that begins beyond it is not taken) and goes on until nothing is left, and restarts by a
 * restart trail (Vaidyanathan, Woop & Benthin 2019), not from a distance.  The trail holds, for each level of
 * the path from the root, the place (among the node's hit children, front to back) of the child the path
 * goes through, and whether that child is the last: those before it are done.  A pop sets the trail from the
 * entry (its level and place); a restart moves on to the next child at the deepest level with children
 * left, then walks down from the root along the trail.  The order of a node's children is that of their
 * entry distances (ties by slot), every time the node is visited: the hit test's distance bounds only drop
 * the children beyond the nearest hit, at the end of that order, so the places on the trail stay valid. */
#if defined(VX_STRUCTURE_BVH8)
#define VX_WIDTH 8
#define VX_TRAIL_BITS 3
#define VX_WIDE(field) VX_BVH8_NODE_##field
#else
#define VX_WIDTH 4
#define VX_TRAIL_BITS 2
#define VX_WIDE(field) VX_BVH4_NODE_##field
#endif
#define VX_TRAIL

typedef struct {
    uint ref;
    float t0, t1;
    uchar level;  /* the node's depth, the root's 0 */
    uchar place;  /* among its parent's hit children, front to back */
    uchar last;   /* the last of them */
} VxEntry;

#include "vx_stack.h"

inline VxEntry vx_root_entry(uint root, float t0, float t1, float3 root_lo, float3 root_hi)
{
    VxEntry e = {root, t0, t1, 0, 0, 1};
    return e;
}

/* Leaves hold grid positions. */
inline int3 vx_leaf_origin(const VxEntry *e)
{
    return (int3)(0, 0, 0);
}

/* The trail's place at a level. */
inline uint vx_trail_place(const VxStack *s, uint level)
{
    return (uint)(s->trail >> (VX_TRAIL_BITS * level)) & ((1u << VX_TRAIL_BITS) - 1u);
}

/* A restart after a node of `level` finished: the next child at the deepest level above it with children
 * left, the places below that level cleared; false where no level has any left.  The done bits below it are
 * left: each level's is set when its node is visited, before a restart reads it. */
inline bool vx_trail_advance(VxStack *s, uint level)
{
    uint open = ~s->done & ((1u << level) - 1u);
    uint at = 31u - clz(open | 1u);
    bool any = open != 0u;
    s->trail = (s->trail & ((1ul << (VX_TRAIL_BITS * (at + 1u))) - 1ul)) + ((ulong)any << (VX_TRAIL_BITS * at));
    return any;
}

/* One compare-exchange of the sorting network: children a and b by entry distance, then slot. */
#define VX_CMPX(a, b)                                                                            \
    {                                                                                            \
        bool swap = (tin[b] < tin[a]) | ((tin[b] == tin[a]) & (slot[b] < slot[a]));              \
        float x0 = tin[a], x1 = tout[a];                                                         \
        uint x2 = ref[a], x3 = slot[a];                                                          \
        tin[a] = swap ? tin[b] : tin[a], tout[a] = swap ? tout[b] : tout[a];                     \
        ref[a] = swap ? ref[b] : ref[a], slot[a] = swap ? slot[b] : slot[a];                     \
        tin[b] = swap ? x0 : tin[b], tout[b] = swap ? x1 : tout[b];                              \
        ref[b] = swap ? x2 : ref[b], slot[b] = swap ? x3 : slot[b];                              \
    }

inline bool vx_interior(__global const uint *nodes, VxEntry *cur, VxStack *stack, const VxRay *r, float tlo,
                        float *last_exit, VxHit *best VX_TRACE_PARAM)
{
    VX_MEMORY_EVENT(VX_BLOCK_INTERIOR, VX_BUFFER_NODES, cur->ref);
    uint node = cur->ref;
    uint3 origin = (uint3)(VX_WIDE(ORIGIN)(nodes, node, 0), VX_WIDE(ORIGIN)(nodes, node, 1),
                           VX_WIDE(ORIGIN)(nodes, node, 2));
    uint3 e = (uint3)(VX_WIDE(EXPONENT)(nodes, node, 0), VX_WIDE(EXPONENT)(nodes, node, 1),
                      VX_WIDE(EXPONENT)(nodes, node, 2));
    /* A node the nearest hit so far begins before holds nothing nearer. */
    bool live = cur->t0 < best->t;
    float tin[VX_WIDTH], tout[VX_WIDTH];
    uint ref[VX_WIDTH], slot[VX_WIDTH];
    int hits = 0;
    /* Unrolled: a loop's back edge would be a branch inside the block. */
    #pragma unroll
    for (int c = 0; c < VX_WIDTH; ++c) {
        uint3 lo = (uint3)(VX_WIDE(LO)(nodes, node, 3 * c), VX_WIDE(LO)(nodes, node, 3 * c + 1),
                           VX_WIDE(LO)(nodes, node, 3 * c + 2));
        uint3 hi = (uint3)(VX_WIDE(HI)(nodes, node, 3 * c), VX_WIDE(HI)(nodes, node, 3 * c + 1),
                           VX_WIDE(HI)(nodes, node, 3 * c + 2));
        float2 t = vx_slab(r, convert_float3(origin + (lo << e)), convert_float3(origin + (hi << e)));
        t = (float2)(fmax(t.x, tlo), fmin(t.y, r->tmax));
        ref[c] = VX_WIDE(CHILD)(nodes, node, c);
        bool hit = live & (ref[c] != VX_EMPTY_CHILD) & (t.x < t.y) & (t.x < best->t);
        tin[c] = hit ? t.x : INFINITY;
        tout[c] = t.y;
        slot[c] = (uint)c;
        hits += hit ? 1 : 0;
    }
    /* Sorting networks (Knuth, TAOCP 5.3.4: 5 and 19 comparators; tests/test_wide_bvh.py checks they sort). */
#if VX_WIDTH == 8
    VX_CMPX(0, 2) VX_CMPX(1, 3) VX_CMPX(4, 6) VX_CMPX(5, 7)
    VX_CMPX(0, 4) VX_CMPX(1, 5) VX_CMPX(2, 6) VX_CMPX(3, 7)
    VX_CMPX(0, 1) VX_CMPX(2, 3) VX_CMPX(4, 5) VX_CMPX(6, 7)
    VX_CMPX(2, 4) VX_CMPX(3, 5)
    VX_CMPX(1, 4) VX_CMPX(3, 6)
    VX_CMPX(1, 2) VX_CMPX(3, 4) VX_CMPX(5, 6)
#else
    VX_CMPX(0, 1) VX_CMPX(2, 3)
    VX_CMPX(0, 2) VX_CMPX(1, 3)
    VX_CMPX(1, 2)
#endif
    uint level = cur->level;
    int k = (int)vx_trail_place(stack, level);
    bool finished = k >= hits;
    /* Descending into the last child left, or finishing, leaves the level nothing more. */
    stack->done = (stack->done & ~(1u << level)) | ((uint)(k + 1 >= hits) << level);
    /* The child at place k.  A finished node (k past the hits) takes one it will not visit, one level down: the
     * latch then pops, restarts or ends, and a restart counts from the levels above that one, whose last (this
     * node's) is done.  So cur is set either way: kept where the node finished, the compiler would branch. */
    VxEntry next = {ref[0], tin[0], tout[0], (uchar)(level + 1u), 0, (uchar)(1 >= hits)};
    #pragma unroll
    for (int p = 1; p < VX_WIDTH; ++p) {
        VxEntry child = {ref[p], tin[p], tout[p], (uchar)(level + 1u), (uchar)p, (uchar)(p + 1 >= hits)};
        next = p == k ? child : next;
    }
    /* The children after it wait on the stack, the nearest on top. */
    if (hits - k > 1) {
        VX_EVENT(VX_BLOCK_PUSH);
        int lost = 0;
        #pragma unroll
        for (int p = VX_WIDTH - 1; p > 0; --p) {
            VxEntry child = {ref[p], tin[p], tout[p], (uchar)(level + 1u), (uchar)p, (uchar)(p + 1 >= hits)};
            lost += vx_push_if(stack, child, (p > k) & (p < hits)) ? 1 : 0;
        }
        /* Counted as the blocks are: a push is a step's pushes, a drop a step that lost entries. */
        VX_COUNT(best, pushes, 1);
        if (lost > 0) {
            VX_EVENT(VX_BLOCK_DROP);
            VX_COUNT(best, drops, 1);
        }
    }
    /* last_exit is not set: a restart follows the trail, not a distance. */
    *cur = next;
    return finished;
}
