"""The QP of one real-time iteration, and the interface of the back ends that solve it.

The QP is in Δ form around the iterate w (``StageWiseLayout``): its unknown is the step Δw, its
multipliers are the new multipliers. Stage k's data, as the stage derivatives give them at
(y_k, λ_k, μ_k):

    min  Σ_k ½ Δy_kᵀ H_k Δy_k + ∇ℓ_kᵀ Δy_k          (H_k: ∇²_yy (ℓ + λᵀF + μᵀc), convexified)
    s.t. ∂F/∂y_k Δy_k − Δξ_{k+1} = −(F(ξ_k, τ_k) − ξ_{k+1})
         lbc − c_k ≤ ∂c/∂y_k Δy_k ≤ ubc − c_k,  lbw − w ≤ Δw ≤ ubw − w,  Δξ_0 = ξ_fb − ξ_0

Two back ends solve it: HPIPM through its own OCP QP interface (``agents.control.qp_hpipm``,
``qp_interface: direct``) and HPIPM through CasADi's ``conic`` (``agents.control.qp_conic``,
``qp_interface: casadi``). Each takes the stage data as they are and convexifies the Hessian
blocks itself (the direct one knows which columns it leaves out).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np


@dataclass(frozen=True)
class StageQp:
    """One QP's data, N stages (arrays may be views into the stage function's output buffer,
    valid until its next call)."""

    w: np.ndarray
    """The iterate linearized at, shape (n_w,), its ξ_0 the measured state."""
    state: np.ndarray
    """ξ_fb, the measured state, shape (12,) [m, rad; NED | m/s, rad/s; body]."""
    jac_next: np.ndarray
    """∂F/∂y_k column-major, shape (N, 12·n_y)."""
    grad: np.ndarray
    """∇ℓ_k, shape (N, n_y)."""
    c: np.ndarray
    """c_k, shape (N, n_c)."""
    jac_c: np.ndarray
    """∂c/∂y_k column-major, shape (N, n_c·n_y)."""
    hessians: np.ndarray
    """∇²_yy (ℓ + λᵀF + μᵀc) of each stage, not yet convexified, shape (N, n_y, n_y)."""
    gap: np.ndarray
    """F(ξ_k, τ_k) − ξ_{k+1}, shape (N, 12)."""
    lbc: np.ndarray
    """Lower bounds of every stage's c, shape (n_c,) (``StageWiseOcp.constraint_bounds``)."""
    ubc: np.ndarray
    """Upper bounds of every stage's c, shape (n_c,)."""


class QpResult(NamedTuple):
    """A QP's solution in CasADi's convention, whichever back end solved it."""

    values: dict[str, np.ndarray]
    """``x``: the step Δw, shape (n_w,); ``lam_a``: the rows' multipliers, shape (n_rows,);
    ``lam_x``: the variable bounds' multipliers, shape (n_w,) (zero from the direct back end)."""
    solved: bool
    """The back end reports success."""
    status: str
    """The back end's own return text."""
    iterations: int
    """Interior-point iterations."""
    stepped: np.ndarray | None = None
    """w + Δw, shape (n_w,), where the back end has tested the step itself (the compiled
    iteration); None: the controller adds and tests it."""
    acceptable: bool = False
    """With ``stepped``: the step may be taken (finite multipliers, a plausible plan, a usable
    first input; ``RtiController``'s test)."""


class QpBackend(Protocol):
    """A QP solver of the real-time iteration: ``fill`` it, then ``solve``."""

    def fill(self, qp: StageQp) -> None:
        """Write the QP into the solver's inputs."""
        ...

    def warm_start(self, lam: np.ndarray, lam_x: np.ndarray) -> None:
        """Start the next ``solve`` from the rows' multipliers ``lam`` (n_rows,) and the bounds'
        ``lam_x`` (n_w,) (``solver_options.qp_warm_start``)."""
        ...

    def solve(self) -> QpResult:
        """Solve the QP last filled."""
        ...
