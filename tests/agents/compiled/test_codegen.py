"""Compiled CasADi functions (agents.compiled.codegen): a library is built once per key and
gives CasADi's outputs; shared subexpressions keep them to the bit; the vector flags follow the
CPU and are part of the key.
"""

from __future__ import annotations

import threading
import time

import casadi as ca
import numpy as np
import pytest

from agents.compiled import codegen
from agents.compiled.codegen import compiled, library_key


def test_compiled_function_is_cached_and_equal(tmp_path) -> None:
    x = ca.SX.sym("x", 3)
    function = ca.Function("cache_probe", [x], [ca.sin(x) * ca.sumsqr(x)])
    first, built = compiled(function, tmp_path)
    assert built
    second, built_again = compiled(function, tmp_path)
    assert not built_again
    value = np.array([0.3, -1.2, 2.0])
    expected = np.asarray(function(value)).ravel()
    np.testing.assert_allclose(np.asarray(first(value)).ravel(), expected, rtol=1e-14)
    np.testing.assert_allclose(np.asarray(second(value)).ravel(), expected, rtol=1e-14)
    changed = ca.Function("cache_probe", [x], [ca.cos(x) * ca.sumsqr(x)])
    assert library_key(changed) != library_key(function)


def test_shared_subexpressions_give_the_same_outputs_to_the_bit(tmp_path) -> None:
    """``compiled(..., shared_subexpressions=True)``: fewer instructions, the same outputs to the
    bit, compiled and not, and a library of its own."""
    x = ca.SX.sym("x", 3)
    repeated = ca.sin(x[0] * x[1]) + ca.exp(x[2])
    function = ca.Function(
        "cse_probe", [x], [ca.vertcat(repeated**2, ca.cos(repeated) * x[0], ca.sin(x[0] * x[1]))]
    )
    shared = codegen.without_repeated_subexpressions(function)
    assert shared.n_instructions() < function.n_instructions()
    assert (shared.name(), shared.name_in(), shared.name_out()) == (
        function.name(),
        function.name_in(),
        function.name_out(),
    )
    assert library_key(function, shared_subexpressions=True) != library_key(function)
    library, built = compiled(function, tmp_path, shared_subexpressions=True)
    assert built and len(list(tmp_path.glob("cse_probe_*.so"))) == 1
    for value in (np.array([0.3, -1.2, 2.0]), np.array([-2.5, 0.7, -0.1])):
        expected = np.asarray(function(value)).ravel()
        np.testing.assert_array_equal(np.asarray(shared(value)).ravel(), expected)
        np.testing.assert_array_equal(np.asarray(library(value)).ravel(), expected)


def test_vector_flags_only_where_the_cpu_has_avx2(monkeypatch: pytest.MonkeyPatch) -> None:
    """-mavx2 only on an x86-64 CPU that reports AVX2, and a library built with it is not the
    one a CPU without AVX2 would load (the flags are in its name)."""
    x = ca.SX.sym("x", 2)
    function = ca.Function("flag_probe", [x], [x * x])
    monkeypatch.setattr(codegen.platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(codegen, "_cpu_flags", lambda: {"sse2", "avx", "avx2"})
    assert codegen.compiler_flags() == codegen.COMPILER_FLAGS + codegen.VECTOR_FLAGS
    with_avx2 = library_key(function)
    monkeypatch.setattr(codegen, "_cpu_flags", lambda: {"sse2", "avx"})
    assert codegen.compiler_flags() == codegen.COMPILER_FLAGS
    assert library_key(function) != with_avx2
    monkeypatch.setattr(codegen, "_cpu_flags", lambda: {"avx2"})
    monkeypatch.setattr(codegen.platform, "machine", lambda: "aarch64")
    assert codegen.compiler_flags() == codegen.COMPILER_FLAGS


def test_a_compile_under_way_stops_whole_when_the_command_is_asked_to_stop(
    tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``stop_compiling`` (Ctrl-C in ``swarm simulate``) kills the compiler's whole process group,
    the compiler proper that the driver runs too, caches nothing, and no compile starts after it."""
    fake = tmp_path / "slow-cc"
    pid_file = tmp_path / "compiler-proper.pid"
    # Like gcc: a driver that runs the compiler proper as its child and waits for it.
    fake.write_text(f"#!/bin/sh\nsleep 60 &\necho $! > {pid_file}\nwait\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    monkeypatch.setattr(codegen, "_stopping", threading.Event())
    x = ca.SX.sym("x", 2)
    function = ca.Function("stop_probe", [x], [x * x])
    timer = threading.Timer(0.5, codegen.stop_compiling)
    timer.start()
    started = time.monotonic()
    with pytest.raises(codegen.CompilationError, match="the command is stopping"):
        compiled(function, tmp_path)
    assert time.monotonic() - started < 10.0  # not the 60 s the compiler would take
    compiler_proper = int(pid_file.read_text())
    deadline = time.monotonic() + 5.0
    while _running(compiler_proper) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _running(compiler_proper)
    assert not list(tmp_path.glob("stop_probe_*.so"))
    with pytest.raises(codegen.CompilationError, match="the command is stopping"):
        compiled(ca.Function("stop_probe_later", [x], [x + 1]), tmp_path)


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (not a zombie)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False
