/* The traversal loop shared by the structures' steps.
 *
 * The structure's header, included before this one, defines VxEntry (a stack
 * entry: node reference, distance interval, and whatever else locates the
 * node), vx_root_entry(), vx_leaf_origin() (what a leaf's positions are
 * relative to) and vx_interior(): one interior-node step, which
 * either moves cur to a child (pushing what it leaves for later) and returns
 * false, or finishes the node, records the distance it finished at, and
 * returns true.  An iteration of the loop has one of two shapes
 * (kernels/cfg.toml):
 *
 * if-if (the default): one node per iteration, an interior step or a leaf:
 * loop, interior | leaf, next, cont, then the caller's join.
 * while-while (VX_LOOP_WHILE, Aila & Laine 2009): each iteration descends
 * through interior nodes in an inner loop (interior, up, descend) until the
 * current node is a leaf or nothing is left (found), then tests that leaf:
 * lanes that reach a leaf wait at found for the warp's other lanes, so the
 * warp tests leaves together instead of splitting every iteration.  Both
 * visit the same nodes in the same order, so hits, counters and stack
 * behaviour are the same.
 *
 * vx_trace runs a ray's whole traversal; every return leads to the caller's
 * block done.  Persistent threads (render.cl) run the iterations of a ray in
 * their own loop, one iteration per turn, taking a new ray when one ends.
 *
 * Front to back, stopping at the first hit; on a stack that ran empty after
 * drops it restarts at the root from the last finished distance (a node
 * ending there now has an empty interval), so results do not depend on the
 * stack size.  With VX_TRAIL (the wide BVHs, whose quantised boxes may
 * overlap) the traversal keeps the nearest hit until nothing is left, and
 * restarts along its restart trail (wide_bvh_traverse.h). */

/* Where a traversal starts and restarts: the root node, its box, and the
 * ray's distances in that box. */
typedef struct {
    uint ref;
    float3 lo, hi;
    float2 t;
} VxRoot;

/* The root's entry for the ray from tlo on. */
inline VxEntry vx_root(const VxRoot *start, const VxRay *r, float tlo)
{
    return vx_root_entry(start->ref, fmax(start->t.x, tlo), fmin(start->t.y, r->tmax), start->lo, start->hi);
}

/* Start a traversal at the root (block root): best a miss, the stack empty,
 * tlo and last_exit at tmin, start the root and the ray's distances in its
 * box, cur the root's entry; false where the ray misses the box. */
inline bool vx_start(uint root, float3 root_lo, float3 root_hi, const VxRay *r, VxHit *best, VxStack *stack,
                     float *tlo, float *last_exit, VxRoot *start, VxEntry *cur VX_TRACE_PARAM)
{
    *best = vx_miss();
    vx_stack_init(stack);
    *tlo = *last_exit = r->tmin;
    VX_EVENT(VX_BLOCK_ROOT);
    VxRoot s = {root, root_lo, root_hi, vx_slab(r, root_lo, root_hi)};
    *start = s;
    *cur = vx_root(start, r, *tlo);
    return !(cur->t0 >= cur->t1);
}

/* The end of an iteration shared by the traversals (blocks "next" and "cont"
 * of kernels/cfg.toml; the caller's block "join" follows): leave on a hit
 * (with VX_TRAIL not before nothing is left), after VX_MAX_STEPS iterations,
 * or when a finished node leaves nothing to pop and nothing was dropped
 * (VX_LATCH_HIT, VX_LATCH_MISS); otherwise pop, restart at the root beyond
 * the last finished distance (with VX_TRAIL: along the trail), or descend
 * (cur already set), and go on (VX_LATCH_GO).
 *
 * The ways out are one test of flags made with & and selects, and the
 * restart sets the root's entry itself, so that no code runs under a branch
 * inside next, cont or the caller's join (traversal/weights.py). */
#define VX_LATCH_HIT 0
#define VX_LATCH_MISS 1
#define VX_LATCH_GO 2
inline int vx_latch(VxStack *s, VxEntry *cur, bool done, int steps, VxHit *h, const VxRay *r, const VxRoot *start,
                    float *tlo, float last_exit VX_TRACE_PARAM)
{
    VX_EVENT(VX_BLOCK_NEXT);
    /* The step limit is tested here, not at the loop head, so that the loop
     * has one exit block, as cfg.toml declares. */
    h->voxel.x = steps >= VX_MAX_STEPS ? VX_STEP_LIMIT : h->voxel.x;
    bool hit = h->voxel.x != VX_MISS;
    bool empty = done & (s->count == 0) & !s->dropped;
#ifdef VX_TRAIL
    /* The nearest hit is known once nothing is left (or the step limit is reached). */
    bool end = empty | (steps >= VX_MAX_STEPS);
#else
    bool end = hit | empty;
#endif
    /* The result made before the branch and returned after it, once: made on one side, the compiler would
     * leave it there. */
    int result = end ? (hit ? VX_LATCH_HIT : VX_LATCH_MISS) : VX_LATCH_GO;
    if (result == VX_LATCH_GO) {
        VX_EVENT(VX_BLOCK_CONT);
        /* A finished node with the stack empty here has dropped entries: restart. */
        bool pop = done & (s->count > 0);
        if (pop) {
            VX_EVENT(VX_BLOCK_POP);
            vx_pop(s, cur, h);
        } else if (done) {
            VX_EVENT(VX_BLOCK_RESTART);
            VX_COUNT(h, restarts, 1);
            s->top = 0;
            s->dropped = false;
#ifdef VX_TRAIL
            bool left = vx_trail_advance(s, cur->level);
            *cur = vx_root(start, r, *tlo);
            result = (!left | (cur->t0 >= cur->t1)) ? (hit ? VX_LATCH_HIT : VX_LATCH_MISS) : VX_LATCH_GO;
#else
            *tlo = last_exit;
            *cur = vx_root(start, r, *tlo);
            /* Nothing of the root is left beyond the last finished distance: a miss. */
            result = cur->t0 >= cur->t1 ? VX_LATCH_MISS : VX_LATCH_GO;
#endif
        }
    }
    return result;
}

