"""C code generation of CasADi functions, compiled once and cached on disk.

``compile_function(f)`` generates C for ``f``, compiles it with the system C compiler into a
shared library under a cache directory outside the repository, and loads it back with
``casadi.external``. The library's name carries a hash of the generated source, the compiler
flags and the CasADi version, so an unchanged function is compiled once per machine and
every later process (a study's workers, the next benchmark) loads it in milliseconds.

The cache directory is ``$ROBOTMPC_CACHE_DIR`` or ``$XDG_CACHE_HOME/robotmpc/codegen``
(``~/.cache/robotmpc/codegen``). ``$ROBOTMPC_COMPILE_LEVEL`` (a ``CompileLevel`` name: O0, O2,
O2_NATIVE) sets the flags of every library the process builds, whatever the code asks for:
the test suite sets O0, since on a machine with an empty cache gcc's -O2 time is most of it. Without a C compiler, or when compiling fails, the
function is returned as it is (CasADi's virtual machine evaluates it) and a warning is logged:
slower, never wrong.
"""

from __future__ import annotations

import enum
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from robotmpc.errors import ConfigError

__all__ = [
    "CompileLevel",
    "CompiledFunction",
    "cache_directory",
    "compile_function",
    "compiler_available",
    "optimization_flags",
]

logger = logging.getLogger(__name__)

_FLAGS = ("-fPIC", "-shared")
LARGE_SOURCE_CHARS = 1_000_000
"""Generated C above this size compiles at -O0 unless told otherwise: measured on this kind of
machine for a three-link arm's SQP stage function (2.1 MB of C), -O0 builds in 2.6 s against
38 s at -O2 (30 s at -O1) and runs 3.3 times slower (179 against 55 us per call). The
two-link arm's functions are far below it and always get -O2."""


class CompileLevel(enum.Enum):
    """The C compiler's optimisation flags (``compile_function``'s ``optimize``)."""

    O0 = ("-O0",)
    """No optimisation: large sources build in seconds, run about 3 times slower."""
    O2 = ("-O2",)
    """gcc's -O2 (what ``optimize=True`` means)."""
    O2_NATIVE = ("-O2", "-march=native")
    """-O2 for this machine's processor (vector and fused multiply-add instructions): the
    Panda's SQP data function runs about 15 % faster than at -O2 (0.72 against 0.89 ms);
    rounding differs from -O2 (contracted multiply-adds). The cache key then includes the
    processor, so a library is never loaded on another one."""


def optimization_flag(source: str, optimize: bool | None = None) -> str:
    """-O2 or -O0: ``optimize`` True or False forces one, None picks by the source's size."""
    if optimize is None:
        optimize = len(source) <= LARGE_SOURCE_CHARS
    return "-O2" if optimize else "-O0"


COMPILE_LEVEL_VARIABLE = "ROBOTMPC_COMPILE_LEVEL"
"""The environment variable that sets every library's ``CompileLevel`` by name."""


def forced_level() -> CompileLevel | None:
    """The ``CompileLevel`` that ``$ROBOTMPC_COMPILE_LEVEL`` names, None when it is unset or
    empty (a ``ConfigError`` naming the variable and the levels for any other value)."""
    name = os.environ.get(COMPILE_LEVEL_VARIABLE, "").strip()
    if not name:
        return None
    try:
        return CompileLevel[name.upper()]
    except KeyError:
        levels = ", ".join(level.name for level in CompileLevel)
        raise ConfigError(f"${COMPILE_LEVEL_VARIABLE} must be one of {levels}, got {name!r}") from None


def optimization_flags(source: str, optimize: bool | CompileLevel | None = None) -> tuple[str, ...]:
    """The optimisation flags: ``$ROBOTMPC_COMPILE_LEVEL``'s when set, else a
    ``CompileLevel``'s, or ``optimization_flag``'s for a bool or None."""
    level = forced_level()
    if level is not None:
        return level.value
    if isinstance(optimize, CompileLevel):
        return optimize.value
    return (optimization_flag(source, optimize),)


def _processor() -> str:
    """This machine's processor, for the cache key of -march=native libraries."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            lines = [line for line in info if line.startswith(("model name", "flags"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.processor() or platform.machine()


def cache_directory() -> Path:
    """Where compiled libraries live (created on first use)."""
    env = os.environ.get("ROBOTMPC_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "robotmpc" / "codegen"


def compiler_available() -> bool:
    """True when a C compiler (``$CC``, ``gcc`` or ``cc``) is on the path."""
    return _compiler() is not None


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return name
    return None


@dataclass(frozen=True)
class CompiledFunction:
    """A function and how it was obtained.

    Attributes
    ----------
    function: the compiled function (or the original one when compilation was not possible).
    compiled: True when ``function`` runs compiled C.
    compile_time_s: seconds spent generating and compiling now (0 when loaded from the cache).
    path: the shared library, or None.
    """

    function: ca.Function
    compiled: bool
    compile_time_s: float
    path: Path | None


def compile_function(
    function: ca.Function, *, enabled: bool = True, optimize: bool | CompileLevel | None = None
) -> CompiledFunction:
    """``function`` compiled to C and loaded back (cached on disk by a hash of its source).

    ``enabled=False`` returns the function uncompiled (for comparisons and tests);
    ``optimize`` chooses -O2 (True) or -O0 (False), None by size (``LARGE_SOURCE_CHARS``), or
    a ``CompileLevel``'s flags.
    """
    if not enabled:
        return CompiledFunction(function, False, 0.0, None)
    compiler = _compiler()
    if compiler is None:
        logger.warning("no C compiler found: %s runs in CasADi's virtual machine", function.name())
        return CompiledFunction(function, False, 0.0, None)
    started = time.perf_counter()
    name = function.name()
    generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    generator.add(function)
    source = generator.dump()
    flags = (*optimization_flags(source, optimize), *_FLAGS)
    parts = [source, " ".join(flags), compiler, ca.CasadiMeta.version()]
    if "-march=native" in flags:
        parts.append(_processor())
    key = hashlib.sha256("\n".join(parts).encode("utf-8")).hexdigest()[:20]
    directory = cache_directory()
    library = directory / f"{name}_{key}.so"
    compile_time = 0.0
    if not library.exists():
        try:
            directory.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=directory) as scratch:
                c_file = Path(scratch) / f"{name}.c"
                c_file.write_text(source, encoding="utf-8")
                built = Path(scratch) / library.name
                subprocess.run(
                    [compiler, *flags, str(c_file), "-o", str(built), "-lm"],
                    check=True,
                    capture_output=True,
                    text=True,
                )
                os.replace(built, library)  # atomic: concurrent workers never see half a file
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, "stderr", "") or str(exc)
            logger.warning("compiling %s failed, using CasADi's virtual machine: %s", name, detail[:200])
            return CompiledFunction(function, False, 0.0, None)
        compile_time = time.perf_counter() - started
        logger.info("compiled %s (%s) in %.2f s into %s", name, flags[0], compile_time, library)
    return CompiledFunction(ca.external(name, str(library)), True, compile_time, library)
