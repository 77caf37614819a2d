"""The participant's picture of the forest: the UAV's forward camera and its inspection inset.

Pure and headless: `render` turns a layout and a pose into an RGB image (numpy, H x W x 3
uint8); the window (`hsastudy.cli.view`) only shows it. The forward camera is a pinhole at
the view's camera height, looking along the UAV's yaw, with the protocol's horizontal field of
view; square pixels, so the focal length is f = (W/2) / tan(fov/2) pixels both ways and the
horizon is the image's middle. The trees are vertical cylinders on flat ground and the arena's
walls vertical planes, so one ray per image column is exact: each column's ray finds the nearest
trunk or wall, whose image spans from the ground line to its top at the perpendicular depth
(no fish-eye). A tree of radius r at distance d straight ahead is 2·f·tan(asin(r/d)) pixels
wide at the horizon. Targets are markers, a striped pole with a flag at its top that never
reaches the camera's height (visible from afar, below the horizon; plain green once inspected),
standing in a disc of the inspection radius on the ground. The inset (top right) is the
downward camera: the ground below the UAV, the target disc when the UAV is over it, a cross at
the point straight below. Nothing in the picture depends on the condition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from hsastudy.study.layout import Layout
from hsastudy.study.protocol import Protocol
from hsastudy.study.protocol_rules import TREE_HEIGHT_M
from hsastudy.vocab import EventKind, Outcome

WALL_HEIGHT_M = 2.0  # the arena's walls (ours)
# A target's marker (ours): a thin striped pole with a flag (a short, wider drum) at its top,
# standing in the target's disc. Its top is MARKER_SHARE of the camera's height, so it is seen
# from afar, below the horizon, and never stands in front of the camera's eye: a UAV hovering
# over a target looks over it (a 2 m post there was a red and white slab across the picture).
MARKER_SHARE = 0.6
POST_RADIUS_M = 0.03
FLAG_RADIUS_M = 0.12
FLAG_SHARE = 0.25  # the flag: the top quarter of the marker's height
STRIPE_M = 0.1  # the bands of an uninspected target's pole
SUN = (math.cos(2.4), math.sin(2.4))  # the light's direction in the ground plane (world frame)
FOG_M = 30.0  # distance over which colours fade halfway to the horizon's
SKY_TOP, SKY_HORIZON = (95, 145, 215), (200, 220, 240)
GRASS = ((92, 140, 70), (80, 126, 60))  # the ground's 1 m checks
BARK = (110, 80, 55)
WALL = (170, 170, 165)
TARGET = (225, 55, 35)  # uninspected: red (and white bands on its post)
BAND = (245, 245, 245)
INSPECTED = (40, 160, 90)  # inspected: green, plain
BORDER = (250, 250, 250)


@dataclass(frozen=True)
class Camera:
    """The view's cameras (`protocol_model.View`), sizes in pixels, angles in degrees, metres."""

    width_px: int
    height_px: int
    fov_deg: float
    camera_height_m: float
    inset_width_px: int
    inset_height_px: int
    inset_fov_deg: float
    target_radius_m: float

    @classmethod
    def from_protocol(cls, p: Protocol, size: tuple[int, int] | None = None) -> Camera:
        """size: (width, height) instead of the protocol's (the inset scales with it)."""
        v = p.view
        w, h = size or (v.width_px, v.height_px)
        scale = w / v.width_px
        return cls(w, h, v.fov_deg, v.camera_height_m,
                   max(16, round(v.inset_width_px * scale)),
                   max(16, round(v.inset_height_px * h / v.height_px)),
                   v.inset_fov_deg, p.targets.inspect_radius_m)  # fmt: skip

    @property
    def focal_px(self) -> float:
        return (self.width_px / 2) / math.tan(math.radians(self.fov_deg) / 2)


