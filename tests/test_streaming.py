"""engine.streaming (the on-line session, replanning) and the WebSocket /walks/stream."""

from __future__ import annotations

import copy
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from engine.engines import ENGINES
from engine.errors import PlanError
from engine.generate import generate, make_stepper
from engine.models.walk_frame import walk_frame
from engine.planning.footsteps import make_plan, plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS
from engine.streaming import OnlineSession, continue_walk, session_pattern

API = "/api/v1"
ONLINE = [n for n, e in ENGINES.items() if e.online]


def session(plan, engine="cart_table"):
    return OnlineSession(plan, TALOS, make_stepper(engine, TALOS, plan.sampling_period))


# ----------------------------------------------------------------------------- engine side


@pytest.mark.parametrize("engine", ONLINE)
def test_session_equals_solve(engine):
    plan = plan_walk(TALOS, 6, 0.2, turn=0.1)
    want = generate(plan, TALOS, engine)
    s = session(plan, engine)
    chunks = list(s.chunks(137))
    assert [c.k0 for c in chunks] == list(range(0, want.n_samples, 137))
    com = np.vstack([c.com for c in chunks])
    zmp = np.vstack([c.zmp for c in chunks])
    # equal to rounding: online1's batch is the same recursion vectorised (see test_engines) [m]
    assert np.abs(com - want.com).max() < 1e-9 and np.abs(zmp - want.zmp).max() < 1e-9
    got = session_pattern(s, engine)
    assert got.metrics["zmp_error_max"] == pytest.approx(want.metrics["zmp_error_max"], abs=1e-9)


def _run_until(s, k):
    while s.k < k:
        s.next_chunk(50)


def test_replan_keeps_state_and_changes_the_rest():
    plan = plan_walk(TALOS, 8, 0.2)
    s = session(plan)
    _run_until(s, 700)  # step 3 landed at 3.4 s, step 4 (lift-off 3.6 s) not begun
    assert s.locked_footsteps() == 4
    before = s.outputs()[1].copy()
    new = continue_walk(TALOS, s.plan.footsteps, 4, 4, stride=0.1, turn=0.2)
    from_k = s.replan(new)
    assert from_k == s.k == 700
    assert np.array_equal(s.outputs()[1], before)  # the past is kept
    assert s.plan.footsteps[:4] == plan.footsteps[:4] and s.plan.footsteps[4:] != plan.footsteps[4:]
    list(s.chunks(100))
    p = session_pattern(s, "cart_table")
    step = np.linalg.norm(np.diff(p.com, axis=0), axis=1)
    ref = generate(plan, TALOS)
    assert step.max() <= 1.05 * np.linalg.norm(np.diff(ref.com, axis=0), axis=1).max()
    assert p.metrics["support_margin_min"] > 0.02  # ZMP inside the new support polygons
    assert p.metrics["replans"] == [700]


@pytest.mark.parametrize("engine", ONLINE)
def test_a_replan_that_changes_nothing_changes_nothing(engine):
    """What an engine computed ahead is recomputed after a replan: same plan, same samples."""
    plan = plan_walk(TALOS, 6, 0.2, turn=0.1)
    a, b = session(plan, engine), session(plan, engine)
    list(a.chunks(173))
    _run_until(b, 700)
    b.replan(plan.footsteps)
    list(b.chunks(173))
    # the chunks differ (a block of steps per chunk, online1's solved as a fixed point to 1e-10):
    # the same samples to that rounding, the jerk to its share of it
    (ua, xa, pa), (ub, xb, pb) = a.outputs(), b.outputs()
    assert np.abs(xa[:, [0, 3]] - xb[:, [0, 3]]).max() < 1e-10  # CoM [m]
    assert np.abs(pa - pb).max() < 1e-9  # model ZMP [m]
    assert np.abs(ua - ub).max() < 1e-8 * max(1.0, np.abs(ua).max())


@pytest.mark.parametrize("engine", ONLINE)
def test_a_replan_moves_the_pattern_without_a_jump(engine):
    plan = plan_walk(TALOS, 8, 0.2)
    s = session(plan, engine)
    _run_until(s, 700)
    s.replan(continue_walk(TALOS, s.plan.footsteps, 4, 4, stride=0.1, turn=0.2))
    list(s.chunks(100))
    p = session_pattern(s, engine)
    step = np.linalg.norm(np.diff(p.com, axis=0), axis=1)
    ref = generate(plan, TALOS, engine)
    assert step.max() <= 1.05 * np.linalg.norm(np.diff(ref.com, axis=0), axis=1).max()
    assert p.metrics["support_margin_min"] > 0.0


