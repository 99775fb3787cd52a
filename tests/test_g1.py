"""The Unitree G1, the third tested robot: `robot init`'s file, unedited, identified and walked.

The robot file is generated at test time from the installed example-robot-data package (never
copied into the project) and identified into a temporary model store (12 plans and the engines'
model class only, to keep the suite bounded; bench/bench_robots.py runs the 40-plan
identification and measures the issue's target, the quadratic engines' multi-body error at most
half the cart-table's, which the test does not assert: here, the identified model must make
every quadratic engine's pattern better than the cart-table's on the multi-body robot).
"""

from __future__ import annotations

import pytest

from engine.generate import generate
from engine.identification.run import VARIANTS, identify
from engine.models.store import ModelStore
from engine.planning.footsteps import Timing, plan_walk
from engine.robots.registry import load_robot_file

# an identification (about a minute of CPU even at 12 plans): the quick local run skips it, .ci/run runs it
pytestmark = pytest.mark.slow

PLANS = 12  # walks of the fit (and 12 held out, plain and excited)


@pytest.fixture(scope="module")
def g1(g1_derived, tmp_path_factory):
    folder = tmp_path_factory.mktemp("g1")
    robot = load_robot_file(g1_derived[1])
    models = ModelStore(folder / "models")
    report = identify(robot, PLANS, 0, models, variants=VARIANTS[:1])  # the class the engines use
    return robot, models, report


def test_g1_identification_completes_and_says_what_it_redrew(g1):
    robot, models, report = g1
    assert report["robot"] == "g1"
    assert models.active("g1", 0.005, robot.params.com_height) is not None
    red = report["dataset"]["redrawn"]
    assert set(red) == {"fit", "held_out", "held_out_excited"}
    for r in red.values():
        assert r["count"] == sum(r["by_reason"].values())
    # robot init's bend leaves the ankle roll room for the slow and wide walks drawn: few redraws
    # (its old file, feet as wide as the hips, had 13 of 18 draws refused by the IK)
    walks = PLANS + 2 * report["dataset"]["held_out"]
    assert sum(r["count"] for r in red.values()) <= walks // 4, red
    # the quadratic system explains part of the residual on walks it never saw
    assert report["feet_input"]["held_out"]["ratio_rms"] < 1.0


def test_g1_quadratic_engines_beat_the_cart_tables_multibody_error(g1):
    robot, models, _ = g1
    plan = plan_walk(robot.params, 8, stride=0.15, timing=Timing(0.8, 0.2))
    err = {
        name: generate(plan, robot, name, include={"multibody"}, models=models).metrics["multibody_zmp_error_max"]
        for name in ("cart_table", "offline", "online1", "online2")
    }
    for name in ("offline", "online1", "online2"):
        assert err[name] < err["cart_table"], err
