/* The two passes of the reference study.
 *
 * vx_primary traces one camera ray per pixel and stores the first voxel hit
 * and the face it entered.  vx_secondary reads those hits and traces
 * VX_SPP rays per pixel of the type VX_RAYS (shadow: 1 ray to the point
 * light; soft: VX_SPP rays to random points of the area light (with VX_SOFT_HEMISPHERE: in a
 * cosine-weighted hemisphere about the direction to the point light, as long); ao: VX_SPP
 * cosine-weighted rays of length ao_length about the face normal).  One
 * work-item is one pixel (see vx_pixel_of), or, with persistent threads
 * (VX_PERSISTENT), one of the work-group's lanes that take its pixels' rays
 * as they come; the host concatenates this file
 * after the layout header, the block ids, vx_common.h, vx_leaf.h, the
 * structure's node step (bvh_, kd_ or octree_traverse.h) and vx_traverse.h,
 * resolving #include lines itself (traversal/program.py).
 *
 * Outputs, per pixel p = y * width + x, and sample s:
 *   primary:   voxel[p] = (x, y, z, face) or (-1, 0, 0, -1); t[p]
 *   secondary: voxel[p * VX_SPP + s] = (x, y, z, traced) with x = -1 on a
 *              miss; traced = 0 where the pixel had no primary hit, or
 *              where a sampled run's build (VX_SAMPLE_SUBSET) does not
 *              trace sample s; t[...]
 * face = 2 * axis + 1 if the entered face looks towards -axis, 2 * axis if
 * towards +axis. */

#ifndef VX_SPP
#define VX_SPP 1
#endif

/* Secondary rays start this far (grid units) off the hit face, several float
 * ulps even at 65535. */
#define VX_OFFSET (1.0f / 32.0f)

#ifdef VX_COUNTERS
#define VX_COUNTER_ARGS , __global int *counters
#define VX_STORE_COUNTERS(slot, h) vx_store_counters(counters, (slot), &(h))
inline void vx_store_counters(__global int *c, size_t slot, const VxHit *h)
{
    __global int *o = c + 7 * slot;
    o[0] = h->count.interior;
    o[1] = h->count.leaves;
    o[2] = h->count.voxels;
    o[3] = h->count.pushes;
    o[4] = h->count.pops;
    o[5] = h->count.drops;
    o[6] = h->count.restarts;
}
#else
#define VX_COUNTER_ARGS
#define VX_STORE_COUNTERS(slot, h) ((void)0)
#endif

#ifdef VX_STORE_RAYS
#define VX_RAY_ARGS , __global float4 *ray_o, __global float4 *ray_d
#define VX_STORE_RAY(slot, r) (ray_o[slot] = (float4)((r).o, (r).tmin), ray_d[slot] = (float4)((r).d, (r).tmax))
#else
#define VX_RAY_ARGS
#define VX_STORE_RAY(slot, r) ((void)0)
#endif

#if defined(VX_TRACE)
#define VX_TRACE_ARGS , __global uint2 *trace_pool, __global uint *trace_chunks, uint trace_pool_chunks, \
                      __global uint *trace_counts, __global const uint2 *trace_groups
/* A traced launch runs the frame's work-groups that trace_groups lists (.x), in its order: a sampled frame's
 * units lie apart, and a launch for each cost more than tracing it.  .y is the first sample the group's pixels
 * trace (see VX_SUBSET_FIRST).  Work-item k of the launch is the frame's item VX_ITEM(), and starts in the pool's
 * chunk k. */
#define VX_ITEM() ((size_t)trace_groups[get_group_id(0)].x * get_local_size(0) + get_local_id(0))
#define VX_TRACE_BEGIN() \
    VxTrace trace_slice = {trace_pool, trace_chunks, trace_pool_chunks, (uint)get_global_id(0) * VX_TRACE_CHUNK, \
                           0u, 0}; \
    VxTrace *trace = &trace_slice
#define VX_TRACE_END() (trace_counts[get_global_id(0)] = trace_slice.n)
#elif defined(VX_PROBE)
#define VX_TRACE_ARGS , __global uint *probe_hist
#define VX_TRACE_BEGIN() \
    VxTrace trace_slice = {0, 0, 0u, 0u, 0u, probe_hist}; \
    VxTrace *trace = &trace_slice
#define VX_TRACE_END() ((void)0)
#else
#define VX_TRACE_ARGS
#define VX_TRACE_BEGIN() ((void)0)
#define VX_TRACE_END() ((void)0)
#endif
#ifndef VX_ITEM
#define VX_ITEM() get_global_id(0)
#endif

