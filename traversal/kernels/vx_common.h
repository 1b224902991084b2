/* Shared definitions of the voxtrace kernels: rays, boxes, random numbers, sampling, pixel tiles.
 *
 * All arithmetic that makes a ray uses + - * / and sqrt only, with contraction
 * off and (host option) correctly rounded division and square root, so that
 * traversal/rays.py regenerates every ray bit for bit on the host. */
#pragma OPENCL FP_CONTRACT OFF

/* Values of VX_RAYS, the secondary ray type of vx_secondary. */
#define VX_RAYS_SHADOW 1
#define VX_RAYS_SOFT 2
#define VX_RAYS_AO 3

#define VX_MISS (-1)
#define VX_STEP_LIMIT (-2)  /* traversal gave up after VX_MAX_STEPS; a bug, never a result */

#ifndef VX_MAX_STEPS
#define VX_MAX_STEPS 1000000
#endif

/* Work-item to pixel: work-group g covers the 8x8 tile g of the image (tiles in
 * row-major order); inside a tile, local id l maps to the pixel at the Morton
 * decode of l (x from the even bits, y from the odd ones).  So any run of
 * 2^k consecutive work-items aligned to 2^k covers a compact block: 64 an
 * 8x8 tile, 32 an 8x4 half, 16 a 4x4 quarter, 8 a 4x2 block. */
#define VX_TILE 8
#define VX_TILE_ITEMS (VX_TILE * VX_TILE)

inline int2 vx_pixel_of(uint gid, uint width)
{
    uint tiles_x = (width + VX_TILE - 1) / VX_TILE;
    uint tile = gid / VX_TILE_ITEMS, l = gid % VX_TILE_ITEMS;
    uint mx = (l & 1u) | ((l >> 1) & 2u) | ((l >> 2) & 4u);
    uint my = ((l >> 1) & 1u) | ((l >> 2) & 2u) | ((l >> 3) & 4u);
    return (int2)((int)((tile % tiles_x) * VX_TILE + mx), (int)((tile / tiles_x) * VX_TILE + my));
}

typedef struct {
    float3 o;    /* origin, grid units */
    float3 d;    /* direction */
    float3 inv;  /* 1 / d, +-inf where a component is +-0 */
    int3 neg;    /* sign bits of inv: which box plane is near */
    float tmin, tmax;
} VxRay;

/* Per-ray traversal counters; maintained only when VX_COUNTERS is defined. */
typedef struct {
    int interior;  /* interior nodes visited */
    int leaves;    /* leaves visited */
    int voxels;    /* voxels tested */
    int pushes, pops;
    int drops;     /* stack entries lost to overflow */
    int restarts;
} VxCounters;

#ifdef VX_COUNTERS
#define VX_COUNT(h, field, n) ((h)->count.field += (n))
#else
#define VX_COUNT(h, field, n) ((void)0)
#endif

typedef struct {
    int3 voxel;  /* x = VX_MISS on a miss */
    float t;     /* entry distance, in units of |d| */
#ifdef VX_COUNTERS
    VxCounters count;
#endif
} VxHit;

/* Instrumentation at every block of kernels/cfg.toml (ids from traversal/cfg.py).
 *
 * VX_TRACE: each work-item appends (block | buffer << 8, index) pairs to its
 * chunks of the trace pool (traversal/traces.py): it starts in the chunk of
 * its own index in the launch, and when a chunk's VX_TRACE_CHUNK - 1 event
 * slots are full it takes the next free chunk from the pool's counter and
 * links to it from the last slot.  n counts every event, written or not: once
 * the pool has no chunk left a work-item only counts, and the counter past
 * the pool's size tells the host to trace the batch again with a pool of the
 * size the counts ask for.  A memory event's index counts the buffer's own elements (a
 * node of the nodes buffer, a ushort word of the leaves buffer), never bytes:
 * index x element size would wrap past 4 GiB in 32 bits, so the host scales
 * it in 64 (simt/warps.py).  An index event (VX_INDEX_EVENT) reads no buffer
 * and records a number of the block's in the index: the fetch block's queue
 * position.
 *
 * VX_PROBE_NV / VX_PROBE_AMD / VX_PROBE_BALLOT: the lowest active lane of each
 * warp adds one to hist[block * VX_PROBE_STRIDE + active lanes], the active
 * mask read from the hardware: inline PTX (activemask, %laneid) on NVIDIA,
 * the EXEC mask on AMD, cl_khr_subgroup_ballot elsewhere.
 *
 * VX_MARK: each point is an empty inline-assembly statement naming its block
 * ("; vx_block N"), and nothing else.  Compiled for a GPU target, the markers
 * show where each block's code went, so the control flow and instruction
 * counts of the kernel the GPU runs can be read back per block
 * (traversal/compiled.py); it is never built for running.
 *
 * With none of them, the points compile to nothing. */
