"""Atomic output: a file or folder appears whole under its final name, or not at all.

Shared by every layer that writes results:

:func:`atomic_path`
    a file, written under a hidden temporary name beside it and renamed.
:func:`atomic_dir`
    a folder, written as a hidden temporary sibling and renamed into place
    (replacing an earlier output of the same command, never a folder of
    other files).
:func:`replace_partitions`
    for folders that gather Hive partitions of many runs (``simulate``,
    ``run``): one run's partitions, written to a scratch folder, replace
    that run's old partitions of every dataset (none of the old ones is
    kept beside the new ones).
:func:`check_output_file`, :func:`check_output_dir`
    checks made before any work starts, naming the user's path.
:func:`folder_lock`
    an exclusive lock on an output folder (``OUT/.lock``, naming the holder's pid).

Errors while writing are reported under the user's path, never under a
temporary name: :class:`~accel.util.errors.InputError` ``PATH: cannot write (REASON)``.
"""

import contextlib
import errno
import os
import shutil
import tempfile
import threading
from pathlib import Path

from accel.util.errors import InputError
from accel.util.faults import fault_point


def display(path):
    """``path`` as text that can be printed, whatever bytes its name holds."""
    return os.fsencode(os.fspath(path)).decode("utf-8", "backslashreplace")


def check_name(path):
    """Refuse an output name that is empty (it would name the current folder) or not valid UTF-8 (Parquet and
    JSON tools can not store it)."""
    if not os.fspath(path):
        raise InputError("the output name is empty; name a file or folder")
    try:
        os.fspath(path).encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(f"{display(path)}: the output name is not valid UTF-8; choose a UTF-8 name") from None


def _reason(err):
    if getattr(err, "errno", None):
        return os.strerror(err.errno)
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


@contextlib.contextmanager
def user_path(path):
    """Report an OSError raised inside (pyarrow's carry no file name) under ``path``."""
    try:
        yield
    except InputError:
        raise
    except OSError as err:
        raise InputError(f"{display(path)}: cannot write ({_reason(err)})") from None


@contextlib.contextmanager
def shown_as(tmp, path):
    """Errors about files inside the temporary folder ``tmp`` name the user's ``path`` instead."""
    try:
        with user_path(path):
            yield
    except InputError as err:
        text = str(err)
        if display(tmp) in text:
            text = f"{display(path)}: {text.split(': ', 1)[1] if ': ' in text else text}"
            raise InputError(text) from None
        raise


def _writable_ancestor(path):
    """Check that ``path`` could be created: its nearest existing ancestor is a writable folder."""
    parent = Path(path).absolute().parent
    while not parent.exists():
        if parent.is_symlink():
            raise InputError(f"{display(parent)}: a broken link in the output path {display(path)}")
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{display(path)}: {display(parent)} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{display(path)}: folder {display(parent)} is not writable")


def check_output_file(path, reads=()):
    """Check an output file's path before the work that fills it: not a folder, not one of the files ``reads``
    that the command reads (the same file by device and inode, so a hard or symbolic link is caught too)."""
    check_name(path)
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{display(path)}: is a folder; name the output file")
    for source in reads:
        if _same_file(path, source):
            raise InputError(f"{display(path)}: is the input {display(source)} (the same file); name another "
                             "output file")
    if path.exists() and not os.access(path.parent, os.W_OK | os.X_OK):
        raise InputError(f"{display(path)}: folder {display(path.parent)} is not writable")
    _writable_ancestor(path)


def _same_file(a, b):
    try:
        return os.path.samefile(a, b)
    except OSError:
        # One of them does not exist (yet): the same file only if both name the same place.
        return Path(a).resolve() == Path(b).resolve()


def check_output_dir(path, owned=None):
    """Check an output folder's path before the work that fills it.

    ``owned``: for a folder replaced whole (:func:`atomic_dir`), the names an
    earlier output of the same command holds; an existing folder holding
    anything else is refused rather than deleted.
    """
    check_name(path)
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{display(path)}: exists and is not a folder")
    if path.is_dir():
        if owned is not None:
            others = sorted(p.name for p in path.iterdir() if p.name not in owned)
            if others:
                raise InputError(f"{display(path)}: the folder holds other files ({', '.join(others[:3])}); "
                                 "name a new or empty folder, or an earlier output of this command")
        if not os.access(path, os.W_OK | os.X_OK):
            raise InputError(f"{display(path)}: folder is not writable")
    _writable_ancestor(path)


_UMASK_LOCK = threading.Lock()


