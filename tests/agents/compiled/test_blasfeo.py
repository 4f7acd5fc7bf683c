"""Which BLASFEO the fast path loads (``agents.compiled.blasfeo``): the package's own copy first,
then the side install; ``SWARM_BLASFEO`` over both; one clear warning when none is loaded. Each
case in a fresh interpreter, since a process loads its BLASFEO once. And the function the
project replaces: the same norm as either build's, found before theirs."""

from __future__ import annotations

import ctypes
import importlib.util
import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import casadi
import numpy as np
import pytest

from agents.compiled import blasfeo
from tests.support.repo import REPO_ROOT

PROBE = """
import json, logging, sys
logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s %(message)s")
from pathlib import Path
from agents.compiled import blasfeo
if len(sys.argv) > 1:
    blasfeo.PACKAGED_LIBRARY = Path(sys.argv[1])
first, again = blasfeo.load(), blasfeo.load()
print(json.dumps({"same": first is again, "library": str(first.library) if first.library else None,
                  "name": first.name, "mapped": bool(first.library) and blasfeo.is_mapped(first.library)}))
"""


def _probe(env: dict[str, str], *argv: str) -> tuple[dict, str]:
    done = subprocess.run(
        [sys.executable, "-c", PROBE, *argv],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO_ROOT,
    )
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stderr


def _an_optimized_library() -> Path:
    for library in blasfeo.candidates():
        if library.exists():
            return library
    pytest.skip("no optimized libblasfeo.so here (neither packaged nor installed aside)")


def test_a_missing_library_is_said_once_with_its_consequence_and_the_fix(tmp_path: Path) -> None:
    figures, stderr = _probe({blasfeo.ENVIRONMENT_VARIABLE: str(tmp_path / "libblasfeo.so")})

    assert figures["library"] is None and figures["same"]
    assert figures["name"] == f"generic ({tmp_path / 'libblasfeo.so'} does not exist)"
    warnings = [line for line in stderr.splitlines() if line.startswith("WARNING agents.compiled.blasfeo")]
    assert len(warnings) == 1, stderr  # two load() calls, one warning
    assert "generic BLASFEO" in warnings[0] and "slower" in warnings[0]
    assert f"Fix: point {blasfeo.ENVIRONMENT_VARIABLE} at a libblasfeo.so" in warnings[0]


def test_without_any_optimized_library_the_warning_names_the_install(tmp_path: Path) -> None:
    """No SWARM_BLASFEO, no packaged copy and no side install (both pointed at missing files)."""
    probe = PROBE.replace(
        "first, again =", f"blasfeo.LIBRARY = Path({str(tmp_path / 'aside.so')!r})\nfirst, again ="
    )
    done = subprocess.run(
        [sys.executable, "-c", probe, str(tmp_path / "packaged.so")],
        env={**os.environ, blasfeo.ENVIRONMENT_VARIABLE: ""},
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO_ROOT,
    )
    figures = json.loads(done.stdout.strip().splitlines()[-1])

    assert figures["library"] is None
    assert (
        figures["name"] == f"generic (neither {tmp_path / 'packaged.so'} nor {tmp_path / 'aside.so'} exists)"
    )
    warnings = [
        line for line in done.stderr.splitlines() if line.startswith("WARNING agents.compiled.blasfeo")
    ]
    assert len(warnings) == 1 and "`pip install .`" in warnings[0], done.stderr


def test_the_generic_build_on_request_is_not_warned_about() -> None:
    figures, stderr = _probe({blasfeo.ENVIRONMENT_VARIABLE: blasfeo.GENERIC})

    assert figures["library"] is None
    assert "WARNING" not in stderr


def test_the_packaged_copy_comes_before_the_side_install(tmp_path: Path) -> None:
    if blasfeo.REQUIRED_CPU_FLAGS - blasfeo.cpu_flags():
        pytest.skip("this CPU cannot run the optimized kernels")
    packaged = tmp_path / "lib" / "libblasfeo.so"
    packaged.parent.mkdir()
    shutil.copy2(_an_optimized_library(), packaged)
    env = {blasfeo.ENVIRONMENT_VARIABLE: ""}

    figures, stderr = _probe(env, str(packaged))

    assert figures["library"] == str(packaged) and figures["mapped"], stderr
    assert "WARNING" not in stderr
    assert blasfeo.candidates() == [blasfeo.PACKAGED_LIBRARY, blasfeo.LIBRARY]
    assert blasfeo.PACKAGED_LIBRARY == Path(blasfeo.__file__).resolve().parent / "lib" / "libblasfeo.so"


