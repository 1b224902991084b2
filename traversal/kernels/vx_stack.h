/* The short stack with restart shared by the traversals.
 *
 * A ring of VX_STACK_SIZE entries of the including traversal's VxEntry type.
 * Pushing onto a full stack overwrites the oldest entry and marks the stack
 * as having dropped work; when a pop finds the stack empty after a drop, the
 * traversal restarts from the root beyond the last distance it finished (or,
 * with VX_TRAIL, along its restart trail: wide_bvh_traverse.h). */
#ifndef VX_STACK_SIZE
#define VX_STACK_SIZE 8
#endif

typedef struct {
#ifdef VX_TRAIL
    VxEntry e[VX_STACK_SIZE + 1];  /* and a spare slot: vx_push_if's store where it does not push */
#else
    VxEntry e[VX_STACK_SIZE];
#endif
    int top;    /* next free slot */
    int count;  /* live entries, <= VX_STACK_SIZE */
    bool dropped;
#ifdef VX_TRAIL
    ulong trail;  /* per level of the path, VX_TRAIL_BITS bits: the place of the child it goes through */
    uint done;    /* per level: that child is the last */
#endif
} VxStack;

inline void vx_stack_init(VxStack *s)
{
    s->top = 0;
    s->count = 0;
    s->dropped = false;
#ifdef VX_TRAIL
    s->trail = 0ul;
    s->done = 0u;
#endif
}

/* Push v where take holds, by selects; true where that overwrote the oldest entry.  With VX_TRAIL v is
 * stored either way, in the spare slot where it is not pushed: a store made only where take holds would be
 * a branch inside the block. */
inline bool vx_push_if(VxStack *s, VxEntry v, bool take)
{
#ifdef VX_TRAIL
    s->e[take ? s->top : VX_STACK_SIZE] = v;
#else
    s->e[s->top] = take ? v : s->e[s->top];
#endif
    bool full = s->count == VX_STACK_SIZE;
    s->top = take ? (s->top + 1) % VX_STACK_SIZE : s->top;
    s->count += (take & !full) ? 1 : 0;
    s->dropped = s->dropped | (take & full);
    return take & full;
}

inline void vx_push(VxStack *s, VxEntry v, VxHit *h VX_TRACE_PARAM)
{
    VX_EVENT(VX_BLOCK_PUSH);
    VX_COUNT(h, pushes, 1);
    /* The stack's fields by selects: the one branch left is the drop's, whose side is a block. */
    if (vx_push_if(s, v, true)) {
        VX_EVENT(VX_BLOCK_DROP);
        VX_COUNT(h, drops, 1);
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
#ifdef VX_TRAIL
    /* The path now goes through v: its place at its parent's level, the levels below cleared. */
    uint up = v->level - 1u;
    s->trail = (s->trail & ((1ul << (VX_TRAIL_BITS * up)) - 1ul)) | ((ulong)v->place << (VX_TRAIL_BITS * up));
    s->done = (s->done & ((1u << up) - 1u)) | ((uint)v->last << up);
#endif
}
