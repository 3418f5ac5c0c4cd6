"""Target profiles: which compiler and which machine flags build a generated controller for a processor.

The one table of targets (:data:`TARGETS`).  Everything that compiles for a target takes its compiler,
binutils and flags from here: ``safegen build --target``, ``safegen bench --target``
(:mod:`safegen.footprint`), and the generated ``Makefile`` (variable ``TARGET``) and
``toolchain-arm-none-eabi.cmake`` (cache variable ``SAFEGEN_TARGET``), whose flags are rendered from
this table by ``safegen build``.

Where the flags come from:

* ``-mcpu``, ``-mfpu``, ``-mfloat-abi``, ``-mthumb``: GCC manual, "ARM Options"
  (https://gcc.gnu.org/onlinedocs/gcc/ARM-Options.html).  ``-mfloat-abi=hard`` passes floating-point
  arguments in FPU registers (the objects do not link with ``soft``/``softfp`` objects); ``-mthumb``
  is the only instruction set of an M-profile core, stated explicitly.
* The FPU of each core: Arm Cortex-M7 Technical Reference Manual (ARM DDI 0489), "Floating Point Unit":
  FPv5, single and double precision in the double-precision configuration, 16 double registers, GCC
  ``fpv5-d16``; Arm Cortex-M4 Technical Reference Manual (ARM DDI 0439), "Floating Point Unit": FPv4-SP,
  *single precision only*, GCC ``fpv4-sp-d16``; Arm Cortex-M33 Technical Reference Manual (ARM 100230),
  "Floating-Point Unit": FPv5 single precision, GCC ``fpv5-sp-d16``.
* Each combination selects a hard-float multilib of the GNU Arm toolchain (its ``readme.txt`` table
  "Architecture and options"; ``arm-none-eabi-gcc -print-multi-lib`` lists them): ``thumb/v7e-m+dp/hard``,
  ``thumb/v7e-m+fp/hard`` and ``thumb/v8-m.main+fp/hard``, so newlib's ``libc.a`` and ``libm.a`` exist
  for each (``tests/test_targets.py`` checks it with ``-print-multi-directory``).

A core whose FPU lacks a precision still compiles code in that precision: GCC turns every operation into
a call of the EABI run-time helpers (``__aeabi_dadd``, ``__aeabi_dmul``, ...; "Run-time ABI for the Arm
Architecture", ARM IHI 0043), tens of cycles each instead of one instruction.  :func:`emulates_in_software`
says when that happens (double on the Cortex-M4F and M33), so that callers warn.

Precision: every function takes ``precision`` ("double" or "single", default "double"; the real type of the
generated controller, :mod:`safegen.precision`); :func:`require_precision` validates it.
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass

from .errors import BuildError, SafegenError

#: real types in rank order: a precision is done in hardware when the FPU's precision ranks at least as high
PRECISION_RANK = {"single": 1, "double": 2}
#: precisions that ``safegen build`` generates
GENERATED_PRECISIONS = ("double", "single")
#: the language and warning flags every build of the controller uses (host and cross)
COMMON_CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2")
#: Debian packages of the Arm cross toolchain (compiler + binutils, and newlib's C library and libm)
ARM_DEBIAN_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi")


class TargetError(SafegenError, ValueError):
    """An unknown target or a precision that cannot be built (a ValueError; the CLI prints it as an error)."""


@dataclass(frozen=True)
class Target:
    """One build profile.

    ``cc`` is the C compiler; ``binutils_prefix`` is prepended to ``ar``, ``nm``, ``size`` (empty for the
    host's own binutils); ``flags`` are the machine flags added to :data:`COMMON_CFLAGS`;
    ``fpu_precision`` is the widest precision the FPU computes in hardware ("double", "single", or None
    for a core without FPU, where all floating point is emulated); ``packages`` are the Debian packages
    that provide the toolchain (empty for the host); ``cmake_processor`` is ``CMAKE_SYSTEM_PROCESSOR``.
    """

    name: str
    description: str
    cc: str
    binutils_prefix: str
    flags: tuple[str, ...]
    fpu_precision: str | None
    packages: tuple[str, ...] = ()
    cmake_processor: str = ""

    @property
    def cross(self) -> bool:
        """True for a target other than this machine (no harness, plant or shared libraries there)."""
        return self.name != HOST

    def tool(self, name: str) -> str:
        """The binutils program ``name`` (``ar``, ``nm``, ``size``) of this target's toolchain."""
        return self.binutils_prefix + name

    def cflags(self, precision: str = "double") -> tuple[str, ...]:
        """Every flag of a controller build in ``precision``: the common flags, then the machine flags."""
        require_precision(precision)
        return COMMON_CFLAGS + self.flags

    def missing_tools(self) -> list[str]:
        """The toolchain programs (compiler, ``ar``, ``nm``, ``size``) not found on PATH."""
        return [t for t in (self.cc, self.tool("ar"), self.tool("nm"), self.tool("size")) if shutil.which(t) is None]

    def require_toolchain(self) -> None:
        """Raise a BuildError naming what to install when a program of the toolchain is missing."""
        missing = self.missing_tools()
        if not missing:
            return
        if self.packages:
            raise BuildError(
                f"target {self.name} needs the cross toolchain; not found: {', '.join(missing)}. Install the "
                f"Debian packages {' '.join(self.packages)} (`sudo apt-get install {' '.join(self.packages)}`, "
                "or `bash .ci/install-os-packages`, which installs every OS package the project uses)")
        raise BuildError(f"target {self.name} needs a C compiler and binutils; not found: {', '.join(missing)}")


HOST = "host"

_ARM = dict(cc="arm-none-eabi-gcc", binutils_prefix="arm-none-eabi-", packages=ARM_DEBIAN_PACKAGES,
            cmake_processor="arm")

#: The target table, in the order in which help texts and generated files list it.
TARGETS: tuple[Target, ...] = (
    # The build machine: its `cc`, no machine flags (x86-64 and AArch64 have double-precision hardware).
    Target(HOST, "this machine: its cc, no machine flags", cc="cc", binutils_prefix="", flags=(),
           fpu_precision="double"),
    Target("cortex-m7", "Arm Cortex-M7 with the double-precision FPv5 FPU (e.g. STM32F7/H7, i.MX RT)",
           flags=("-mcpu=cortex-m7", "-mfpu=fpv5-d16", "-mfloat-abi=hard", "-mthumb"),
           fpu_precision="double", **_ARM),
    Target("cortex-m4f", "Arm Cortex-M4 with the single-precision FPv4-SP FPU (e.g. STM32F4, nRF52)",
           flags=("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-mthumb"),
           fpu_precision="single", **_ARM),
    Target("cortex-m33", "Arm Cortex-M33 with the single-precision FPv5 FPU (e.g. STM32U5/L5, nRF53)",
           flags=("-mcpu=cortex-m33", "-mfpu=fpv5-sp-d16", "-mfloat-abi=hard", "-mthumb"),
           fpu_precision="single", **_ARM),
)

#: the generated CMake toolchain file (one per model folder) and the SAFEGEN_TARGET it defaults to
CMAKE_TOOLCHAIN_FILE = "toolchain-arm-none-eabi.cmake"
CMAKE_DEFAULT = "cortex-m7"

NAMES: tuple[str, ...] = tuple(t.name for t in TARGETS)
CROSS: tuple[Target, ...] = tuple(t for t in TARGETS if t.cross)
#: the targets of the arm-none-eabi toolchain (the generated CMake toolchain file chooses among them)
ARM_EABI: tuple[Target, ...] = tuple(t for t in TARGETS if t.cc == _ARM["cc"])


def get(name: str) -> Target:
    """The profile called ``name``; a TargetError listing the known ones otherwise."""
    for t in TARGETS:
        if t.name == name:
            return t
    raise TargetError(f"unknown target {name!r}: choose one of {', '.join(NAMES)}")


def require_precision(precision: str) -> str:
    """``precision`` if safegen can build it; a TargetError (a ValueError) saying why not otherwise."""
    if precision not in PRECISION_RANK:
        raise TargetError(f"unknown precision {precision!r}: choose one of {', '.join(PRECISION_RANK)}")
    if precision not in GENERATED_PRECISIONS:
        raise TargetError(f"{precision} precision is not generated yet: the generated controllers are double "
                          "precision only (build with precision 'double')")
    return precision


def emulates_in_software(target: Target | str, precision: str = "double") -> bool:
    """True when ``precision`` arithmetic on ``target`` runs in software (double on a single-precision FPU,
    anything on a core without FPU): the build works but every operation is a library call."""
    t = get(target) if isinstance(target, str) else target
    require_precision(precision)
    if t.fpu_precision is None:
        return True
    return PRECISION_RANK[precision] > PRECISION_RANK[t.fpu_precision]


def emulation_warning(target: Target | str, precision: str = "double") -> str | None:
    """The warning to print for a build of ``precision`` on ``target``, or None if its FPU does it."""
    t = get(target) if isinstance(target, str) else target
    if not emulates_in_software(t, precision):
        return None
    fpu = f"a {t.fpu_precision}-precision FPU" if t.fpu_precision else "no FPU"
    return (f"{t.name} has {fpu}: {precision}-precision arithmetic is emulated in software (EABI helpers "
            "__aeabi_dadd, __aeabi_dmul, ...), many times slower than in hardware; the controller is correct, "
            "but budget its step time for software floating point")