/* Trace one ray and record how it ended.  Every lane leaves vx_trace through
 * one point (block done), whichever iteration its ray ended in, and only then
 * branches on hit or miss: two branches, so a probe counts each side's lanes
 * under its own block. */
#define VX_TRACE_RAY(h, r, ON_HIT) \
    VxHit h = vx_trace(nodes, leaves, root, root_lo.xyz, root_hi.xyz, &(r) VX_TRACE_ARG); \
    VX_END_RAY(h, ON_HIT)
/* ON_HIT: what a hit computes for its store (in block hit, so that only the lanes that hit run it). */
#define VX_END_RAY(h, ON_HIT) \
    VX_EVENT(VX_BLOCK_DONE); \
    if ((h).voxel.x >= 0) { \
        VX_EVENT(VX_BLOCK_HIT); \
        ON_HIT; \
    } else { \
        VX_EVENT(VX_BLOCK_MISS); \
    } \
    VX_EVENT(VX_BLOCK_STORE)
#define VX_NOTHING ((void)0)

#ifdef VX_PERSISTENT
/* Persistent threads with dynamic ray fetch (Aila & Laine 2009), over a
 * work-group: its work-items put the items they would trace (a pixel in the
 * image; for vx_secondary one with a primary hit; a given ray) in a queue in
 * local memory, and then run one loop (VX_PERSISTENT_LOOP) in which, every
 * iteration, a lane without a ray takes ray k of the queue (item k % n and
 * sample k / n of the n items: samples first, so the first n rays are the
 * static loop's first samples) and a lane with one runs an iteration of its
 * traversal (vx_iteration); a ray that ends is stored in the same iteration.
 * All lanes meet at the iteration's end (join), so a lane whose ray has
 * ended takes the next one while the others go on, instead of waiting for
 * the warp's slowest ray.  The lanes leave the loop when the queue is empty.
 *
 * Which work-item traces a ray depends on timing; its result does not: each
 * ray's outputs go to its pixel and sample.  The fetch event records k, so
 * the simulator deals the rays to lanes in queue order as a SIMT machine
 * would (simt/warps.py), whichever work-items traced them.
 *
 * queue[0] counts the items, queue[1] the rays taken; a kernel declares it
 * with its items (VX_GROUP_ITEMS of them: one per work-item of the lane
 * map's work-group, the launch's local size, traversal/lane_maps.py) at kernel scope, where OpenCL C 1.2 puts
 * __local variables. */
inline void vx_queue_open(volatile __local uint *queue)
{
    if (get_local_id(0) == 0)
        queue[0] = queue[1] = 0u;
    barrier(CLK_LOCAL_MEM_FENCE);
}

/* The next ray of the queue: its number, the queue's length or more when none is left. */
inline uint vx_fetch(volatile __local uint *queue VX_TRACE_PARAM)
{
    uint k = atomic_inc(&queue[1]);
    VX_INDEX_EVENT(VX_BLOCK_FETCH, k);
    return k;
}

/* The persistent loop over rays 0 .. total-1 of the queue.  MAKE_RAY(k) sets
 * the ray r of queue position k and its output slot (and stores the ray,
 * where the kernel does); HIT_FACE(r, best) is what a hit puts in face
 * (-1 on a miss); STORE_RESULT() stores the ray's hit, best, at slot. */
#define VX_PERSISTENT_LOOP(total, MAKE_RAY, HIT_FACE, STORE_RESULT) \
    do { \
        VxRay r; \
        size_t slot = 0; \
        VxHit best; \
        VxStack stack; \
        VxEntry cur; \
        float tlo, last_exit; \
        VxRoot start; \
        int steps = 0; \
        bool active = false, alive = true; \
        while (alive) { \
            VX_EVENT(VX_BLOCK_HEAD); \
            bool ended = false; \
            if (!active) { \
                uint k = vx_fetch(queue VX_TRACE_ARG); \
                if (k < (total)) { \
                    VX_EVENT(VX_BLOCK_SAMPLE); \
                    MAKE_RAY(k); \
                    active = vx_start(root, root_lo.xyz, root_hi.xyz, &r, &best, &stack, &tlo, &last_exit, \
                                      &start, &cur VX_TRACE_ARG); \
                    ended = !active; \
                    steps = 0; \
                } else { \
                    alive = false; \
                } \
            } \
            /* Lanes that fetched meet the others before the iteration. */ \
            VX_EVENT(VX_BLOCK_STEP); \
            if (active) { \
                int next = vx_iteration(nodes, leaves, &r, &stack, &cur, &start, &tlo, &last_exit, &best, \
                                        ++steps VX_TRACE_ARG); \
                ended = next != VX_LATCH_GO; \
                active = !ended; \
            } \
            if (ended) { \
                int face = -1; \
                VX_END_RAY(best, face = HIT_FACE(r, best)); \
                STORE_RESULT(); \
            } \
            VX_EVENT(VX_BLOCK_JOIN); \
        } \
    } while (0)
