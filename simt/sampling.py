"""Sampled simulation: a seeded part of a frame's rays, and 95 % intervals for its ratios.

Two designs (:data:`DESIGNS`, :class:`Sampling`); each gives a :class:`SamplePlan`: the units of the
frame it draws, the work-item ranges to trace, and the samples their pixels trace.

Work-groups (the default)
    A *unit* is the shortest run of whole work-groups that every simulated
    width divides (``lcm`` of the work-group and the widths: one 64-item
    work-group for W <= 64), so that no warp straddles two units.  Of the
    frame's ``N`` units, ``n = ceil(F_g N)`` (at least :data:`MIN_WINDOWS`)
    are drawn one in each of ``n`` strata of consecutive units (from
    ``floor(j N / n)`` to ``floor((j + 1) N / n)``, each drawn on its own),
    which spreads them over the image.  A systematic sample (one ``u`` for all) spreads them as
    evenly but aliases with the image: on the built-in room at 320 x 180,
    every 20th of its 40 tiles a row drew two columns of the image, 5 points
    off the primary rays' efficiency.  In a frame
    of several samples per pixel, each drawn unit's pixels trace every
    ``m``-th sample from a start drawn for the unit (:func:`sample_stride`:
    ``m`` divides the samples per pixel and ``1/m`` is nearest ``sqrt(F)``,
    unless ``samples_per_pixel`` sets it; ``F_g = F m``), each with the
    direction it has in the whole frame (the kernels' random numbers hash
    the seed, the sample and the pixel).  Only the units drawn are launched,
    in both passes, the traced one in a launch per batch of units (a list
    of their work-groups, each with its first sample).  Under the static loops a warp's steps depend only on
    its own lanes, and each sample is an iteration of the sample loop that
    its lanes run together, so a warp's figures over the samples drawn are a
    sample of its figures over all of them: the lane counts of the blocks a
    lane runs per ray are weighed ``m`` times
    (:meth:`SamplePlan.expansion`), those of the entry and the exit once.
    Persistent threads deal a work-group's rays to its own lanes, so whole
    work-groups are valid units for them too.
Windows
    A *dispatch window* is a run of consecutive work-groups that fills the
    GPU once: the preset's compute units times the work-groups one unit holds
    at the preset's own SIMD width (``resident_warps * width / group_items``),
    :func:`window_items` work-items in all (112,640 for ``gcn-w9100``,
    270,336 for ``h100-sxm``); the frame's last window may be shorter.  The
    window is a unit of the frame, not of a width: one traced run feeds every
    width, so at a narrower width a window holds more warps than fit at once
    and at a wider one fewer.  A sampled width must divide the window
    (:func:`check_sample_widths`), so that every warp lies in one window.
    Every sample of every pixel of a window is traced.  A 1280 x 720 frame is
    only 8.2 windows of ``gcn-w9100``, so this design cannot shorten it.
Choice of windows
    ``n = ceil(F * N)`` of the frame's ``N`` windows (at least
    :data:`MIN_WINDOWS`, at most ``N``), drawn without replacement by a
    generator seeded with the run's seed (:func:`choose_windows`).  Only the
    chosen windows and their warm-up windows are traced
    (:func:`window_ranges`), at most ``2n``, so the cost of tracing falls
    with ``F`` as well as that of simulating, in both passes.  With ``n = N``
    the run is the unsampled one, number for number.
Cache model state
    Under ``work-groups`` the drawn units go one after another through one
    cache model: a unit's warps share the compute units and the caches with
    those of the units drawn before and after it, not with their neighbours
    in the frame, so the hit rates are those of the sample's own stream, not
    estimates of the frame's (``voxtrace bench sampling`` measures the
    difference); the efficiencies do not depend on the cache model.  Under
    ``windows`` the traced windows go one after another, in frame order, through one
    cache model, and each sampled window is preceded by its predecessor in
    the frame, simulated as a *warm-up* window whose warps are not counted
    (nor written to any dataset): a sampled window starts with the caches
    and the resident warps the frame's own predecessor leaves, and its last
    warps share the units with the next traced window's first, as in the
    whole frame.  The alternatives are worse.  A window fills the GPU
    exactly once, so on its own (cold caches, flushed at its end) it would
    spend its whole life draining: occupancy falling from full to nothing,
    fewer co-resident warps sharing each L1, every line a compulsory miss.
    Kept warm but without warm-up, a window starts with the lines of
    another part of the image.  On the built-in room at 64 (KD tree,
    primary rays, W = 64, 150 windows of a 2-unit preset with a 1 KiB L1
    and an 8 KiB L2, 30 draws of 15 windows) the frame's L1 and L2 hit
    rates of 0.751 and 0.938 came out 0.836 and 0.719 cold, 0.767 and 0.889
    warm, 0.758 and 0.925 with the warm-up.  What is left, lines an L2
    keeps from further back than one window, is the smaller the more
    traffic a window makes against the L2's size: with ``gcn-w9100`` (the
    room at 128, 2560 x 1440, W = 64, 33 windows, six draws of five) the
    frame's 0.950 and 0.984 came out 0.944-0.962 (mean 0.951) and
    0.967-0.989 (mean 0.984), inside the sampling error.  This bias is not
    in the intervals (they are sampling error only), and
    the intervals of the cache ratios treat windows as independent though
    their caches are not; efficiencies do not depend on the cache model at
    all.
Which design, by measurement
    ``voxtrace bench sampling`` simulates a frame whole and then sampled
    over several seeds.  On the Conference room at 1024 (640 x 360 x 36,
    F = 0.05, W = 16, 32, 64; ``reports/paper/validation.md``) the
    work-groups design put the soft-shadow and AO efficiencies within
    0.10-0.51 points of the whole frame's, every one of 90 intervals holding
    it, at 0.02-0.05 of the whole frame's time; primary and shadow rays,
    whose only unit is the work-group, came out 0.9-2.7 points off (so
    ``reports/paper`` simulates them whole).  Its cache hit rates were 7-20
    (L1) and 3-14 (L2) points off: the bias of the sample's own stream
    described above.  The *samples* design of the bench (every unit, a
    subset of each pixel's samples: ``--sample F --samples-per-pixel K``
    with ``F = K / spp``) keeps the frame's mix of resident warps: on the
    built-in room its hit rates were within 2.7-4.5 (L1) and 3.5-4.7 (L2)
    points, at 0.37-0.43 of the whole frame's time.  Hence the default:
    work-groups for efficiencies, whole frames or the samples design for
    cache figures.  Windows with warm-up (below) cannot shorten a 1280 x 720
    frame at all.
Estimator
    Every ratio metric (:data:`RATIOS`) of the frame is ``R = Y / X``, sums
    over units.  It is estimated by the ratio of the sampled units' sums,
    ``r = sum(y) / sum(x)``, whose standard error is the linearised one of
    simple random sampling without replacement, ``se^2 = (1 - n/N) s_d^2 /
    (n xbar^2)`` with ``d_i = y_i - r x_i``, ``s_d^2 = sum(d^2) / (n - 1)``
    and ``xbar`` the mean of the sampled ``x`` (Cochran, *Sampling
    Techniques*, 3rd ed., section 6.4).  The 95 % interval is the
    bootstrap-t one over windows: ``[r - q(0.975) se, r - q(0.025) se]``,
    ``q`` the quantiles of ``(r* - r) / se*`` over :data:`RESAMPLES`
    resamples of the sampled windows with replacement, drawn with the run's
    seed (Efron & Tibshirani, *An Introduction to the Bootstrap*, section
    12.5).  Windows' ratios are skewed (a few costly windows where the
    efficiency drops), and the symmetric ``r +- t(0.975, n-1) se`` covered
    the frame's efficiency in 85-90 % of the draws of 5-15 windows where
    the bootstrap-t covered 89-93 % (the KD tree's primary rays, the
    hardest case of ``tests/test_sampling.py``), at the price of wider
    intervals (median width 1.4 times the symmetric one's of 5 windows, 1.2
    times of 15, and a long tail of very wide ones from few windows).  Over
    the three structures, primary and AO rays and W = 8, 32, 64 of that
    room (1000 draws each), the bootstrap-t covered it in 89-96 % of draws
    of 8 windows, 91-97 % of 15 and 93-96 % of 30.  The interval is not
    clipped to the metric's range; the finite-population correction makes
    it of zero width when every window is simulated.  Under ``work-groups``
    the same estimator runs over units; where the samples are drawn too (a
    second stage), each unit's sums are themselves estimates and the
    correction is left out (the ultimate-cluster variance: conservative,
    since it counts the between-unit spread that a sample of every unit does
    not have).  On the built-in room (KD tree, AO, 4 samples per pixel,
    W = 32 and 64, 40 % of the units and one sample in four) the frame's
    efficiencies lay in at least 90 % of the intervals over 200 draws
    (``tests/test_work_group_sampling.py``).
"""

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from accel.util.errors import OptionError

