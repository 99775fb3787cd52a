"""One identification run: data set, split, fit, held-out report, model file.

The walks are split by index: the last quarter is the held-out set that neither the fit
nor the choice of n2 sees; of the rest, one walk in five chooses n2 (validation).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

from engine.identification.dataset import make_dataset
from engine.identification.fit import evaluate, fit_second_block


def identify(robot, n_plans: int = 40, seed: int = 0, out_dir: str | Path | None = None, progress: Callable[[float, str], None] | None = None) -> dict:
    """Identify the quadratic system of ``robot``; returns the fit report (and writes the model).

    The report holds, on the held-out walks, the RMS and max of p_multibody - p_model per
    axis for the cart-table alone and for the quadratic model, in the walk frame and in the
    paper's world frame, and the share of the residual variance the second block explains.
    """
    t0 = time.perf_counter()
    walks = make_dataset(robot, n_plans, seed, progress=(lambda f, m: progress(0.5 * f, m)) if progress else None)
    n_test = max(1, n_plans // 4)
    fit_set, test = walks[:-n_test], walks[-n_test:]
    val = fit_set[::5]
    train = [w for i, w in enumerate(fit_set) if i % 5]
    report = {
        "robot": robot.name,
        "sampling_period": walks[0].plan.sampling_period,
        "com_height": robot.params.com_height,
        "dataset": {"plans": n_plans, "seed": seed, "train": len(train), "validation": len(val), "held_out": len(test)},
    }
    best = None
    for i, use_frame in enumerate((True, False)):
        if progress:
            progress(0.5 + 0.25 * i, f"fitting ({'walk frame' if use_frame else 'world frame'})")
        fit = fit_second_block(train, val, robot.params.com_height, use_frame=use_frame)
        held = evaluate(fit.model, test, use_frame)
        key = "walk_frame" if use_frame else "world_frame"
        report[key] = {"sections": list(fit.sections), "n2": fit.model.n2, "validation_rms": fit.validation_rms, "held_out": held}
        if use_frame:
            best = fit
    report["seconds"] = time.perf_counter() - t0
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        model = best.model
        model = type(model)(model.com_height, model.sampling_period, model.A2, model.B2, model.C2, report)
        model.save(out / f"{robot.name}_quadratic.json")
        (out / f"{robot.name}_fit_report.json").write_text(json.dumps(report, indent=1))
    if progress:
        progress(1.0, "done")
    return report
