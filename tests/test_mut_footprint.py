"""The sole's footprint rules of engine.robots.derive judged whole by mutation testing (issue 18):
each URDF shape's points against its definition, the hull's vertical extent at an x, and the
largest axis-aligned rectangle on shapes whose optimum is known. No URDF is loaded: microseconds."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from engine.errors import RobotError
from engine.robots.derive import _hull, _shape_points, _y_range, inscribed_rectangle

URDF = Path("/robots/r.urdf")


def _geom(xml: str) -> ET.Element:
    return ET.fromstring(f"<geometry>{xml}</geometry>")


def test_a_box_is_its_eight_corners():
    pts, kind = _shape_points(_geom('<box size="0.2 0.1 0.04"/>'), URDF, ())
    assert kind == "box" and pts.shape == (8, 3)
    assert sorted(map(tuple, pts)) == sorted(
        (a, b, c) for a in (-0.1, 0.1) for b in (-0.05, 0.05) for c in (-0.02, 0.02)
    )


def test_a_sphere_is_its_centre_and_radius():
    pts, kind = _shape_points(_geom('<sphere radius="0.03"/>'), URDF, ())
    assert kind == "sphere" and np.array_equal(pts, [[0.0, 0.0, 0.0, 0.03]])


def test_a_cylinder_is_two_rings_of_evenly_spaced_points_at_its_ends():
    pts, kind = _shape_points(_geom('<cylinder radius="0.05" length="0.2"/>'), URDF, ())
    assert kind == "cylinder" and pts.shape == (48, 3)
    assert np.allclose(np.hypot(pts[:, 0], pts[:, 1]), 0.05)
    assert sorted(set(np.round(pts[:, 2], 12))) == [-0.1, 0.1] and np.sum(pts[:, 2] > 0) == 24
    angles = np.sort(np.mod(np.arctan2(pts[:24, 1], pts[:24, 0]), 2 * math.pi))
    assert np.allclose(np.diff(angles), 2 * math.pi / 24) and angles[0] == pytest.approx(0.0, abs=1e-12)


def test_a_mesh_is_its_vertices_scaled_and_an_unknown_shape_none(tmp_path):
    (tmp_path / "foot.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 2 0\nv 0 0 3\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    pts, kind = _shape_points(_geom('<mesh filename="foot.obj" scale="0.1 0.2 0.5"/>'), tmp_path / "r.urdf", ())
    assert kind == "mesh foot.obj"
    assert sorted(map(tuple, np.round(pts, 12))) == sorted(
        [(0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, 0.4, 0.0), (0.0, 0.0, 1.5)]
    )
    unscaled, _ = _shape_points(_geom('<mesh filename="file://foot.obj"/>'), tmp_path / "r.urdf", ())
    assert np.allclose(np.sort(unscaled.max(axis=0)), [1.0, 2.0, 3.0])
    assert _shape_points(_geom('<mesh filename="package://nopkg/foot.obj"/>'), tmp_path / "r.urdf", (tmp_path,)) is None
    assert _shape_points(_geom("<capsule/>"), URDF, ()) is None


def _diamond():
    return np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [0.2, 0.1]])  # an inner point too


def test_the_hull_s_vertical_extent_at_an_x():
    hull = _hull(_diamond())
    assert len(hull) == 4
    assert _y_range(hull, 0.0) == pytest.approx((-1.0, 1.0))
    assert _y_range(hull, 0.5) == pytest.approx((-0.5, 0.5))
    assert _y_range(hull, -0.75) == pytest.approx((-0.25, 0.25))
    assert _y_range(hull, 1.5) == (0.0, 0.0)  # outside the hull
    square = _hull(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]]))
    # on a vertical edge: both of its ends
    assert _y_range(square, 0.0) == pytest.approx((0.0, 1.0)) and _y_range(square, 2.0) == pytest.approx((0.0, 1.0))
    assert _y_range(square, 1.3) == pytest.approx((0.0, 1.0))


@pytest.mark.parametrize(
    "points, want",
    [
        # a rectangle is its own largest rectangle
        (np.array([[0.1, -0.2], [0.5, -0.2], [0.5, 0.3], [0.1, 0.3], [0.3, 0.0]]), (0.1, 0.5, -0.2, 0.3)),
        # a diamond |x| + |y| <= 1: the square of half-side 1/2 (x trimmed by 25 % at each end)
        (_diamond(), (-0.5, 0.5, -0.5, 0.5)),
        # the diamond moved and stretched: the same rectangle moved and stretched
        (_diamond() * [0.2, 0.1] + [0.05, -0.01], (-0.05, 0.15, -0.06, 0.04)),
    ],
)
def test_the_largest_inscribed_rectangle_of_shapes_whose_optimum_is_known(points, want):
    assert inscribed_rectangle(points) == pytest.approx(want, abs=1e-12)


def test_a_right_triangle_s_rectangle_is_inside_it_and_the_best_of_the_trims():
    """x + y <= 1 over the unit corner: the optimum (1/2 x 1/2) lies beyond the trims' 25 %, so the
    best trim is the 25 % one at the hypotenuse's end, and the rectangle stays inside."""
    x0, x1, y0, y1 = inscribed_rectangle(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    assert (x0, x1, y0, y1) == pytest.approx((0.0, 0.75, 0.0, 0.25))
    assert x1 + y1 <= 1.0 + 1e-12


@pytest.mark.parametrize("points", [np.zeros((4, 2)), np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])])
def test_a_footprint_without_area_is_refused(points):
    with pytest.raises(RobotError) as e:
        inscribed_rectangle(points)
    n = len(np.unique(points, axis=0))
    assert e.value.field == "sole" and e.value.message == f"the sole's footprint has {n} distinct points: no area"


