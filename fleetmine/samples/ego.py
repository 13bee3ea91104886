"""Ego motion of the synthetic vehicle / robot: smooth motion along the world z axis.

The reference camera sits ``height`` metres above the ground, drives along +z at a slowly
varying speed, weaves a little within its lane and pitches with the suspension. ``pose(t)`` is
the camera->world (4, 4) matrix (world: x right, y down, z along the road).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["EgoMotion"]

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class EgoMotion:
    """Analytic ego trajectory; every quantity is a smooth function of time t (s)."""

    height: float
    speed: float
    speed_swing: float = 0.0
    swing_period_s: float = 9.0
    weave: float = 0.15
    weave_period_s: float = 7.0
    pitch_amplitude: float = 0.004
    pitch_period_s: float = 1.3
    x0: float = 0.0
    phase: float = 0.0

    def _z(self, t: float) -> float:
        w = 2 * np.pi / self.swing_period_s
        return self.speed * t + self.speed_swing / w * (np.sin(w * t + self.phase) - np.sin(self.phase))

    def _x(self, t: float) -> float:
        return self.x0 + self.weave * np.sin(2 * np.pi * t / self.weave_period_s + self.phase)

    def position(self, t: float) -> F64:
        """Camera centre in the world at time t."""
        return np.array([self._x(t), -self.height, self._z(t)])

    def yaw(self, t: float, dt: float = 1e-3) -> float:
        """Heading (rotation about world y; 0 = along +z, positive turns towards +x)."""
        dx = self._x(t + dt) - self._x(t - dt)
        dz = self._z(t + dt) - self._z(t - dt)
        return float(np.arctan2(dx, dz))

    def pitch(self, t: float) -> float:
        """Pitch (rotation about the camera x axis, positive = nose up)."""
        return float(self.pitch_amplitude * np.sin(2 * np.pi * t / self.pitch_period_s + 2 * self.phase))

    def rotation(self, t: float) -> F64:
        """Camera->world rotation: heading about world y, then pitch about camera x."""
        psi, theta = self.yaw(t), self.pitch(t)
        c, s = np.cos(psi), np.sin(psi)
        ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        cp, sp = np.cos(theta), np.sin(theta)
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
        return ry @ rx

    def pose(self, t: float) -> F64:
        """(4, 4) camera->world matrix at time t."""
        m = np.eye(4)
        m[:3, :3] = self.rotation(t)
        m[:3, 3] = self.position(t)
        return m

    def velocity(self, t: float, dt: float = 1e-3) -> F64:
        """World velocity (3,) of the camera centre, m/s."""
        return (self.position(t + dt) - self.position(t - dt)) / (2 * dt)

    def acceleration(self, t: float, dt: float = 1e-2) -> F64:
        return (self.velocity(t + dt) - self.velocity(t - dt)) / (2 * dt)

    def yaw_rate(self, t: float, dt: float = 1e-3) -> float:
        return (self.yaw(t + dt) - self.yaw(t - dt)) / (2 * dt)