def _umask():
    # os.umask can only be read by setting it, and a thread that creates a file meanwhile gets the 0 set for the
    # read: Linux says it in /proc; elsewhere the reads at least do not interleave (and restore a 0).
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        umask = os.umask(0)
        os.umask(umask)
    return umask


def _sibling_prefix(path, suffix):
    """The prefix of a hidden temporary sibling of ``path`` (``.NAME.``) whose whole name, with ``suffix`` and
    tempfile's 8 random characters, fits the file system's limit: ``NAME`` cut where the user's name is near it."""
    try:
        limit = os.pathconf(path.parent, "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    name = path.name
    while name and len(f".{name}.{'x' * 8}{suffix}".encode("utf-8", "surrogateescape")) > limit:
        name = name[:-1]
    return f".{name}."


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it to ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left as it
    was, so an interrupted or failed write never leaves partial output.
    """
    check_name(path)
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{display(path)}: is a folder; name the output file")
    # The real suffix last, for writers that pick the format from the name.
    prefix, suffix = _sibling_prefix(path, f".tmp{path.suffix}"), f".tmp{path.suffix}"
    with user_path(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        _sweep(path.parent, prefix, suffix)
        fd, tmp = _claimed(lambda: tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=path.parent))
    try:
        with user_path(path):
            # mkstemp makes the file private; give the result the permissions a plain open() would.
            os.chmod(tmp, 0o666 & ~_umask())
            yield Path(tmp)
            fault_point("write")
            os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_dir(path):
    """Yield a temporary folder beside ``path``; on success it replaces ``path``.

    On any exception (a full disk, SIGINT) the temporary folder is removed and
    ``path`` is left as it was: the folder is complete or absent.
    """
    check_name(path)
    path = Path(path)
    old_prefix = _sibling_prefix(path, ".old")
    with user_path(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        # A run killed between its two renames left the earlier output aside, and none in its place: put back.
        _sweep(path.parent, old_prefix, ".old",
               keep=lambda old: (old / "x").is_dir() and not path.exists() and os.replace(old / "x", path))
    with scratch_dir(path.parent, _sibling_prefix(path, ".tmp"), ".tmp", shown=path) as tmp:
        with shown_as(tmp, path):
            os.chmod(tmp, 0o777 & ~_umask())
            yield tmp
            fault_point("write")
            if not path.exists():
                os.replace(tmp, path)
                return
            # The earlier output goes aside (and is put back on an error) until the new one is in place.
            with scratch_dir(path.parent, old_prefix, ".old", shown=path) as old:
                try:
                    os.replace(path, old / "x")
                    fault_point("write")
                    os.replace(tmp, path)
                except BaseException:
                    if not path.exists() and (old / "x").exists():
                        os.replace(old / "x", path)
                    raise


_TEMP_CHARACTERS = frozenset("abcdefghijklmnopqrstuvwxyz0123456789_")
"""The characters of the 8 that :mod:`tempfile` puts in a temporary's name."""


def _claimed(create):
    """``(fd, name)`` of a temporary that ``create()`` makes (``mkstemp``'s pair, or ``mkdtemp``'s name, opened
    here), claimed (``flock``) as this process's until ``fd`` is closed or the process dies.

    A sweep (:func:`_sweep`) of another process may remove the name between its creation and the claim; the
    claim then holds a file the name no longer leads to, and a new temporary is made.  Where the file system
    has no ``flock`` for it (NFS for folders), the temporary is not claimed, and no sweep removes it either.
    """
    import fcntl

    while True:
        made = create()
        if isinstance(made, tuple):
            fd, name = made
        else:
            name = made
            try:
                fd = os.open(name, os.O_RDONLY)
            except FileNotFoundError:
                continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError as err:
            if err.errno in (errno.EBADF, errno.ENOLCK, errno.EINVAL, errno.EOPNOTSUPP):
                return fd, name
            os.close(fd)
            raise
        try:
            if os.stat(name).st_ino == os.fstat(fd).st_ino:
                return fd, name
        except FileNotFoundError:
            pass
        os.close(fd)


def _sweep(folder, prefix, suffix, keep=None):
    """Remove the temporaries ``PREFIX????????SUFFIX`` (tempfile's names) in ``folder`` that no live process
    holds (:func:`_claimed`): the leftovers of a killed run, removed by the next write of the same output.
    ``keep(path)``, where given, first takes out what the leftover holds that must not be lost."""
    import fcntl

    size = len(prefix) + 8 + len(suffix)
    found = []
    with contextlib.suppress(OSError), os.scandir(folder) as entries:
        found = [e.path for e in entries if len(e.name) == size and e.name.startswith(prefix)
                 and e.name.endswith(suffix) and set(e.name[len(prefix):len(prefix) + 8]) <= _TEMP_CHARACTERS]
    for name in found:
        try:
            # Not a FIFO's open that waits for a writer, not a link's target.
            fd = os.open(name, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            # Held by a live process, or not lockable here: not known to be a leftover.
            os.close(fd)
            continue
        try:
            if keep is not None:
                with contextlib.suppress(OSError):
                    keep(Path(name))
            if os.path.isdir(name):
                shutil.rmtree(name, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    os.unlink(name)
        finally:
            os.close(fd)


@contextlib.contextmanager
def scratch_dir(folder, prefix, suffix=".tmp", shown=None):
    """A new temporary folder ``PREFIX????????SUFFIX`` in ``folder``, removed at the end whatever happens.

    One that a killed run left under the same pattern is removed first (it is
    held, :func:`_claimed`, while in use).  Errors name ``shown`` (default:
    ``folder``).
    """
    with user_path(shown or folder):
        Path(folder).mkdir(parents=True, exist_ok=True)
        _sweep(folder, prefix, suffix)
        fd, tmp = _claimed(lambda: tempfile.mkdtemp(prefix=prefix, suffix=suffix, dir=folder))
    try:
        yield Path(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        os.close(fd)


def replace_partitions(scratch, out, partition):
    """Move one run's partitions from ``scratch`` into ``out``, replacing that run's old ones.

    ``scratch`` and ``out`` hold datasets ``NAME/PARTITION/...``; for every
    dataset in either, ``out/NAME/PARTITION`` becomes ``scratch/NAME/PARTITION``
    (or disappears, where this run wrote none of that dataset), so a summary
    never mixes rows of an earlier run with other options.  The old
    partitions are moved aside first and deleted last; on an error they are
    put back.
    """
    scratch, out = Path(scratch), Path(out)
    names = sorted({p.name for root in (scratch, out) if root.is_dir() for p in root.iterdir()
                    if p.is_dir() and not p.name.startswith(".")})
    with scratch_dir(out, ".replaced.", "") as trash, user_path(out):
        moved, placed = [], []
        try:
            for i, name in enumerate(names):
                target = out / name / partition
                if target.exists():
                    os.replace(target, trash / str(i))
                    moved.append((trash / str(i), target))
            fault_point("write")
            for name in names:
                source = scratch / name / partition
                if source.exists():
                    target = out / name / partition
                    target.parent.mkdir(parents=True, exist_ok=True)
                    os.replace(source, target)
                    placed.append((target, source))
        except BaseException:
            for target, source in reversed(placed):
                with contextlib.suppress(OSError):
                    os.replace(target, source)
            for aside, target in moved:
                with contextlib.suppress(OSError):
                    os.replace(aside, target)
            raise


@contextlib.contextmanager
def folder_lock(folder, what="output folder"):
    """Hold an exclusive lock on ``folder`` (``folder/.lock``, fcntl.flock) while inside.

    A second process asking for the same folder gets an :class:`InputError`
    naming the folder and the holder's pid.  The lock goes with the process
    (a killed holder leaves no stale lock); the file stays, holding the last
    holder's pid.  A folder this call made is removed again when the block
    ends in an error with nothing but the lock in it: a refused run leaves
    no folder behind.
    """
    import fcntl

    folder = Path(folder)
    check_name(folder)
    lock = folder / ".lock"
    made = not folder.exists()
    # A holder that gives up a folder it made removes the lock file: whoever locked that file meanwhile holds a
    # lock on nothing, so a lock counts only on the file the path names now (else: try again).
    for _ in range(100):
        with user_path(folder):
            folder.mkdir(parents=True, exist_ok=True)
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise InputError(f"{display(folder)}: {what} is in use by voxtrace process {holder} "
                             f"(lock {display(lock)}); wait for it to finish") from None
        try:
            current = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            current = False
        if current:
            break
        os.close(fd)
    else:
        raise InputError(f"{display(folder)}: {what} keeps being removed while locked; try again")
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    except BaseException:
        # Best effort: a failure here must not hide the error that ended the block.
        with contextlib.suppress(OSError):
            if made and [p.name for p in folder.iterdir()] == [".lock"]:
                # Unlinked while still held: a process waiting on this file sees it go, and tries again.
                lock.unlink()
                folder.rmdir()
        raise
    finally:
        os.close(fd)