/* Iteration steps (from 1) of a traversal, up to the latch: VX_LATCH_HIT
 * or VX_LATCH_MISS where the traversal has ended, else VX_LATCH_GO.  The
 * state lives in the caller's variables, not in a struct: one holding the
 * stack's array would keep them all in scratch memory.  Inlined first, as if
 * written in vx_trace, so that vx_trace compiles as it did before it was a
 * function of its own. */
__attribute__((always_inline)) inline int vx_iteration(__global const uint *nodes, __global const ushort *leaves, const VxRay *r, VxStack *stack,
                        VxEntry *cur, const VxRoot *start, float *tlo, float *last_exit, VxHit *best, int steps
                        VX_TRACE_PARAM)
{
    VX_EVENT(VX_BLOCK_LOOP);
#ifdef VX_LOOP_WHILE
    /* The descent's steps are not counted against VX_MAX_STEPS: it ends, as
     * the tree is finite and each pop shrinks the stack. */
    bool none = false;
    while (!none && !(cur->ref & VX_LEAF_FLAG)) {
        VX_COUNT(best, interior, 1);
        bool finished = vx_interior(nodes, cur, stack, r, *tlo, last_exit, best VX_TRACE_ARG);
        /* A finished node: go on with the next one of the stack, or leave
         * the descent with nothing (the latch ends the traversal or restarts
         * it).  Both flags before the branch, so that none is made under it. */
        bool up = finished & (stack->count > 0);
        none = finished & !up;
        if (up) {
            VX_EVENT(VX_BLOCK_UP);
            vx_pop(stack, cur, best);
        }
        /* The inner loop's latch: the paths of a descent step join. */
        VX_EVENT(VX_BLOCK_DESCEND);
    }
    VX_EVENT(VX_BLOCK_FOUND);
    if (!none) {
        vx_leaf_test(leaves, cur->ref, vx_leaf_origin(cur), r, best VX_TRACE_ARG);
        *last_exit = cur->t1;
    }
    /* Every node of the iteration is finished: no descent is left to the latch. */
    return vx_latch(stack, cur, true, steps, best, r, start, tlo, *last_exit VX_TRACE_ARG);
#else
    bool done = true;
    if (cur->ref & VX_LEAF_FLAG) {
        vx_leaf_test(leaves, cur->ref, vx_leaf_origin(cur), r, best VX_TRACE_ARG);
        *last_exit = cur->t1;
    } else {
        VX_COUNT(best, interior, 1);
        done = vx_interior(nodes, cur, stack, r, *tlo, last_exit, best VX_TRACE_ARG);
    }
    return vx_latch(stack, cur, done, steps, best, r, start, tlo, *last_exit VX_TRACE_ARG);
#endif
}

/* Inlined always: the compiled-graph checks read the kernel as one function (an 8-wide step made it too
 * large for the inliner on NVPTX). */
__attribute__((always_inline)) inline VxHit vx_trace(__global const uint *nodes, __global const ushort *leaves, uint root,
                      float3 root_lo, float3 root_hi, const VxRay *r VX_TRACE_PARAM)
{
    /* As vx_start does for persistent threads, in variables declared with
     * their first values (through pointers the compiler would make other
     * code of the same loop). */
    VxHit best = vx_miss();
    VxStack stack;
    vx_stack_init(&stack);
    float tlo = r->tmin, last_exit = r->tmin;
    VX_EVENT(VX_BLOCK_ROOT);
    VxRoot start = {root, root_lo, root_hi, vx_slab(r, root_lo, root_hi)};
    VxEntry cur = vx_root(&start, r, tlo);
    if (cur.t0 >= cur.t1)
        return best;
    for (int steps = 1;; ++steps) {
        int next = vx_iteration(nodes, leaves, r, &stack, &cur, &start, &tlo, &last_exit, &best, steps VX_TRACE_ARG);
        /* Every path of the iteration, the two ways out included, meets here
         * before the loop exit test: the compiler makes this the loop's one
         * latch whatever the source says (the exits become a flag tested
         * after the join), so it is where the lanes of next and cont
         * reconverge, and it must be a block of its own. */
        VX_EVENT(VX_BLOCK_JOIN);
        if (next != VX_LATCH_GO)
            return best;
    }
}
