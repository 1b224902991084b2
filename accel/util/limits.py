"""Work limits, checked before a command launches anything: the memory and disk its estimate needs.

A frame's estimate (:func:`traversal.frame.frame_work`): its result buffers
on the host and the device (a floor: the optional buffers come on top), and
the rays ``render`` writes (uncompressed: about a ceiling).  Work past this
machine's physical memory or past the free space of the output's file system
is refused with one line that says what it would need; the command-line flag
:data:`NO_LIMITS_FLAG` starts it anyway (for a machine with swap, or a disk
that will be freed).
"""

import os
import shutil
from pathlib import Path

from accel.util.atomic import display
from accel.util.errors import InputError

NO_LIMITS_FLAG = "--no-limits"
GIB = 2**30


def machine_memory():
    """This machine's physical memory in bytes; None where the system does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def free_disk(path):
    """Bytes free to this user on the file system that ``path`` (or its nearest existing ancestor) lies on."""
    place = Path(path).absolute()
    while not place.exists() and place != place.parent:
        place = place.parent
    try:
        return shutil.disk_usage(place).free
    except OSError:
        return None


def size_text(n):
    """``n`` bytes in the largest binary unit up to GiB that keeps them at 1 or more: ``75.0 KiB``."""
    for unit, scale in (("GiB", GIB), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} B"


def check_work(what, memory=0, disk=0, output=None, smaller="trace a smaller image or fewer samples"):
    """Refuse work whose estimate passes this machine's memory or the output's free disk, in one line.

    Parameters
    ----------
    what : str
        The work as the user named it (``"16384 x 16384 at 1024 samples a pixel"``).
    memory, disk : int
        Bytes the work needs in memory, and writes under ``output``.
    smaller : str
        What would fit instead.
    """
    have = machine_memory()
    if have is not None and memory > have:
        raise InputError(f"{what}: the frame's results take {size_text(memory)}, more than this machine's "
                         f"{size_text(have)} of memory; {smaller}, or give {NO_LIMITS_FLAG} to start it anyway")
    free = free_disk(output) if output is not None and disk else None
    if free is not None and disk > free:
        raise InputError(f"{display(output)}: the frame's outputs take about {size_text(disk)}, more than the "
                         f"{size_text(free)} free there; {smaller}, free some space, or give {NO_LIMITS_FLAG} "
                         "to start it anyway")
