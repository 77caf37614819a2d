"""The rules a usable protocol must meet: one message per broken rule (key, value, rule).

Besides signs and types: geometry that fits (a packing bound on the trees), CBF gains whose
characteristic polynomial has real negative roots (what the safety guarantee needs), and bounds on
every value that would make a run hang or exhaust memory.
"""

from __future__ import annotations

import math

from hsastudy.study.protocol_model import COMMANDS, FILTERS, PLANTS, SAMPLINGS, SQUARES, Protocol

MAX_CONDITIONS = 10  # the rankings template names its places first .. tenth
MIN_DT_S = 1e-4  # 10 kHz
MIN_CELL_M = 0.005
MAX_GRID_CELLS = (
    4_000_000  # the reachability grid of one layout (a 25 x 15 m arena at 5 cm: 150,000)
)


def _upper_bounds(p: Protocol):
    """(key, value, limit, why) of every value with an upper bound."""
    cells = (p.arena.width_m / p.layout.reachability_cell_m) * (
        p.arena.height_m / p.layout.reachability_cell_m
    )
    return [
        ("arena.width_m", p.arena.width_m, 200.0, "the planning and reachability grids"),
        ("arena.height_m", p.arena.height_m, 200.0, "the planning and reachability grids"),
        ("targets.count", p.targets.count, 20, "targets per trial"),
        (
            "design.trials_per_condition",
            p.design.trials_per_condition,
            100,
            "trials a person flies",
        ),
        ("design.participants", p.design.participants, 999, "ids have at most 3 digits"),
        ("layout.max_attempts", p.layout.max_attempts, 100_000, "layout draws per trial"),
        ("layout.reachability_cell_m", p.layout.reachability_cell_m, 1.0, "coarser misses gaps"),
        ("layout grid cells", cells, MAX_GRID_CELLS, "arena area / reachability_cell_m²"),
        ("trial.timeout_s", p.trial.timeout_s, 3600.0, "an hour-long trial is not a trial"),
        ("trial.practice_s", p.trial.practice_s, 3600.0, "an hour of practice"),
        ("live.device_timeout_s", p.live.device_timeout_s, 10.0, "a pause must come quickly"),
        ("live.abort_after_s", p.live.abort_after_s, 3600.0, "an hour paused"),
        ("plant.lag_tau_s", p.plant.lag_tau_s, 10.0, "a lag over 10 s is not a UAV"),
        ("plant.max_accel_mps2", p.plant.max_accel_mps2, 1000.0, "100 g is not a UAV"),
        ("stylus.workspace_m", p.stylus.workspace_m, 1.0, "no stylus reaches a metre"),
        ("stylus.speed_limit_mps", p.stylus.speed_limit_mps, 50.0, "a forest UAV"),
    ]


def max_trees_that_fit(p: Protocol) -> int:
    """Upper bound on trees whose centres keep the spacing inside the allowed rectangle.

    Discs of diameter s (the centre spacing) around each centre do not overlap and lie in the
    rectangle grown by s/2; the densest packing fills at most pi/(2 sqrt 3) of any region.
    """
    s = 2 * p.trees.radius_m + p.trees.min_gap_m
    inset = p.trees.radius_m + p.trees.edge_margin_m
    w = p.arena.width_m - 2 * inset + s
    h = p.arena.height_m - 2 * inset + s
    if w <= s or h <= s:
        return 0
    return int(2 * w * h / (math.sqrt(3) * s * s))


TREE_HEIGHT_M = (
    3.0  # the trunks' height in the view and the log's scene (ours; the paper's are tall)
)