def render(
    camera: Camera,
    layout: Layout,
    x_m: float,
    y_m: float,
    yaw_rad: float,
    inspected=(),
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The participant's picture at pose (x, y, yaw) (world frame; m, rad): the forward camera
    with the inspection inset in its top right corner (rows 0..inset_height_px, the last
    inset_width_px columns). inspected: indices of the targets inspected.
    Returns (height_px, width_px, 3) uint8 RGB: a view of a column-major (width, height, 3)
    buffer (`out` if given: what pygame's surfarray blits directly)."""
    h, w = camera.height_px, camera.width_px
    img = np.empty((w, h, 3), np.uint8) if out is None else out
    done = np.zeros(len(layout.targets), np.bool_)
    for i in inspected:
        done[int(i)] = True
    trees = np.ascontiguousarray(layout.trees, dtype=np.float64).reshape(-1, 2)
    targets = np.ascontiguousarray(layout.targets, dtype=np.float64).reshape(-1, 2)
    aw, ah = layout.arena_m
    _forward(img, x_m, y_m, yaw_rad, camera.focal_px, camera.camera_height_m, trees,
             layout.tree_radius_m, targets, done, camera.target_radius_m, aw, ah)  # fmt: skip
    iw, ih = camera.inset_width_px, camera.inset_height_px
    _inset(img, 0, w - iw, ih, iw, x_m, y_m, yaw_rad, camera.camera_height_m,
           math.radians(camera.inset_fov_deg), trees, layout.tree_radius_m, targets, done,
           camera.target_radius_m, aw, ah)  # fmt: skip
    return img.transpose(1, 0, 2)


class LoggedFlight:
    """A trial log as pictures: its layout, and at trial time t (s) the tick shown (the first
    at or after t, the last after the end), the pose and the targets inspected by then.
    trial, ticks, events: a `mcaplog.TrialLog`'s (ticks: arrays, at least one tick)."""

    def __init__(self, trial: dict, ticks: dict, events: list[dict]):
        self.layout = Layout.from_dict(trial["layout"])
        self.t_s = np.asarray(ticks["t_s"], float)
        self.pos = np.asarray(ticks["pos_m"], float).reshape(-1, 2)
        self.yaw = np.asarray(ticks["yaw_rad"], float)
        self.inspections = [
            (e["t_s"], e["target"]) for e in events if e["kind"] == EventKind.INSPECT
        ]
        self.ending = ending_text(events, len(self.layout.targets))

    def frame(self, t: float) -> tuple[int, tuple[float, float, float], list[int]]:
        """(tick index, (x m, y m, yaw rad), inspected targets) at trial time t."""
        k = min(len(self.t_s) - 1, int(np.searchsorted(self.t_s, t)))
        pose = (float(self.pos[k, 0]), float(self.pos[k, 1]), float(self.yaw[k]))
        return k, pose, [target for when, target in self.inspections if when <= t]


def ending_text(events: list[dict], n_targets: int) -> str:
    """How a logged trial ended, in words (shown at the end of a playback): its trial_end
    outcome and reason, the crash's speed, the targets inspected; "the log ends before the
    trial did" for a truncated log."""
    ends = [e for e in events if e["kind"] == EventKind.TRIAL_END]
    seen = sum(e["kind"] == EventKind.INSPECT for e in events)
    targets = f"{seen} of {n_targets} targets inspected"
    if not ends:
        return f"the log ends before the trial did ({targets})"
    outcome, reason = ends[-1].get("outcome"), ends[-1].get("reason")
    if outcome == Outcome.CRASH:
        crash = [e for e in events if e["kind"] == EventKind.CRASH]
        speed = crash[-1].get("normal_speed_mps") if crash else None
        at = f" at {speed:.2f} m/s" if isinstance(speed, float) else ""
        return f"crashed into a trunk{at} ({targets})"
    if outcome == Outcome.SUCCESS:
        return f"{Outcome.SUCCESS}: every target inspected ({seen} of {n_targets})"
    if outcome == Outcome.TIMEOUT:
        return f"timed out ({targets})"
    why = f" ({reason})" if reason else ""
    return f"{Outcome.ABORTED}{why} ({targets})"


@njit(cache=True, fastmath=True)
def _fog(c, dist):
    """A colour (r, g, b floats) faded toward the horizon's with distance (m)."""
    k = 1.0 - math.exp(-dist * 0.6931 / FOG_M)
    h = SKY_HORIZON
    return (c[0] + (h[0] - c[0]) * k, c[1] + (h[1] - c[1]) * k, c[2] + (h[2] - c[2]) * k)


@njit(cache=True, fastmath=True)
def _scale(c, k):
    return (c[0] * k, c[1] * k, c[2] * k)


@njit(cache=True, fastmath=True)
def _ground(gx, gy, targets, done, disc_r):
    """The ground's colour at (gx, gy): checks, and the target discs."""
    for j in range(targets.shape[0]):
        dx, dy = gx - targets[j, 0], gy - targets[j, 1]
        if dx * dx + dy * dy < disc_r * disc_r:
            return INSPECTED if done[j] else TARGET
    return GRASS[(int(math.floor(gx)) + int(math.floor(gy))) & 1]


@njit(cache=True, fastmath=True)
def _ray_cylinders(ox, oy, dx, dy, centres, r):
    """(distance, index) of the nearest cylinder a ray from outside them meets; (inf, -1)."""
    best, hit = np.inf, -1
    for i in range(centres.shape[0]):
        cx, cy = centres[i, 0] - ox, centres[i, 1] - oy
        b = cx * dx + cy * dy
        c2 = cx * cx + cy * cy - r * r
        disc = b * b - c2
        if c2 > 0.0 and disc >= 0.0:
            t = b - math.sqrt(disc)
            if 0.0 < t < best:
                best, hit = t, i
    return best, hit


@njit(cache=True, fastmath=True)
def _ray_walls(ox, oy, dx, dy, aw, ah):
    """(distance, coordinate along the wall) where a ray from inside the arena meets a wall."""
    best, along = np.inf, 0.0
    for bound, o, d, other_o, other_d in ((aw, ox, dx, oy, dy), (0.0, ox, dx, oy, dy),
                                          (ah, oy, dy, ox, dx), (0.0, oy, dy, ox, dx)):  # fmt: skip
        if d != 0.0:
            t = (bound - o) / d
            if 0.0 < t < best:
                best, along = t, other_o + t * other_d
    return best, along


@njit(cache=True, fastmath=True)
def _forward(img, ox, oy, yaw, f, cam_h, trees, tree_r, targets, done, disc_r, aw, ah):
    """The forward camera into img (width, height, 3), one ray per column."""
    wid, hgt = img.shape[0], img.shape[1]
    mid = hgt / 2.0
    for c in range(wid):
        a = math.atan2(wid / 2.0 - (c + 0.5), f)
        th = yaw + a
        dx, dy = math.cos(th), math.sin(th)
        ca = math.cos(a)
        t_tree, i_tree = _ray_cylinders(ox, oy, dx, dy, trees, tree_r)
        t_wall, along = _ray_walls(ox, oy, dx, dy, aw, ah)
        t_post, i_post = _ray_cylinders(ox, oy, dx, dy, targets, POST_RADIUS_M)
        t_flag, i_flag = _ray_cylinders(ox, oy, dx, dy, targets, FLAG_RADIUS_M)
        if t_tree < t_wall:
            t_solid, top_m = t_tree, TREE_HEIGHT_M
            px, py = ox + t_tree * dx - trees[i_tree, 0], oy + t_tree * dy - trees[i_tree, 1]
            nx, ny = px / tree_r, py / tree_r
            shade = 0.35 + 0.65 * max(0.0, nx * SUN[0] + ny * SUN[1])
            stripe = 0.88 if int(math.floor((math.atan2(ny, nx) + math.pi) * 6.0)) & 1 else 1.0
            solid = _scale(BARK, shade * stripe)
        else:
            t_solid, top_m = t_wall, WALL_HEIGHT_M
            solid = _scale(WALL, 0.9 if int(math.floor(along)) & 1 else 1.0)
        z_solid = t_solid * ca
        solid = _fog(solid, t_solid)
        top = mid - f * (top_m - cam_h) / z_solid
        bottom = mid + f * cam_h / z_solid
        marker_top = MARKER_SHARE * cam_h
        flag_bottom = (1.0 - FLAG_SHARE) * marker_top
        post = t_post < t_solid
        z_post, p_top, p_bottom = 1.0, 0.0, -1.0
        if post:  # the pole, from the ground to the flag
            z_post = t_post * ca
            p_top = mid + f * (cam_h - flag_bottom) / z_post
            p_bottom = mid + f * cam_h / z_post
        flag = t_flag < t_solid
        z_flag, f_top, f_bottom = 1.0, 0.0, -1.0
        if flag:  # the flag's drum, seen where the ray meets it
            z_flag = t_flag * ca
            f_top = mid + f * (cam_h - marker_top) / z_flag
            f_bottom = mid + f * (cam_h - flag_bottom) / z_flag
        for r in range(hgt):
            yc = r + 0.5
            if flag and f_top <= yc < f_bottom:
                col = _fog(INSPECTED if done[i_flag] else TARGET, t_flag)
            elif post and p_top <= yc < p_bottom:
                if done[i_post]:
                    col = INSPECTED
                else:
                    height = cam_h + (mid - yc) * z_post / f
                    col = BAND if int(math.floor(height / STRIPE_M)) & 1 else TARGET
                col = _fog(col, t_post)
            elif top <= yc < bottom:
                col = solid
            elif yc < mid:
                k = yc / mid
                col = (SKY_TOP[0] + (SKY_HORIZON[0] - SKY_TOP[0]) * k,
                       SKY_TOP[1] + (SKY_HORIZON[1] - SKY_TOP[1]) * k,
                       SKY_TOP[2] + (SKY_HORIZON[2] - SKY_TOP[2]) * k)  # fmt: skip
            else:
                dist = f * cam_h / (yc - mid) / ca
                g = _ground(ox + dist * dx, oy + dist * dy, targets, done, disc_r)
                col = _fog(g, dist)
            img[c, r, 0], img[c, r, 1], img[c, r, 2] = col[0], col[1], col[2]


@njit(cache=True, fastmath=True)
def _inset(img, y0, x0, ih, iw, ox, oy, yaw, cam_h, fov, trees, tree_r, targets, done, disc_r,
           aw, ah):  # fmt: skip
    """The downward camera into img[x0:x0+iw, y0:y0+ih] (img: width, height, 3), with a border
    and a centre cross: image up is the UAV's forward, image left its left."""
    s = 2.0 * cam_h * math.tan(fov / 2.0) / iw  # metres per pixel on the ground
    cy, sy = math.cos(yaw), math.sin(yaw)
    reach = 0.5 * s * math.hypot(iw, ih) + tree_r  # trunks farther than this are not in it
    near = np.empty((trees.shape[0], 2))
    n_near = 0
    for k in range(trees.shape[0]):
        if math.hypot(trees[k, 0] - ox, trees[k, 1] - oy) < reach:
            near[n_near, 0], near[n_near, 1] = trees[k, 0], trees[k, 1]
            n_near += 1
    for i in range(ih):
        fwd = (ih / 2.0 - (i + 0.5)) * s
        for j in range(iw):
            left = (iw / 2.0 - (j + 0.5)) * s
            gx = ox + fwd * cy - left * sy
            gy = oy + fwd * sy + left * cy
            if i < 2 or j < 2 or i >= ih - 2 or j >= iw - 2:
                col = BORDER
            elif (abs(i - ih // 2) < 1 and abs(j - iw // 2) < 8) or (
                abs(j - iw // 2) < 1 and abs(i - ih // 2) < 8
            ):
                col = BORDER
            elif gx < 0.0 or gy < 0.0 or gx > aw or gy > ah:
                col = WALL
            else:
                col = _ground(gx, gy, targets, done, disc_r)
                for k in range(n_near):
                    dx, dy = gx - near[k, 0], gy - near[k, 1]
                    if dx * dx + dy * dy < tree_r * tree_r:
                        col = BARK
            img[x0 + j, y0 + i, 0], img[x0 + j, y0 + i, 1], img[x0 + j, y0 + i, 2] = col


def warm_up() -> None:
    """Compile (or load from the cache) the view's kernels now."""
    lay = Layout((10.0, 10.0), np.array([[5.0, 5.0]]), 0.2, 0.25, np.array([[2.0, 2.0]]),
                 (1.0, 1.0, 0.0))  # fmt: skip
    render(Camera(64, 48, 90.0, 1.0, 16, 16, 90.0, 0.5), lay, 1.0, 1.0, 0.0)
