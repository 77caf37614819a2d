"""The device's side of the engine: the stylus mapping and the force law's frames (pure math).

Frames: world x along the arena's long side; body x forward (the camera), body y left; device x
right, y up, z toward the user (metres). The flying plane of the stylus is (forward, left) =
(−z, −x). Both engines (`sim`, `reference`) use these.
"""

from __future__ import annotations

import math


def stylus_to_body_velocity(
    x_m: float, z_m: float, kv_per_s: float, dead_zone_m: float, speed_limit_mps: float
) -> tuple[float, float]:
    """Desired body velocity (forward, left) in m/s from the stylus's plane position.

    Radial dead-zone with offset: |v| = Kv (|p| − dead-zone) outside it, so speed starts at 0;
    then capped at the speed limit.
    """
    fwd, left = -z_m, -x_m
    r = math.hypot(fwd, left)
    if r <= dead_zone_m:
        return 0.0, 0.0
    speed = min(kv_per_s * (r - dead_zone_m), speed_limit_mps)
    return speed * fwd / r, speed * left / r


def body_to_world(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx - s * vy, s * vx + c * vy


def world_force_to_device(fx: float, fy: float, yaw: float) -> tuple[float, float, float]:
    """A world-frame planar force as a device-frame force (the inverse of the stylus mapping)."""
    c, s = math.cos(yaw), math.sin(yaw)
    fwd, left = c * fx + s * fy, -s * fx + c * fy
    return -left, 0.0, -fwd


def restoring_force(
    x_m: float, z_m: float, dead_zone_m: float, magnitude_n: float
) -> tuple[float, float, float]:
    """Constant force toward the dead-zone centre while the stylus is outside it (device frame)."""
    r = math.hypot(x_m, z_m)
    if r <= dead_zone_m:
        return 0.0, 0.0, 0.0
    return -magnitude_n * x_m / r, 0.0, -magnitude_n * z_m / r


def saturate(f: tuple[float, float, float], limit: float) -> tuple[float, float, float]:
    n = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    if n <= limit:
        return f
    k = limit / n
    return f[0] * k, f[1] * k, f[2] * k