@pytest.mark.parametrize("engine", ["online1", "online2"])
def test_a_replan_with_other_footsteps_goes_on_from_the_state_at_from_k(engine):
    """After a real replan, sample k >= from_k is the engine's step from the state at from_k on the new plan.

    The reference is a copy of the stepper taken at from_k, rewound (it forgets what it had
    computed ahead for the old plan: online1's feet part, online2's passes) and stepped with
    the new timeline's windows and walk frame. A session that kept the old plan's look-ahead
    is off by millimetres of ZMP; this is equal to rounding.
    """
    plan = plan_walk(TALOS, 5, 0.2)
    s = session(plan, engine)
    _run_until(s, 700)
    here = copy.deepcopy(s.stepper)
    new = continue_walk(TALOS, s.plan.footsteps, s.locked_footsteps(), 3, stride=0.1, turn=0.2)
    from_k = s.replan(new)
    assert from_k == 700
    list(s.chunks(250))
    u, x1, zmp = s.outputs()
    tl = build_timeline(make_plan(new, TALOS, plan.timing, plan.sampling_period), TALOS)
    h = here.horizon
    old = build_timeline(plan, TALOS).zmp_reference[from_k : from_k + h]
    assert np.abs(old - tl.zmp_reference[from_k : from_k + h]).max() > 0.05  # the replan changed what it previews [m]
    frame = walk_frame(tl, TALOS, here.frame_kind)
    here.rewind()
    u_size = max(1.0, float(np.abs(u).max()))  # [m/s^3]
    for k in range(from_k, tl.n_samples):
        uk, xk, pk = here.step(tl.zmp_reference[k : k + h], frame[k : k + h])
        # the session's chunks are block steps (Stepper.steps, online1's a fixed point to 1e-10): equal to
        # that rounding, six orders of magnitude below the millimetres of a kept look-ahead
        assert (
            np.abs(uk - u[k]).max() < 1e-8 * u_size
            and np.abs(xk - x1[k]).max() < 1e-9
            and np.abs(pk - zmp[k]).max() < 1e-9
        ), k


@pytest.mark.parametrize("engine", ONLINE)
def test_steps_added_once_the_closing_phase_began_are_refused_and_the_walk_ends(engine):
    # the live stream's failure (issue 12): a replan that reached the server at from_k 2520 of a
    # 10-step walk (2601 samples), after its last footstep landed (11.4 s, sample 2280), made the
    # closing double support a step; the chunk's divergence check then ended the stream
    plan = plan_walk(TALOS, 10, 0.2)
    want = generate(plan, TALOS, engine)
    s = session(plan, engine)
    landed = int(round(build_timeline(plan, TALOS).footstep_timing[-1].touch_down / plan.sampling_period))
    _run_until(s, landed + 200)
    k = s.k
    with pytest.raises(PlanError) as e:
        s.replan(continue_walk(TALOS, s.plan.footsteps, s.locked_footsteps(), 3, stride=0.1))
    assert e.value.field == "footsteps" and "already walked" in e.value.message and f"sample is {k}" in e.value.message
    assert s.k == k and s.n_samples == want.n_samples and s.replans == []  # the session is as it was
    com = np.vstack([c.com for c in s.chunks(20)])  # and goes on to its end, no DivergenceError
    assert s.done and np.abs(com - want.com[k:]).max() < 1e-9


@pytest.mark.parametrize("k", [600, 2000, 2240])  # the last: 40 samples before the last footstep lands
def test_an_accepted_replan_keeps_the_reference_of_the_walked_samples(k):
    plan = plan_walk(TALOS, 10, 0.2)
    s = session(plan)
    _run_until(s, k)
    old = s.timeline.zmp_reference[: s.k].copy()
    from_k = s.replan(continue_walk(TALOS, s.plan.footsteps, s.locked_footsteps(), 3, stride=0.1))
    assert np.array_equal(s.timeline.zmp_reference[:from_k], old)
    assert len(list(s.chunks(50))) > 0 and s.done  # no DivergenceError on the new timeline


