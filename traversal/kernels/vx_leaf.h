/* The leaf test shared by all structures: the nearest of a leaf's voxels.
 *
 * A leaf is a count followed by count (x, y, z) ushort positions
 * (accel/builders/layouts.py), relative to origin (the structure's
 * vx_leaf_origin: 0 but for the octree's cells).  A voxel is the closed box [p, p + 1]; it is hit when
 * the ray spends a positive distance in it, max(t_entry, tmin) < min(t_exit,
 * tmax), at t = max(t_entry, tmin).  A ray that only touches a voxel at one
 * point (an edge or corner passed exactly, a start on its surface pointing
 * away) does not hit it: such touches depend on the order of traversal, and
 * the traversals only count intervals of positive length, so the result is
 * the same for every stack size.  Among equally near voxels of one leaf the
 * first wins. */
inline void vx_leaf_test(__global const ushort *leaves, uint ref, int3 origin, const VxRay *r, VxHit *best VX_TRACE_PARAM)
{
    uint w = ref & ~VX_LEAF_FLAG;
    VX_MEMORY_EVENT(VX_BLOCK_LEAF, VX_BUFFER_LEAVES, w);
    uint n = leaves[w];
    VX_COUNT(best, leaves, 1);
    VX_COUNT(best, voxels, n);
    for (uint i = 0; i < n; ++i) {
        uint q = w + 1 + 3 * i;
        VX_MEMORY_EVENT(VX_BLOCK_VOXEL, VX_BUFFER_LEAVES, q);
        int3 p = origin + (int3)(leaves[q], leaves[q + 1], leaves[q + 2]);
        float3 lo = convert_float3(p);
        float2 t = vx_slab(r, lo, lo + 1.0f);
        float tn = fmax(t.x, r->tmin);
        if (tn < fmin(t.y, r->tmax) && tn < best->t) {
            best->voxel = p;
            best->t = tn;
        }
    }
}