#endif

/* One ray's outputs: voxel and w (the entered face, or the traced flag), distance, counters. */
#define VX_STORE_RESULT(slot, h, w) \
    (out_voxel[slot] = (int4)((h).voxel, (w)), out_t[slot] = (h).t, VX_STORE_COUNTERS(slot, h))

#define VX_SCENE_ARGS __global const uint *nodes, __global const ushort *leaves, uint root, \
    float4 root_lo, float4 root_hi, uint width, uint height, float4 eye, float4 cam_u, float4 cam_v, float4 cam_w

inline float3 vx_camera_dir(int2 px, uint width, uint height, float4 cam_u, float4 cam_v, float4 cam_w)
{
    float sx = 2.0f * ((float)px.x + 0.5f) / (float)width - 1.0f;
    float sy = 1.0f - 2.0f * ((float)px.y + 0.5f) / (float)height;
    return vx_normalize(cam_w.xyz + sx * cam_u.xyz + sy * cam_v.xyz);
}

inline VxRay vx_camera_ray(int2 px, uint width, uint height, float4 eye, float4 cam_u, float4 cam_v, float4 cam_w)
{
    return vx_ray(eye.xyz, vx_camera_dir(px, width, height, cam_u, cam_v, cam_w), 0.0f, INFINITY);
}

/* A primary ray's w output on a hit: the face through which the ray entered the voxel it hit (-1, set
 * before, on a miss). */
#define VX_FACE(r, h) vx_entry_face(&(r), (h).voxel, (h).t)
/* Kernels whose w output is not a face. */
#define VX_NO_FACE(r, h) (-1)

/* The face through which the ray entered the voxel it hit. */
inline int vx_entry_face(const VxRay *r, int3 voxel, float t)
{
    float3 lo = convert_float3(voxel);
    float3 tn = (select(lo, lo + 1.0f, r->neg) - r->o) * r->inv;
    tn = select(tn, (float3)(-INFINITY), isnan(tn));
    int axis = tn.y > tn.x ? 1 : 0;
    axis = tn.z > vx_comp(tn, axis) ? 2 : axis;
    /* The ray started inside the voxel: take the face it looks at most directly.  Selects, not branches. */
    float3 ad = fabs(r->d);
    int facing = ad.y > ad.x ? 1 : 0;
    facing = ad.z > vx_comp(ad, facing) ? 2 : facing;
    axis = vx_comp(tn, axis) < r->tmin ? facing : axis;
    return 2 * axis + (vx_comp(r->d, axis) > 0.0f ? 1 : 0);
}

__kernel void vx_primary(VX_SCENE_ARGS, __global int4 *out_voxel, __global float *out_t VX_RAY_ARGS VX_COUNTER_ARGS
                         VX_TRACE_ARGS)
{
    size_t gid = VX_ITEM();
    VX_TRACE_BEGIN();
    VX_EVENT(VX_BLOCK_ENTRY);
    int2 px = vx_pixel_of((uint)gid, width);
#ifdef VX_PERSISTENT
    __local uint queue[2], items[VX_GROUP_ITEMS];
    vx_queue_open(queue);
    if (px.x < (int)width && px.y < (int)height) {
        VX_EVENT(VX_BLOCK_ENQUEUE);
        items[atomic_inc(&queue[0])] = (uint)gid;
    }
    barrier(CLK_LOCAL_MEM_FENCE);
#define VX_MAKE(k) \
    int2 q = vx_pixel_of(items[k], width); \
    slot = (size_t)q.y * width + (size_t)q.x; \
    r = vx_camera_ray(q, width, height, eye, cam_u, cam_v, cam_w); \
    VX_STORE_RAY(slot, r)
#define VX_STORE() VX_STORE_RESULT(slot, best, face)
    VX_PERSISTENT_LOOP(queue[0], VX_MAKE, VX_FACE, VX_STORE);
#undef VX_MAKE
#undef VX_STORE
#else
    if (px.x < (int)width && px.y < (int)height) {
        size_t p = (size_t)px.y * width + (size_t)px.x;
        VX_EVENT(VX_BLOCK_SAMPLE);
        VxRay r = vx_camera_ray(px, width, height, eye, cam_u, cam_v, cam_w);
        VX_STORE_RAY(p, r);
        int face = -1;
        VX_TRACE_RAY(h, r, face = VX_FACE(r, h));
        VX_STORE_RESULT(p, h, face);
    }
#endif
    VX_EVENT(VX_BLOCK_EXIT);
    VX_TRACE_END();
}

