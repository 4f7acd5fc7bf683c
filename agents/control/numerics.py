"""The numerics of the real-time iteration that are neither the problem nor the QP: the
convexification of the stage Hessians and the plausibility check of a plan.

Each real-time iteration's QP takes each stage's exact Hessian of the Lagrangian made positive
definite, its eigenvalues floored (``convexify``, ``BlockConvexifier``): Gauss-Newton Hessians
are not an option with the CLF in the problem (its curvature, times the large multiplier the CLF
row has at t = 0, makes Gauss-Newton steps grow without bound). A plan whose states the
vehicle's model cannot follow faithfully is refused (``plan_is_plausible``).
"""

from __future__ import annotations

import numpy as np

from swarm.mission import ControllerSpec

PLAUSIBLE_ATTITUDE_RAD = 1.4
"""No plan is taken whose roll or pitch exceeds this [rad] (the Euler kinematics are singular
at π/2)."""
PLAUSIBLE_RATE_FACTOR = 2.0
"""… or whose angular rates exceed this many times their (soft) bound: beyond, the model's RK4
at the control step diverges (quadratic drag), and linearizing there gives overflowing data."""


def plan_is_plausible(states: np.ndarray, spec: ControllerSpec) -> bool:
    """A planned state sequence (N+1, 12) [NED world pose, body velocities] that is finite and
    physically possible for the vehicle: a QP step beyond this is refused as a failed step."""
    if not np.isfinite(states).all():
        return False
    attitude_limit, rate_limit = plausibility_limits(spec)
    attitude_ok = np.abs(states[:, 3:5]).max() <= attitude_limit
    return bool(attitude_ok and np.abs(states[:, 9:12]).max() <= rate_limit)


def plausibility_limits(spec: ControllerSpec) -> tuple[float, float]:
    """``plan_is_plausible``'s bounds: on |roll| and |pitch| [rad], and on |p|, |q|, |r| [rad/s]."""
    attitude_limit = min(PLAUSIBLE_ATTITUDE_RAD, 1.5 * spec.attitude_limit_rad)
    return attitude_limit, PLAUSIBLE_RATE_FACTOR * spec.angular_speed_limit_rad_s


class BlockConvexifier:
    """``convexify`` of the stage blocks, done on the part of each block that is coupled.

    A variable whose Hessian row has no structural off-diagonal entry (s_v: a square cost; s_c
    and the state-bound slack: linear) is its own 1×1 block; the eigenvalue floor of the whole
    block is the floor of those diagonal entries together with the eigenvalue floor of the
    coupled rest, so only that rest (24 of a stage's 27 rows with six CBF slots) is decomposed."""

    def __init__(self, pattern: np.ndarray, floor: float) -> None:
        """``pattern``: the structural nonzeros of a stage Hessian, (n_y, n_y) booleans;
        ``floor``: the smallest eigenvalue a block is given."""
        off_diagonal = pattern & ~np.eye(len(pattern), dtype=bool)
        coupled = off_diagonal.any(axis=1)
        self.coupled = np.flatnonzero(coupled)
        self.separate = np.flatnonzero(~coupled)
        self.floor = floor

    def __call__(self, hessians: np.ndarray) -> np.ndarray:
        """The convexified copy of the symmetric stage blocks ``hessians``, shape (N, n_y, n_y)."""
        out = np.zeros_like(hessians)
        core = (slice(None), self.coupled[:, None], self.coupled)
        blocks = hessians[core]
        # A block whose eigenvalues all exceed the floor is its own floor; a Cholesky
        # factorization of it minus floor·I tells so at a fraction of a decomposition's cost.
        indefinite = not_definite(blocks - self.floor * np.eye(len(self.coupled)))
        if indefinite:
            blocks[indefinite] = convexify(blocks[indefinite], self.floor)
        out[core] = blocks
        diagonal = (slice(None), self.separate, self.separate)
        out[diagonal] = np.maximum(hessians[diagonal], self.floor)
        return out


def not_definite(blocks: np.ndarray) -> list[int]:
    """Indices of the symmetric blocks (M, n, n) that have no Cholesky factor."""
    if _batched_cholesky is not None:
        # numpy's batched factorization, which marks a failed block with NaN instead of
        # raising for the whole stack: one call instead of one per block.
        with np.errstate(invalid="ignore"):
            factors = _batched_cholesky(blocks, signature="d->d")
        return np.flatnonzero(np.isnan(factors).any(axis=(1, 2))).tolist()
    indefinite = []
    for k, block in enumerate(blocks):
        try:
            np.linalg.cholesky(block)
        except np.linalg.LinAlgError:
            indefinite.append(k)
    return indefinite


try:  # numpy's internal gufunc behind np.linalg.cholesky; the loop above where it is missing
    from numpy.linalg._umath_linalg import cholesky_lo as _batched_cholesky
except ImportError:  # pragma: no cover - depends on the numpy build
    _batched_cholesky = None


def convexify(hessians: np.ndarray, floor: float) -> np.ndarray:
    """Each symmetric block with its eigenvalues floored at ``floor``, shape (N, n, n)."""
    values, vectors = np.linalg.eigh(hessians)
    np.maximum(values, floor, out=values)
    return (vectors * values[:, None, :]) @ vectors.transpose(0, 2, 1)