from .cache import WarpHits

LEVEL = 0.95
"""Confidence level of the intervals."""

RESAMPLES = 1999
"""Bootstrap resamples of an interval."""

MIN_WINDOWS = 5
"""Fewest windows a sampled run draws: with fewer, resamples are too few and too alike to bound a ratio
(of two windows, a zero-width interval wherever one of them has none of a ratio's denominator)."""

RATIOS = {
    "efficiency": ("weighted_active", "weighted_issued"),
    "efficiency_unweighted": ("active", "lane_slots"),
    "efficiency_loop": ("loop_active", "loop_issued"),
    "lines_per_request": ("lines", "requests"),
    "l1_hit_rate": ("l1_hits", "lines"),
    "l2_hit_rate": ("l2_hits", "l1_misses"),
}
"""The summary's ratio metrics (:func:`simt.run.simulate_frame`): numerator and denominator, counts of
:class:`UnitCounts`."""

STEP_COUNTS = ("weighted_active", "weighted_issued", "active", "lane_slots", "loop_active", "loop_issued", "requests",
               "lines")
"""The counts of :data:`COUNTS` that do not depend on the caches: sums over the steps (:func:`step_sums`)."""

COUNTS = STEP_COUNTS + ("l1_hits", "l1_misses", "l2_hits")
"""What :class:`UnitCounts` sums per window: :data:`STEP_COUNTS` and the sectors that hit in L1, missed L1
(``lines - l1_hits``) and hit L2."""