/* Given rays, for tests and benchmarks: origin.xyz with tmin in .w, direction.xyz with tmax in .w. */
__kernel void vx_trace_rays(__global const uint *nodes, __global const ushort *leaves, uint root, float4 root_lo,
                            float4 root_hi, __global const float4 *origin, __global const float4 *direction, uint n,
                            __global int4 *out_voxel, __global float *out_t VX_COUNTER_ARGS VX_TRACE_ARGS)
{
    size_t i = VX_ITEM();
    VX_TRACE_BEGIN();
    VX_EVENT(VX_BLOCK_ENTRY);
#ifdef VX_PERSISTENT
    __local uint queue[2], items[VX_GROUP_ITEMS];
    vx_queue_open(queue);
    if (i < n) {
        VX_EVENT(VX_BLOCK_ENQUEUE);
        items[atomic_inc(&queue[0])] = (uint)i;
    }
    barrier(CLK_LOCAL_MEM_FENCE);
#define VX_MAKE(k) \
    slot = items[k]; \
    r = vx_ray(origin[slot].xyz, direction[slot].xyz, origin[slot].w, direction[slot].w)
#define VX_STORE() VX_STORE_RESULT(slot, best, 1)
    VX_PERSISTENT_LOOP(queue[0], VX_MAKE, VX_NO_FACE, VX_STORE);
#undef VX_MAKE
#undef VX_STORE
#else
    if (i < n) {
        float4 o = origin[i], d = direction[i];
        VX_EVENT(VX_BLOCK_SAMPLE);
        VxRay r = vx_ray(o.xyz, d.xyz, o.w, d.w);
        VX_TRACE_RAY(h, r, VX_NOTHING);
        VX_STORE_RESULT(i, h, 1);
    }
#endif
    VX_EVENT(VX_BLOCK_EXIT);
    VX_TRACE_END();
}

#ifdef VX_RAYS
/* With VX_SAMPLE_SUBSET (a sampled run's build), a pixel traces its samples sample_first, sample_first +
 * sample_stride, ... below VX_SPP, each with the direction it has in the whole frame; without, all of them,
 * compiled as they always were.  A traced launch takes each work-group's first sample from trace_groups: its
 * groups are units drawn each with its own. */
#ifdef VX_SAMPLE_SUBSET
#ifdef VX_TRACE
#define VX_SUBSET_ARGS , uint sample_stride
#define VX_SUBSET_FIRST ((int)trace_groups[get_group_id(0)].y)
#else
#define VX_SUBSET_ARGS , uint sample_first, uint sample_stride
#define VX_SUBSET_FIRST ((int)sample_first)
#endif
#define VX_SUBSET_STRIDE ((int)sample_stride)
#define VX_SUBSET_COUNT (((uint)VX_SPP - (uint)VX_SUBSET_FIRST + sample_stride - 1u) / sample_stride)
#else
#define VX_SUBSET_ARGS
#define VX_SUBSET_FIRST 0
#define VX_SUBSET_STRIDE 1
#define VX_SUBSET_COUNT ((uint)VX_SPP)
#endif

/* Sample s of pixel p, a secondary ray from origin, off the hit face (axis, sign). */
inline VxRay vx_secondary_ray(float3 origin, int axis, float sign, int s, size_t p, float4 light, float4 edge_u,
                              float4 edge_v, float ao_length, uint seed)
{
#if VX_RAYS == VX_RAYS_SHADOW
    return vx_ray(origin, light.xyz - origin, 0.0f, 1.0f);
#elif VX_RAYS == VX_RAYS_SOFT && defined(VX_SOFT_HEMISPHERE)
    /* The reference study's soft shadows: a hemisphere about the direction to the point light, as long. */
    float3 to_light = light.xyz - origin;
    float len = sqrt(to_light.x * to_light.x + to_light.y * to_light.y + to_light.z * to_light.z);
    float u1 = vx_random(seed, 0u, (uint)s, (uint)p), u2 = vx_random(seed, 1u, (uint)s, (uint)p);
    float3 n = (float3)(to_light.x / len, to_light.y / len, to_light.z / len);
    return vx_ray(origin, vx_cosine_about(u1, u2, n, len), 0.0f, 1.0f);
#elif VX_RAYS == VX_RAYS_SOFT
    float u1 = vx_random(seed, 0u, (uint)s, (uint)p), u2 = vx_random(seed, 1u, (uint)s, (uint)p);
    return vx_ray(origin, light.xyz + u1 * edge_u.xyz + u2 * edge_v.xyz - origin, 0.0f, 1.0f);
#else
    float u1 = vx_random(seed, 0u, (uint)s, (uint)p), u2 = vx_random(seed, 1u, (uint)s, (uint)p);
    return vx_ray(origin, vx_cosine_hemisphere(u1, u2, axis, sign), 0.0f, ao_length);
#endif
}