#define VX_NO_BUFFER 255u
#define VX_PROBE_STRIDE 129u
#if defined(VX_PROBE_NV) || defined(VX_PROBE_AMD) || defined(VX_PROBE_BALLOT)
#define VX_PROBE
#endif
#ifdef VX_PROBE_BALLOT
#pragma OPENCL EXTENSION cl_khr_subgroup_ballot : enable
#endif

#ifdef VX_PROBE
inline void vx_probe(__global uint *hist, uint block)
{
#if defined(VX_PROBE_NV)
    uint mask, lane;
    __asm__ __volatile__("activemask.b32 %0;" : "=r"(mask));
    __asm__ __volatile__("mov.u32 %0, %%laneid;" : "=r"(lane));
    uint active = popcount(mask);
    bool leader = lane == 31 - clz(mask & (~mask + 1u));
#elif defined(VX_PROBE_AMD)
    ulong exec = __builtin_amdgcn_read_exec();
    uint lane = __builtin_amdgcn_mbcnt_hi(~0u, __builtin_amdgcn_mbcnt_lo(~0u, 0u));
    uint active = (uint)popcount(exec);
    bool leader = lane == 63 - clz(exec & (~exec + 1ul));
#else
    uint4 ballot = sub_group_ballot(1);
    uint active = sub_group_ballot_bit_count(ballot);
    bool leader = get_sub_group_local_id() == sub_group_ballot_find_lsb(ballot);
#endif
    if (leader)
        atomic_inc(hist + block * VX_PROBE_STRIDE + active);
}
#endif

#if defined(VX_TRACE) || defined(VX_PROBE)
#define VX_TRACE_FULL 0xFFFFFFFFu
typedef struct {
    __global uint2 *pool;
    __global uint *chunks;  /* chunks handed out so far */
    uint pool_chunks;
    uint at;                /* slot of the next event, VX_TRACE_FULL once the pool has run out */
    uint n;
    __global uint *hist;
} VxTrace;
inline void vx_event(VxTrace *t, uint block, uint buffer, uint index)
{
#ifdef VX_TRACE
    if (t->at != VX_TRACE_FULL && t->at % VX_TRACE_CHUNK == VX_TRACE_CHUNK - 1) {
        uint k = atomic_inc(t->chunks);
        if (k < t->pool_chunks) {
            t->pool[t->at] = (uint2)(k, 0u);
            t->at = k * VX_TRACE_CHUNK;
        } else {
            t->at = VX_TRACE_FULL;
        }
    }
    if (t->at != VX_TRACE_FULL)
        t->pool[t->at++] = (uint2)(block | (buffer << 8), index);
    t->n++;
#endif
#ifdef VX_PROBE
    vx_probe(t->hist, block);
#endif
}
#define VX_TRACE_PARAM , VxTrace *trace
#define VX_TRACE_ARG , trace
#define VX_EVENT(block) vx_event(trace, (block), VX_NO_BUFFER, 0u)
#define VX_MEMORY_EVENT(block, buffer, index) vx_event(trace, (block), (buffer), (uint)(index))
#define VX_INDEX_EVENT(block, index) vx_event(trace, (block), VX_NO_BUFFER, (uint)(index))
#elif defined(VX_MARK)
#define VX_TRACE_PARAM
#define VX_TRACE_ARG
#define VX_EVENT(block) __asm__ __volatile__("; vx_block %0" ::"i"(block))
#define VX_MEMORY_EVENT(block, buffer, index) VX_EVENT(block)
#define VX_INDEX_EVENT(block, index) VX_EVENT(block)
#else
#define VX_TRACE_PARAM
#define VX_TRACE_ARG
#define VX_EVENT(block) ((void)0)
#define VX_MEMORY_EVENT(block, buffer, index) ((void)0)
#define VX_INDEX_EVENT(block, index) ((void)0)
#endif

