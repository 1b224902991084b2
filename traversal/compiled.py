"""The kernels as a GPU compiles them: clang and libclc, for the targets of the study and of the presets.

No GPU is needed: clang's AMDGPU and NVPTX back-ends turn the same OpenCL C
source that PoCL runs into GCN assembly or PTX, and into LLVM IR.  Built with
``VX_MARK`` (:class:`~traversal.program.KernelOptions` ``mark=True``), every
instrumentation point of ``kernels/cfg.toml`` leaves a ``; vx_block N``
comment in that output, so the code of each block can be found there.

The build is the one the device would make: the same source text
(:func:`~traversal.program.kernel_source`), the same options
(:meth:`~traversal.program.KernelOptions.flags`), ``-O2``, and libclc's
built-ins for the target linked in.
"""

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .program import kernel_source

LIBCLC_DIR = Path("/usr/lib/clc")

MARKER = re.compile(r";\s*vx_block\s+(\d+)")
"""A ``VX_MARK`` marker as it appears in assembly and in LLVM IR; group 1 is the block id."""


@dataclass(frozen=True)
class Target:
    """A GPU target of clang.

    Attributes
    ----------
    name : str
        The name used on the command line and in weight tables.
    triple, cpu : str
        clang's ``-target`` and ``-mcpu`` (``-march`` for NVPTX).
    libclc : str
        libclc's bitcode for the target (in :data:`LIBCLC_DIR`).
    isa : {"gcn", "ptx"}
        What the assembly is.
    wave : int
        Lanes of the target's warp or wavefront.
    doc : str
    """

    name: str
    triple: str
    cpu: str
    libclc: str
    isa: str
    wave: int
    doc: str


TARGETS = {
    # The mesa triple (amdgcn--) because libclc's GCN bitcode is built for it;
    # the code generated for the chip is the same as under amdhsa.
    "gfx701": Target("gfx701", "amdgcn--", "gfx701", "hawaii-amdgcn--.bc", "gcn", 64,
                     "GCN 2 (Hawaii): the AMD FirePro W9100 of the reference study, wave64"),
    "gfx90a": Target("gfx90a", "amdgcn--", "gfx90a", "gfx90a-amdgcn--.bc", "gcn", 64,
                     "CDNA 2 (MI200), wave64"),
    "sm_90": Target("sm_90", "nvptx64-nvidia-cuda", "sm_90", "nvptx64--nvidiacl.bc", "ptx", 32,
                    "NVIDIA Hopper (H100) PTX: virtual ISA, an approximation of the SASS ptxas makes"),
}


class CompilerMissing(RuntimeError):
    """clang or libclc is not installed."""


def clang():
    """Path of clang (``clang-19``, else ``clang``), or :class:`CompilerMissing`."""
    for name in ("clang-19", "clang"):
        path = shutil.which(name)
        if path:
            return path
    raise CompilerMissing("clang-19 is not installed (Debian: apt-get install clang-19 libclc-19)")


def get_target(name):
    from accel.errors import InputError

    if name not in TARGETS:
        raise InputError(f"unknown target {name!r}; choose one of {', '.join(TARGETS)}")
    return TARGETS[name]


def compile_kernel(options, target, emit="asm"):
    """Compile the kernel source of ``options`` for a GPU target.

    Parameters
    ----------
    options : traversal.program.KernelOptions
    target : str or Target
    emit : {"asm", "llvm"}
        Target assembly (GCN or PTX) or optimised LLVM IR (text).

    Returns
    -------
    str
        The compiler's output.
    """
    return compile_source(kernel_source(options.structure), options.flags(), target, emit, what=options)


def compile_source(source, flags, target, emit="asm", what="the source"):
    """Compile OpenCL C source text for a GPU target, as :func:`compile_kernel` does its kernels.

    Parameters
    ----------
    source : str
    flags : sequence of str
        Build options (``-cl-std=...``, ``-D...``).
    target : str or Target
    emit : {"asm", "llvm"}
    what : object
        What is compiled, for the error message.

    Returns
    -------
    str
    """
    t = get_target(target) if isinstance(target, str) else target
    lib = LIBCLC_DIR / t.libclc
    if not lib.exists():
        raise CompilerMissing(f"{lib}: libclc's bitcode for {t.name} is missing (Debian: apt-get install libclc-19)")
    with tempfile.TemporaryDirectory(prefix="vx-clang-") as tmp:
        src = Path(tmp, "kernel.cl")
        src.write_text(source)
        out = Path(tmp, "kernel.out")
        cpu = f"-march={t.cpu}" if t.isa == "ptx" else f"-mcpu={t.cpu}"
        cmd = [clang(), "-x", "cl", "-target", t.triple, cpu, "-nogpulib", "-O2", "-S",
               "-Xclang", "-mlink-builtin-bitcode", "-Xclang", str(lib), "-Wno-linker-warnings",
               *flags, str(src), "-o", str(out)]
        if emit == "llvm":
            cmd.insert(-3, "-emit-llvm")
        elif emit != "asm":
            raise ValueError(f"emit must be 'asm' or 'llvm', not {emit!r}")
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode:
            raise RuntimeError(f"clang failed for {what} on {t.name}:\n{run.stderr}")
        return out.read_text()
