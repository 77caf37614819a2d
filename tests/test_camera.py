"""The participant's view against the pinhole model: widths, what is in and out of view, the
inspection inset, and how an inspected target looks."""

import math

import numpy as np
import pytest

from hsastudy.study.layout import Layout
from hsastudy.view.camera import INSPECTED, TARGET, Camera, render


def one_tree(x, y, r, targets=()):
    return Layout(
        arena_m=(60.0, 40.0),
        trees=np.array([[x, y]], float).reshape(-1, 2),
        tree_radius_m=r,
        uav_radius_m=0.25,
        targets=np.array(targets, float).reshape(-1, 2),
        start=(5.0, 20.0, 0.0),
    )


def no_tree(targets=()):
    return Layout((60.0, 40.0), np.zeros((0, 2)), 0.3, 0.25,
                  np.array(targets, float).reshape(-1, 2), (5.0, 20.0, 0.0))  # fmt: skip


@pytest.fixture(scope="module")
def cam(protocol):
    return Camera.from_protocol(protocol)


def test_the_view_takes_the_protocols_field_of_view_and_size(protocol, cam):
    assert (cam.width_px, cam.height_px) == (protocol.view.width_px, protocol.view.height_px)
    assert cam.focal_px == pytest.approx(640 / math.tan(math.radians(45)))  # 1280 px, 90°
    small = Camera.from_protocol(protocol, (640, 360))
    assert small.focal_px == pytest.approx(cam.focal_px / 2)  # same field of view, half the size


@pytest.mark.parametrize(
    "r, d, fov",
    [
        (0.3, 2.0, 90.0),
        (0.3, 5.0, 90.0),
        (0.5, 12.0, 90.0),
        (0.25, 3.0, 60.0),
        (0.4, 1.2, 110.0),
    ],  # fmt: skip
)
def test_a_tree_straight_ahead_is_as_wide_as_the_pinhole_model_says(protocol, r, d, fov):
    cam = Camera(1280, 720, fov, protocol.view.camera_height_m, 320, 240, 90.0, 0.5)
    x, y = 5.0, 20.0
    with_tree = render(cam, one_tree(x + d, y, r), x, y, 0.0)
    without = render(cam, no_tree(), x, y, 0.0)
    row = cam.height_px // 2  # the horizon
    covered = np.any(with_tree[row] != without[row], axis=1)
    expected = 2 * cam.focal_px * math.tan(math.asin(r / d))
    assert abs(int(covered.sum()) - expected) <= 3
    cols = np.flatnonzero(covered)  # one block, centred on the image's middle
    assert cols[-1] - cols[0] + 1 == covered.sum()
    assert abs((cols[0] + cols[-1] + 1) / 2 - cam.width_px / 2) <= 1.0


def test_a_tree_is_not_in_the_forward_view_once_the_uav_turns_away(cam):
    x, y = 5.0, 20.0
    lay = one_tree(x + 3.0, y, 0.3)
    for yaw in (math.pi / 2, -math.pi / 2, math.pi):
        a = render(cam, lay, x, y, yaw)
        b = render(cam, no_tree(), x, y, yaw)
        assert np.array_equal(a, b)
    half_fov = math.radians(cam.fov_deg) / 2
    inside = render(cam, lay, x, y, half_fov - 0.2)  # still just inside the field of view
    assert not np.array_equal(inside, render(cam, no_tree(), x, y, half_fov - 0.2))


def inset(cam, img):
    return img[: cam.inset_height_px, cam.width_px - cam.inset_width_px :]  # the top right corner


def count(img, colour):
    return int(np.all(img == np.array(colour, np.uint8), axis=-1).sum())


def test_a_target_below_the_uav_is_in_the_inset_and_not_from_3_m_away(cam):
    target = (20.0, 20.0)
    lay = no_tree([target])
    over = render(cam, lay, *target, 0.3)
    assert (
        count(inset(cam, over), TARGET)
        > 0.3
        * math.pi
        * 0.5**2
        / (
            2
            * cam.camera_height_m
            * math.tan(math.radians(cam.inset_fov_deg) / 2)
            / cam.inset_width_px
        )
        ** 2
    )  # most of the 0.5 m disc, in ground pixels
    for dx, dy in ((3.0, 0.0), (0.0, 3.0), (-3.0, 0.0), (2.1, 2.1)):
        away = render(cam, lay, target[0] + dx, target[1] + dy, 0.3)
        assert count(inset(cam, away), TARGET) == 0


