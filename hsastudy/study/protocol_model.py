"""The study protocol's records: frozen dataclasses, one per section of a protocol file, and
the content hash that identifies a study.

A protocol file (`protocol.load`) has one table per section; units are part of the key names.
Keys added by a later version of hsastudy (`LATER_KEYS`) may be omitted by a file written before
them: they take the value that version documents, and at that value they are left out of the
hash, so a study begun with an earlier version keeps its schedules. The rules a usable protocol
must meet are `protocol_rules`; reading and checking a file is `protocol`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from dataclasses import dataclass, fields

from hsastudy.errors import ProtocolError

COMMANDS = ("u_ref", "u_cbf")
FILTERS = ("exact", "osqp")
SAMPLINGS = ("zoh", "continuous")  # the CBF condition on the held input, or at the tick only
PLANTS = ("ideal", "lag")
SQUARES = ("williams", "cyclic")


@dataclass(frozen=True)
class Meta:
    name: str
    description: str


@dataclass(frozen=True)
class Arena:
    width_m: float
    height_m: float


@dataclass(frozen=True)
class Trees:
    count: int
    radius_m: float
    min_gap_m: float
    edge_margin_m: float


@dataclass(frozen=True)
class Uav:
    radius_m: float
    start_xy_m: tuple[float, float]
    start_yaw_rad: float
    start_clear_radius_m: float


@dataclass(frozen=True)
class Targets:
    count: int
    tree_clearance_m: float
    edge_clearance_m: float
    min_separation_m: float
    min_start_distance_m: float
    inspect_radius_m: float


@dataclass(frozen=True)
class Stylus:
    kv_mps_per_cm: float
    dead_zone_cm: float
    speed_limit_mps: float
    yaw_rate_radps: float
    restoring_force_n: float
    workspace_m: float  # |x|, |y|, |z| of any real stylus position, m (device frame)


@dataclass(frozen=True)
class Control:
    dt_s: float
    cbf_k1: float
    cbf_k2: float
    walls_are_barriers: bool
    cbf_margin_m: float
    haptic_gain_n_per_mps2: float
    force_limit_n: float
    filter: str
    velocity_tau_s: float  # the velocity tracker: u_ref = (x2d − x2) / tau (the paper: tau = dt)
    cbf_sampling: str  # "zoh": safe between ticks (docs/safety.md); "continuous": at ticks only


@dataclass(frozen=True)
class Plant:
    model: str
    lag_tau_s: float
    max_accel_mps2: float  # the brake's deceleration (the safety filter's backup), m/s²


@dataclass(frozen=True)
class Trial:
    crash_speed_mps: float
    timeout_s: float
    practice_s: float


@dataclass(frozen=True)
class Live:
    device_timeout_s: float
    abort_after_s: float


@dataclass(frozen=True)
class Design:
    trials_per_condition: int
    participants: int
    square: str


@dataclass(frozen=True)
class Condition:
    """One teleoperation condition (paper, Table I)."""

    name: str
    command: str  # "u_ref" (the human's command reaches the UAV) or "u_cbf" (the filtered one)
    haptic: bool  # whether the stylus feels Kf (u_CBF - u_ref)


@dataclass(frozen=True)
class Layout:
    max_attempts: int
    reachability_cell_m: float


@dataclass(frozen=True)
class Pilot:
    """Skill distributions of synthetic participants: each field is (mean, sd)."""

    speed_mps: tuple[float, float]
    lookahead_m: tuple[float, float]
    reaction_s: tuple[float, float]
    noise_m: tuple[float, float]
    margin_m: tuple[float, float]
    arm_stiffness_npm: tuple[float, float]
    learning: tuple[float, float]


@dataclass(frozen=True)
class View:
    """The participant's view (hsastudy's; the paper states none of it): the UAV's forward
    camera, a pinhole at camera_height_m looking along the yaw with a horizontal field of view
    fov_deg, drawn at width_px x height_px; the downward inspection camera as an inset of
    inset_width_px x inset_height_px (top right) with field of view inset_fov_deg across its
    width; frames per second fps."""

    fov_deg: float
    camera_height_m: float
    width_px: int
    height_px: int
    inset_width_px: int
    inset_height_px: int
    inset_fov_deg: float
    fps: float


@dataclass(frozen=True)
class Protocol:
    protocol: Meta
    arena: Arena
    trees: Trees
    uav: Uav
    targets: Targets
    stylus: Stylus
    control: Control
    plant: Plant
    trial: Trial
    live: Live
    design: Design
    conditions: tuple[Condition, ...]
    layout: Layout
    pilot: Pilot
    view: View

    # ---- derived quantities (not in the file) -------------------------------------------
    @property
    def contact_radius_m(self) -> float:
        """Trunk centre to UAV centre at contact: tree radius + UAV radius (paper), m."""
        return self.trees.radius_m + self.uav.radius_m

    @property
    def barrier_radius_m(self) -> float:
        """r of the barrier h = |x1 - x_o|^2 - r^2: the contact radius + control.cbf_margin_m, m
        (as `engine.geometry.barrier_radius_m` for a layout)."""
        return self.contact_radius_m + self.control.cbf_margin_m

    @property
    def kv_per_s(self) -> float:
        """Rate-mapping gain in (m/s)/m (the file states it per cm)."""
        return self.stylus.kv_mps_per_cm * 100.0

    @property
    def dead_zone_m(self) -> float:
        return self.stylus.dead_zone_cm / 100.0

    @property
    def condition_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.conditions)

    def condition(self, name: str) -> Condition:
        for c in self.conditions:
            if c.name == name:
                return c
        raise ProtocolError(
            self.protocol.name,
            [f"unknown condition {name!r}; the protocol has {', '.join(self.condition_names)}"],
        )

    @property
    def trials_per_participant(self) -> int:
        return len(self.conditions) * self.design.trials_per_condition

    def to_dict(self) -> dict:
        """The resolved protocol as plain JSON-able data, in file form (conditions as a table)."""
        out: dict[str, typing.Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "conditions":
                out["conditions"] = {
                    c.name: {"command": c.command, "haptic": c.haptic} for c in value
                }
            else:
                out[f.name] = {
                    k: list(v) if isinstance(v, tuple) else v
                    for k, v in dataclasses.asdict(value).items()
                }
        return out

    @property
    def hash(self) -> str:
        """sha256 of the canonical JSON form of every section but [pilot]: identifies the study a
        real participant takes part in, whatever the file's layout. Schedules record it and
        `run` checks it. The synthetic pilot's parameters have their own hash (`pilot_hash`),
        so tuning the pilot never locks real participants out of their schedules."""
        study = {k: v for k, v in _hash_form(self.to_dict()).items() if k != "pilot"}
        return _sha256(study)

    def matches(self, recorded_hash: str) -> bool:
        """Whether a schedule's recorded hash is this protocol's. Schedules written before the
        pilot got its own hash (hsastudy 0.1) recorded the hash of the whole file: accepted."""
        return recorded_hash in (self.hash, _sha256(_hash_form(self.to_dict())))

    @property
    def pilot_hash(self) -> str:
        """sha256 of the canonical JSON form of the [pilot] section (synthetic participants)."""
        return _sha256(self.to_dict()["pilot"])


def _sha256(data) -> str:
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


# Keys added after hsastudy 0.1: (section, key) -> (default, version that added it). A default may
# be a function of the section's other values. A file may omit them; see the module docstring.
LATER_KEYS: dict[tuple[str, str], tuple[typing.Any, str]] = {
    ("stylus", "workspace_m"): (0.2, "0.2"),
    # The paper's u_ref = (x2d − x2)/Δt: a file written before the key flies tau = its dt_s.
    ("control", "velocity_tau_s"): (lambda control: control.get("dt_s"), "0.2"),
    # A file written before the sampled-data filter flies the filter it was written for.
    ("control", "cbf_sampling"): ("continuous", "0.3"),
    ("plant", "max_accel_mps2"): (20.0, "0.3"),
    # The participant's view (a whole section; a file without it has these).
    ("view", "fov_deg"): (90.0, "0.3"),
    ("view", "camera_height_m"): (1.0, "0.3"),
    ("view", "width_px"): (1280, "0.3"),
    ("view", "height_px"): (720, "0.3"),
    ("view", "inset_width_px"): (320, "0.3"),
    ("view", "inset_height_px"): (240, "0.3"),
    ("view", "inset_fov_deg"): (90.0, "0.3"),
    ("view", "fps"): (60.0, "0.3"),
}
LATER_SECTIONS = ("view",)  # sections a file may omit (every key has its later default)


def later_default(section: str, key: str, table: dict):
    default = LATER_KEYS[(section, key)][0]
    return default(table) if callable(default) else default


def _hash_form(data: dict) -> dict:
    """The protocol's dict without the later keys that hold their default (see LATER_KEYS)."""
    out = {name: dict(table) for name, table in data.items()}
    for (section, key), _ in LATER_KEYS.items():
        table = out.get(section, {})
        if key in table and table[key] == later_default(section, key, table):
            del table[key]
    return {name: table for name, table in out.items() if table or not data[name]}
