"""Small defining equations of stratum B's helpers that the end-to-end tests do not pin (issue 18's
mutation survivors): the synthetic walk's CoM sway, the CoP of a wrench, the verdict's line, the
MCAP's footstep orientation and metadata. No robot model, no simulation: milliseconds each."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from engine.export.mcap import _yaw_quaternion, pattern_mcap
from engine.robots.params import TALOS
from engine.simulation.contact import centre_of_pressure
from engine.simulation.verdict import describe
from engine.wholebody.synthetic import synthetic_walk


def test_the_synthetic_com_sways_to_the_support_sole_by_the_sway_fraction_at_mid_swing():
    """At mid swing (u = 1/2) the CoM is the midpoint of the two stances' midpoints, moved towards
    the support sole (the foot that does not move) by ``sway`` of the way: the sway profile
    sin^3(pi w) is 1 there and the blend 1/2, so the CoM window is centred on the swing."""
    ss, ds, stand, T, sway = 0.7, 0.1, 0.3, 0.005, 0.6
    w = synthetic_walk(
        TALOS, steps=4, stride=0.15, turn=0.1, single_support=ss, double_support=ds, stand=stand, sway=sway
    )
    period = ss + ds
    for k in range(1, 5):
        mover, support = ("right", "left") if k % 2 == 1 else ("left", "right")
        i_mid = int(round((stand + (k - 1) * period + ds + ss / 2) / T))
        before, after = int(round((stand + (k - 1) * period) / T)), int(round((stand + k * period) / T))
        m_a = 0.5 * (w.feet["left"][before, :2] + w.feet["right"][before, :2])
        m_b = 0.5 * (w.feet["left"][after, :2] + w.feet["right"][after, :2])
        p_sup = w.feet[support][i_mid, :2]
        assert np.array_equal(w.feet[support][before], w.feet[support][after])  # the support foot stays put
        assert not np.allclose(w.feet[mover][before, :2], w.feet[mover][after, :2])
        mid = 0.5 * (m_a + m_b)
        assert np.allclose(w.com[i_mid, :2], mid + sway * (p_sup - mid), atol=1e-9), k


def test_the_centre_of_pressure_of_one_wrench_and_of_a_batch():
    """CoP on z = 0 of a wrench about the origin: (-N_y / F_z, N_x / F_z), for any leading shape;
    NaN without a normal force."""
    f, n = np.array([1.0, -2.0, 400.0]), np.array([8.0, -12.0, 0.5])
    assert np.allclose(centre_of_pressure(f, n), [12.0 / 400.0, 8.0 / 400.0])
    rng = np.random.default_rng(3)
    force = rng.normal(0.0, 1.0, (2, 5, 3)) + [0.0, 0.0, 300.0]
    moment = rng.normal(0.0, 10.0, (2, 5, 3))
    cop = centre_of_pressure(force, moment)
    assert cop.shape == (2, 5, 2)
    assert np.allclose(cop[..., 0], -moment[..., 1] / force[..., 2])
    assert np.allclose(cop[..., 1], moment[..., 0] / force[..., 2])
    force[1, 2, 2] = 0.0
    assert np.isnan(centre_of_pressure(force, moment)[1, 2]).all()


@pytest.mark.parametrize(
    "sim, line",
    [
        ({"verdict": "walked"}, "walked"),
        ({"verdict": "drifted", "drift_reason": "the left sole is 40 mm off"}, "drifted: the left sole is 40 mm off"),
        ({"verdict": "fell", "fall_time": 1.234, "fall_reason": "tilt"}, "fell at 1.23 s: tilt"),
        ({"verdict": "fell", "fall_reason": "height"}, "fell: height"),
        ({"walked": True}, "walked"),  # a part written before the verdict field: its flag decides
        ({"walked": False, "fall_time": 2.0, "fall_reason": "slip"}, "fell at 2.00 s: slip"),
    ],
)
def test_the_verdict_line_follows_the_verdict_field(sim, line):
    assert describe(sim) == line


@pytest.mark.parametrize("yaw", [0.3, -1.2, 2.5, math.pi])
def test_a_footstep_s_orientation_is_the_unit_quaternion_of_its_yaw_about_z(yaw):
    q = _yaw_quaternion(yaw)
    assert (q["x"], q["y"]) == (0.0, 0.0)
    assert math.isclose(q["z"] ** 2 + q["w"] ** 2, 1.0)
    # rotating the x axis by q gives (cos yaw, sin yaw)
    assert math.isclose(q["w"] ** 2 - q["z"] ** 2, math.cos(yaw), abs_tol=1e-12)
    assert math.isclose(2 * q["w"] * q["z"], math.sin(yaw), abs_tol=1e-12)


def test_an_mcap_of_a_pattern_without_robot_or_engine_names_them_empty():
    """The file has no profile (plain JSON channels, not ROS) and its ``quadgait`` metadata says
    what the pattern says, an empty name where the pattern has none (not "None")."""
    t = np.arange(3) * 0.01
    pattern = {
        "t": t.tolist(),
        "com": [[0.0, 0.0, 0.8]] * 3,
        "zmp": [[0.0, 0.0]] * 3,
        "footsteps": [{"side": "left", "x": 0.0, "y": 0.1, "yaw": 0.0}],
        "sampling_period": 0.01,
    }
    reader = make_reader(io.BytesIO(pattern_mcap(pattern)))
    assert reader.get_header().profile == ""
    (meta,) = list(reader.iter_metadata())
    assert meta.name == "quadgait"
    assert meta.metadata == {"robot": "", "engine": "", "sampling_period": "0.01"}


def test_a_simulation_of_a_pattern_without_joints_or_of_another_robot_says_what_to_change():
    from types import SimpleNamespace

    from engine.errors import ParameterError
    from engine.simulation.pipeline import add_simulation

    robot = SimpleNamespace(name="talos")
    with pytest.raises(ParameterError) as e:
        add_simulation(SimpleNamespace(joints=None, robot="talos"), robot)
    assert e.value.field == "include" and "(include 'joints')" in e.value.message
    with pytest.raises(ParameterError) as e:
        add_simulation(SimpleNamespace(joints=object(), robot="g1"), robot)
    assert e.value.field == "robot" and e.value.message == "the pattern is for robot 'g1', not 'talos'"


def test_mcap_messages_are_numbered_per_channel_from_zero():
    t = np.arange(4) * 0.01
    pattern = {
        "t": t.tolist(),
        "com": [[0.0, 0.0, 0.8]] * 4,
        "zmp": [[0.0, 0.0]] * 4,
        "footsteps": [
            {"side": "left", "x": 0.0, "y": 0.1, "yaw": 0.0},
            {"side": "right", "x": 0.1, "y": -0.1, "yaw": 0.0},
        ],
    }
    reader = make_reader(io.BytesIO(pattern_mcap(pattern)))
    per: dict[str, list[int]] = {}
    for _, channel, m in reader.iter_messages(log_time_order=False):
        per.setdefault(channel.topic, []).append(m.sequence)
    assert per == {"/com": [0, 1, 2, 3], "/zmp/model": [0, 1, 2, 3], "/footsteps": [0, 1]}


def test_an_export_of_something_that_is_not_a_pattern_says_so():
    from engine.errors import ExportError
    from engine.export.parts import require

    with pytest.raises(ExportError) as e:
        require({"detail": "not found"}, "com", "csv")
    assert (
        e.value.message
        == "format 'csv' needs the pattern's 'com', which this result lacks (it is not a walking pattern)"
    )
    with pytest.raises(ExportError) as e:
        require({"t": [0.0]}, "joints", "csv", "; hint")
    assert e.value.message == "format 'csv' needs the pattern's 'joints', which this result lacks; hint"


def test_the_redraw_summary_counts_per_family_and_per_reason():
    from engine.identification.dataset import redraw_summary

    redraws = [
        {"family": "straight", "stage": "plan", "reason": "too long"},
        {"family": "straight", "stage": "walk", "reason": "fell"},
        {"family": "turn", "stage": "plan", "reason": "too long"},
    ]
    assert redraw_summary(redraws) == {
        "count": 3,
        "by_family": {"straight": 2, "turn": 1},
        "by_reason": {"plan: too long": 2, "walk: fell": 1},
    }


def test_a_robot_is_referenced_by_name_if_built_in_else_by_its_file():
    from types import SimpleNamespace

    from engine.identification.dataset import robot_reference

    assert robot_reference(SimpleNamespace(name="talos", source="builtin")) == "talos"
    assert robot_reference(SimpleNamespace(name="g1", source="/robots/g1.toml")) == "/robots/g1.toml"
    assert robot_reference(SimpleNamespace(name="talos")) == "talos"  # an object without a source: built in


def test_a_walk_context_is_sent_to_a_worker_without_the_caller_s_robot():
    """Pickled (what a Ray actor receives), the context names the robot and leaves the caller's
    loaded robot behind: the worker loads its own from the name."""
    import pickle

    from engine.identification.dataset import WalkContext

    ctx = WalkContext("talos", local=object())
    back = pickle.loads(pickle.dumps(ctx))
    assert back == ctx and back.local is None and vars(back) == {"robot": "talos", "frame": ctx.frame, "local": None}


def test_the_variance_explained_is_about_each_axis_s_own_mean():
    """evaluate's share of the residual's variance the second block accounts for: 1 - sum |e - mean e|^2 /
    sum |r - mean r|^2, the means per axis (an offset between the axes is no variance); on weighted samples only."""
    from types import SimpleNamespace

    from engine.identification.fit import evaluate

    rng = np.random.default_rng(5)
    n = 200
    r = rng.normal(0.0, 0.01, (n, 2)) + [0.05, -0.03]  # the axes' residuals about different means
    corr = 0.8 * (r - [0.05, -0.03])
    weight = np.ones(n)
    weight[:10] = 0.0
    walk = SimpleNamespace(u=None, x1=None, frame=None, weight=weight, residual=r)
    model = SimpleNamespace(frame=None, correction=lambda u, x1, frame: (None, corr))
    out = evaluate(model, [walk])
    sel = weight > 0
    rs, es = r[sel], (r - corr)[sel]
    want = 1.0 - np.sum((es - es.mean(0)) ** 2) / np.sum((rs - rs.mean(0)) ** 2)
    assert out["variance_explained"] == pytest.approx(want, rel=1e-12) and out["samples"] == n - 10
    assert out["cart_table_rms_x"] == pytest.approx(np.sqrt(np.mean(rs[:, 0] ** 2)))


@pytest.mark.parametrize("asked", [None, False, True])
def test_the_whole_body_uses_the_yaw_compensation_asked_for_or_the_default(monkeypatch, asked):
    from types import SimpleNamespace

    from engine.wholebody import pipeline

    seen = []

    class Stop(Exception):
        pass

    def solve_ik(robot, com, feet, *, yaw_compensation, **kw):
        seen.append(yaw_compensation)
        raise Stop  # the IK itself is not the point here

    monkeypatch.setattr(pipeline, "solve_ik", solve_ik)
    pattern = SimpleNamespace(com=None, sampling_period=0.005)
    timeline = SimpleNamespace(feet=None, footstep_index=None)
    with pytest.raises(Stop):
        pipeline.add_wholebody(pattern, timeline, object(), yaw_compensation=asked)
    assert seen == [pipeline.YAW_COMPENSATION if asked is None else asked]
