"""Kernel hits against the DDA ground truth, with the disagreements that floating point allows.

The kernels trace in float32, the oracle (:mod:`accel.oracle.dda`) in float64 on the
same float32 rays.  A ray's results *agree* when both miss or both report the
same voxel.  Otherwise the disagreement is classified:

``tie``
    Both hit, at the same distance within ``tol`` grid units, and the
    kernel's voxel really is touched there: equally near voxels (entered
    through a shared edge or corner, or a start on a shared face), where
    either answer is right.
``sliver``
    The voxel the kernel missed (or the extra voxel it hit) is touched by the
    ray over less than ``tol`` grid units, below what float32 traversal can
    resolve; the kernel's own voxel, if any, is touched by the ray no nearer
    than the oracle's.
``mismatch``
    Anything else: a bug.

``tol`` is ``TOLERANCE_ULPS`` float32 ulps of the largest coordinate the ray
reaches (at least 64), so it scales with the grid resolution as float32 does.
"""

from dataclasses import dataclass

import numpy as np

TOLERANCE_ULPS = 32


@dataclass(frozen=True)
class Agreement:
    """Counts of each class, and a per-ray class array (0 agree, 1 tie, 2 sliver, 3 mismatch)."""

    agree: int
    tie: int
    sliver: int
    mismatch: int
    kind: np.ndarray

    @property
    def total(self):
        return self.agree + self.tie + self.sliver + self.mismatch

    def as_dict(self):
        return {"rays": self.total, "agree": self.agree, "tie": self.tie, "sliver": self.sliver,
                "mismatch": self.mismatch}


def _touch(o, d, voxel, tmin, tmax):
    """float64 entry distance and touched length (grid units) of each ray in its voxel (closed box)."""
    lo = voxel.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (lo - o) * inv
        t1 = (lo + 1.0 - o) * inv
    tn = np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1))
    tf = np.where(np.isnan(t1), np.inf, np.maximum(t0, t1))
    tn = np.where(np.isnan(t0) | np.isnan(t1), -np.inf, tn)
    tf = np.where(np.isnan(t0) | np.isnan(t1), np.inf, tf)
    enter = np.maximum(tn.max(axis=1), tmin)
    leave = np.minimum(tf.min(axis=1), tmax)
    return enter, (leave - enter) * np.linalg.norm(d, axis=1)


def compare_hits(origins, directions, t_min, t_max, kernel_voxel, kernel_t, oracle):
    """Classify each ray's kernel result against the oracle's.

    Parameters
    ----------
    origins, directions : (N, 3) float32
        The rays as traced (grid units).
    t_min, t_max : float or (N,) array
    kernel_voxel : (N, 3) int
        Kernel's voxel, x = -1 on a miss.
    kernel_t : (N,) float
    oracle : accel.oracle.dda.DDAHits
        The DDA's results for the same rays.

    Returns
    -------
    Agreement
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    n = len(o)
    tmin = np.broadcast_to(np.asarray(t_min, dtype=np.float64), (n,))
    tmax = np.broadcast_to(np.asarray(t_max, dtype=np.float64), (n,))
    kv = np.asarray(kernel_voxel)
    k_hit, o_hit = kv[:, 0] >= 0, oracle.index >= 0
    same = (k_hit == o_hit) & (~k_hit | np.all(kv == oracle.voxel, axis=1))
    kind = np.where(same, 0, 3)
    bad = np.nonzero(~same)[0]
    if bad.size:
        far = o[bad] + np.where(np.isfinite(tmax[bad]), tmax[bad], 0.0)[:, None] * d[bad]
        scale = np.maximum(np.abs(np.concatenate([o[bad], far], axis=1)).max(axis=1), 64.0)
        tol = TOLERANCE_ULPS * scale * np.finfo(np.float32).eps
        speed = np.linalg.norm(d[bad], axis=1)
        kb, ob = k_hit[bad], o_hit[bad]
        k_enter, k_len = _touch(o[bad], d[bad], np.where(kb[:, None], kv[bad], 0), tmin[bad], tmax[bad])
        o_enter, o_len = _touch(o[bad], d[bad], np.where(ob[:, None], oracle.voxel[bad], 0), tmin[bad], tmax[bad])
        k_real = kb & (k_len >= -tol)
        tie = kb & ob & k_real & (np.abs(k_enter - oracle.t[bad]) * speed <= tol)
        sliver_missed = ob & (o_len <= tol) & (~kb | (k_real & (k_enter >= o_enter - tol / speed)))
        sliver_extra = kb & ~ob & (k_len <= tol) & (k_len >= -tol)
        kind[bad] = np.where(tie, 1, np.where(sliver_missed | sliver_extra, 2, 3))
    counts = np.bincount(kind, minlength=4)
    return Agreement(int(counts[0]), int(counts[1]), int(counts[2]), int(counts[3]), kind)
