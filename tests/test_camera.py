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
