"""One identification run: data sets, fit, held-out report, model file.

Walks the fit learns from (``n_plans`` of them, excited: see engine.identification.dataset)
are split by index: one in five chooses n2 (validation), the others are fitted. The held-out
walks are other plans (a quarter as many, from another seed), plain cart-table patterns as an
engine produces them, and the same plans excited; neither the fit nor any choice sees them.

Three model classes are fitted on the same data and reported side by side, and each is
written as its own model version (engine.models.store keys include the class): ``feet_input``
(stance-foot frame, with the feet input E2 s_k: quadgait's extension), ``paper_walk_frame``
(the paper's u (x) X1 alone, in the same frame) and ``paper`` (the paper's eq. 9 exactly, in
the world frame).
"""

from __future__ import annotations

import platform
import subprocess
import time
from pathlib import Path
from typing import Callable

from engine.identification.dataset import FAMILIES, make_datasets, redraw_summary
from engine.identification.fit import evaluate, fit_second_blocks
from engine.models.store import ModelStore
from engine.models.walk_frame import DEFAULT_FRAME

EXCITATION = 0.02  # [m] RMS of the reference perturbation of the fitted walks
HELD_OUT_SEED_OFFSET = 1_000_003
# (model class, walk frame, feet input): the class names are engine.models.store.model_class's
VARIANTS = (
    ("feet_input", DEFAULT_FRAME, True),
    ("paper_walk_frame", DEFAULT_FRAME, False),
    ("paper", None, False),
)


def _code_version() -> str:
    try:
        root = Path(__file__).resolve().parents[2]
        return (
            subprocess.run(
                ["git", "-C", str(root), "describe", "--always", "--dirty"], capture_output=True, text=True, timeout=5
            ).stdout.strip()
            or "unknown"
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def identify(
    robot,
    n_plans: int = 40,
    seed: int = 0,
    store: ModelStore | None = None,
    progress: Callable[[float, str], None] | None = None,
    variants: tuple = VARIANTS,
    executor=None,
) -> dict:
    """Identify the quadratic system of ``robot``; returns the fit report and writes the model into ``store``.

    The report holds, for every model class fitted, on the held-out walks (plain and
    excited) the RMS and max of p_multibody - p_model per axis for the cart-table alone and
    for the quadratic model, their ratio, and the share of the residual's variance that the
    second block explains; the same per envelope family on the plain held-out walks
    (``held_out_by_family``). Every class's model is written to ``store`` as a new version
    (engine.models.store: it becomes active only by a promotion, or when its key had no model
    at all), with the report as its provenance; the report's ``model_versions`` names them
    by class (``model_version``: the first class's). Without a store nothing is written.

    ``executor``: where the data walks run (engine.batch.executor: a LocalExecutor or a
    RayExecutor; None: the local pool on this machine's cores); the walks do not depend on it.
    The pole searches of the fit run on this machine's cores (engine.identification.parallel).
    """
    t0 = time.perf_counter()
    say = progress or (lambda f, m: None)
    n_test = max(2 * len(FAMILIES), n_plans // 4)  # at least two held-out walks of every family
    redraws: dict[str, list] = {"fit": [], "held_out": [], "held_out_excited": []}
    # the three data sets in one pool (engine.identification.dataset.make_datasets): each is what its own call would draw
    fit_set, held, held_x = make_datasets(
        robot,
        [
            (n_plans, seed, EXCITATION, redraws["fit"]),
            (n_test, seed + HELD_OUT_SEED_OFFSET, 0.0, redraws["held_out"]),
            (n_test, seed + HELD_OUT_SEED_OFFSET, EXCITATION, redraws["held_out_excited"]),
        ],
        progress=lambda f, m: say(0.5 * f, f"data: {m}"),
        executor=executor,
    )
    val = fit_set[::5]
    train = [w for i, w in enumerate(fit_set) if i % 5]
    report = {
        "robot": robot.name,
        "sampling_period": fit_set[0].plan.sampling_period,
        "com_height": robot.params.com_height,
        "dataset": {
            "plans": n_plans,
            "seed": seed,
            "excitation_m": EXCITATION,
            "train": len(train),
            "validation": len(val),
            "held_out": len(held),
            "held_out_seed": seed + HELD_OUT_SEED_OFFSET,
            "families": list(FAMILIES),
            "samples_train": int(sum(w.u.shape[0] for w in train)),
            # draws the robot could not walk, drawn again (engine.identification.dataset.make_datasets)
            "redrawn": {k: redraw_summary(v) for k, v in redraws.items()},
        },
        "code_version": _code_version(),
        "python": platform.python_version(),
    }
    tf = time.perf_counter()
    # every class's pole searches in one pool (engine.identification.fit.fit_second_blocks)
    fits = fit_second_blocks(
        train,
        val,
        robot.params.com_height,
        tuple((frame, feet) for _, frame, feet in variants),
        progress=lambda f, m: say(0.5 + 0.5 * f, f"fitting: {m}"),
    )
    report["fit_seconds"] = time.perf_counter() - tf  # all classes: their searches share the cores
    models = {}
    for (name, frame, feet), fit in zip(variants, fits):
        report[name] = {
            "frame": frame,
            "feet_input": feet,
            "sections": list(fit.sections),
            "n2": fit.model.n2,
            "validation_rms": fit.validation_rms,
            "held_out": evaluate(fit.model, held),
            "held_out_excited": evaluate(fit.model, held_x),
            "held_out_by_family": {f: evaluate(fit.model, [w for w in held if w.family == f]) for f in FAMILIES},
        }
        models[name] = fit.model
    report["seconds"] = time.perf_counter() - t0
    if store is not None:
        written = {name: store.write(m, report, robot.name).to_json() for name, m in models.items()}
        report["model_versions"] = written
        report["model_version"] = written[variants[0][0]]
    say(1.0, "done")
    return report