def test_replan_refuses_to_move_a_walked_or_lifted_foot():
    plan = plan_walk(TALOS, 8, 0.2)
    s = session(plan)
    _run_until(s, 600)  # step 3 in the air (lift-off 2.6 s, touch-down 3.4 s)
    moved = list(plan.footsteps)
    from engine.planning.footsteps import Footstep

    moved[3] = Footstep(moved[3].side, moved[3].x + 0.05, moved[3].y, moved[3].yaw)  # in the air now
    with pytest.raises(PlanError) as e:
        s.replan(moved)
    assert e.value.field == "footsteps[3]" and e.value.footstep == 3 and "in the air" in e.value.message
    moved = list(plan.footsteps)
    moved[2] = Footstep(moved[2].side, moved[2].x + 0.05, moved[2].y, moved[2].yaw)  # walked
    with pytest.raises(PlanError) as e:
        s.replan(moved)
    assert e.value.field == "footsteps[2]" and e.value.footstep == 2 and "on the ground" in e.value.message
    with pytest.raises(PlanError) as e:
        s.replan(plan.footsteps[:3])
    # the missing one is named: footsteps 0..3 are locked, the replan stops before footstep 3
    assert e.value.field == "footsteps" and e.value.footstep == 3
    # refused replans leave the session as it was
    list(s.chunks(500))
    assert np.abs(session_pattern(s, "cart_table").com - generate(plan, TALOS).com).max() < 1e-11


def test_replan_refuses_to_turn_a_walked_foot_but_takes_a_full_turn_as_the_same_heading():
    """A locked footstep is the same only if its side, x, y AND heading are: turning a walked foot in place is
    refused like moving it; its heading plus 2 pi is the same heading (compared modulo 2 pi)."""
    import math

    from engine.planning.footsteps import Footstep

    plan = plan_walk(TALOS, 8, 0.2)
    s = session(plan)
    _run_until(s, 600)  # footsteps 0..3 locked, footstep 2 on the ground
    turned = list(plan.footsteps)
    f = turned[2]
    turned[2] = Footstep(f.side, f.x, f.y, f.yaw + 0.1)
    with pytest.raises(PlanError) as e:
        s.replan(turned)
    assert e.value.field == "footsteps[2]" and e.value.footstep == 2 and "on the ground" in e.value.message
    assert s.replans == []
    same = list(plan.footsteps)
    same[2] = Footstep(f.side, f.x, f.y, f.yaw + 2.0 * math.pi)
    s.replan(same)  # accepted: nothing changed
    list(s.chunks(500))
    assert np.abs(session_pattern(s, "cart_table").com - generate(plan, TALOS).com).max() < 1e-9


def test_continue_walk_alternates_and_closes():
    plan = plan_walk(TALOS, 8, 0.2)
    fs = continue_walk(TALOS, plan.footsteps, 5, 3, stride=0.15)
    assert fs[:5] == list(plan.footsteps[:5])
    sides = [f.side for f in fs]
    assert all(a != b for a, b in zip(sides, sides[1:]))
    assert fs[-1].x == pytest.approx(fs[-2].x)  # the closing step lands beside the previous one
    with pytest.raises(PlanError):
        continue_walk(TALOS, plan.footsteps, 5, 0)


def test_streaming_does_not_import_the_service():
    import subprocess
    import sys

    code = "import sys, engine.streaming; bad = [m for m in ('fastapi', 'pydantic', 'app', 'starlette') if m in sys.modules]; print(bad); sys.exit(bool(bad))"
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
    )  # a hang guard: a starved nice-19 process under mutmut took over 60 s
    assert r.returncode == 0, r.stdout + r.stderr


# ----------------------------------------------------------------------------- WebSocket


@pytest.fixture(scope="module")
def client():
    # not the session's shared service: a thread pool's progress queue is app.worker's module
    # global, which every later thread-pool app takes over, and these streams assert progress
    with TestClient(create_app(Settings(pool="thread", workers=2)), raise_server_exceptions=False) as c:
        yield c


def collect(ws, replan_at=None, replan=None):
    """All messages of a stream; sends ``replan`` once a samples message reaches sample ``replan_at``."""
    msgs = []
    sent = False
    while True:
        m = ws.receive_json()
        msgs.append(m)
        if m["type"] == "samples" and replan is not None and not sent and m["k0"] + len(m["t"]) >= replan_at:
            ws.send_json(replan)
            sent = True
        if m["type"] == "done" or (m["type"] == "error" and m.get("status") != 422):  # the server closes after those
            return msgs


