"""Running the kernels: scene buffers uploaded once, kernel builds cached, profiled passes.

Times come from OpenCL profiling events: each timed pass is warmed up on one
work-group and then run ``repeats`` times; :attr:`TraceResult.seconds` holds
every timed run.  For secondary rays only pass 2 is timed, as in the reference study.
"""

import statistics
from dataclasses import dataclass, field, replace

import numpy as np

from accel.util.faults import fault_point

from .cfg import DEFAULT_LOOP
from .devices import choose_device
from .lane_maps import DEFAULT_LANE_MAP, get_lane_map
from .program import KernelOptions, build_program
from .traces import CHUNK, LaneTraces, chunks_needed

MISS = -1
"""A miss's voxel x (``VX_MISS`` of ``kernels/vx_common.h``)."""

COUNTER_NAMES = ("interior", "leaves", "voxels", "pushes", "pops", "drops", "restarts")
"""Per-ray counters, in the order the kernels store them."""


@dataclass
class TraceResult:
    """What a pass returned.

    Attributes
    ----------
    rays : str
    options : KernelOptions
    width, height : int
    primary_voxel : (H*W, 4) int32
        Per pixel ``y * W + x``: voxel x, y, z (x = -1 on a miss) and entry face.
    primary_t : (H*W,) float32
    voxel : (H*W*spp, 4) int32 or None
        Secondary rays, per pixel and sample: x, y, z (x = -1 on a miss), traced flag.
    t : (H*W*spp,) float32 or None
    ray_origin, ray_direction : (N, 4) float32 or None
        With ``store_rays``: origin and tmin, direction and tmax of every ray of
        the timed pass, indexed like its outputs.
    counters : (N, 7) int32 or None
        With ``counters``: :data:`COUNTER_NAMES` per ray of the timed pass.
    seconds : list of float
        Device time of each timed run of the measured pass.
    samples : (int, int)
        The samples each pixel traced: ``(first, stride)`` (:meth:`Tracer.trace`).
    """

    rays: str
    options: KernelOptions
    width: int
    height: int
    primary_voxel: np.ndarray
    primary_t: np.ndarray
    voxel: np.ndarray = None
    t: np.ndarray = None
    ray_origin: np.ndarray = None
    ray_direction: np.ndarray = None
    counters: np.ndarray = None
    seconds: list = field(default_factory=list)
    samples: tuple = (0, 1)

    @property
    def median_seconds(self):
        return statistics.median(self.seconds)

    @property
    def n_rays(self):
        """Rays traced by the measured pass."""
        if self.voxel is None:
            return self.width * self.height
        return int(np.count_nonzero(self.voxel[:, 3]))


def _float4(v, w=0.0):
    import pyopencl as cl

    return cl.cltypes.make_float4(float(v[0]), float(v[1]), float(v[2]), float(w))


