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

inline void vx_push(VxStack *s, VxEntry v, VxHit *h)
{
    s->e[s->top] = v;
    s->top = (s->top + 1) % VX_STACK_SIZE;
    VX_COUNT(h, pushes, 1);
    if (s->count == VX_STACK_SIZE) {
        s->dropped = true;
        VX_COUNT(h, drops, 1);
    } else {
        s->count++;
    }
}

inline bool vx_pop(VxStack *s, VxEntry *v, VxHit *h)
{
    if (s->count == 0)
        return false;
    s->top = (s->top + VX_STACK_SIZE - 1) % VX_STACK_SIZE;
    *v = s->e[s->top];
    s->count--;
    VX_COUNT(h, pops, 1);
    return true;
}
