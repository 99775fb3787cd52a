"""engine.errors judged whole (docs/results.md "tests", session 9, mut9a): each error's message (the facts it must
name), its field, its evidence dict exactly (always-there and set-only attributes), and its pickled copy (a worker
process sends the exception itself)."""

from __future__ import annotations

import dataclasses
import math
import pickle

import pytest

from engine import errors as E


def roundtrip(e):
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is type(e) and back.args == e.args and back.__dict__ == e.__dict__
    assert back.evidence() == e.evidence()
    return back


def test_the_root_and_plan_errors_carry_message_field_and_footstep_only_when_set():
    e = E.EngineError("bad", field="x.y")
    assert (str(e), e.message, e.field, e.evidence()) == ("bad", "bad", "x.y", {"message": "bad", "field": "x.y"})
    assert E.EngineError("bad").evidence() == {"message": "bad"}
    p = E.PlanError("too far", field="footsteps[3]", footstep=3)
    assert p.evidence() == {"message": "too far", "field": "footsteps[3]", "footstep": 3}
    assert E.PlanError("no", footstep=0).evidence() == {"message": "no", "footstep": 0}  # 0 is set
    assert E.PlanError("no").evidence() == {"message": "no"}
    roundtrip(p)
    assert E.CancelledError("stopped").evidence() == {"message": "stopped"}


def test_an_envelope_error_names_its_bound_limit_value_unit_and_engine_when_set():
    e = E.EnvelopeError(
        "fast", bound="max_forward_speed", limit=0.4, value=0.5, unit="m/s", field="footsteps[2]", footstep=2
    )
    assert isinstance(e, E.PlanError)
    assert e.evidence() == {
        "message": "fast",
        "field": "footsteps[2]",
        "bound": "max_forward_speed",
        "limit": 0.4,
        "value": 0.5,
        "unit": "m/s",
        "footstep": 2,
    }
    e2 = E.EnvelopeError("fast", bound="b", limit=1.0, value=2.0, unit="s", engine="online2")
    assert e2.evidence()["engine"] == "online2" and "footstep" not in e2.evidence()
    roundtrip(e2)


def test_an_option_error_is_a_parameter_error_of_options_dot_its_name():
    e = E.OptionError("eps", "eps must be ...", bound="a number in [0, 1]", minimum=0.0, maximum=1.0, setting="max_eps")
    assert isinstance(e, E.ParameterError) and e.field == "options.eps"
    assert e.evidence() == {
        "message": "eps must be ...",
        "field": "options.eps",
        "option": "eps",
        "bound": "a number in [0, 1]",
        "minimum": 0.0,
        "maximum": 1.0,
        "setting": "max_eps",
    }
    c = E.OptionError("mode", "m", bound="one of a, b", choices=["a", "b"])
    assert c.evidence() == {
        "message": "m",
        "field": "options.mode",
        "option": "mode",
        "bound": "one of a, b",
        "choices": ["a", "b"],
    }
    roundtrip(c)


@pytest.mark.parametrize("cls", [None, "paper"])
def test_a_missing_model_says_how_to_get_one(cls):
    e = E.ModelNotIdentifiedError("bot", 0.005, 0.87, cls)
    assert isinstance(e, E.ModelError)
    of_class = "" if cls is None else " of class 'paper'"
    assert e.message.startswith(
        f"robot 'bot' has no identified quadratic system{of_class} for Ts = 0.005 s and CoM height 0.87 m;"
    )
    assert "`quadgait identify --robot bot`" in e.message and e.message.endswith("or use engine cart_table")
    assert e.field == ("robot" if cls is None else "model_class")
    want = {"message": e.message, "field": e.field, "robot": "bot", "sampling_period": 0.005}
    assert e.evidence() == (want if cls is None else {**want, "model_class": "paper"})
    roundtrip(e)


