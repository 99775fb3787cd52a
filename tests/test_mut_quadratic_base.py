"""engine.engines.quadratic_base judged whole (docs/results.md "tests", session 9, mut9a): the on-line engines'
second block (SecondBlockStepper's one product per sample, relative to the start point) and their block frame
(FrameRows) against the model's own sample-by-sample form (QuadraticStepper, local_sample), through frames that
change every few samples, with and without the feet input, in the world and in a walk frame."""

from __future__ import annotations

import numpy as np
import pytest

from engine.engines.quadratic_base import FrameRows, SecondBlockStepper
from engine.models.quadratic import QuadraticSystem
from engine.models.walk_frame import local_sample, walk_frame
from engine.planning.footsteps import plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS


def _model(feet: bool, frame: str | None, seed: int = 1) -> QuadraticSystem:
    rng = np.random.default_rng(seed)
    n2 = 3
    return QuadraticSystem(
        0.8,
        0.005,
        np.diag([0.5, 0.7, 0.9]),
        rng.normal(size=(n2, 12)),
        rng.normal(size=(2, n2)),
        E2=rng.normal(size=(n2, 11)) if feet else None,
        frame=frame,
    )


@pytest.mark.parametrize("feet, frame", [(True, "stance_foot"), (False, "stance_foot"), (False, None)])
def test_the_engines_second_block_is_the_models_sample_by_sample(feet, frame):
    model = _model(feet, frame)
    rng = np.random.default_rng(2)
    n, c0 = 40, np.array([0.3, -0.7])
    u, x1, s = rng.normal(size=(n, 2)), rng.normal(size=(n, 6)), rng.normal(size=(n, 11))
    origin = np.repeat(rng.normal(size=(5, 2)), 8, axis=0)  # a new frame every 8 samples
    heading = np.repeat(rng.normal(size=5), 8)
    ours, theirs = SecondBlockStepper(model, c0, feet=feet), model.stepper()
    for k in range(n):
        o, h = (None, 0.0) if frame is None else (origin[k], float(heading[k]))
        x = x1[k] - np.array([c0[0], 0, 0, c0[1], 0, 0])  # the engines' X1 - c0
        if o is None:
            want_local = x1[k]
        else:
            want_local = local_sample(u[k], x1[k], o, h)[1]
        np.testing.assert_allclose(ours.local_state(x, o, h), want_local, rtol=0, atol=1e-12)
        corr = ours.step(u[k], x, o, h, s[k] if feet else None)
        want, _ = theirs.step(u[k], x1[k], o, h, s[k] if feet else None)
        np.testing.assert_allclose(corr, want, rtol=1e-12, atol=1e-12, err_msg=f"sample {k}")
        np.testing.assert_allclose(ours.state, theirs.state, rtol=1e-12, atol=1e-12)
    if feet:
        from engine.errors import ParameterError

        with pytest.raises(ParameterError) as e:
            ours.step(u[0], x1[0], origin[0], 0.0)
        assert e.value.field == "feet"


@pytest.mark.parametrize("axis", [0, 1])
def test_a_frame_that_moves_along_one_axis_only_is_a_new_frame(axis):
    """The frame's cache key compares heading and both origin coordinates: an origin moving along x (or y)
    alone, at the same heading, is a new frame for local_state and step."""
    model = _model(False, "stance_foot")
    rng = np.random.default_rng(3)
    c0 = np.array([0.3, -0.7])
    ours = SecondBlockStepper(model, c0, feet=False)
    origin, h = np.array([0.1, 0.2]), 0.4
    for k in range(4):
        o = origin.copy()
        o[axis] += 0.05 * k
        u, x1 = rng.normal(size=2), rng.normal(size=6)
        x = x1 - np.array([c0[0], 0, 0, c0[1], 0, 0])
        np.testing.assert_allclose(ours.local_state(x, o, h), local_sample(u, x1, o, h)[1], rtol=0, atol=1e-12)