__kernel void vx_secondary(VX_SCENE_ARGS, __global const int4 *prim_voxel, __global const float *prim_t,
                           float4 light, float4 edge_u, float4 edge_v, float ao_length, uint seed VX_SUBSET_ARGS,
                           __global int4 *out_voxel, __global float *out_t VX_RAY_ARGS VX_COUNTER_ARGS VX_TRACE_ARGS)
{
    size_t gid = VX_ITEM();
    VX_TRACE_BEGIN();
    VX_EVENT(VX_BLOCK_ENTRY);
    int2 px = vx_pixel_of((uint)gid, width);
    size_t p = (size_t)px.y * width + (size_t)px.x;
    /* The samples of a pixel without a primary hit are misses, (VX_MISS, 0, 0, 0) at INFINITY, as the host
     * fills the outputs before the launch: no work-item stores them, so no code runs under that branch. */
    bool inside = (px.x < (int)width) & (px.y < (int)height);
    /* Read for every work-item, and a miss outside the image by arithmetic, not a select: the compiler makes a
     * select of a load into a branch around it. */
    int4 prim = prim_voxel[inside ? p : 0];
    prim.x |= -(int)!inside;
#ifdef VX_PERSISTENT
    /* The items: the pixel, and its rays' origin with the hit face. */
    __local uint queue[2], items[VX_GROUP_ITEMS];
    __local float4 item_origin[VX_GROUP_ITEMS];
    vx_queue_open(queue);
#endif
    if (prim.x >= 0) {
#ifdef VX_PERSISTENT
        VX_EVENT(VX_BLOCK_ENQUEUE);
#endif
        float3 d0 = vx_camera_dir(px, width, height, cam_u, cam_v, cam_w);
        float3 hit = eye.xyz + prim_t[p] * d0;
        int axis = prim.w >> 1;
        float sign = (prim.w & 1) ? -1.0f : 1.0f;
        float3 normal = (float3)((float)(axis == 0), (float)(axis == 1), (float)(axis == 2));
        float3 origin = hit + sign * VX_OFFSET * normal;
#ifdef VX_PERSISTENT
        uint q = atomic_inc(&queue[0]);
        items[q] = (uint)p;
        item_origin[q] = (float4)(origin, as_float(prim.w));
    }  /* prim.x >= 0: the work-item's own pixel is queued, not traced by it */
    barrier(CLK_LOCAL_MEM_FENCE);
    uint n = queue[0];
#define VX_MAKE(k) \
    uint item = (k) % n; \
    int face = as_int(item_origin[item].w), s = VX_SUBSET_FIRST + (int)((k) / n) * VX_SUBSET_STRIDE; \
    slot = items[item] * VX_SPP + s; \
    r = vx_secondary_ray(item_origin[item].xyz, face >> 1, (face & 1) ? -1.0f : 1.0f, s, items[item], light, \
                         edge_u, edge_v, ao_length, seed); \
    VX_STORE_RAY(slot, r)
#define VX_STORE() VX_STORE_RESULT(slot, best, 1)
    VX_PERSISTENT_LOOP(n * VX_SUBSET_COUNT, VX_MAKE, VX_NO_FACE, VX_STORE);
#undef VX_MAKE
#undef VX_STORE
#else
        for (int s = VX_SUBSET_FIRST; s < VX_SPP; s += VX_SUBSET_STRIDE) {
            VX_EVENT(VX_BLOCK_SAMPLE);
            VxRay r = vx_secondary_ray(origin, axis, sign, s, p, light, edge_u, edge_v, ao_length, seed);
            size_t slot = p * VX_SPP + s;
            VX_STORE_RAY(slot, r);
            VX_TRACE_RAY(h, r, VX_NOTHING);
            VX_STORE_RESULT(slot, h, 1);
        }
    }
#endif
    VX_EVENT(VX_BLOCK_EXIT);
    VX_TRACE_END();
}
#endif
