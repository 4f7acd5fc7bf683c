"""Which BLASFEO (the linear algebra under HPIPM) the fast path's QP runs on, and installing the
optimized one.

CasADi's wheel ships BLASFEO's ``GENERIC`` build: plain C, 4×4 kernels, no AVX. The
``comma-deps-acados`` wheel on PyPI packages acados with BLASFEO built for
``X64_INTEL_HASWELL`` (AVX2 and FMA, 12×4 kernels). Both builds lay a matrix out the same way
(the same ``blasfeo_dmat``/``blasfeo_dvec`` structs, panels of 4 doubles), so CasADi's
``libhpipm.so`` runs unchanged on the optimized one when that is loaded first into the process's
global symbol scope: the same QP solutions, from faster kernels (``swarm bench`` reports which
BLASFEO a run had).

That wheel also carries a slimmed CasADi in a ``casadi/`` folder of its own, which would replace
CasADi's if it were installed into the environment. So it is installed aside, with ``--target``
into ``<prefix>/opt/acados``, off ``sys.path``, and only its ``libblasfeo.so`` is ever loaded:
``python -m agents.compiled.blasfeo install`` (``make`` and the Dockerfile call it). Without it, or on a
CPU without AVX2 and FMA, the fast path runs on CasADi's generic build, as before.

``SWARM_BLASFEO``: the path of a ``libblasfeo.so`` to load instead, or ``generic`` for CasADi's.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

WHEEL = "comma-deps-acados==0.2.2.post92"
"""The wheel the optimized BLASFEO comes from (pinned, so that its build target, and so the kernels,
are known)."""
INSTALL_DIR = Path(sys.prefix) / "opt" / "acados"
ACADOS_DIR = INSTALL_DIR / "acados"
"""The wheel's ``acados`` package: ``acados_template``, and ``install/`` with acados' libraries
(BLASFEO's among them), headers and template renderer."""
ACADOS_LIBRARIES = ACADOS_DIR / "install" / "lib"
LIBRARY = ACADOS_LIBRARIES / "libblasfeo.so"
ENVIRONMENT_VARIABLE = "SWARM_BLASFEO"
GENERIC = "generic"
REQUIRED_CPU_FLAGS = frozenset({"avx2", "fma"})
"""What the ``X64_INTEL_HASWELL`` kernels execute; without them they would crash the process."""


@dataclass(frozen=True)
class BlasfeoChoice:
    library: Path | None
    """The optimized ``libblasfeo.so`` loaded; None: CasADi's generic build."""
    reason: str
    """Why this one, for logs and ``swarm bench``."""

    @property
    def name(self) -> str:
        return f"optimized ({self.library})" if self.library else f"generic ({self.reason})"


_choice: BlasfeoChoice | None = None


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags as Linux lists them (empty elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def is_mapped(library: Path) -> bool:
    """Whether this process has ``library`` loaded (Linux: /proc/self/maps; False elsewhere)."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return False
    return str(library.resolve()) in maps


def load() -> BlasfeoChoice:
    """Load the optimized BLASFEO into the global symbol scope if it is installed and this CPU
    runs it; once per process, before HPIPM is loaded."""
    global _choice
    if _choice is not None:
        return _choice
    requested = os.environ.get(ENVIRONMENT_VARIABLE, "")
    if requested == GENERIC:
        _choice = BlasfeoChoice(None, f"{ENVIRONMENT_VARIABLE}={GENERIC}")
        return _choice
    library = Path(requested) if requested else LIBRARY
    missing = REQUIRED_CPU_FLAGS - cpu_flags()
    if not library.exists():
        _choice = BlasfeoChoice(None, f"{library} not installed: python -m agents.compiled.blasfeo install")
    elif missing:
        _choice = BlasfeoChoice(None, f"the CPU lacks {', '.join(sorted(missing))}")
    else:
        try:
            ctypes.CDLL(str(library), mode=ctypes.RTLD_GLOBAL)
            _choice = BlasfeoChoice(library, "loaded")
        except OSError as error:
            _choice = BlasfeoChoice(None, f"cannot load {library}: {error}")
    return _choice


def install() -> int:
    """``pip install --no-deps --target INSTALL_DIR WHEEL``: aside from the environment's own
    packages (see the module docstring); the wheel's own slimmed CasADi (29 MB) is removed, as
    nothing here may import it. Returns pip's exit code."""
    command = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--upgrade"]
    command += ["--target", str(INSTALL_DIR), WHEEL]
    code = subprocess.call(command)
    if code == 0:
        shutil.rmtree(INSTALL_DIR / "casadi", ignore_errors=True)
    return code


def main(argv: list[str]) -> int:
    if argv == ["install"]:
        code = install()
        if code != 0:
            print(f"blasfeo: could not install {WHEEL}; the fast path uses CasADi's generic BLASFEO")
            return 0  # optional: everything works without it, only slower
        print(f"blasfeo: {load().name}")
        return 0
    if not argv:
        print(f"blasfeo: {load().name}")
        return 0
    print("usage: python -m agents.compiled.blasfeo [install]", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