# ----------------------------------------------------------------------------- a shrunk limit's reason


def test_a_shrunk_limit_s_reason_is_its_key_s_first_problem_after_the_first_colon_cut_to_the_comment_s_length():
    from engine.robots.check import Problem
    from engine.robots.derive import REASON_CHARS, _reason

    long = "y" * (REASON_CHARS + 30)
    problems = [
        Problem("step_limits.max_yaw", "turn walk at step_limits.max_yaw: first: second"),
        Problem("step_limits.max_forward", f"forward walk at step_limits.max_forward: {long}"),
        Problem("step_limits.max_yaw", "turn walk: another"),
        Problem("posture.bend", "no colon at all"),
    ]
    assert _reason(problems, "step_limits.max_yaw") == "first: second"
    assert _reason(problems, "step_limits.max_forward") == long[:REASON_CHARS]
    assert _reason(problems, "posture.bend") == "no colon at all"


# ----------------------------------------------------------------------------- example-robot-data's folder


def test_example_robot_data_is_found_on_sys_path_without_the_distribution_s_file_list(monkeypatch, tmp_path):
    """The fallback for an install without a RECORD: the first sys.path entry holding the TALOS URDF
    under cmeel.prefix/share/example-robot-data; none: a RobotError naming the package."""
    import importlib.metadata
    import sys

    from engine.robots import registry

    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "distribution", missing)
    decoy = tmp_path / "a" / "cmeel.prefix" / "share" / "example-robot-data"
    (decoy / "robots" / "talos_data" / "robots").mkdir(parents=True)  # the folder without the URDF
    real = tmp_path / "b" / "cmeel.prefix" / "share" / "example-robot-data"
    (real / "robots" / "talos_data" / "robots").mkdir(parents=True)
    (real / "robots" / "talos_data" / "robots" / "talos_reduced.urdf").write_text("<robot/>")
    monkeypatch.setattr(sys, "path", [str(tmp_path / "a"), str(tmp_path / "b"), str(tmp_path / "c")])
    assert registry.example_robot_data_dir() == real
    monkeypatch.setattr(sys, "path", [str(tmp_path / "a")])
    with pytest.raises(RobotError) as e:
        registry.example_robot_data_dir()
    assert e.value.field == "robot"
    assert e.value.message == "TALOS needs the example-robot-data package (pip install example-robot-data)"
    # a distribution whose file list lacks the URDF (or has none) falls back to sys.path too
    monkeypatch.setattr(sys, "path", [str(tmp_path / "b")])
    monkeypatch.setattr(
        importlib.metadata, "distribution", lambda name: type("D", (), {"files": None, "locate_file": None})()
    )
    assert registry.example_robot_data_dir() == real


def test_example_robot_data_is_found_by_the_distribution_s_file_list(monkeypatch, tmp_path):
    """Three folders above the robots/ folder the distribution's TALOS URDF is in, whatever the slashes."""
    import importlib.metadata
    import sys

    from engine.robots import registry

    root = tmp_path / "site" / "cmeel.prefix" / "share" / "example-robot-data"
    urdf = root / "robots" / "talos_data" / "robots" / "talos_reduced.urdf"
    urdf.parent.mkdir(parents=True)
    urdf.write_text("<robot/>")
    rel = "cmeel.prefix\\share\\example-robot-data\\robots\\talos_data\\robots\\talos_reduced.urdf"

    class Dist:
        files = ["cmeel.prefix/share/example-robot-data/README", rel]

        def locate_file(self, f):
            return tmp_path / "site" / str(f).replace("\\", "/")

    monkeypatch.setattr(importlib.metadata, "distribution", lambda name: Dist())
    monkeypatch.setattr(sys, "path", [])
    assert registry.example_robot_data_dir() == root.resolve()