def test_an_inspected_target_is_drawn_differently(cam):
    target = (12.0, 20.0)
    lay = no_tree([target])
    before = render(cam, lay, 5.0, 20.0, 0.0)
    after = render(cam, lay, 5.0, 20.0, 0.0, inspected=[0])

    def red(img):  # the red of an uninspected target, faded or not by distance
        rgb = img.astype(int)
        return int(((rgb[..., 0] > rgb[..., 1] + 60) & (rgb[..., 0] > rgb[..., 2] + 60)).sum())

    assert red(before) > 100 and red(after) == 0
    assert np.any(before != after, axis=-1).sum() > 100
    over = render(cam, lay, *target, 0.0, inspected=[0])
    assert count(inset(cam, over), INSPECTED) > 0 and count(inset(cam, over), TARGET) == 0


def _red_or_white(img: np.ndarray) -> np.ndarray:
    """Pixels of a target's red (faded or not) or its white bands."""
    rgb = img.astype(int)
    red = (rgb[..., 0] > rgb[..., 1] + 60) & (rgb[..., 0] > rgb[..., 2] + 60)
    return red | (rgb.min(axis=-1) > 230)


def test_hovering_over_a_target_nothing_red_or_white_at_the_horizon_in_the_middle(protocol, cam):
    """A marker's top is below the camera: hovering over a target, the UAV looks over its
    marker (a 2 m post there was a red and white slab across a third of the picture). Every
    marker stays below the horizon by 0.4·f/d ≥ 8.8 px at the arena's 29 m diagonal: the
    horizon's rows ±8 px hold nothing red or white, whatever the yaw, for every target of the
    shipped protocol's layouts, hovering anywhere within the pilot's 0.3 m."""
    from hsastudy.study.layout import generate_layout

    h, w = cam.height_px, cam.width_px
    rng = np.random.default_rng(5)
    for seed in range(4):
        lay = generate_layout(1000 + seed, protocol)
        for k, (tx, ty) in enumerate(lay.targets):
            for yaw in np.linspace(-math.pi, math.pi, 6, endpoint=False):
                off = rng.uniform(-0.2, 0.2, 2)
                for done in ((), (k,)):
                    img = render(cam, lay, tx + off[0], ty + off[1], yaw, inspected=done)
                    band = img[h // 2 - 8 : h // 2 + 9, w // 3 : 2 * w // 3]
                    assert not _red_or_white(band).any(), (seed, k, yaw)


def test_a_marker_ahead_is_seen_below_the_horizon_and_never_above_it(cam):
    target = (12.0, 20.0)
    img = render(cam, no_tree([target]), 5.0, 20.0, 0.0)
    marked = _red_or_white(img[:, : cam.width_px - cam.inset_width_px])
    rows = np.flatnonzero(marked.any(axis=1))
    assert len(rows) > 10  # seen from 7 m
    # the marker's top, 0.6 of the camera's height, at 7 m: f·0.4/7 px below the horizon
    top = cam.height_px / 2 + cam.focal_px * (1 - 0.6) * cam.camera_height_m / 7.0
    assert rows.min() >= math.floor(top) - 1


def test_the_ending_says_how_the_trial_ended():
    from hsastudy.view.camera import ending_text

    inspect = [{"kind": "inspect", "t_s": 1.0, "target": 0}]
    crash = inspect + [
        {"kind": "contact_begin", "t_s": 2.0},
        {"kind": "crash", "t_s": 2.0, "normal_speed_mps": 2.19},
        {"kind": "trial_end", "t_s": 2.0, "outcome": "crash"},
    ]
    assert ending_text(crash, 4) == "crashed into a trunk at 2.19 m/s (1 of 4 targets inspected)"
    aborted = [*inspect, {"kind": "trial_end", "t_s": 3.0, "outcome": "aborted",
                          "reason": "device_lost"}]  # fmt: skip
    assert ending_text(aborted, 4) == "aborted (device_lost) (1 of 4 targets inspected)"
    assert ending_text(inspect, 4) == "the log ends before the trial did (1 of 4 targets inspected)"