def samples(msgs):
    ch = [m for m in msgs if m["type"] == "samples"]
    ks = [m["k0"] for m in ch]
    assert ks == sorted(ks)
    k = 0
    for m in ch:
        assert m["k0"] == k
        k += len(m["t"])
    return {key: np.array([row for m in ch for row in m[key]]) for key in ("t", "com", "zmp", "zmp_reference")}


@pytest.mark.parametrize("engine", ONLINE)
def test_stream_equals_walks(client, engine):
    body = {"engine": engine, "walk": {"steps": 5, "stride": 0.2, "turn": 0.1}}
    want = client.post(f"{API}/walks", json=body).json()
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json({**body, "chunk": 250})
        msgs = collect(ws)
    started = msgs[0]
    assert started["type"] == "started" and started["n_samples"] == len(want["t"])
    assert started["online"] is True and started["chunk"] == 250
    for key in ("robot", "engine", "sampling_period", "model", "model_class", "footsteps", "support_polygons"):
        assert started[key] == want[key], key  # the pattern's own description, before its samples
    got = samples(msgs)
    for key in ("t", "com", "zmp", "zmp_reference"):
        assert np.abs(got[key] - np.array(want[key])).max() < 1e-9, key  # to rounding [m]
    done = msgs[-1]
    assert done["type"] == "done" and done["n_samples"] == len(want["t"]) and done["replans"] == []
    metrics = _without_timing(done["metrics"])
    # the pattern's metrics (zmp_error_max, support_margin_min, ...); the stepper's own figures (online1's
    # relinearisations, online2's passes) are /walks' only
    assert {"zmp_error_max", "zmp_error_rms", "support_margin_min"} <= metrics.keys() <= want["metrics"].keys()
    for key, value in metrics.items():
        assert value == pytest.approx(want["metrics"][key], abs=1e-9), key


def _without_timing(metrics):
    return {k: v for k, v in metrics.items() if "seconds" not in k}


@pytest.mark.parametrize(
    "body",
    [{"engine": "offline"}, {"engine": "cart_table", "include": {"multibody": True}}],
    ids=["offline", "cart_table+multibody"],
)
def test_stream_of_an_engine_without_stepper(client, body):
    """Not on-line (an iterative engine, or a whole-body part): progress while it computes, then the
    /walks pattern in order, chunk by chunk; a replan meanwhile is answered "cannot replan" and the stream goes on."""
    body = {**body, "walk": {"steps": 2, "stride": 0.2}}
    want = client.post(f"{API}/walks", json=body).json()
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json({**body, "chunk": 150})
        ws.send_json({"type": "replan", "walk": {"steps": 1}})  # read while the engine computes
        msgs = collect(ws)
    types = [m["type"] for m in msgs]
    assert types[0] == "started" and msgs[0]["online"] is False and msgs[0]["chunk"] == 150
    assert msgs[0]["n_samples"] == len(want["t"])
    for key in ("robot", "engine", "sampling_period", "model", "model_class", "footsteps", "support_polygons"):
        assert msgs[0][key] == want[key], key
    assert types[-1] == "done" and msgs[-1]["replans"] == []
    first = types.index("samples")
    assert all(m["type"] in ("progress", "error") for m in msgs[1:first])
    fractions = [m["fraction"] for m in msgs[:first] if m["type"] == "progress"]
    assert fractions == sorted(fractions) and all(0.0 <= f <= 1.0 for f in fractions)
    if body["engine"] == "offline":  # an iterative engine reports each iteration
        assert fractions
    err = [m for m in msgs if m["type"] == "error"]
    assert (
        len(err) == 1
        and err[0]["status"] == 422
        and err[0]["detail"][0]["loc"] == ["replan"]
        and "cannot replan" in err[0]["detail"][0]["msg"]
    )
    assert types.index("error") < first  # answered while computing, not after
    got = samples(msgs)  # in order, contiguous from 0
    assert [m["k0"] for m in msgs if m["type"] == "samples"] == list(range(0, len(want["t"]), 150))
    for key in ("t", "com", "zmp", "zmp_reference"):
        assert np.array_equal(got[key], np.array(want[key])), key
    done = msgs[-1]
    assert done["n_samples"] == len(want["t"]) and _without_timing(done["metrics"]) == _without_timing(want["metrics"])
    if "zmp_multibody" in want:
        assert done["zmp_multibody"] == want["zmp_multibody"]


