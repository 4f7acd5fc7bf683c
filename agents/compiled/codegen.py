"""Compiled CasADi functions, built once per machine and cached on disk.

A CasADi function evaluated by its virtual machine is several times slower than the same
function generated as C and compiled. This module owns that step: the C source is generated
from the function, compiled with the system's C compiler into a shared library, and loaded back
with ``casadi.external``. The library's name carries a hash of the function's serialized
expression graph and of the compiler command, so that any change to the model or the settings it
was built from gives a new library, never a stale one. Small C helpers of the project's own
(``compiled_source``) go through the same cache.

Several agent processes of one swarm start at the same moment and ask for the same library: a
file lock lets the first one compile it while the others wait for it and load it.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import logging
import os
import platform
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

COMPILER_FLAGS = ("-O2", "-fPIC", "-shared")
VECTOR_FLAGS = ("-mavx2",)
"""Added where the CPU has AVX2 (``compiler_flags``). Without FMA contraction or fast-math the
results are the same to the bit, and the mapped stage derivatives of the rti path run faster,
for the same compile time."""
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


def library_key(function: ca.Function, shared_subexpressions: bool = False) -> str:
    """The hash in the name of ``function``'s library (see ``compiled`` for the flag)."""
    digest = hashlib.sha256()
    digest.update(ca.__version__.encode())
    digest.update(" ".join(compiler_flags()).encode())
    if shared_subexpressions:
        digest.update(b"cse")
    digest.update(function.serialize().encode())
    return digest.hexdigest()[:20]


def compiled(
    function: ca.Function,
    directory: Path | None = None,
    key: str | None = None,
    shared_subexpressions: bool = False,
) -> tuple[ca.Function, bool]:
    """The compiled twin of ``function`` and whether it was built now (False: from the cache).
    ``key``: ``library_key(function, shared_subexpressions)``, where the caller has it already
    (0.1 s for the rti path's stage derivatives).

    ``shared_subexpressions``: an SX function's repeated subexpressions are computed once
    (``casadi.cse``) in the generated code. Each is the same operations on the same operands, so
    the outputs are the same to the bit; for the rti path's stage derivatives, whose exact
    Hessian repeats much of RK4's graph, some 40 % fewer instructions and a faster call, for a
    compile several times longer (about a minute). Done only when
    the library is built, since it takes about a second.

    Raises ``CompilationError`` when no library can be built; callers may then keep ``function``
    itself, which gives the same numbers more slowly."""
    name = function.name()

    def write_source(work: Path) -> Path:
        generated = without_repeated_subexpressions(function) if shared_subexpressions else function
        generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        generator.add(generated)
        generator.generate(str(work) + os.sep)
        return work / f"{name}.c"

    stem = f"{name}_{key or library_key(function, shared_subexpressions)}"
    library, built = _cached_library(stem, write_source, directory)
    return ca.external(name, str(library)), built


def library_path(name: str, key: str, directory: Path | None = None) -> Path:
    """Where ``compiled`` keeps the library of the function ``name`` with ``key``."""
    return (directory or cache_dir()) / f"{name}_{key}{LIBRARY_SUFFIX}"


def compiled_if_possible(function: ca.Function) -> ca.Function:
    """``compiled(function)``, or ``function`` itself (with a warning) where no library can be
    built: the same numbers, from CasADi's virtual machine. For the small functions that
    every control step calls (the plant, the estimator, the safety filter), where compiled code
    is an order of magnitude faster a call."""
    try:
        return compiled(function)[0]
    except CompilationError as error:
        log.warning("%s not compiled (%s); using CasADi's virtual machine", function.name(), error)
        return function


def without_repeated_subexpressions(function: ca.Function) -> ca.Function:
    """``function`` (SX) with each repeated subexpression computed once; same name, inputs and
    outputs."""
    inputs = [ca.SX.sym(function.name_in(i), function.sparsity_in(i)) for i in range(function.n_in())]
    outputs = function.call(inputs)
    return ca.Function(
        function.name(), inputs, [ca.cse(out) for out in outputs], function.name_in(), function.name_out()
    )