def test_a_model_version_or_promotion_refused_names_both_versions_and_scores():
    u = E.UnknownModelVersionError("bot", "v3")
    assert (u.message, u.field) == ("robot 'bot' has no model version 'v3'", "version")
    assert u.evidence() == {"message": u.message, "field": "version", "robot": "bot", "version": "v3"}
    roundtrip(u)
    p = E.PromotionRefusedError("bot", "v3", "v1", 0.61234, 0.5)
    assert p.message == (
        "model 'v3' of robot 'bot' is not promoted: its held-out RMS ratio 0.6123 does not beat the active model"
        " 'v1''s 0.5000 (lower is better); force it to promote anyway"
    )
    assert p.field == "version"
    assert p.evidence() == {
        "message": p.message,
        "field": "version",
        "robot": "bot",
        "version": "v3",
        "active": "v1",
        "held_out_ratio_rms": 0.61234,
        "active_held_out_ratio_rms": 0.5,
    }
    assert "(unknown) does not beat" in E.PromotionRefusedError("bot", "v3", "v1", None, 0.5).message
    r = E.PromotionRefusedError("bot", None, None, None, None, reason="nothing to roll back")
    assert r.message == "nothing to roll back" and r.evidence()["version"] is None
    roundtrip(p)


def test_an_unknown_name_lists_the_known_ones():
    for cls, what in ((E.UnknownRobotError, "robot"), (E.UnknownEngineError, "engine")):
        e = cls("zed", ["a", "b"])
        assert e.message == f"unknown {what} 'zed'; known {what}s: a, b" and e.field == what
        assert e.evidence() == {"message": e.message, "field": what, "known": ["a", "b"]}
        assert e.name == "zed" and roundtrip(e).known == ["a", "b"]
    assert isinstance(E.UnknownRobotError("x", []), E.RobotError)


def test_ik_convergence_and_export_errors_carry_their_numbers():
    ik = E.IKError("no reach", sample=12, residual=0.003, footstep=4)
    assert ik.field == "footsteps" and ik.evidence() == {
        "message": "no reach",
        "field": "footsteps",
        "sample": 12,
        "residual": 0.003,
        "footstep": 4,
    }
    assert E.IKError("no", sample=1, residual=0.1).field is None
    c = E.ConvergenceError("slow", residual=1e-3, iterations=50)
    assert c.evidence() == {"message": "slow", "residual": 1e-3, "iterations": 50}
    assert E.ConvergenceError("slow", residual=1e-3).evidence() == {"message": "slow", "residual": 1e-3}
    x = E.ExportError("no joints", format="joints.csv", part="joints")
    assert x.evidence() == {"message": "no joints", "field": "format", "format": "joints.csv", "part": "joints"}
    roundtrip(x)


@pytest.mark.parametrize("value", [0.1234, math.inf, math.nan])
def test_a_divergence_names_engine_model_sample_and_how_far_or_that_the_state_is_not_finite(value):
    e = E.DivergenceError("online1", "of bot, class paper", 17, value, 0.1)
    assert isinstance(e, E.ConvergenceError)
    finite = math.isfinite(value)
    what = f"|p_model - p_ref| = {value * 1e3:.1f} mm" if finite else "a non-finite state"
    assert e.message == (
        f"engine online1 diverged with the quadratic system of bot, class paper: at sample 17 its model ZMP has {what},"
        " beyond the bound of 100 mm; no pattern is returned (try another model_class or engine)"
    )
    assert e.evidence() == {
        "message": e.message,
        "residual": value if finite else None,
        "engine": "online1",
        "model": "of bot, class paper",
        "sample": 17,
        "value": value if finite else None,
        "bound": 0.1,
    }
    assert type(e.sample) is int and type(e.bound) is float
    roundtrip(e)


# ----------------------------------------------------------------------------- engines.divergence


