/* The traversal loop shared by the three structures.
 *
 * The structure's header, included before this one, defines VxEntry (a stack
 * entry: node reference, distance interval, and whatever else locates the
 * node), vx_root_entry() and vx_interior(): one interior-node step, which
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
 * stack size. */

/* The root's entry for the ray from tlo on, t being the ray's distances in the root's box: where a
 * traversal starts and restarts. */
inline VxEntry vx_root(uint root, float3 root_lo, float3 root_hi, const VxRay *r, float2 t, float tlo)
{
    return vx_root_entry(root, fmax(t.x, tlo), fmin(t.y, r->tmax), root_lo, root_hi);
}

/* Start a traversal at the root (block root): best a miss, the stack empty,
 * tlo and last_exit at tmin, t the ray's distances in the root's box, cur
 * the root's entry; false where the ray misses the box. */
inline bool vx_start(uint root, float3 root_lo, float3 root_hi, const VxRay *r, VxHit *best, VxStack *stack,
                     float *tlo, float *last_exit, float2 *t, VxEntry *cur VX_TRACE_PARAM)
{
    *best = vx_miss();
    vx_stack_init(stack);
    *tlo = *last_exit = r->tmin;
    VX_EVENT(VX_BLOCK_ROOT);
    *t = vx_slab(r, root_lo, root_hi);
    *cur = vx_root(root, root_lo, root_hi, r, *t, *tlo);
    return !(cur->t0 >= cur->t1);
}

/* Iteration steps (from 1) of a traversal, up to the latch: VX_LATCH_HIT
 * or VX_LATCH_MISS where the traversal has ended, VX_LATCH_RESTART where
 * the caller re-enters at the root (vx_root from tlo = last_exit).  The
 * state lives in the caller's variables, not in a struct: one holding the
 * stack's array would keep them all in scratch memory.  Inlined first, as if
 * written in vx_trace, so that vx_trace compiles as it did before it was a
 * function of its own. */
__attribute__((always_inline)) inline int vx_iteration(__global const uint *nodes, __global const ushort *leaves, const VxRay *r, VxStack *stack,
                        VxEntry *cur, float tlo, float *last_exit, VxHit *best, int steps VX_TRACE_PARAM)
{
    VX_EVENT(VX_BLOCK_LOOP);
#ifdef VX_LOOP_WHILE
    /* An empty interval is only the root's after a restart beyond its exit:
     * every pushed entry has a non-empty one, so the test is needed here
     * only, not after a pop.  The descent's steps are not counted against
     * VX_MAX_STEPS: it ends, as the tree is finite and each pop shrinks the
     * stack. */
    bool none = cur->t0 >= cur->t1;
    while (!none && !(cur->ref & VX_LEAF_FLAG)) {
        VX_COUNT(best, interior, 1);
        if (vx_interior(nodes, cur, stack, r, tlo, last_exit, best VX_TRACE_ARG)) {
            /* A finished node: go on with the next one of the stack, or leave
             * the descent with nothing (the latch ends the traversal or
             * restarts it). */
            if (stack->count > 0) {
                VX_EVENT(VX_BLOCK_UP);
                vx_pop(stack, cur, best);
            } else {
                none = true;
            }
        }
        /* The inner loop's latch: the paths of a descent step join. */
        VX_EVENT(VX_BLOCK_DESCEND);
    }
    VX_EVENT(VX_BLOCK_FOUND);
    if (!none) {
        vx_leaf_test(leaves, cur->ref, r, best VX_TRACE_ARG);
        *last_exit = cur->t1;
    }
    /* Every node of the iteration is finished: no descent is left to the latch. */
    return vx_latch(stack, cur, true, steps, best VX_TRACE_ARG);
#else
    bool done = true;
    if (cur->t0 >= cur->t1) {
        /* An empty interval: only the root after a restart beyond its exit. */
    } else if (cur->ref & VX_LEAF_FLAG) {
        vx_leaf_test(leaves, cur->ref, r, best VX_TRACE_ARG);
        *last_exit = cur->t1;
    } else {
        VX_COUNT(best, interior, 1);
        done = vx_interior(nodes, cur, stack, r, tlo, last_exit, best VX_TRACE_ARG);
    }
    return vx_latch(stack, cur, done, steps, best VX_TRACE_ARG);
#endif
}

inline VxHit vx_trace(__global const uint *nodes, __global const ushort *leaves, uint root,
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
    float2 t = vx_slab(r, root_lo, root_hi);
    VxEntry cur = vx_root(root, root_lo, root_hi, r, t, tlo);
    if (cur.t0 >= cur.t1)
        return best;
    for (int steps = 1;; ++steps) {
        int next = vx_iteration(nodes, leaves, r, &stack, &cur, tlo, &last_exit, &best, steps VX_TRACE_ARG);
        /* Every path of the iteration, the two ways out included, meets here
         * before the loop exit test: the compiler makes this the loop's one
         * latch whatever the source says (the exits become a flag tested
         * after the join), so it is where the lanes of next and cont
         * reconverge, and it must be a block of its own. */
        VX_EVENT(VX_BLOCK_JOIN);
        if (next == VX_LATCH_HIT || next == VX_LATCH_MISS)
            return best;
        if (next == VX_LATCH_RESTART) {
            tlo = last_exit;
            cur = vx_root(root, root_lo, root_hi, r, t, tlo);
        }
    }
}
