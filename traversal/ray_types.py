"""The ray types of the two passes, their samples per pixel and the kernel each one runs.

The graph and weight tables (:mod:`traversal.cfg`), the kernel builds
(:mod:`traversal.program`) and the host's ray regeneration all key by these.
"""

RAY_TYPES = ("primary", "shadow", "soft", "ao")
"""Ray types: camera rays, and the secondary rays of pass 2."""

SECONDARY_CODES = {"shadow": 1, "soft": 2, "ao": 3}
"""Values of ``VX_RAYS`` (``VX_RAYS_SHADOW`` ... in ``vx_common.h``)."""

DEFAULT_SPP = {"primary": 1, "shadow": 1, "soft": 36, "ao": 36}
"""Rays per pixel of each type in the reference study."""

KERNELS = {"primary": "vx_primary", "shadow": "vx_secondary", "soft": "vx_secondary", "ao": "vx_secondary"}
"""The kernel whose launch is measured for each ray type (secondary rays run pass 1 first)."""


def samples_for(rays, spp=None):
    """Rays per pixel of a ray type: 1 for primary and shadow rays, else ``spp`` (default 36)."""
    if DEFAULT_SPP[rays] == 1:
        return 1
    return DEFAULT_SPP[rays] if spp is None else int(spp)