@pytest.mark.parametrize(
    "where, what, value",
    [
        ("zmp", "far", 0.1 + 1e-9),
        ("zmp", "nan", None),
        ("zmp", "inf", None),
        ("u", "nan", None),
        ("u", "inf", None),
        ("x1", "nan", None),
        ("x1", "inf", None),
    ],
)
def test_check_output_stops_at_the_first_sample_out_of_bound_or_not_finite(where, what, value):
    """check_output judged whole: |p - p_ref| at exactly the bound passes, just past it is the error at its sample
    (k0 on), and a non-finite jerk, state or ZMP is the error with no value; the earliest bad sample is named, and
    an earlier one out of bound wins over a later non-finite one."""
    import numpy as np

    from engine.engines.divergence import ZMP_BOUND, check_output

    n = 30
    u, x1, zmp, ref = np.zeros((n, 2)), np.zeros((n, 6)), np.zeros((n, 2)), np.zeros((n, 2))
    zmp[:, 0] = ref[:, 0] = np.linspace(0, 1, n)
    zmp[5, 1] = ZMP_BOUND  # at the bound: in
    check_output("e", u, x1, zmp, ref, "m", k0=3)
    arr = {"u": u, "x1": x1, "zmp": zmp}[where]
    if what == "far":
        zmp[17, 1] = ref[17, 1] + value
    else:
        arr[17, -1] = np.nan if what == "nan" else np.inf
    with pytest.raises(E.DivergenceError) as e:
        check_output("online9", u, x1, zmp, ref, "of bot", k0=100)
    err = e.value
    assert (err.engine, err.model, err.sample, err.bound) == ("online9", "of bot", 117, ZMP_BOUND)
    assert err.value == (pytest.approx(value, rel=1e-9) if value is not None else None)
    zmp[9, 0] += 0.2  # an earlier sample out of bound: that one is named
    with pytest.raises(E.DivergenceError) as e:
        check_output("online9", u, x1, zmp, ref, "of bot")
    assert e.value.sample == 9 and e.value.value == pytest.approx(0.2)


def test_a_model_is_described_by_robot_class_and_version_when_known():
    from engine.engines.divergence import describe_model
    from engine.models.store import ModelStore
    from engine.robots.params import TALOS

    stored = ModelStore(None).require("talos", 0.005, TALOS.com_height, "paper")
    assert describe_model(None) == "none (the cart-table alone)"
    assert describe_model(stored.model) == "of talos, class paper"
    assert (
        describe_model(stored.model, stored.info.to_json()) == f"of talos, class paper, version {stored.info.version}"
    )
    assert describe_model(stored.model, {"robot": "bot"}) == "of bot, class paper"
    bare = dataclasses.replace(stored.model, provenance={})
    assert describe_model(bare) == "of ?, class paper"


# ----------------------------------------------------------------------------- geometry


def test_angles_wrap_to_minus_pi_pi_yaws_average_on_the_short_arc_and_rz_rotates_about_z():
    import numpy as np

    from engine.geometry import mean_yaw, rot_z, wrap_angle

    for a in (0.0, 3.0, -3.0, 7.0, -7.0, 100.0, math.pi, -math.pi):
        w = wrap_angle(a)
        assert type(w) is float and -math.pi <= w < math.pi and abs(math.remainder(w - a, 2 * math.pi)) < 1e-12
    assert wrap_angle(math.pi) == -math.pi and wrap_angle(3) == pytest.approx(3.0)
    arr = wrap_angle(np.array([[0.0, 4.0], [-4.0, 2 * math.pi]]))
    assert arr.shape == (2, 2) and arr.dtype == float
    np.testing.assert_allclose(arr, [[0.0, 4.0 - 2 * math.pi], [2 * math.pi - 4.0, 0.0]], atol=1e-12)
    assert wrap_angle(True) == pytest.approx(1.0)  # a bool is taken as the array's 1.0
    across = float(mean_yaw(math.pi - 0.1, -math.pi + 0.1))  # across the cut: pi (as -pi, beside yaw_right), not 0
    assert across == pytest.approx(-math.pi)
    assert mean_yaw(0.2, 0.6) == pytest.approx(0.4)
    np.testing.assert_allclose(
        mean_yaw(np.array([0.0, 3.0]), np.array([1.0, -3.0])), [0.5, -3.0 + (6.0 - 2 * math.pi) / 2]
    )
    yaw = np.array([0.0, 0.5, -2.0])
    R = rot_z(yaw)
    assert R.shape == (3, 3, 3)
    for k, t in enumerate(yaw):
        c, s = math.cos(t), math.sin(t)
        np.testing.assert_allclose(R[k], [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