_WEIGHTED = {"weighted_active", "weighted_issued", "loop_active", "loop_issued"}
"""The counts of :data:`COUNTS` that are sums of weights (the others are integers)."""

_SALT = 0x5A4D_504C
"""Mixed into the seed so that the windows drawn do not follow the kernel's random numbers."""


def window_items(preset, group_items):
    """Work-items of one dispatch window of ``preset``: its compute units times the work-groups a unit holds.

    Parameters
    ----------
    preset : simt.presets.GpuPreset
    group_items : int
        Work-items per work-group (:attr:`traversal.lane_maps.LaneMap.group_items`).
    """
    groups_per_unit = max(1, preset.resident_warps * preset.width // group_items)
    return preset.compute_units * groups_per_unit * group_items


def check_sample(value):
    """``value`` as a float if it is a fraction in (0, 1]; else an :class:`OptionError` naming ``sample``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < value <= 1.0:
        raise OptionError("{sample} {value!r}: expected a fraction of the frame's rays in (0, 1]",
                          value=value)
    return float(value)


def check_sample_widths(widths, preset, group_items):
    """Refuse a width that does not divide the dispatch window (its warps would straddle two windows)."""
    items = window_items(preset, group_items)
    for w in widths:
        if items % w:
            raise OptionError("{widths}: SIMD width {w} does not divide the {items} work-items of a {name} "
                              "dispatch window, as the widths of a sampled run must (powers of two up to {top} do)",
                              w=w, items=items, name=preset.name, top=items & -items)


def n_windows(n_items, items):
    """Windows of a frame of ``n_items`` work-items, ``items`` each (the last one may be shorter)."""
    return -(-n_items // items)


def choose_windows(total, fraction, seed):
    """The windows a run samples: ``ceil(fraction * total)`` of ``0 .. total-1`` (:data:`MIN_WINDOWS` at least),
    ascending.

    Returns
    -------
    (n,) int64
        Window indices; all of them where ``n`` reaches ``total``.
    """
    n = min(total, max(MIN_WINDOWS, math.ceil(fraction * total)))
    if n == total:
        return np.arange(total, dtype=np.int64)
    rng = np.random.default_rng([int(seed), _SALT])
    return np.sort(rng.choice(total, size=n, replace=False)).astype(np.int64)


def window_ranges(windows, items, n_items):
    """What a run traces: the work-item ranges of ``windows`` (ascending) and of their warm-up windows.

    Returns
    -------
    list of (int, int, bool)
        ``(first, end, counted)`` in frame order; ``counted`` is False for
        a warm-up window (the one before a sampled window, where that one is
        not sampled itself).  Adjacent windows of one kind form one range.
    """
    chosen = set(int(k) for k in windows)
    warm = {k - 1 for k in chosen if k > 0} - chosen
    ranges = []
    for k in sorted(chosen | warm):
        first, end, counted = k * items, min((k + 1) * items, n_items), k in chosen
        if ranges and ranges[-1][1] == first and ranges[-1][2] == counted:
            ranges[-1] = (ranges[-1][0], end, counted)
        else:
            ranges.append((first, end, counted))
    return ranges


DESIGNS = ("work-groups", "windows")
"""Sampling designs (the module docstring): runs of work-groups and per-pixel samples, or dispatch windows."""


@dataclass(frozen=True)
class Sampling:
    """What a sampled run traces of a frame.

    Attributes
    ----------
    fraction : float
        Of the frame's rays, in (0, 1]; 1 (with ``samples_per_pixel`` None):
        the whole frame.
    design : {"work-groups", "windows"}
        :data:`DESIGNS`.
    samples_per_pixel : int or None
        With ``work-groups``, the samples each pixel of a frame of several
        traces (a divisor of the frame's samples per pixel); None: chosen with
        the fraction (:func:`sample_stride`).
    seed : int or None
        Seed of the draws and of the intervals' resamples; None: the frame's
        seed (so that one seed fixes a run).  Another seed draws another sample
        of the same frame.
    """

    fraction: float = 1.0
    design: str = "work-groups"
    samples_per_pixel: int = None
    seed: int = None

    def __post_init__(self):
        object.__setattr__(self, "fraction", check_sample(self.fraction))
        if self.design not in DESIGNS:
            raise OptionError("{sample_design} {value!r}: use {valid}", value=self.design, valid=", ".join(DESIGNS))
        k = self.samples_per_pixel
        if k is not None and (isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1):
            raise OptionError("{samples_per_pixel} {value!r}: expected a positive whole number", value=k)
        if self.seed is not None and not 0 <= self.seed < 2**32:
            raise OptionError("{sample_seed} {value} is outside 0..{top}", value=self.seed, top=2**32 - 1)
        if k is not None and self.design != "work-groups":
            raise OptionError("{samples_per_pixel} goes with {sample_design} work-groups, not {value}",
                              value=self.design)

    @property
    def whole(self):
        """Whether the run traces the whole frame."""
        return self.fraction == 1.0 and self.samples_per_pixel is None

    def check_frame(self, spp, widths, preset, group_items, per_ray_loop=True):
        """Refuse a sampling that does not fit a frame of ``spp`` samples per pixel at ``widths``; without a
        ``per_ray_loop`` (persistent threads, whose lanes run the loop around their rays once each, not per ray)
        a subset of the samples is refused."""
        if self.design == "windows" and not self.whole:
            check_sample_widths(widths, preset, group_items)
        k = self.samples_per_pixel
        if k is None or k == spp:
            return
        if spp == 1:
            raise OptionError("{samples_per_pixel} {value}: the frame traces one ray per pixel", value=k)
        if spp % k:
            raise OptionError("{samples_per_pixel} {value}: does not divide the frame's {spp_value} samples per "
                              "pixel", value=k, spp_value=spp)
        if k / spp < self.fraction:
            raise OptionError("{samples_per_pixel} {value} of {spp_value} samples per pixel trace fewer rays than "
                              "{sample} {fraction} asks for", value=k, spp_value=spp, fraction=self.fraction)
        if not per_ray_loop:
            raise OptionError("{samples_per_pixel}: persistent threads run their loop once a lane, not once a "
                              "ray, so its steps can not be weighed by the samples left out; leave it unset")

    def stride(self, spp, per_ray_loop=True):
        """Every how many of a pixel's ``spp`` samples the run traces (:func:`sample_stride`; 1 under
        ``windows``, for the whole frame, and without a ``per_ray_loop``)."""
        if self.design == "windows" or self.whole or not per_ray_loop:
            return 1
        return sample_stride(spp, self.fraction, self.samples_per_pixel)

    def plan(self, n_items, spp, widths, preset, group_items, seed, per_ray_loop=True):
        """The :class:`SamplePlan` of a frame of ``n_items`` work-items and ``spp`` samples per pixel; without a
        ``per_ray_loop`` (:meth:`check_frame`), every sample of the units drawn."""
        if self.design == "windows":
            items = window_items(preset, group_items)
            total = n_windows(n_items, items)
            chosen = choose_windows(total, self.fraction, seed) if not self.whole else np.arange(total)
            ranges = [(a, b, counted, (0, 1)) for a, b, counted in window_ranges(chosen, items, n_items)]
            return SamplePlan(self.design, items, total, chosen, ranges, 1, spp)
        items = math.lcm(group_items, *widths)
        total = -(-n_items // items)
        stride = self.stride(spp, per_ray_loop)
        n = min(total, max(MIN_WINDOWS, math.ceil(min(1.0, self.fraction * stride) * total)))
        rng = np.random.default_rng([int(seed), _SALT, 2])
        # One unit drawn in each of n strata of consecutive units, independently: spread over the image like a
        # systematic sample, without the systematic sample's alias of a stride that divides the image's rows.
        bounds = np.arange(n + 1, dtype=np.int64) * total // n
        chosen = bounds[:-1] + rng.integers(0, np.diff(bounds)) if n < total else np.arange(total, dtype=np.int64)
        starts = rng.integers(0, stride, n) if stride > 1 else np.zeros(n, np.int64)
        ranges = []
        for unit, start in zip(chosen.tolist(), starts.tolist()):
            first, end = unit * items, min((unit + 1) * items, n_items)
            if ranges and ranges[-1][1] == first and ranges[-1][3][0] == start:
                ranges[-1] = (ranges[-1][0], end, True, (start, stride))
            else:
                ranges.append((first, end, True, (start, stride)))
        return SamplePlan(self.design, items, total, chosen, ranges, stride, spp)


def sample_stride(spp, fraction, samples_per_pixel=None):
    """Every how many of a pixel's ``spp`` samples a work-groups run traces: ``spp / samples_per_pixel``, or
    the divisor ``m`` of ``spp`` whose ``1 / m`` is nearest ``sqrt(fraction)`` (the rest of the fraction taken
    in work-groups), no larger than ``1 / fraction``."""
    if spp == 1:
        return 1
    if samples_per_pixel is not None:
        return spp // samples_per_pixel
    divisors = [m for m in range(1, spp + 1) if spp % m == 0 and m * fraction <= 1.0]
    return min(divisors, key=lambda m: (abs(1.0 / m - math.sqrt(fraction)), m))


@dataclass(frozen=True)
class SamplePlan:
    """What one frame's sampled run traces and counts (:meth:`Sampling.plan`).

    Attributes
    ----------
    design : str
    unit_items : int
        Work-items per unit: a dispatch window, or the shortest run of whole
        work-groups that every width divides.
    total_units : int
        Units of the frame.
    chosen : (n,) int64
        The units drawn, ascending.
    ranges : list of (first, end, counted, (sample_first, sample_stride))
        The work-items to trace in frame order, whether they count (not
        where a warm-up window), and the samples their pixels trace.
    stride : int
        A pixel traces every ``stride``-th of its samples.
    spp : int
    """

    design: str
    unit_items: int
    total_units: int
    chosen: np.ndarray
    ranges: list
    stride: int
    spp: int

    @property
    def sampled(self):
        """Whether the plan leaves anything of the frame out."""
        return len(self.chosen) < self.total_units or self.stride > 1

    def expansion(self, cfg):
        """Per block of ``cfg``, how many of the frame's steps a traced one stands for: the stride for the
        blocks a lane runs per ray (:meth:`traversal.cfg.ControlFlowGraph.per_ray_blocks`), 1 for the rest; None
        where every sample is traced."""
        if self.stride == 1:
            return None
        expand = np.ones(len(cfg.names))
        expand[list(cfg.per_ray_blocks())] = self.stride
        return expand

    @property
    def interval_units(self):
        """The ``total`` of :func:`ratio_interval`: the frame's units, None where the samples are drawn too."""
        return None if self.stride > 1 else self.total_units


_NO_SPREAD = 1e-12
"""A standard error below this share of its ratio is rounding (weighted sums of windows of one ratio), not spread."""


@nb.njit(cache=True, error_model="numpy")
def _standard_error(y, x, pick, ratio):
    """The linearised standard error of ratio ``ratio`` over the windows ``pick`` (indices into ``y`` and
    ``x``, at least two), without the finite-population correction."""
    n = len(pick)
    squares = total_x = 0.0
    for i in pick:
        d = y[i] - ratio * x[i]
        squares += d * d
        total_x += x[i]
    return math.sqrt(squares / ((n - 1) * n)) / (total_x / n)


@nb.njit(cache=True, error_model="numpy")
def _bootstrap_t(y, x, pick, estimate):
    """Per resample (a row of ``pick``), its ratio's distance from ``estimate`` in its own standard errors.

    nan where a resample has none of the denominator (no ratio), or where its ratios differ by rounding only
    (no spread): neither says anything of the ratio's.  A loop over each resample's windows, where numpy
    gathered them into (resamples, n) arrays: a 1280 x 720 frame's intervals took 2.3 s a width.
    """
    out = np.empty(pick.shape[0])
    for b in range(pick.shape[0]):
        total_y = total_x = 0.0
        for i in pick[b]:
            total_y += y[i]
            total_x += x[i]
        ratio = total_y / total_x
        se = _standard_error(y, x, pick[b], ratio)
        out[b] = (ratio - estimate) / se if se > _NO_SPREAD * abs(ratio) else np.nan
    return out


def ratio_interval(estimate, y, x, total, seed, level=LEVEL):
    """The interval of a ratio estimate from the sampled windows' numerators and denominators.

    Parameters
    ----------
    estimate : float
        ``sum(y) / sum(x)`` (passed in so that it is exactly the figure the
        interval is reported beside).
    y, x : (n,) array_like of float
        Numerator and denominator of each sampled window.
    total : int or None
        Units of the frame, ``N >= n``; None where each unit's figures are
        themselves sampled (a second stage), so that no finite-population
        correction applies.
    seed : int
        Seed of the bootstrap resamples (the run's).

    Returns
    -------
    [float, float]
        Lower and upper bound; ``[estimate, estimate]`` where ``n == N`` or
        every sampled window has the same ratio; nan bounds where the
        estimate is nan or fewer than two sampled windows have any of the
        denominator (one window's ratio says nothing of the others').
    """
    y, x = np.asarray(y, dtype=np.float64), np.asarray(x, dtype=np.float64)
    n = len(y)
    if n == total or not math.isfinite(estimate):
        return [estimate, estimate]
    if np.count_nonzero(x) < 2:
        return [math.nan, math.nan]
    fpc = 1.0 if total is None else 1.0 - n / total
    se = math.sqrt(fpc) * _standard_error(y, x, np.arange(n), float(estimate))
    if se <= _NO_SPREAD * abs(estimate):
        return [estimate, estimate]
    pick = np.random.default_rng([int(seed), _SALT, 1]).integers(0, n, (RESAMPLES, n))
    tb = _bootstrap_t(y, x, pick, float(estimate))
    q_lo, q_hi = np.quantile(tb[np.isfinite(tb)], [0.5 - level / 2, 0.5 + level / 2])
    return [estimate - float(q_hi) * se, estimate - float(q_lo) * se]


def half_width(value, interval):
    """The larger distance from ``value`` to either bound of its ``interval``: what a report prints after "±"."""
    return max(interval[1] - value, value - interval[0])


def step_sums(steps, width, weights, in_loop, expand=None, slot=None, n_slots=1, block_counts=None):
    """The sums of :data:`STEP_COUNTS` over steps, per slot: the one source of the frame's totals
    (:func:`simt.run.simulate_frame`) and of each unit's (:class:`UnitCounts`).

    Parameters
    ----------
    steps : simt.warps.WarpSteps
    width : int
    weights : traversal.cfg.StepWeights
        Weight of each block and of the code on each edge.
    in_loop : (B,) bool
        Blocks of the traversal loop (a step's edges count where its block does).
    expand : (B,) float64, optional
        Per block, how many of the frame's steps a traced one stands for
        (:meth:`SamplePlan.expansion`): the lane counts behind the
        efficiencies are weighed by it, the memory counts are not.
    slot : (S,) int64, optional
        The slot (unit) each step counts in, ``0 .. n_slots-1``; default all in 0.
    n_slots : int
    block_counts : ((B,) int64, (B,) int64), optional
        Steps and active lanes per block, added to in place.

    Returns
    -------
    (n_slots, len(STEP_COUNTS)) float64
        Column ``k``: the sum of count ``STEP_COUNTS[k]`` over each slot's steps.
    """
    n_blocks = len(weights.block)
    expand = np.ones(n_blocks) if expand is None else np.asarray(expand, np.float64)
    # No slots: none read (an array of zeros per step cost the kernel a page of zeros every 512 steps).
    slot = np.zeros(0, np.int64) if slot is None else np.asarray(slot, np.int64)
    counts = block_counts or (np.zeros(n_blocks, np.int64), np.zeros(n_blocks, np.int64))
    sums = np.zeros((n_slots, len(STEP_COUNTS)))
    _add_step_sums(steps.block, steps.active, steps.successors, steps.line_start, slot,
                   np.asarray(weights.block, np.float64), np.asarray(weights.edge, np.float64),
                   np.asarray(in_loop, np.bool_), expand, float(width), sums, *counts)
    return sums


@nb.njit(cache=True, nogil=True)
def _add_step_sums(block, active, successors, line_start, slot, weight, edge_weight, in_loop, expand, width, sums,
                   block_steps, block_active):
    # One pass, in STEP_COUNTS's order (a dozen numpy passes of S floats each cost as much as the cache model).
    for s in range(block.shape[0]):
        b, u = block[s], slot[s] if slot.shape[0] else 0
        e, w, a = expand[b], weight[b], np.float64(active[s])
        # The code on the edges the step's lanes take (traversal.cfg.StepWeights).
        wa, wi = w * a, w
        for c in range(successors.shape[1]):
            if successors[s, c] > 0:
                wa += edge_weight[b, c] * successors[s, c]
                wi += edge_weight[b, c]
        n_lines = line_start[s + 1] - line_start[s]
        sums[u, 0] += wa * e
        sums[u, 1] += wi * e * width
        sums[u, 2] += a * e
        sums[u, 3] += e * width
        if in_loop[b]:
            sums[u, 4] += wa * e
            sums[u, 5] += wi * e * width
        sums[u, 6] += n_lines > 0
        sums[u, 7] += n_lines
        block_steps[b] += 1
        block_active[b] += active[s]


class UnitCounts:
    """Per sampled unit (a dispatch window, or a run of work-groups), the sums behind the summary's ratios at
    one width.

    The same sums as the totals :func:`simt.run.simulate_frame` keeps
    (``efficiency`` is ``weighted_active / weighted_issued`` of each; both
    from :func:`step_sums` and the cache model's hits per warp), split by
    the unit of each warp.  Steps are counted as the warps are replayed
    (:meth:`count_steps`), hits as the cache model finishes them
    (:meth:`count_hits`).

    Parameters
    ----------
    units : (n,) int64
        The sampled units, ascending.
    items : int
        Work-items per unit (:attr:`SamplePlan.unit_items`).
    width : int
    weights : traversal.cfg.StepWeights
        Weight of each block and of the code on each edge.
    in_loop : (B,) bool
        Blocks of the traversal loop.
    expand : (B,) float64, optional
        :meth:`SamplePlan.expansion`.

    Attributes
    ----------
    sums : dict of str to (n,) float64
        By :data:`COUNTS`: ``weighted_active`` (weight x active lanes),
        ``weighted_issued`` (weight x W), ``active``, ``lane_slots`` (W per
        step), ``loop_active``, ``loop_issued`` (the same over loop blocks),
        ``requests`` (memory steps), ``lines`` (sectors), ``l1_hits``,
        ``l1_misses``, ``l2_hits``.
    """

    def __init__(self, units, items, width, weights, in_loop, expand=None):
        self.units, self.items, self.width = np.asarray(units, np.int64), int(items), int(width)
        self.weights, self.in_loop, self.expand = weights, in_loop, expand
        self._sums = {k: np.zeros(len(self.units)) for k in STEP_COUNTS + ("l1_hits", "l2_hits")}

    @property
    def sums(self):
        return {**self._sums, "l1_misses": self._sums["lines"] - self._sums["l1_hits"]}

    def sampled(self, warp):
        """Which of the warps ``warp`` (int array) lie in sampled units, and each one's index among them.

        Returns
        -------
        keep : bool array, the shape of ``warp``
        slot : int64 array, the shape of ``warp``
            Index in :attr:`units` (meaningless where not ``keep``).
        """
        unit = warp * self.width // self.items
        slot = np.minimum(np.searchsorted(self.units, unit), len(self.units) - 1)
        return self.units[slot] == unit, slot

    def count_steps(self, steps, block_counts=None):
        """Count the steps of replayed warps; return those of sampled units.

        Parameters
        ----------
        steps : simt.warps.WarpSteps
        block_counts : ((B,) int64, (B,) int64), optional
            Steps and active lanes per block of the sampled units' steps, added to in place.

        Returns
        -------
        steps : simt.warps.WarpSteps
            ``steps`` without the warps of warm-up windows.
        sums : (len(STEP_COUNTS),) float64
            Their sums of :data:`STEP_COUNTS`.
        """
        keep, slot = self.sampled(steps.warp)
        if not keep.all():
            steps, slot = steps.take(keep), slot[keep]
        sums = step_sums(steps, self.width, self.weights, self.in_loop, self.expand, slot, len(self.units),
                         block_counts)
        for k, name in enumerate(STEP_COUNTS):
            self._sums[name] += sums[:, k]
        return steps, sums.sum(axis=0)

    def count_hits(self, hits):
        """Count the hits of the warps the cache model finished (a :class:`simt.cache.WarpHits`); return
        those of sampled units."""
        keep, slot = self.sampled(hits.warp)
        n = len(self.units)
        for k, v in (("l1_hits", hits.l1), ("l2_hits", hits.l2)):
            self._sums[k] += np.bincount(slot[keep], weights=v[keep], minlength=n)
        return WarpHits(hits.warp[keep], hits.l1[keep], hits.l2[keep])

    def columns(self):
        """The ``units`` dataset's columns (:mod:`simt.datasets`): ``unit``, ``first_lane`` and :data:`COUNTS`."""
        sums = self.sums
        return {"unit": self.units, "first_lane": self.units * self.items,
                **{k: sums[k] if k in _WEIGHTED else sums[k].astype(np.int64) for k in COUNTS}}

    def intervals(self, row, total, seed):
        """``{metric}_ci`` of every :data:`RATIOS` metric of a summary ``row`` over a frame of ``total`` units
        (None: a sample whose second stage is drawn too, so no finite-population correction)."""
        sums = self.sums
        return {f"{m}_ci": ratio_interval(row[m], sums[y], sums[x], total, seed) for m, (y, x) in RATIOS.items()}