def test_the_build_hook_finds_the_wheel_and_writes_blasfeos_licence(tmp_path: Path) -> None:
    """setup.py's helpers on the side install's copy of the wheel (the build environment's own is
    gone after a build): BLASFEO's 2-clause BSD text, from its header, without the comment frame."""
    spec = importlib.util.spec_from_file_location("project_setup", REPO_ROOT / "setup.py")
    assert spec is not None and spec.loader is not None
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    install = blasfeo.ACADOS_DIR / "install"
    if not (install / "lib" / "libblasfeo.so").exists():
        pytest.skip("comma-deps-acados is not installed aside here")

    text = hook._licence_text(install)

    assert "Copyright (C) 2019 by Gianluca Frison" in text and "The 2-Clause BSD License" in text
    assert "SUCH DAMAGE." in text and "*" not in text.replace("X64_INTEL_HASWELL", "")
    assert hook.PACKAGE_LIB == Path("agents") / "compiled" / "lib"


class _Vector(ctypes.Structure):
    """``struct blasfeo_dvec`` (``blasfeo_common.h``)."""

    _fields_ = [
        ("mem", ctypes.c_void_p),
        ("pa", ctypes.c_void_p),
        ("m", ctypes.c_int),
        ("pm", ctypes.c_int),
        ("memsize", ctypes.c_int),
    ]


def _norm(function, values: np.ndarray, start: int, count: int) -> bytes:  # noqa: ANN001 - a ctypes function
    vector = _Vector(0, values.ctypes.data, len(values), len(values), 0)
    norm = ctypes.c_double(-1.0)
    function(count, ctypes.byref(vector), start, ctypes.byref(norm))
    return struct.pack("<d", norm.value)


def _vectors() -> list[np.ndarray]:
    """Lengths 0 to 40 (across the vector width and the tail) and HPIPM's residual sizes, with
    NaN, infinities, signed zeros, denormals and magnitudes from 1e-300 to 1e300."""
    rng = np.random.default_rng(7)
    vectors = []
    for size in [*range(41), 240, 540, 1440]:
        for case in range(6):
            values = rng.standard_normal(size) * 10.0 ** rng.integers(-300, 300, size).astype(float)
            if size and case == 1:
                values[rng.integers(size)] = np.nan
            if size and case == 2:
                values[rng.integers(size)] = -np.inf
            if case == 3:
                values[:] = -0.0
            if size and case == 4:
                values[rng.integers(size)] = 5e-324
            if size and case == 5:
                values[-1] = -1e300  # the largest in the scalar tail, after the vector loop
            vectors.append(values)
    return vectors


def test_the_overriding_norm_is_both_builds_norm_to_the_bit() -> None:
    """The replacement ``blasfeo_dvecnrm_inf`` against the generic build's own and, where it is
    installed, the optimized build's, each called through its own library's handle."""
    replacement = ctypes.CDLL(str(blasfeo.overrides_helper())).blasfeo_dvecnrm_inf
    builds = {"generic": ctypes.CDLL(str(Path(casadi.__file__).resolve().parent / "libblasfeo.so"))}
    optimized = next((path for path in blasfeo.candidates() if path.exists()), None)
    if optimized is not None and not blasfeo.REQUIRED_CPU_FLAGS - blasfeo.cpu_flags():
        builds["optimized"] = ctypes.CDLL(str(optimized))
    compared = 0
    for values in _vectors():
        for start in {0, min(3, len(values)), len(values) // 2}:
            ours = _norm(replacement, values, start, len(values) - start)
            for name, build in builds.items():
                assert ours == _norm(build.blasfeo_dvecnrm_inf, values, start, len(values) - start), (
                    name,
                    len(values),
                    start,
                )
                compared += 1
    assert compared > 400
    nan = np.array([1.0, np.nan, 2.0] * 4)
    assert np.isnan(struct.unpack("<d", _norm(replacement, nan, 0, len(nan)))[0])


def test_after_loading_the_process_finds_the_overriding_norm_first() -> None:
    """What HPIPM's call resolves to: the first definition in the global symbol scope."""
    probe = """
import ctypes, json
from agents.compiled import blasfeo
blasfeo.load()
found = ctypes.cast(ctypes.CDLL(None).blasfeo_dvecnrm_inf, ctypes.c_void_p).value
ours = ctypes.cast(ctypes.CDLL(str(blasfeo.overrides_helper())).blasfeo_dvecnrm_inf, ctypes.c_void_p).value
print(json.dumps({"found_is_ours": found == ours, "overrides": list(blasfeo.overrides())}))
"""
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=REPO_ROOT
    )
    figures = json.loads(done.stdout.strip().splitlines()[-1])

    assert figures == {"found_is_ours": True, "overrides": ["blasfeo_dvecnrm_inf"]}, done.stderr
