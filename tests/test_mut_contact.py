"""engine.simulation.contact.ground_wrench against its defining sum (issue 18: 112 mutants, read before
only through whole MuJoCo walks, where every contact is floor-first): F = sum f, N = sum r x f over the
floor-sole contacts, f = +-C^T f_c by which geom the sole is, the soles touching flagged. MuJoCo's contact
arrays and ``mj_contactForce`` are stood in for by hand-made ones, so every branch is reached in microseconds."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from engine.simulation import contact

FLOOR, LEFT, RIGHT, OTHER = 0, 4, 7, 9


def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def _scene(monkeypatch, pairs, seed=0):
    """A fake (sim, data) with one contact per geom pair, and each contact's local force f_c and frame C."""
    rng = np.random.default_rng(seed)
    n = len(pairs)
    frames = np.array([_rotation(rng) for _ in range(n)])
    local = rng.normal(size=(n, 6))
    pos = rng.normal(size=(n, 3))
    data = SimpleNamespace(
        ncon=n,
        contact=SimpleNamespace(
            geom=np.array(pairs, dtype=np.int32).reshape(n, 2),
            frame=frames.reshape(n, 9),
            pos=pos,
        ),
    )
    sim = SimpleNamespace(model=object(), floor_geom=FLOOR, sole_geoms={"left": LEFT, "right": RIGHT})
    asked = []

    def mj_contact_force(model, data_, i, out):
        assert model is sim.model and data_ is data
        asked.append(i)
        out[:] = local[i]

    monkeypatch.setattr(contact.mujoco, "mj_contactForce", mj_contact_force)
    return sim, data, frames, local, pos, asked


def test_the_wrench_is_the_sum_of_the_floor_sole_forces_and_their_moments(monkeypatch):
    pairs = [(FLOOR, LEFT), (RIGHT, FLOOR), (LEFT, RIGHT), (FLOOR, OTHER), (FLOOR, RIGHT), (OTHER, LEFT)]
    sim, data, frames, local, pos, asked = _scene(monkeypatch, pairs)
    touching = np.array([False, False])
    force, moment = contact.ground_wrench(sim, data, touching)
    want_f, want_n = np.zeros(3), np.zeros(3)
    for i, sign in ((0, 1.0), (1, -1.0), (4, 1.0)):  # the floor's force on the sole: negated when the sole is geom1
        f = sign * frames[i].T @ local[i, :3]
        want_f += f
        want_n += np.cross(pos[i], f)
    assert np.allclose(force, want_f, atol=1e-12) and np.allclose(moment, want_n, atol=1e-12)
    assert force.shape == moment.shape == (3,)
    assert asked == [0, 1, 4]  # only the floor-sole contacts' forces are asked for
    assert touching.tolist() == [True, True]


@pytest.mark.parametrize(
    "pairs, flags",
    [
        ([(FLOOR, LEFT)], [True, False]),
        ([(LEFT, FLOOR), (LEFT, RIGHT)], [True, False]),
        ([(RIGHT, FLOOR), (FLOOR, OTHER)], [False, True]),
        ([(FLOOR, RIGHT), (FLOOR, RIGHT)], [False, True]),
    ],
)
def test_the_soles_touching_are_flagged_and_the_others_cleared(monkeypatch, pairs, flags):
    sim, data, frames, local, pos, _ = _scene(monkeypatch, pairs, seed=len(pairs))
    touching = np.array([True, True])
    force, _ = contact.ground_wrench(sim, data, touching)
    assert touching.tolist() == flags
    # one sole's wrench alone is the same without a flag array
    again, _ = contact.ground_wrench(sim, data)
    assert np.array_equal(force, again)


@pytest.mark.parametrize("pairs", [[], [(LEFT, RIGHT), (FLOOR, OTHER), (OTHER, RIGHT)]])
def test_no_floor_sole_contact_is_no_wrench_and_no_sole_touching(monkeypatch, pairs):
    sim, data, *_, asked = _scene(monkeypatch, pairs)
    touching = np.array([True, True])
    force, moment = contact.ground_wrench(sim, data, touching)
    assert force.tolist() == [0.0, 0.0, 0.0] and moment.tolist() == [0.0, 0.0, 0.0]
    assert touching.tolist() == [False, False] and asked == []
    force, moment = contact.ground_wrench(sim, data)
    assert force.shape == moment.shape == (3,)
