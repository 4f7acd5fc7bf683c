"""Thruster allocation and saturation of the BlueROV2 Heavy (eight T200 thrusters).
"""

from __future__ import annotations

import numpy as np

# BlueROV2 Heavy thruster configuration matrix: column j is the generalized force [N; N·m, body]
# produced by 1 N of thrust from thruster j. Thrusters 1-4 are the horizontal, 45°-vectored ones,
# 5-8 the vertical ones. Geometry as published by von Benzon et al. (2022), J. Mar. Sci. Eng.
# 10(12):1898, eq. (12).
THRUSTER_CONFIGURATION = np.array(
    [
        [0.707, 0.707, -0.707, -0.707, 0.0, 0.0, 0.0, 0.0],
        [-0.707, 0.707, -0.707, 0.707, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, -1.0, 1.0, 1.0, -1.0],
        [0.06, -0.06, 0.06, -0.06, -0.218, -0.218, 0.218, 0.218],
        [0.06, 0.06, -0.06, -0.06, 0.120, -0.120, 0.120, -0.120],
        [-0.1888, 0.1888, 0.1888, -0.1888, 0.0, 0.0, 0.0, 0.0],
    ]
)
# Blue Robotics T200 at 16 V (datasheet): 5.25 kgf forward, 4.1 kgf reverse.
THRUST_FORWARD_MAX_N = 51.5
THRUST_REVERSE_MAX_N = 40.2


class ThrusterAllocation:
    """τ → per-thruster thrust (least-squares, pseudo-inverse) → clip → τ actually produced."""

    def __init__(
        self,
        configuration: np.ndarray = THRUSTER_CONFIGURATION,
        forward_max_n: float = THRUST_FORWARD_MAX_N,
        reverse_max_n: float = THRUST_REVERSE_MAX_N,
    ) -> None:
        self.configuration = np.asarray(configuration, dtype=float)
        self.forward_max_n = forward_max_n
        self.reverse_max_n = reverse_max_n
        self._pinv = np.linalg.pinv(self.configuration)

    def thrusts(self, tau: np.ndarray) -> np.ndarray:
        """Per-thruster thrust [N] that produces ``tau`` [N, N·m; body], before saturation."""
        return self._pinv @ np.asarray(tau, dtype=float)

    def saturate(self, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        """Generalized force [N, N·m; body] the thrusters really produce, and whether any clipped."""
        thrust = self.thrusts(tau)
        clipped = np.clip(thrust, -self.reverse_max_n, self.forward_max_n)
        return self.configuration @ clipped, bool(np.any(clipped != thrust))