def _margin(zmp, footsteps, from_k, old_footsteps):
    """Support margin of every sample: old polygons before from_k, new ones from it."""
    from engine.planning.footsteps import Footstep, FootstepPlan

    def tl(fs):
        return build_timeline(FootstepPlan(tuple(Footstep(f["side"], f["x"], f["y"], f["yaw"]) for f in fs)), TALOS)

    def fit(z, n):  # support_margin takes one ZMP per sample of its timeline
        return np.vstack([z[:n], np.repeat(z[-1:], max(0, n - len(z)), axis=0)])

    new, old = tl(footsteps), tl(old_footsteps)
    assert new.n_samples == len(zmp)
    m_new = new.support_margin(zmp)
    m_old = old.support_margin(fit(zmp, old.n_samples))
    return np.concatenate([m_old[:from_k], m_new[from_k:]])


def test_stream_replan_mid_walk(client):
    body = {"engine": "cart_table", "walk": {"steps": 8, "stride": 0.2}, "chunk": 20, "pace": 20.0}
    ref = client.post(f"{API}/walks", json={k: v for k, v in body.items() if k not in ("chunk", "pace")}).json()
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json(body)
        msgs = collect(ws, replan_at=600, replan={"type": "replan", "walk": {"steps": 4, "stride": 0.1, "turn": 0.25}})
    types = [m["type"] for m in msgs]
    assert "error" not in types, [m for m in msgs if m["type"] == "error"]
    rp = next(m for m in msgs if m["type"] == "replanned")
    from_k = rp["from_k"]
    started = msgs[0]
    locked = [f for f in started["footsteps"] if f["lift_off"] < from_k * 0.005 or f["lift_off"] == 0.0]
    assert rp["footsteps"][: len(locked)] == locked  # walked / in-the-air footsteps unchanged
    assert rp["footsteps"][len(locked) :] != started["footsteps"][len(locked) :]
    # the new walk's turns: the left foot leads a left turn (its steps turn, the right ones close in),
    # and the closing step does not turn
    leads = sum(f["side"] == "left" for f in rp["footsteps"][len(locked) : -1])
    assert leads >= 1
    assert rp["footsteps"][-1]["yaw"] == pytest.approx(leads * 0.25)
    got = samples(msgs)
    assert len(got["t"]) == rp["n_samples"] == msgs[-1]["n_samples"]
    # no jump: no CoM or ZMP step larger than the engine's own per-sample motion
    step = np.linalg.norm(np.diff(got["com"], axis=0), axis=1)
    own = np.linalg.norm(np.diff(np.array(ref["com"]), axis=0), axis=1).max()
    assert step.max() <= 1.05 * own
    zstep = np.linalg.norm(np.diff(got["zmp"], axis=0), axis=1)
    assert (
        zstep[from_k - 5 : from_k + 5].max()
        <= 1.05 * np.linalg.norm(np.diff(np.array(ref["zmp"]), axis=0), axis=1).max()
    )
    # the ZMP stays inside the (new) support polygons
    margin = _margin(got["zmp"], rp["footsteps"], from_k, started["footsteps"])
    assert margin.min() > 0.0
    assert msgs[-1]["replans"] == [from_k]


def test_stream_refused_replan_does_not_stop_it(client):
    body = {"engine": "cart_table", "walk": {"steps": 6, "stride": 0.2}, "chunk": 20, "pace": 20.0}
    want = client.post(f"{API}/walks", json={"engine": "cart_table", "walk": body["walk"]}).json()
    fs = [{k: f[k] for k in ("side", "x", "y", "yaw")} for f in want["footsteps"]]
    fs[2]["x"] += 0.05  # the first step: lifted at 1.6 s (k = 320)
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json(body)
        msgs = collect(ws, replan_at=400, replan={"type": "replan", "footsteps": fs})
    err = [m for m in msgs if m["type"] == "error"]
    assert len(err) == 1 and err[0]["status"] == 422 and err[0]["detail"][0]["loc"] == ["replan", "footsteps", 2]
    assert msgs[-1]["type"] == "done"
    got = samples(msgs)
    assert np.abs(got["com"] - np.array(want["com"])).max() < 1e-11