def compiled_source(name: str, source: str, directory: Path | None = None) -> Path:
    """The shared library built from the C ``source`` (from the cache when built before), for
    ``ctypes``; its name carries a hash of the source and the compiler flags. Raises
    ``CompilationError`` as ``compiled`` does."""
    digest = hashlib.sha256(f"{' '.join(compiler_flags())}\n{source}".encode()).hexdigest()[:20]

    def write_source(work: Path) -> Path:
        path = work / f"{name}.c"
        path.write_text(source, encoding="utf-8")
        return path

    return _cached_library(f"{name}_{digest}", write_source, directory)[0]


def load_helper(build: Callable[[], Path], logger: logging.Logger, instead: str) -> ctypes.CDLL | None:
    """The project's own compiled C helper that ``build()`` returns the path of (``compiled_source``),
    loaded with ctypes; None where it cannot be built or loaded, said once on ``logger`` with
    ``instead``, what is done without it."""
    try:
        return ctypes.CDLL(str(build()))
    except (CompilationError, OSError) as error:
        logger.info("%s: %s", instead, str(error).splitlines()[0])
        return None


def _cached_library(
    stem: str, write_source: Callable[[Path], Path], directory: Path | None
) -> tuple[Path, bool]:
    """``<cache>/<stem>.so``, built from the source that ``write_source(work folder)`` writes if
    it is not there yet, and whether it was built now. Several processes asking at once: a file
    lock lets the first build it while the others wait for it."""
    directory = directory or cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    library = directory / f"{stem}{LIBRARY_SUFFIX}"
    built = False
    with open(directory / f".{library.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not library.exists():
            _build(write_source, library)
            built = True
    return library, built


_stopping = threading.Event()
STOPPING = "not compiled: the command is stopping"
"""The ``CompilationError`` of a compile refused or stopped by ``stop_compiling``."""
COMPILER_POLL_S = 0.2
"""How often a compile under way looks whether the command has been asked to stop [s]."""


def stop_compiling() -> None:
    """From now on in this process no compile starts, and one under way is stopped, its library
    not cached: for a command asked to stop (Ctrl-C) while a first run compiles, which takes
    minutes. What would have been compiled then runs in CasADi's virtual machine, as where there
    is no compiler."""
    _stopping.set()


def _run_compiler(command: list[str]) -> tuple[int, str]:
    """The compiler's exit code and its stderr; stopped (``CompilationError``) once
    ``stop_compiling`` is called. It runs in a process group of its own, which is killed whole
    when it is stopped or the caller is interrupted: the driver (``cc``) and the compiler proper
    it runs (``cc1``), which would otherwise go on for minutes."""
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        while True:
            try:
                _, stderr = process.communicate(timeout=COMPILER_POLL_S)
                return process.returncode, stderr
            except subprocess.TimeoutExpired:
                if _stopping.is_set():
                    raise CompilationError(STOPPING) from None
    finally:
        if process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
            process.communicate()


def _build(write_source: Callable[[Path], Path], library: Path) -> None:
    cc = compiler()
    if cc is None:
        raise CompilationError("no C compiler found (set CC, or install gcc)")
    if _stopping.is_set():
        raise CompilationError(STOPPING)
    started = time.perf_counter()
    # Said, not only logged: a first run can compile for minutes before anything moves.
    log.warning(
        "compiling %s into the solver cache %s (once for these settings on this machine; "
        "`swarm compile` does it ahead)",
        library.stem.rpartition("_")[0],
        library.parent,
    )
    with tempfile.TemporaryDirectory(dir=library.parent) as work:
        source = write_source(Path(work))
        partial = Path(work) / library.name
        command = [cc, *compiler_flags(), str(source), "-o", str(partial), "-lm"]
        returncode, stderr = _run_compiler(command)
        if returncode < 0:
            stopped_by = signal.Signals(-returncode).name
            raise CompilationError(f"the C compiler was stopped by {stopped_by}; nothing was cached")
        if returncode != 0:
            raise CompilationError(f"{' '.join(command)} failed:\n{stderr[-2000:]}")
        # Renamed into place only when whole, so a process that dies mid-build leaves no library.
        os.replace(partial, library)
    log.info("compiled %s in %.1f s → %s", source.name, time.perf_counter() - started, library)
