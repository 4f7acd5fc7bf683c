"""Converged solutions kept in the solver cache, keyed by everything they were computed from.

The fast path's converged first solve (IPOPT at t = 0, before the mission clock starts) is the
longest thing a vehicle does before its first step, most of a run's start-up. Its result is a
function of its inputs alone: the compiled stage derivatives (their library key: the expression
graph, CasADi's version, the compiler flags), the code that assembles the NLP around them, IPOPT's
options, the first iterate, the bounds and the parameters. A run that asks for the very same solve
again (the same mission, started the same way) takes the stored result, which is what the solve
would return, bit for bit; any other input, or another version of the code, gives another key and a
solve of its own.

Only converged results are kept (``SUCCESS_STATUSES``): a solve cut short by its wall-time cap
depends on the machine's load. A file that cannot be read, or does not fit the problem, is
ignored and solved again; a file is written whole or not at all (renamed into place).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.compiled.codegen import cache_dir

log = logging.getLogger(__name__)

FORMAT = b"converged-solve v1"
"""Part of every key: a change of what is stored gives new keys."""
SUFFIX = ".npz"


@dataclass(frozen=True)
class StoredSolution:
    """A converged NLP solve: primal ``w`` and the constraints' multipliers ``lam_g`` (the
    problem's own variable and row order and units), IPOPT's return status and iteration count."""

    w: np.ndarray
    lam_g: np.ndarray
    status: str
    iterations: int


def solution_key(parts: Iterable[bytes | str | np.ndarray]) -> str:
    """A hash of every input of a solve; arrays by dtype, shape and bytes."""
    digest = hashlib.sha256(FORMAT)
    for part in parts:
        if isinstance(part, np.ndarray):
            array = np.ascontiguousarray(part)
            data = f"{array.dtype.str}{array.shape}".encode() + array.tobytes()
        elif isinstance(part, str):
            data = part.encode()
        else:
            data = bytes(part)
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()[:32]


def _path(name: str, key: str, directory: Path | None) -> Path:
    return (directory or cache_dir()) / f"{name}_{key}{SUFFIX}"


def load_solution(
    name: str, key: str, n_w: int, n_rows: int, directory: Path | None = None
) -> StoredSolution | None:
    """The solution stored under ``key``, if there is one that fits (``n_w`` variables,
    ``n_rows`` constraint rows, finite); None otherwise."""
    path = _path(name, key, directory)
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as stored:
            solution = StoredSolution(
                w=np.array(stored["w"], dtype=float),
                lam_g=np.array(stored["lam_g"], dtype=float),
                status=str(stored["status"]),
                iterations=int(stored["iterations"]),
            )
    except (OSError, KeyError, ValueError, TypeError) as error:
        log.warning("ignoring the stored solve %s: %s", path, error)
        return None
    fits = (
        solution.w.shape == (n_w,)
        and solution.lam_g.shape == (n_rows,)
        and bool(np.isfinite(solution.w).all() and np.isfinite(solution.lam_g).all())
    )
    if not fits:
        log.warning("ignoring the stored solve %s: it does not fit the problem", path)
        return None
    return solution


def store_solution(name: str, key: str, solution: StoredSolution, directory: Path | None = None) -> None:
    """Keep ``solution`` under ``key``; a failure to write is logged, never raised (the solve
    itself has succeeded)."""
    path = _path(name, key, directory)
    partial_name: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=SUFFIX, delete=False) as partial:
            partial_name = partial.name
            np.savez(
                partial,
                w=solution.w,
                lam_g=solution.lam_g,
                status=np.array(solution.status),
                iterations=np.array(solution.iterations),
            )
        os.replace(partial_name, path)
    except OSError as error:
        log.warning("could not keep the solve in %s: %s", path, error)
        if partial_name is not None:
            with contextlib.suppress(OSError):
                os.unlink(partial_name)
