"""Compiled CasADi functions, built once per machine and cached on disk.

A CasADi function evaluated by its virtual machine is several times slower than the same
function generated as C and compiled. This module owns that step: the C source is generated
from the function, compiled with the system's C compiler into a shared library, and loaded back
with ``casadi.external``. The library's name carries a hash of the function's serialized
expression graph and of the compiler command, so that any change to the model or the settings it
was built from gives a new library, never a stale one.

Several agent processes of one swarm start at the same moment and ask for the same library: a
file lock lets the first one compile it while the others wait for it and load it.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

COMPILER_FLAGS = ("-O2", "-fPIC", "-shared")
VECTOR_FLAGS = ("-mavx2",)
"""Added where the CPU has AVX2 (``compiler_flags``). Without FMA contraction or fast-math the
results are the same to the bit; the mapped stage derivatives of the rti path took 0.44 instead
of 0.56 ms a call here, for the same compile time."""
CACHE_ENV = "SWARM_CACHE_DIR"
LIBRARY_SUFFIX = ".so"
"""The file name ending of a compiled library in the cache."""


class CompilationError(RuntimeError):
    """The C compiler failed, or there is none."""


def cache_dir() -> Path:
    """``$SWARM_CACHE_DIR``, else ``$XDG_CACHE_HOME/dnmpc-swarm``, else ``~/.cache/dnmpc-swarm``."""
    configured = os.environ.get(CACHE_ENV)
    if configured:
        return Path(configured)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dnmpc-swarm"


def compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def compiler_flags() -> tuple[str, ...]:
    """``COMPILER_FLAGS``, and ``VECTOR_FLAGS`` on an x86-64 CPU that reports AVX2. The flags are
    part of the library's name (``library_key``): a cache moved to a CPU without AVX2 is rebuilt
    there, not loaded."""
    if platform.machine().lower() in ("x86_64", "amd64") and "avx2" in _cpu_flags():
        return COMPILER_FLAGS + VECTOR_FLAGS
    return COMPILER_FLAGS


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return set()


def library_key(function: ca.Function) -> str:
    digest = hashlib.sha256()
    digest.update(ca.__version__.encode())
    digest.update(" ".join(compiler_flags()).encode())
    digest.update(function.serialize().encode())
    return digest.hexdigest()[:20]


def compiled(
    function: ca.Function, directory: Path | None = None, key: str | None = None
) -> tuple[ca.Function, bool]:
    """The compiled twin of ``function`` and whether it was built now (False: from the cache).
    ``key``: ``library_key(function)``, where the caller has it already (0.1 s for the rti
    path's stage derivatives).

    Raises ``CompilationError`` when no library can be built; callers may then keep ``function``
    itself, which gives the same numbers more slowly."""
    directory = directory or cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    name = function.name()
    library = directory / f"{name}_{key or library_key(function)}{LIBRARY_SUFFIX}"
    built = False
    with open(directory / f".{library.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not library.exists():
            _build(function, library)
            built = True
    return ca.external(name, str(library)), built


def _build(function: ca.Function, library: Path) -> None:
    cc = compiler()
    if cc is None:
        raise CompilationError("no C compiler found (set CC, or install gcc)")
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=library.parent) as work:
        source_name = f"{function.name()}.c"
        generator = ca.CodeGenerator(source_name, {"with_header": False})
        generator.add(function)
        generator.generate(work + os.sep)
        partial = Path(work) / library.name
        command = [cc, *compiler_flags(), str(Path(work) / source_name), "-o", str(partial), "-lm"]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            raise CompilationError(f"{' '.join(command)} failed:\n{result.stderr[-2000:]}")
        # Renamed into place only when whole, so a process that dies mid-build leaves no library.
        os.replace(partial, library)
    log.info("compiled %s in %.1f s → %s", function.name(), time.perf_counter() - started, library)