class Tracer:
    """One tree on one device.

    Parameters
    ----------
    tree : accel.builders.trees.Tree
    device : str, optional
        Device name (see :func:`traversal.devices.choose_device`).
    """

    def __init__(self, tree, device=None):
        self.tree = tree
        self._kernels = {}
        self._open(device)
        self._trace_pool = _TracePool(self.context, self.queue)
        # The node bytes as they are (a view: no copy of a tree of gigabytes); a tree whose root is a leaf has
        # no interior nodes, and device buffers can not be empty.
        nodes = np.ascontiguousarray(tree.nodes).view(np.uint8).reshape(-1)
        if nodes.size == 0:
            nodes = np.zeros(4, np.uint8)
        self._nodes = self._upload(nodes)
        self._leaves = self._upload(np.ascontiguousarray(tree.leaves, dtype=np.uint16))
        cell = tree.root_cell.astype(np.float64)
        self._scene = [self._nodes, self._leaves, np.uint32(tree.root), _float4(cell[:3]), _float4(cell[3:])]

    def _open(self, device):
        """Pick the device and make its context and queue."""
        import pyopencl as cl

        self.device, self.device_info = choose_device(device)
        self.context = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.context, properties=cl.command_queue_properties.PROFILING_ENABLE)

    def _kernel(self, options, name):
        """The kernel ``name`` of the build for ``options``, created once per tracer."""
        import pyopencl as cl

        key = (options, name)
        if key not in self._kernels:
            self._kernels[key] = cl.Kernel(build_program(self.context, options), name)
        return self._kernels[key]

    def _buffer(self, shape, dtype, fill=0):
        """A device buffer of ``shape`` and ``dtype`` filled with ``fill`` (a scalar, or one row's values), and
        the host array :meth:`_copy_back` copies it into: slots a kernel does not write read back as ``fill``.

        The host array is left unwritten until then.  Filled on the host and copied, an AO frame's 33 M output
        slots cost a second copy of 660 MB and a second each time a frame was traced.
        """
        import pyopencl as cl

        host = np.empty(shape, dtype=dtype)
        if host.nbytes == 0:
            return host, cl.Buffer(self.context, cl.mem_flags.READ_WRITE, 4)
        buf = cl.Buffer(self.context, cl.mem_flags.READ_WRITE, host.nbytes)
        row = host.shape[-1] if np.ndim(fill) else 1
        cl.enqueue_fill_buffer(self.queue, buf, np.full(row, fill, dtype=dtype), 0, host.nbytes)
        return host, buf

    def _upload(self, host):
        """A read-only device buffer of the host array ``host``, which must outlive it.

        A CPU device reads ``host`` where it is (``USE_HOST_PTR``): a copy would
        double the memory a large tree takes, 2.3 GB for the BVH of the
        Conference room at 8192.  Other devices get a copy in their own memory.
        """
        import pyopencl as cl

        mf = cl.mem_flags
        where = mf.USE_HOST_PTR if self.device.type & cl.device_type.CPU else mf.COPY_HOST_PTR
        return cl.Buffer(self.context, mf.READ_ONLY | where, hostbuf=host)

    def _copy_back(self, host, buf):
        """Queue a copy of device buffer ``buf`` into ``host``; done by :meth:`_finish`."""
        import pyopencl as cl

        cl.enqueue_copy(self.queue, host, buf)

    def _finish(self):
        self.queue.finish()

    def _launch(self, kernel, args, n, group, first=0):
        """Queue ``n`` work-items from ``first`` on in work-groups of ``group``, without waiting for them."""
        kernel(self.queue, (n,), (group,), *args, global_offset=(first,))

    def _run(self, kernel, args, n, repeats, group, first=0):
        """Launch ``n`` work-items from ``first`` on in work-groups of ``group``: once, or ``repeats`` timed runs
        after a warm-up of one work-group."""
        if repeats:
            # What a warm-up is for (the device's compilation of the kernel for this work-group size, its first
            # launch) one work-group does: a warm-up of the whole frame doubled a study's cost for nothing.
            kernel(self.queue, (group,), (group,), *args, global_offset=(first,)).wait()
        times = []
        for _ in range(max(repeats, 1)):
            event = kernel(self.queue, (n,), (group,), *args, global_offset=(first,))
            event.wait()
            times.append((event.profile.end - event.profile.start) * 1e-9)
        return times[:repeats]

    def trace_rays(self, origins, directions, t_min=0.0, t_max=np.inf, stack_size=8, counters=False,
                   loop=DEFAULT_LOOP):
        """Trace given rays (grid units) with the structure's traversal.

        Parameters
        ----------
        origins, directions : (N, 3) array_like of float32
        t_min, t_max : float or (N,) array_like
        stack_size : int
        counters : bool
        loop : str
            Loop variant (:data:`traversal.cfg.LOOPS`).

        Returns
        -------
        voxel : (N, 3) int32
            First voxel hit, x = -1 on a miss.
        t : (N,) float32
        counters : (N, 7) int32 or None
        """
        n = len(origins)
        if n == 0:
            return np.zeros((0, 3), np.int32), np.zeros(0, np.float32), np.zeros((0, 7), np.int32) if counters else None
        o = np.zeros((n, 4), dtype=np.float32)
        d = np.zeros((n, 4), dtype=np.float32)
        o[:, :3], d[:, :3] = origins, directions
        o[:, 3], d[:, 3] = t_min, t_max
        kernel = self._kernel(KernelOptions(self.tree.structure, stack_size=stack_size, counters=counters, loop=loop),
                              "vx_trace_rays")
        d_o, d_d = self._upload(o), self._upload(d)
        v, d_v = self._buffer((n, 4), np.int32)
        t, d_t = self._buffer(n, np.float32)
        args = self._scene + [d_o, d_d, np.uint32(n), d_v, d_t]
        cnt = None
        if counters:
            cnt, d_cnt = self._buffer((n, 7), np.int32)
            args.append(d_cnt)
        # Given rays have no pixels: any work-group size does; the default map's.
        group = get_lane_map().group_items
        self._run(kernel, args, -(-max(n, 1) // group) * group, 0, group)
        self._copy_back(v, d_v)
        self._copy_back(t, d_t)
        if counters:
            self._copy_back(cnt, d_cnt)
        self._finish()
        return v[:, :3], t, cnt

    def probe_support(self, lane_map=DEFAULT_LANE_MAP):
        """Which active-mask probe this tracer's device has (:func:`traversal.probes.probe_support`).

        For a ``cl_khr_subgroup_ballot`` device the width is the sub-group
        size of the ballot build of ``vx_primary`` at the work-group size of
        ``lane_map``.
        """
        from .probes import probe_support

        def ballot_kernel():
            return self._kernel(KernelOptions(self.tree.structure, probe="ballot", lane_map=lane_map), "vx_primary")

        return probe_support(self.device, ballot_kernel, get_lane_map(lane_map).group_items)

    def probe(self, view, frame, kind):
        """Run the measured pass of ``frame`` (:class:`traversal.frame.FrameOptions`) built with the hardware
        active-mask probe ``kind``.

        Returns
        -------
        (B, STRIDE) uint32
            Per block of the loop variant's graph (:func:`traversal.cfg.kernel_cfg`): warp executions with k
            active lanes.
        """
        from .cfg import kernel_cfg
        from .probes import STRIDE

        hist, d_hist = self._buffer((len(kernel_cfg(frame.loop).names), STRIDE), np.uint32)
        run = _Frame(self, view, frame, probe=kind)
        run.run(run.args + [d_hist], 0)
        self._copy_back(hist, d_hist)
        self._finish()
        return hist

    def traced_pass(self, view, frame, sample_subset=False):
        """The measured pass of ``frame`` (:class:`traversal.frame.FrameOptions`) built with ``VX_TRACE``, ready
        to run over work-item ranges (:meth:`TracedPass.run`); with ``sample_subset``, built to trace a subset of
        each pixel's samples.
        """
        return TracedPass(self, view, frame, sample_subset)

    def trace(self, view, frame, repeats=1, counters=False, store_rays=False, samples=(0, 1)):
        """Trace one frame over the image.

        Parameters
        ----------
        view : traversal.camera.View
        frame : traversal.frame.FrameOptions
            The ray type and kernel settings.  Pass 1 of secondary rays runs the
            default loop variant (every variant gives the same hits); the
            outputs, indexed by pixel, do not depend on the lane map.
        repeats : int
            Timed runs after the warm-up.
        counters, store_rays : bool
            Build with per-ray counters / ray stores (see :class:`TraceResult`).
        samples : (int, int)
            ``(first, stride)``: each pixel traces its samples ``first, first +
            stride, ...`` only, each with the direction it has in the whole frame
            (a sample-subset build); the others' slots stay untraced.  (0, 1): all.

        Returns
        -------
        TraceResult
        """
        first, stride = samples
        subset = (first, stride) != (0, 1)
        if subset and (frame.spp == 1 or not 0 <= first < stride or frame.spp % stride):
            raise ValueError(f"samples {samples}: a subset of a pixel's samples needs a frame of several samples a "
                             f"pixel and a stride that divides its {frame.spp}")
        run = _Frame(self, view, frame, counters=counters, store_rays=store_rays, sample_subset=subset)
        if subset:
            run.args[run.samples_arg:run.samples_arg + 2] = np.uint32(first), np.uint32(stride)
        options = run.options
        slots = len(run.t) if run.t is not None else view.width * view.height
        extra, hosts = [], []
        if store_rays:
            ro, d_ro = self._buffer((slots, 4), np.float32)
            rd, d_rd = self._buffer((slots, 4), np.float32)
            extra += [d_ro, d_rd]
            hosts += [(ro, d_ro), (rd, d_rd)]
        if counters:
            cnt, d_cnt = self._buffer((slots, 7), np.int32)
            extra.append(d_cnt)
            hosts.append((cnt, d_cnt))
        result = TraceResult(frame.rays, options, view.width, view.height, run.pv, run.pt, samples=(first, stride))
        result.seconds = run.run(run.args + extra, repeats)
        run.fetch()
        result.voxel, result.t = run.v, run.t
        for host, buf in hosts:
            self._copy_back(host, buf)
        self._finish()
        if store_rays:
            result.ray_origin, result.ray_direction = hosts[0][0], hosts[1][0]
        if counters:
            result.counters = hosts[-1][0]
        fault_point("traced")
        return result


class TracedPass:
    """A traced kernel over one frame, run batch by batch (see :meth:`Tracer.traced_pass`).

    Attributes
    ----------
    n_items : int
        Work-items of the frame (whole work-groups of its lane map).
    lane_map : traversal.lane_maps.LaneMap
    """

    def __init__(self, tracer, view, frame, sample_subset=False):
        self.tracer = tracer
        self._chunks_per_lane = 4.0
        self._frame = _Frame(tracer, view, frame, whole_first_pass=False, trace=True, sample_subset=sample_subset)
        self.options = self._frame.options
        self.lane_map = self.options.lanes
        self.n_items = self._frame.n_items
        self._kernel, self._args = self._frame.kernel, self._frame.args

    def results(self):
        """The measured pass's outputs so far: (voxel, t) as :meth:`Tracer.trace` returns them."""
        self._frame.fetch()
        return self._frame.v, self._frame.t

    def run(self, first, count, pool_chunks=None, max_chunks=None, samples=(0, 1)):
        """Trace work-items ``first .. first+count`` (multiples of the lane map's work-group size), or fewer:
        :meth:`run_groups` of the work-groups they make up."""
        group = self.lane_map.group_items
        if first % group or count % group:
            raise ValueError(f"batches must cover whole work-groups of {group} work-items")
        return self.run_groups(np.arange(first // group, (first + count) // group), pool_chunks, max_chunks, samples)

    def run_groups(self, groups, pool_chunks=None, max_chunks=None, samples=(0, 1)):
        """Trace the work-groups ``groups`` (ascending work-group indices of the frame), or the first of them,
        in one launch.

        For secondary rays pass 1 runs first over the same work-items (a
        launch per run of consecutive groups: pass 1's build is the timed
        kernel's, which runs ranges), and ``samples = (first, stride)`` picks the samples each pixel traces: ``first, first +
        stride, ...`` below the frame's samples per pixel, each with the
        direction it has in the whole frame ((0, 1): all).  ``first`` is
        one for all groups or an array of one per group.

        The pool has ``pool_chunks`` chunks (default: as many as the chunks
        per lane of the batches so far ask for); a batch that runs out of
        chunks is never truncated silently: it is traced again with a pool of
        the size its counts ask for, or, where that would pass
        ``max_chunks``, only its first work-groups whose traces fit (one
        work-group at least), so that memory stays bounded whatever the
        traces' lengths.

        Returns
        -------
        traversal.traces.LaneTraces
            The events of the work-items traced, the groups' items one group
            after another (``len`` of it: the groups' items or fewer), read
            where the kernel wrote them (mapped, not copied, on a device
            sharing the host's memory); the pool is reused by the next call:
            copy what must outlive it.
        """
        import pyopencl as cl

        t = self.tracer
        group = self.lane_map.group_items
        groups = np.asarray(groups, dtype=np.int64)
        count = len(groups) * group
        pool = t._trace_pool
        pool.unmap()
        if self._frame.v is not None:
            # One launch of pass 1 per run of consecutive groups, queued before the traced launch without a wait.
            cuts = np.flatnonzero(np.diff(groups) != 1) + 1
            for run in np.split(groups, cuts):
                self._frame.first_pass(int(run[0]) * group, len(run) * group)
        first_samples, stride = samples
        k = self._frame.samples_arg
        if k is not None:
            self._args[k] = np.uint32(stride)
        elif stride != 1 or np.any(first_samples):
            raise ValueError("a subset of the samples needs a sample_subset build (TracedPass of such a frame)")
        listed = np.empty((len(groups), 2), dtype=np.uint32)
        listed[:, 0], listed[:, 1] = groups, first_samples
        d_groups = t._upload(listed)
        want = pool_chunks or count + int(count * self._chunks_per_lane * 1.25) + group
        want = max(want, count) if max_chunks is None else max(min(want, max_chunks), count)
        while True:
            pool.reserve(want)
            lengths, d_len = t._buffer(count, np.uint32)
            handed, d_handed = t._buffer(1, np.uint32)
            cl.enqueue_copy(t.queue, d_handed, np.array([count], dtype=np.uint32))
            # The kernel may use ``want`` chunks of the buffer (it may hold more, from an earlier batch).
            args = self._args + [pool.buffer, d_handed, np.uint32(want), d_len, d_groups]
            self._kernel(t.queue, (count,), (group,), *args).wait()
            cl.enqueue_copy(t.queue, lengths, d_len)
            cl.enqueue_copy(t.queue, handed, d_handed)
            t.queue.finish()
            lengths = lengths.astype(np.int64)
            need = chunks_needed(lengths)
            if int(handed[0]) <= want:
                break
            if max_chunks is not None and need > max_chunks:
                # The work-groups whose chunks fit, counted as the kernel hands them out (one per lane first).
                per_group = (np.maximum(-(-lengths // (CHUNK - 1)), 1)).reshape(-1, group).sum(axis=1)
                fit = int(np.searchsorted(np.cumsum(per_group), max_chunks, side="right"))
                count = max(1, fit) * group
                need = chunks_needed(lengths[:count])
            want = need
        self._chunks_per_lane = max(need / count - 1.0, 0.0)
        fault_point("traced")
        return LaneTraces(pool.map(need), np.arange(count, dtype=np.int64) * CHUNK, lengths, CHUNK)


class _TracePool:
    """A tracer's trace pool, kept across batches and passes: fresh pages would cost a page fault each.

    It holds the tracer's context and queue, not the tracer: a cycle would keep a dropped tracer's tree (gigabytes
    at 8192) until Python's cycle collector happened to run, which counts objects, not bytes.
    """

    def __init__(self, context, queue):
        self.context, self.queue = context, queue
        self.buffer, self.chunks, self._mapped = None, 0, None

    def reserve(self, chunks):
        """Hold at least ``chunks`` chunks (the slot index of the kernels is 32-bit)."""
        import pyopencl as cl

        if chunks * CHUNK >= 1 << 32:
            raise ValueError(f"a batch of {chunks} trace chunks is past the kernels' 32-bit slot index")
        if self.chunks < chunks:
            self.buffer = self.chunks = None
            self.buffer = cl.Buffer(self.context, cl.mem_flags.READ_WRITE | cl.mem_flags.ALLOC_HOST_PTR,
                                    chunks * CHUNK * 8)
            self.chunks = chunks

    def map(self, chunks):
        """(chunks * CHUNK, 2) uint32: the first ``chunks`` chunks, readable on the host until :meth:`unmap`."""
        import pyopencl as cl

        self._mapped, _ = cl.enqueue_map_buffer(self.queue, self.buffer, cl.map_flags.READ, 0,
                                                (chunks * CHUNK, 2), np.uint32, is_blocking=True)
        return self._mapped

    def unmap(self):
        """Give the pool back to the device (before a kernel writes it again)."""
        if self._mapped is not None:
            self._mapped.base.release(self.queue)
            self.queue.finish()
            self._mapped = None


class _Frame:
    """One frame's kernel arguments: pass 1 run for secondary rays, the measured pass ready to launch.

    ``options`` is the measured pass's build: ``frame``'s with the switches ``build``.

    ``kernel`` and ``args`` are the measured pass (``vx_primary`` for primary
    rays, else ``vx_secondary``) before any optional outputs; ``pv``/``pt``
    and, for secondary rays, ``v``/``t`` are the host arrays :meth:`fetch`
    fills.
    """

    def __init__(self, tracer, view, frame, whole_first_pass=True, **build):
        w, h = view.width, view.height
        self.tracer = tracer
        self.options = options = frame.kernel(tracer.tree.structure, **build)
        self.group = options.lanes.group_items
        self.n_items = options.lanes.work_items(w, h)
        cam = [np.uint32(w), np.uint32(h), _float4(view.eye), _float4(view.cam_u), _float4(view.cam_v),
               _float4(view.cam_w)]
        self.pv, self._d_pv = tracer._buffer((w * h, 4), np.int32)
        self.pt, self._d_pt = tracer._buffer(w * h, np.float32)
        primary = tracer._scene + cam + [self._d_pv, self._d_pt]
        self.v = self.t = self.samples_arg = None
        if options.rays == "primary":
            self.kernel, self.args = tracer._kernel(options, "vx_primary"), primary
            return
        # Pass 1 without the build switches or the loop variant of the measured pass: they belong to pass 2.
        plain = replace(frame, loop=None).kernel(options.structure)
        self._first_pass = tracer._kernel(plain, "vx_primary"), primary
        if whole_first_pass:
            self.first_pass(0, self.n_items)
        slots = w * h * options.spp
        # A secondary ray not traced is a miss: the kernel leaves the samples of pixels without a primary hit.
        self.v, self._d_v = tracer._buffer((slots, 4), np.int32, (MISS, 0, 0, 0))
        self.t, self._d_t = tracer._buffer(slots, np.float32, np.inf)
        light = view.area_corner if options.rays == "soft" and options.soft_light == "area" else view.light
        self.kernel = tracer._kernel(options, "vx_secondary")
        self.args = primary + [_float4(light), _float4(view.area_u), _float4(view.area_v), np.float32(view.ao_length),
                               np.uint32(frame.seed)]
        # The samples a subset build traces (all: from 0 in steps of 1): the first and the stride, set by
        # Tracer.trace; a traced build's stride, set per batch by TracedPass.run_groups with each group's first.
        self.samples_arg = len(self.args) if options.sample_subset else None
        if options.sample_subset:
            self.args += [np.uint32(1)] if options.trace else [np.uint32(0), np.uint32(1)]
        self.args += [self._d_v, self._d_t]

    def first_pass(self, first, count):
        """Queue pass 1 (untraced) over work-items ``first .. first+count``: the primary hits the secondary rays
        of those work-items' pixels start from (the queue is in order: a later launch or copy sees them)."""
        kernel, args = self._first_pass
        self.tracer._launch(kernel, args, count, self.group, first)

    def run(self, args, repeats):
        """Launch the measured pass over the whole frame with ``args``; its timed runs' seconds."""
        return self.tracer._run(self.kernel, args, self.n_items, repeats, self.group)

    def fetch(self):
        """Copy the frame's outputs to the host arrays."""
        t = self.tracer
        t._copy_back(self.pv, self._d_pv)
        t._copy_back(self.pt, self._d_pt)
        if self.t is not None:
            t._copy_back(self.v, self._d_v)
            t._copy_back(self.t, self._d_t)
        t._finish()
