/* The traversal loop shared by the three structures.
 *
 * The structure's header, included before this one, defines VxEntry (a stack
 * entry: node reference, distance interval, and whatever else locates the
 * node), vx_root_entry() and vx_interior(): one interior-node step, which
 * either moves cur to a child (pushing what it leaves for later) and returns
 * false, or finishes the node, records the distance it finished at, and
 * returns true.  The loop has the shape of kernels/cfg.toml: loop, interior
 * | leaf, next, cont, join; every return leads to the caller's block done.
 *
 * Front to back, stopping at the first hit; on a stack that ran empty after
 * drops it restarts at the root from the last finished distance (a node
 * ending there now has an empty interval), so results do not depend on the
 * stack size. */
inline VxHit vx_trace(__global const uint *nodes, __global const ushort *leaves, uint root,
                      float3 root_lo, float3 root_hi, const VxRay *r VX_TRACE_PARAM)
{
    VxHit best = vx_miss();
    VxStack stack;
    vx_stack_init(&stack);
    float tlo = r->tmin, last_exit = r->tmin;
    VX_EVENT(VX_BLOCK_ROOT);
    float2 t = vx_slab(r, root_lo, root_hi);
    VxEntry cur = vx_root_entry(root, fmax(t.x, tlo), fmin(t.y, r->tmax), root_lo, root_hi);
    if (cur.t0 >= cur.t1)
        return best;
    for (int steps = 1;; ++steps) {
        VX_EVENT(VX_BLOCK_LOOP);
        bool done = true;
        if (cur.t0 >= cur.t1) {
            /* An empty interval: only the root after a restart beyond its exit. */
        } else if (cur.ref & VX_LEAF_FLAG) {
            vx_leaf_test(leaves, cur.ref, r, &best VX_TRACE_ARG);
            last_exit = cur.t1;
        } else {
            VX_COUNT(&best, interior, 1);
            done = vx_interior(nodes, &cur, &stack, r, tlo, &last_exit, &best VX_TRACE_ARG);
        }
        int next = vx_latch(&stack, &cur, done, steps, &best VX_TRACE_ARG);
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
            cur = vx_root_entry(root, fmax(t.x, tlo), fmin(t.y, r->tmax), root_lo, root_hi);
        }
    }
}
