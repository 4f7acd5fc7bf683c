"""Which BLASFEO the fast path loads (``agents.compiled.blasfeo``): the package's own copy first,
then the side install; ``SWARM_BLASFEO`` over both; one clear warning when none is loaded. Each
case in a fresh interpreter, since a process loads its BLASFEO once."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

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