def test_stream_replan_with_footsteps(client):
    body = {"engine": "cart_table", "walk": {"steps": 6, "stride": 0.2}, "chunk": 20, "pace": 20.0}
    want = client.post(f"{API}/walks", json={"engine": "cart_table", "walk": body["walk"]}).json()
    fs = [{k: f[k] for k in ("side", "x", "y", "yaw")} for f in want["footsteps"]]
    fs = fs[:6] + [dict(fs[5], side="right", y=-0.085, x=fs[5]["x"])]  # stop one step earlier, feet together
    fs[6]["side"] = "left" if fs[5]["side"] == "right" else "right"
    fs[6]["y"] = 0.085 if fs[6]["side"] == "left" else -0.085
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json(body)
        msgs = collect(ws, replan_at=400, replan={"type": "replan", "footsteps": fs})
    rp = [m for m in msgs if m["type"] == "replanned"]
    assert rp and len(rp[0]["footsteps"]) == 7 and msgs[-1]["type"] == "done"
    assert [m for m in msgs if m["type"] == "error"] == []
    assert [{k: f[k] for k in ("side", "x", "y", "yaw")} for f in rp[0]["footsteps"]] == fs
    # the streamed samples are the engine's session replanned with these footsteps at from_k
    from engine.planning.footsteps import footsteps_from_json
    from engine.robots.registry import load_robot

    params = load_robot("talos").params
    ref = OnlineSession(
        make_plan(footsteps_from_json(want["footsteps"]), params), params, make_stepper("cart_table", params, 0.005)
    )
    from_k = rp[0]["from_k"]
    ref.next_chunk(from_k)
    assert ref.replan(footsteps_from_json(fs)) == from_k
    list(ref.chunks(500))
    got, (_, x1, zmp) = samples(msgs), ref.outputs()
    assert len(got["t"]) == rp[0]["n_samples"] == ref.n_samples
    assert np.abs(got["com"][:, :2] - x1[:, [0, 3]]).max() < 1e-12 and np.abs(got["zmp"] - zmp).max() < 1e-12
    assert np.abs(got["zmp_reference"] - ref.timeline.zmp_reference).max() < 1e-12


@pytest.mark.parametrize(
    "first, loc",
    [
        ({"walk": {"steps": 2}, "chunk": 0}, ["body", "chunk"]),
        ({"walk": {"steps": 2}, "pace": "warp"}, ["body", "pace"]),
        ({"walk": {"steps": 2, "stride": 0.9}}, ["body", "footsteps", 2]),
        ({"walk": {"steps": 2}, "engine": "nope"}, ["body", "engine"]),
        ({"walk": {"steps": 2}, "chunk": 10**6}, ["body", "chunk"]),
    ],
)
def test_stream_invalid_start(client, first, loc):
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json(first)
        m = ws.receive_json()
    assert m["type"] == "error" and m["status"] == 422 and m["detail"][0]["loc"][: len(loc)] == loc


def test_stream_unknown_robot_and_bad_json(client):
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json({"walk": {"steps": 2}, "robot": "r2d2"})
        m = ws.receive_json()
    assert m["type"] == "error" and m["status"] == 404 and "talos" in m["known"]
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_text("{not json")
        m = ws.receive_json()
    assert m["type"] == "error" and m["status"] == 422


def test_stream_bad_replan_message_keeps_streaming(client):
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json({"walk": {"steps": 4}, "chunk": 20, "pace": 20.0})
        msgs = collect(ws, replan_at=100, replan={"type": "replan", "walk": {"steps": -3}})
    err = [m for m in msgs if m["type"] == "error"]
    assert err and err[0]["detail"][0]["loc"][:2] == ["replan", "walk"] and msgs[-1]["type"] == "done"


def test_disconnect_stops_the_stream(client):
    st = client.app.state.quadgait
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json({"walk": {"steps": 20}, "chunk": 10, "pace": "realtime"})
        assert ws.receive_json()["type"] == "started"
        assert ws.receive_json()["type"] == "samples"
        assert st.streams == 1
    t0 = time.monotonic()
    while st.streams and time.monotonic() - t0 < 3.0:
        time.sleep(0.02)
    assert st.streams == 0  # a 20-step walk in real time would take 23 s


def test_stream_limit():
    with TestClient(create_app(Settings(pool="thread", workers=1, max_streams=1))) as c:
        with c.websocket_connect(f"{API}/walks/stream") as ws1:
            ws1.send_json({"walk": {"steps": 10}, "chunk": 10, "pace": "realtime"})
            assert ws1.receive_json()["type"] == "started"
            with c.websocket_connect(f"{API}/walks/stream") as ws2:
                ws2.send_json({"walk": {"steps": 1}})
                m = ws2.receive_json()
            assert m["type"] == "error" and m["status"] == 503
