/* The short stack with restart shared by the traversals.
 *
 * A ring of VX_STACK_SIZE entries of the including traversal's VxEntry type.
 * Pushing onto a full stack overwrites the oldest entry and marks the stack
 * as having dropped work; when a pop finds the stack empty after a drop, the
 * traversal restarts from the root beyond the last distance it finished. */
#ifndef VX_STACK_SIZE
#define VX_STACK_SIZE 8
#endif

typedef struct {
    VxEntry e[VX_STACK_SIZE];
    int top;    /* next free slot */
    int count;  /* live entries, <= VX_STACK_SIZE */
    bool dropped;
} VxStack;

inline void vx_stack_init(VxStack *s)
{
    s->top = 0;
    s->count = 0;
    s->dropped = false;
}

inline void vx_push(VxStack *s, VxEntry v, VxHit *h VX_TRACE_PARAM)
{
    VX_EVENT(VX_BLOCK_PUSH);
    s->e[s->top] = v;
    s->top = (s->top + 1) % VX_STACK_SIZE;
    VX_COUNT(h, pushes, 1);
    if (s->count == VX_STACK_SIZE) {
        s->dropped = true;
        VX_EVENT(VX_BLOCK_DROP);
        VX_COUNT(h, drops, 1);
    } else {
        s->count++;
    }
}

/* Pop into *v; the stack must not be empty.  The caller records the block
 * (pop, or while-while's up): an event's block is a constant of its call site. */
inline void vx_pop(VxStack *s, VxEntry *v, VxHit *h)
{
    s->top = (s->top + VX_STACK_SIZE - 1) % VX_STACK_SIZE;
    *v = s->e[s->top];
    s->count--;
    VX_COUNT(h, pops, 1);
}

/* The end of an iteration shared by the traversals (blocks "next" and "cont"
 * of kernels/cfg.toml; the caller's block "join" follows): leave on a hit
 * (or after VX_MAX_STEPS iterations), or when a finished node leaves nothing
 * to pop and nothing was dropped; otherwise pop, restart (VX_LATCH_RESTART:
 * the caller re-enters at the root), or descend (cur already set). */
#define VX_LATCH_HIT 0
#define VX_LATCH_MISS 1
#define VX_LATCH_GO 2
#define VX_LATCH_RESTART 3
inline int vx_latch(VxStack *s, VxEntry *cur, bool done, int steps, VxHit *h VX_TRACE_PARAM)
{
    VX_EVENT(VX_BLOCK_NEXT);
    /* The step limit is tested here, not at the loop head, so that the loop
     * has one exit block, as cfg.toml declares. */
    if (steps >= VX_MAX_STEPS)
        h->voxel.x = VX_STEP_LIMIT;
    if (h->voxel.x != VX_MISS)
        return VX_LATCH_HIT;
    if (done && s->count == 0 && !s->dropped)
        return VX_LATCH_MISS;
    VX_EVENT(VX_BLOCK_CONT);
    if (!done)
        return VX_LATCH_GO;
    if (s->count > 0) {
        VX_EVENT(VX_BLOCK_POP);
        vx_pop(s, cur, h);
        return VX_LATCH_GO;
    }
    VX_EVENT(VX_BLOCK_RESTART);
    VX_COUNT(h, restarts, 1);
    s->top = 0;
    s->dropped = false;
    return VX_LATCH_RESTART;
}