inline VxRay vx_ray(float3 o, float3 d, float tmin, float tmax)
{
    VxRay r;
    r.o = o;
    r.d = d;
    r.inv = (float3)(1.0f) / d;
    r.neg = signbit(r.inv);
    r.tmin = tmin;
    r.tmax = tmax;
    return r;
}

inline VxHit vx_miss(void)
{
    VxHit h;
    h.voxel = (int3)(VX_MISS, 0, 0);
    h.t = INFINITY;
#ifdef VX_COUNTERS
    h.count = (VxCounters){0, 0, 0, 0, 0, 0, 0};
#endif
    return h;
}

/* Entry and exit distance of the closed box [lo, hi].  The near plane of each
 * axis is picked by the sign of the direction.  A ray lying in a slab's
 * plane gives 0 * inf = NaN there, and fmax / fmin return their other
 * operand for a NaN: that slab then holds the ray for all t, as a closed
 * slab should. */
inline float2 vx_slab(const VxRay *r, float3 lo, float3 hi)
{
    float3 tn = (select(lo, hi, r->neg) - r->o) * r->inv;
    float3 tf = (select(hi, lo, r->neg) - r->o) * r->inv;
    return (float2)(fmax(fmax(tn.x, tn.y), tn.z), fmin(fmin(tf.x, tf.y), tf.z));
}

inline float vx_comp(float3 v, int axis)
{
    return axis == 0 ? v.x : (axis == 1 ? v.y : v.z);
}

/* Counter-based random numbers: lowbias32 (C. Wellons) chained over the seed,
 * the stream (which random number of a sample), the sample and the pixel. */
inline uint vx_hash(uint x)
{
    x ^= x >> 16;
    x *= 0x7feb352du;
    x ^= x >> 15;
    x *= 0x846ca68bu;
    x ^= x >> 16;
    return x;
}

inline float vx_random(uint seed, uint stream, uint sample, uint pixel)
{
    uint h = vx_hash(seed ^ vx_hash(stream ^ vx_hash(sample ^ vx_hash(pixel))));
    return (float)(h >> 8) * (1.0f / 16777216.0f);
}

/* sin and cos on [-pi/4, pi/4] by Taylor polynomials (error < 1e-8): no
 * library transcendental, so host and device agree to the bit. */
inline float2 vx_sincos_quarter(float x)
{
    float x2 = x * x;
    float s = x * (1.0f + x2 * (-1.0f / 6.0f + x2 * (1.0f / 120.0f + x2 * (-1.0f / 5040.0f + x2 * (1.0f / 362880.0f)))));
    float c = 1.0f + x2 * (-0.5f + x2 * (1.0f / 24.0f + x2 * (-1.0f / 720.0f + x2 * (1.0f / 40320.0f))));
    return (float2)(s, c);
}

/* Shirley-Chiu concentric map of [0,1)^2 onto the unit disk. */
inline float2 vx_concentric_disk(float u1, float u2)
{
    float a = 2.0f * u1 - 1.0f, b = 2.0f * u2 - 1.0f;
    if (a == 0.0f && b == 0.0f)
        return (float2)(0.0f, 0.0f);
    if (fabs(a) > fabs(b)) {
        float2 sc = vx_sincos_quarter(0.78539816f * (b / a));
        return (float2)(a * sc.y, a * sc.x);
    }
    float2 sc = vx_sincos_quarter(0.78539816f * (a / b));
    return (float2)(b * sc.x, b * sc.y);
}

/* Cosine-weighted direction about the axis-aligned normal (axis, sign). */
inline float3 vx_cosine_hemisphere(float u1, float u2, int axis, float sign)
{
    float2 p = vx_concentric_disk(u1, u2);
    float h = sign * sqrt(fmax(0.0f, 1.0f - p.x * p.x - p.y * p.y));
    if (axis == 0)
        return (float3)(h, p.x, p.y);
    if (axis == 1)
        return (float3)(p.y, h, p.x);
    return (float3)(p.x, p.y, h);
}

inline float3 vx_normalize(float3 v)
{
    float len = sqrt(v.x * v.x + v.y * v.y + v.z * v.z);
    return (float3)(v.x / len, v.y / len, v.z / len);
}