def test_a_blocks_frame_rows_are_each_samples_local_sample():
    plan = plan_walk(TALOS, 3, 0.15, turn=0.2, start=(0.4, -0.2, 0.7))
    tl = build_timeline(plan, TALOS)
    frame = walk_frame(tl, TALOS, "stance_foot")
    rng = np.random.default_rng(3)
    a, b = 150, 450  # across a change of the stance foot
    n, c0 = b - a, np.array([0.4, -0.2])
    u, x1 = rng.normal(size=(n, 2)), rng.normal(size=(n, 6))
    x = x1 - np.array([c0[0], 0, 0, c0[1], 0, 0])
    rows = FrameRows(frame[a:b], c0, n)
    local = [local_sample(u[i], x1[i], frame.origin[a + i], float(frame.heading[a + i])) for i in range(n)]
    want_in = np.array([np.outer(ul, xl).ravel() for ul, xl in local])
    np.testing.assert_allclose(rows.input(u, x), want_in, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rows.local_states(x), [xl for _, xl in local], rtol=0, atol=1e-12)
    v = rng.normal(size=(n, 2))
    hd = frame.heading[a:b]
    want_w = np.column_stack([np.cos(hd) * v[:, 0] - np.sin(hd) * v[:, 1], np.sin(hd) * v[:, 0] + np.cos(hd) * v[:, 1]])
    np.testing.assert_allclose(rows.to_world(v), want_w, rtol=0, atol=1e-12)
    sub = rows.rows(10, 40)
    np.testing.assert_allclose(sub.input(u[10:40], x[10:40]), want_in[10:40], rtol=1e-12, atol=1e-12)
    world = FrameRows(None, c0, n)  # the world: X1~ = X1 itself
    np.testing.assert_allclose(world.local_states(x), x1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        world.input(u, x), np.array([np.outer(uk, xk).ravel() for uk, xk in zip(u, x1)]), atol=1e-12
    )
    assert world.to_world(v) is v and world.rows(0, 5).world


@pytest.mark.parametrize("kind", ["stance_foot", "zmp_reference"])
def test_the_walk_frame_follows_its_definition_and_turns_vectors_and_states_as_local_sample(kind):
    """walk_frame / _frame / WalkFrame judged whole: stance_foot's origin is the sole centre of the foot carrying the
    robot (single support: the stance foot; double support: the one the ZMP moves to) and its heading that foot's
    yaw; zmp_reference's is the reference and the feet's mean yaw; every row turns states and vectors as local_sample
    does and back; a slice is the frame of those samples; an unknown kind is a ModelError naming it."""
    from engine.errors import ModelError
    from engine.geometry import mean_yaw
    from engine.planning.timeline import DOUBLE, sole_center

    plan = plan_walk(TALOS, 3, 0.15, turn=0.2, start=(0.4, -0.2, 0.7))
    tl = build_timeline(plan, TALOS)
    wf = walk_frame(tl, TALOS, kind)
    n = tl.n_samples
    fs = plan.footsteps
    if kind == "stance_foot":
        carrying = [tl.footstep_index[k] - (0 if tl.phase[k] == DOUBLE else 1) for k in range(n)]
        np.testing.assert_allclose(wf.origin, [sole_center(fs[j], TALOS) for j in carrying], rtol=0, atol=1e-15)
        np.testing.assert_array_equal(wf.heading, [fs[j].yaw for j in carrying])
    else:
        np.testing.assert_array_equal(wf.origin, tl.zmp_reference)
        np.testing.assert_allclose(wf.heading, mean_yaw(tl.feet["left"][:, 3], tl.feet["right"][:, 3]), atol=1e-15)
    assert wf.feet_input is not None and wf.feet_input.shape == (n, 11)
    rng = np.random.default_rng(7)
    x1, u = rng.normal(size=(n, 6)), rng.normal(size=(n, 2))
    local = [local_sample(u[k], x1[k], wf.origin[k], float(wf.heading[k])) for k in range(n)]
    np.testing.assert_allclose(wf.to_local_state(x1), [xl for _, xl in local], rtol=0, atol=1e-12)
    np.testing.assert_allclose(wf.to_local_vector(u), [ul for ul, _ in local], rtol=0, atol=1e-12)
    np.testing.assert_allclose(wf.to_world_vector(wf.to_local_vector(u)), u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(wf.turn_state(wf.turn_state(x1), inverse=True), x1, rtol=0, atol=1e-12)
    part = wf[100:150]
    np.testing.assert_array_equal(part.origin, wf.origin[100:150])
    np.testing.assert_array_equal(part.feet_input, wf.feet_input[100:150])
    with pytest.raises(ModelError, match="unknown walk frame 'pelvis'"):
        walk_frame(tl, TALOS, "pelvis")