def validate(p: Protocol) -> list[str]:
    """Every rule a usable protocol must satisfy; one message per broken rule (key, value, rule)."""
    issues: list[str] = []

    def need(ok: bool, key: str, value, rule: str):
        if not ok:
            issues.append(f"{key} = {value!r}: {rule}")

    positive = [
        ("arena.width_m", p.arena.width_m),
        ("arena.height_m", p.arena.height_m),
        ("trees.radius_m", p.trees.radius_m),
        ("uav.radius_m", p.uav.radius_m),
        ("targets.inspect_radius_m", p.targets.inspect_radius_m),
        ("stylus.kv_mps_per_cm", p.stylus.kv_mps_per_cm),
        ("stylus.speed_limit_mps", p.stylus.speed_limit_mps),
        ("stylus.yaw_rate_radps", p.stylus.yaw_rate_radps),
        ("control.dt_s", p.control.dt_s),
        ("control.force_limit_n", p.control.force_limit_n),
        ("plant.lag_tau_s", p.plant.lag_tau_s),
        ("plant.max_accel_mps2", p.plant.max_accel_mps2),
        ("trial.crash_speed_mps", p.trial.crash_speed_mps),
        ("trial.timeout_s", p.trial.timeout_s),
        ("layout.reachability_cell_m", p.layout.reachability_cell_m),
        ("live.device_timeout_s", p.live.device_timeout_s),
        ("live.abort_after_s", p.live.abort_after_s),
        ("stylus.workspace_m", p.stylus.workspace_m),
        ("control.velocity_tau_s", p.control.velocity_tau_s),
        ("view.camera_height_m", p.view.camera_height_m),
        ("view.fps", p.view.fps),
    ]
    for key, value in positive:
        need(value > 0, key, value, "must be > 0")
    # Upper bounds: values a file may hold that would make a run hang or exhaust memory.
    for key, value, limit, why in _upper_bounds(p):
        need(value <= limit, key, value, f"must be <= {limit:g} ({why})")
    need(
        p.control.dt_s >= MIN_DT_S,
        "control.dt_s",
        p.control.dt_s,
        f"must be >= {MIN_DT_S:g} s (a control loop faster than 10 kHz is not a study setting)",
    )
    need(
        p.control.velocity_tau_s >= p.control.dt_s,
        "control.velocity_tau_s",
        p.control.velocity_tau_s,
        f"must be >= control.dt_s = {p.control.dt_s:g} s (a tracker faster than the control loop "
        "overshoots every tick)",
    )
    need(
        p.layout.reachability_cell_m >= MIN_CELL_M,
        "layout.reachability_cell_m",
        p.layout.reachability_cell_m,
        f"must be >= {MIN_CELL_M:g} m",
    )
    v = p.view
    for key in ("fov_deg", "inset_fov_deg"):
        need(10 <= getattr(v, key) <= 170, f"view.{key}", getattr(v, key),
             "must be in [10, 170] degrees (a pinhole camera)")  # fmt: skip
    for key, low, high in (("width_px", 160, 7680), ("height_px", 120, 4320)):
        need(low <= getattr(v, key) <= high, f"view.{key}", getattr(v, key),
             f"must be in [{low}, {high}] pixels")  # fmt: skip
    need(16 <= v.inset_width_px <= v.width_px // 2, "view.inset_width_px", v.inset_width_px,
         f"must be in [16, view.width_px / 2 = {v.width_px // 2}]")  # fmt: skip
    need(16 <= v.inset_height_px <= v.height_px // 2, "view.inset_height_px", v.inset_height_px,
         f"must be in [16, view.height_px / 2 = {v.height_px // 2}]")  # fmt: skip
    need(v.camera_height_m < TREE_HEIGHT_M, "view.camera_height_m", v.camera_height_m,
         f"must be < the trees' height, {TREE_HEIGHT_M:g} m (it flies among them)")  # fmt: skip
    for name in ("speed_mps", "lookahead_m", "reaction_s", "noise_m", "margin_m"):
        mean, sd = getattr(p.pilot, name)
        need(mean > 0 and sd >= 0, f"pilot.{name}", [mean, sd], "needs a mean > 0 and an sd >= 0")
    for name in ("arm_stiffness_npm", "learning"):
        mean, sd = getattr(p.pilot, name)
        need(mean >= 0 and sd >= 0, f"pilot.{name}", [mean, sd], "needs a mean >= 0 and sd >= 0")
    need(
        p.pilot.arm_stiffness_npm[0] > 0,
        "pilot.arm_stiffness_npm",
        p.pilot.arm_stiffness_npm,
        "needs a mean > 0",
    )
    need(
        p.pilot.reaction_s[0] <= 2.0,
        "pilot.reaction_s",
        p.pilot.reaction_s,
        "a mean reaction over 2 s is not a pilot",
    )
    non_negative = [
        ("trees.count", p.trees.count),
        ("trees.min_gap_m", p.trees.min_gap_m),
        ("trees.edge_margin_m", p.trees.edge_margin_m),
        ("uav.start_clear_radius_m", p.uav.start_clear_radius_m),
        ("targets.tree_clearance_m", p.targets.tree_clearance_m),
        ("targets.edge_clearance_m", p.targets.edge_clearance_m),
        ("targets.min_separation_m", p.targets.min_separation_m),
        ("targets.min_start_distance_m", p.targets.min_start_distance_m),
        ("stylus.dead_zone_cm", p.stylus.dead_zone_cm),
        ("stylus.restoring_force_n", p.stylus.restoring_force_n),
        ("control.haptic_gain_n_per_mps2", p.control.haptic_gain_n_per_mps2),
        ("control.cbf_margin_m", p.control.cbf_margin_m),
        ("trial.practice_s", p.trial.practice_s),
    ]
    for key, value in non_negative:
        need(value >= 0, key, value, "must be >= 0")
    need(p.targets.count >= 1, "targets.count", p.targets.count, "must be >= 1")
    need(
        p.design.trials_per_condition >= 1,
        "design.trials_per_condition",
        p.design.trials_per_condition,
        "must be >= 1",
    )
    need(p.design.participants >= 1, "design.participants", p.design.participants, "must be >= 1")
    need(p.layout.max_attempts >= 1, "layout.max_attempts", p.layout.max_attempts, "must be >= 1")
    need(
        p.control.dt_s <= 0.1,
        "control.dt_s",
        p.control.dt_s,
        "must be <= 0.1 s (a haptic loop runs at 10 Hz or faster)",
    )
    # s^2 + k2 s + k1 is Hurwitz iff both coefficients are positive. The exponential CBF's
    # guarantee (h >= 0 for all time, from a safe start at rest) needs more: real roots -p1, -p2,
    # so that h' + p1 h >= 0 and then h >= 0 follow one after the other (Nguyen & Sreenath 2016).
    # With complex roots h overshoots through zero: measured, SA flights crash into trunks
    # (k1 = 16, k2 = 4: 32 of 96 SA trials; docs/calibration.md).
    need(
        p.control.cbf_k1 > 0,
        "control.cbf_k1",
        p.control.cbf_k1,
        "must be > 0 (s^2 + k2 s + k1 must be Hurwitz)",
    )
    need(
        p.control.cbf_k2 > 0,
        "control.cbf_k2",
        p.control.cbf_k2,
        "must be > 0 (s^2 + k2 s + k1 must be Hurwitz)",
    )
    need(
        p.control.cbf_k2**2 >= 4 * p.control.cbf_k1,
        "control.cbf_k2",
        p.control.cbf_k2,
        f"must be >= 2 sqrt(cbf_k1) = {2 * math.sqrt(max(p.control.cbf_k1, 0)):.4g}: with complex "
        "roots of s^2 + k2 s + k1 the barrier overshoots and SA and HSA can hit a trunk",
    )
    need(
        p.control.filter in FILTERS,
        "control.filter",
        p.control.filter,
        f"must be one of {', '.join(FILTERS)}",
    )
    need(
        p.control.cbf_sampling in SAMPLINGS,
        "control.cbf_sampling",
        p.control.cbf_sampling,
        f"must be one of {', '.join(SAMPLINGS)}",
    )
    need(
        p.plant.model in PLANTS, "plant.model", p.plant.model, f"must be one of {', '.join(PLANTS)}"
    )
    need(
        p.design.square in SQUARES,
        "design.square",
        p.design.square,
        f"must be one of {', '.join(SQUARES)}",
    )
    need(
        2 <= len(p.conditions) <= MAX_CONDITIONS,
        "conditions",
        [c.name for c in p.conditions],
        f"between 2 and {MAX_CONDITIONS} conditions are needed",
    )
    for c in p.conditions:
        need(
            c.command in COMMANDS,
            f"conditions.{c.name}.command",
            c.command,
            f"must be one of {', '.join(COMMANDS)}",
        )
        need(
            c.name.isascii() and c.name.isidentifier() and len(c.name) <= 16,
            f"conditions.{c.name}",
            c.name,
            "a condition name is a short ASCII identifier (A-Z, a-z, 0-9, _; not starting with a "
            "digit; at most 16): it is part of every log's file name",
        )
    if issues:
        return issues  # geometry below assumes positive sizes
    a, u, t, tg = p.arena, p.uav, p.trees, p.targets
    sx, sy = u.start_xy_m
    need(
        u.radius_m < sx < a.width_m - u.radius_m and u.radius_m < sy < a.height_m - u.radius_m,
        "uav.start_xy_m",
        list(u.start_xy_m),
        "the UAV's disc must start inside the arena",
    )
    inset = t.radius_m + t.edge_margin_m
    need(
        2 * inset < min(a.width_m, a.height_m),
        "trees.edge_margin_m",
        t.edge_margin_m,
        "trunks with this margin do not fit in the arena",
    )
    fit = max_trees_that_fit(p)
    need(
        t.count <= fit,
        "trees.count",
        t.count,
        f"at most {fit} trees with centres {2 * t.radius_m + t.min_gap_m:g} m apart fit in a "
        f"{a.width_m:g} x {a.height_m:g} m arena with a {t.edge_margin_m:g} m margin",
    )
    need(
        tg.inspect_radius_m < tg.min_separation_m,
        "targets.inspect_radius_m",
        tg.inspect_radius_m,
        "must be smaller than targets.min_separation_m",
    )
    need(
        2 * tg.edge_clearance_m < min(a.width_m, a.height_m),
        "targets.edge_clearance_m",
        tg.edge_clearance_m,
        "targets with this clearance do not fit in the arena",
    )
    need(
        tg.min_start_distance_m < math.hypot(a.width_m, a.height_m),
        "targets.min_start_distance_m",
        tg.min_start_distance_m,
        "no point of the arena is that far from the start",
    )
    need(
        p.stylus.restoring_force_n <= p.control.force_limit_n,
        "stylus.restoring_force_n",
        p.stylus.restoring_force_n,
        "must not exceed control.force_limit_n",
    )
    return issues
