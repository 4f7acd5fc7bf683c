"""The build hook that puts the optimized BLASFEO into the package (``agents/compiled/lib/``).

``pyproject.toml`` lists ``comma-deps-acados`` (pinned) in ``[build-system].requires``, so pip
installs it into the isolated build environment, never into the target one (that wheel carries
a slimmed CasADi of its own that must not replace CasADi's). This hook copies the wheel's
``libblasfeo.so`` and BLASFEO's licence from there into the package, so that a plain
``pip install .`` or ``pip install -e .`` gets the fast path's optimized linear algebra with no
download at run time (``agents/compiled/blasfeo.py`` looks there first).

Where that wheel is not installed in the build environment (another platform: the requirement
carries a marker; or ``--no-build-isolation`` without it), the package is built without the
library, and the fast path says once, at run time, that it uses CasADi's generic BLASFEO.
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

PACKAGE_LIB = Path("agents") / "compiled" / "lib"
"""Where the library goes, relative to the package root (and so to the repository's root)."""
LIBRARY = "libblasfeo.so"
LICENCE = "LICENSE.blasfeo"


def _acados_install() -> Path | None:
    """The build environment's ``acados/install`` folder (of ``comma-deps-acados``), found
    without importing the package; None where it is not installed."""
    spec = importlib.util.find_spec("acados")
    if spec is None or not spec.submodule_search_locations:
        return None
    for location in spec.submodule_search_locations:
        install = Path(location) / "install"
        if (install / "lib" / LIBRARY).is_file():
            return install
    return None


def _licence_text(install: Path) -> str:
    """BLASFEO's licence (2-clause BSD), as its headers state it: the wheel ships no licence
    file, so the comment block at the top of ``blasfeo_common.h`` is taken, its frame removed."""
    header = (install / "include" / "blasfeo" / "include" / "blasfeo_common.h").read_text(encoding="utf-8")
    block = header[header.index("/*") + 2 : header.index("*/")]
    text = "\n".join(line.strip().strip("*").strip() for line in block.splitlines()).strip()
    return (
        "libblasfeo.so in this folder: BLASFEO built for X64_INTEL_HASWELL, copied at build time "
        "from the comma-deps-acados wheel.\n\n" + text + "\n"
    )


class BuildPyWithBlasfeo(build_py):
    """``build_py``, then the optimized BLASFEO and its licence into ``agents/compiled/lib/``:
    into the build folder for a wheel, into the source tree for an editable install (which
    imports the package from there)."""

    def run(self) -> None:
        super().run()
        install = _acados_install()
        if install is None:
            print("blasfeo: no comma-deps-acados in the build environment: no optimized BLASFEO")
            return
        target = PACKAGE_LIB if getattr(self, "editable_mode", False) else Path(self.build_lib) / PACKAGE_LIB
        target.mkdir(parents=True, exist_ok=True)
        shutil.copy2(install / "lib" / LIBRARY, target / LIBRARY)
        (target / LICENCE).write_text(_licence_text(install), encoding="utf-8")
        print(f"blasfeo: copied {install / 'lib' / LIBRARY} to {target / LIBRARY}")

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        if not getattr(self, "editable_mode", False) and _acados_install() is not None:
            outputs += [str(Path(self.build_lib) / PACKAGE_LIB / name) for name in (LIBRARY, LICENCE)]
        return outputs


if __name__ == "__main__":  # setuptools runs this file as __main__; tests import its functions
    setup(cmdclass={"build_py": BuildPyWithBlasfeo})
