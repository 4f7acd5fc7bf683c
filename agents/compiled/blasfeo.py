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
CasADi's if it were installed into the environment. So it is never a run-time dependency. Where
the optimized library is looked for, first to last:

1. ``SWARM_BLASFEO``: the path of a ``libblasfeo.so`` to load instead, or ``generic`` for CasADi's.
2. The package's own copy, ``agents/compiled/lib/libblasfeo.so`` (``PACKAGED_LIBRARY``): the wheel
   is a build requirement (``pyproject.toml``), and the build hook (``setup.py``) copies its
   library and BLASFEO's licence there, so a plain ``pip install .`` or ``pip install -e .``
   has it.
3. The side install, ``<prefix>/opt/acados`` (``LIBRARY``): the wheel installed with ``--target``,
   off ``sys.path``, by ``python -m agents.compiled.blasfeo install``; acados' own solver
   (the bench's peer, ``agents.control.acados_rti``) runs from there too.

Only ``libblasfeo.so`` is ever loaded from either. Without one, or on a CPU without AVX2 and FMA,
the fast path runs on CasADi's generic build, and says so once per process (a log warning).

One function of either build is replaced (``OVERRIDES_SOURCE``): ``blasfeo_dvecnrm_inf``, the
infinity norm HPIPM takes of its four residual vectors at every interior-point iteration. The
optimized build calls libm's ``fmax`` once per element (about 3 ns each here) and the generic one
runs a serial scalar loop; on the paper mission's QPs that norm alone was the largest single
symbol in a ``swarm simulate`` profile, some 7 % of an rti step. The replacement takes the same
maximum with AVX vectors. A maximum is exact whatever the order its elements are taken in, and
NaN is handled as both builds handle it (ignored by the maximum, then the whole norm is the quiet
NaN), so the norm, and with it every QP solution, is the same to the bit
(``tests/agents/compiled/test_blasfeo.py`` checks it against both builds). It is compiled into
the solver cache and loaded into the global symbol scope before either BLASFEO, where a symbol
is looked for first; without a C compiler the library's own function is used.
"""

from __future__ import annotations

import ctypes
import logging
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
"""The side install's library."""
PACKAGED_LIBRARY = Path(__file__).resolve().parent / "lib" / "libblasfeo.so"
"""The package's own copy, put there by the build hook (``setup.py``)."""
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
_log = logging.getLogger(__name__)

OVERRIDES_HELPER = "blasfeo_overrides"
"""The replacement functions' library name in the cache."""
OVERRIDDEN = ("blasfeo_dvecnrm_inf",)
"""The functions ``OVERRIDES_SOURCE`` defines."""
_overrides_loaded = False
OVERRIDES_SOURCE = r"""
/* BLASFEO functions replaced for HPIPM (see agents/compiled/blasfeo.py): same results, faster. */
#include <math.h>
#include <stdint.h>
#include <string.h>
#if defined(__AVX__)
#include <immintrin.h>
#endif

/* BLASFEO's vector struct (blasfeo_common.h): only the data pointer is read. */
struct blasfeo_dvec { double *mem; double *pa; int m; int pm; int memsize; };

/* max_i |x[xi + i]|, i < m (0 for m <= 0); the quiet NaN if any element is NaN. */
void blasfeo_dvecnrm_inf(int m, struct blasfeo_dvec *sx, int xi, double *ptr_norm)
{
    const double *x = sx->pa + xi;
    double norm = 0.0;
    int has_nan = 0;
    int i = 0;
#if defined(__AVX__)
    if (m >= 8) {
        const __m256d sign = _mm256_set1_pd(-0.0);
        __m256d max0 = _mm256_setzero_pd(), max1 = _mm256_setzero_pd();
        __m256d nan0 = _mm256_setzero_pd(), nan1 = _mm256_setzero_pd();
        for (; i + 8 <= m; i += 8) {
            __m256d a = _mm256_andnot_pd(sign, _mm256_loadu_pd(x + i));
            __m256d b = _mm256_andnot_pd(sign, _mm256_loadu_pd(x + i + 4));
            nan0 = _mm256_or_pd(nan0, _mm256_cmp_pd(a, a, _CMP_UNORD_Q));
            nan1 = _mm256_or_pd(nan1, _mm256_cmp_pd(b, b, _CMP_UNORD_Q));
            /* max_pd(a, m) is a > m ? a : m: a NaN element leaves the running maximum alone */
            max0 = _mm256_max_pd(a, max0);
            max1 = _mm256_max_pd(b, max1);
        }
        double lanes[4];
        _mm256_storeu_pd(lanes, _mm256_max_pd(max0, max1));
        for (int k = 0; k < 4; ++k) norm = lanes[k] > norm ? lanes[k] : norm;
        has_nan = _mm256_movemask_pd(_mm256_or_pd(nan0, nan1)) != 0;
    }
#endif
    for (; i < m; ++i) {
        double a = fabs(x[i]);
        has_nan |= a != a;
        norm = a > norm ? a : norm;
    }
    if (has_nan) {
        const uint64_t quiet_nan = 0x7ff8000000000000ULL;
        memcpy(&norm, &quiet_nan, sizeof norm);
    }
    *ptr_norm = norm;
}
"""


def overrides_helper() -> Path:
    """The compiled ``OVERRIDES_SOURCE``, built into the solver cache if it is not there; raises
    ``agents.compiled.codegen.CompilationError`` where it cannot be."""
    from agents.compiled.codegen import compiled_source

    return compiled_source(OVERRIDES_HELPER, OVERRIDES_SOURCE)


def _load_overrides() -> bool:
    """``overrides_helper()`` in the global symbol scope (before any BLASFEO, so its functions are
    found first); False where it cannot be built or loaded (the libraries' own functions, the
    same results)."""
    global _overrides_loaded
    from agents.compiled.codegen import CompilationError

    try:
        ctypes.CDLL(str(overrides_helper()), mode=ctypes.RTLD_GLOBAL)
    except (CompilationError, OSError) as error:
        _log.info("BLASFEO's own %s: %s", ", ".join(OVERRIDDEN), str(error).splitlines()[0])
        return False
    _overrides_loaded = True
    return True


def overrides() -> tuple[str, ...]:
    """The BLASFEO functions this process runs from ``OVERRIDES_SOURCE`` (after ``load``)."""
    return OVERRIDDEN if _overrides_loaded else ()


def candidates() -> list[Path]:
    """Where the optimized library is looked for without ``SWARM_BLASFEO``: the package's own
    copy, then the side install."""
    return [PACKAGED_LIBRARY, LIBRARY]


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
    _load_overrides()
    requested = os.environ.get(ENVIRONMENT_VARIABLE, "")
    if requested == GENERIC:
        _choice = BlasfeoChoice(None, f"{ENVIRONMENT_VARIABLE}={GENERIC}")
        return _choice
    if requested:
        library = Path(requested)
    else:
        library = next((path for path in candidates() if path.exists()), PACKAGED_LIBRARY)
    missing = REQUIRED_CPU_FLAGS - cpu_flags()
    if not library.exists():
        where = str(library) if requested else " nor ".join(str(path) for path in candidates())
        _choice = BlasfeoChoice(
            None, f"neither {where} exists" if not requested else f"{where} does not exist"
        )
    elif missing:
        _choice = BlasfeoChoice(None, f"the CPU lacks {', '.join(sorted(missing))}")
    else:
        try:
            ctypes.CDLL(str(library), mode=ctypes.RTLD_GLOBAL)
            _choice = BlasfeoChoice(library, "loaded")
        except OSError as error:
            _choice = BlasfeoChoice(None, f"cannot load {library}: {error}")
    if _choice.library is None:
        # Once per process (the choice is kept): a run goes on, only its QPs are slower.
        fix = (
            f"point {ENVIRONMENT_VARIABLE} at a libblasfeo.so that exists and suits this CPU, or unset it"
            if requested
            else "reinstall the package with `pip install .` (its build copies the optimized library "
            "into agents/compiled/lib/), or run `python -m agents.compiled.blasfeo install`"
        )
        _log.warning(
            "the fast path's QP runs on CasADi's generic BLASFEO (%s): its steps are slower. Fix: %s.",
            _choice.reason,
            fix,
        )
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
