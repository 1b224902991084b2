/* The stack entry of the BVH and the KD tree: a node and its distance interval. */
typedef struct {
    uint ref;
    float t0, t1;
} VxEntry;

#include "vx_stack.h"

inline VxEntry vx_root_entry(uint root, float t0, float t1, float3 root_lo, float3 root_hi)
{
    VxEntry e = {root, t0, t1};
    return e;
}

/* Their leaves hold grid positions. */
inline int3 vx_leaf_origin(const VxEntry *e)
{
    return (int3)(0, 0, 0);
}
