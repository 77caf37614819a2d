"""The engine's geometry, once: contact and barrier radii of a layout, the contact tolerance.

A layout carries its own trunk and UAV radii (a log stores them), so these are functions of the
layout; `Protocol.contact_radius_m` and `barrier_radius_m` are the same sums for the protocol's
values.
"""

from __future__ import annotations

# An overlap shallower than this is floating-point rounding on the surface (a UAV that the
# filter holds against a trunk approaches it asymptotically), not contact.
CONTACT_TOL_M = 1e-9


def contact_radius_m(layout) -> float:
    """Trunk centre to UAV centre at contact: trunk + UAV radius, m."""
    return float(layout.tree_radius_m + layout.uav_radius_m)


def barrier_radius_m(layout, margin_m: float) -> float:
    """The checked barrier's radius: contact radius + the barrier margin, m."""
    return contact_radius_m(layout) + float(margin_m)


def wall_inset_m(layout, margin_m: float = 0.0) -> float:
    """How far inside the arena's edge the UAV's centre must stay: UAV radius (+ margin), m."""
    return float(layout.uav_radius_m) + float(margin_m)
