"""OpenCL device choice.

By default voxtrace runs on PoCL's CPU device (what ``pip install
pyopencl[pocl]`` brings).  ``--device NAME`` or the environment variable
``VOXTRACE_DEVICE`` picks another: the first device whose ``"platform:
device"`` label contains NAME (case-insensitive).
"""

import os
from dataclasses import dataclass

from accel.util.errors import InputError

DEVICE_ENV = "VOXTRACE_DEVICE"

INSTALL_HINT = (
    "install an OpenCL runtime: 'pip install \"pyopencl[pocl]\"' brings PoCL for the CPU "
    "(Debian's pocl-opencl-icd is a faster alternative; GPU drivers bring their own)"
)


@dataclass(frozen=True)
class DeviceInfo:
    """One OpenCL device: its label, kind and size."""

    platform: str
    name: str
    kind: str
    compute_units: int
    version: str

    @property
    def label(self):
        return f"{self.platform}: {self.name}"


def _cl():
    try:
        import pyopencl as cl
    except ImportError as err:
        raise InputError(f"pyopencl is not importable ({err}); {INSTALL_HINT}") from None
    return cl


def _all_devices():
    cl = _cl()
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        platforms = []
    found = []
    for platform in platforms:
        try:
            devices = platform.get_devices()
        except cl.Error:
            continue
        found.extend((platform, d) for d in devices)
    if not found:
        raise InputError(f"no OpenCL platform with a device was found; {INSTALL_HINT}")
    return found


def _info(platform, device):
    cl = _cl()
    return DeviceInfo(platform.name.strip(), device.name.strip(), cl.device_type.to_string(device.type),
                      int(device.max_compute_units), device.version.strip())


def list_devices():
    """All OpenCL devices, as :class:`DeviceInfo`."""
    return [_info(p, d) for p, d in _all_devices()]


def choose_device(name=None):
    """The OpenCL device to use.

    Parameters
    ----------
    name : str, optional
        Substring of a ``"platform: device"`` label; default
        ``$VOXTRACE_DEVICE``, then PoCL's CPU device, then the first device.

    Returns
    -------
    device : pyopencl.Device
    info : DeviceInfo
    """
    name = name or os.environ.get(DEVICE_ENV)
    found = _all_devices()
    labels = [_info(p, d) for p, d in found]
    if name:
        for (p, d), info in zip(found, labels):
            if name.lower() in info.label.lower():
                return d, info
        raise InputError(f"no OpenCL device matches {name!r}; available: "
                         + "; ".join(i.label for i in labels))
    for (p, d), info in zip(found, labels):
        if "portable computing language" in info.platform.lower() and info.kind == "CPU":
            return d, info
    return found[0][1], labels[0]
