"""Re-identify a robot and write its shipped models (every class) into engine/data, with their provenance.

    nice ./dev run python tools/ship_models.py --robot talos --plans 60 --seed 0

One identification (engine.identification.run.identify: the fit walks across every family of
the robot's envelope, the held-out walks from another seed), then, per model class, the model
file ``engine/data/{robot}_ts{Ts}[_{class}]_quadratic.json`` (engine.models.store's shipped
name) whose provenance is the whole fit report (held-out ratios overall and per family, the
data set's seed and size, code version) plus the command that made it, and the report beside it
(``..._fit_report.json``). Nothing is written into a user's model folder.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

from engine.identification.run import VARIANTS, identify
from engine.models.store import SHIPPED_DIR, shipped_filename
from engine.robots.registry import load_robot


class _Collect:
    """A store that keeps the identified models instead of writing versions."""

    def __init__(self) -> None:
        self.models: dict = {}

    def write(self, model, report, robot):
        from engine.models.store import model_class

        self.models[model_class(model)] = model

        class _Version:
            @staticmethod
            def to_json() -> str:
                return f"shipped:{model_class(model)}"

        return _Version()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="talos")
    ap.add_argument("--plans", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=SHIPPED_DIR)
    args = ap.parse_args()
    robot = load_robot(args.robot)
    store = _Collect()
    load = "/".join(f"{v:.1f}" for v in os.getloadavg())
    t0 = time.perf_counter()
    report = identify(robot, args.plans, args.seed, store=store)  # type: ignore[arg-type]
    usage = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    report["shipped_by"] = {
        "command": f"nice ./dev run python tools/ship_models.py --robot {args.robot} --plans {args.plans} --seed {args.seed}",
        "wall_seconds": time.perf_counter() - t0,
        "cpu_seconds": sum(u.ru_utime + u.ru_stime for u in usage),
        "load_average_at_start": load,
    }
    report.pop("model_versions", None)
    report.pop("model_version", None)
    for cls, *_ in VARIANTS:
        model = store.models[cls]
        d = model.to_dict()
        d["provenance"] = report
        name = shipped_filename(args.robot, model.sampling_period, cls)
        (args.out / name).write_text(json.dumps(d, indent=1))
        (args.out / name.replace("_quadratic.json", "_fit_report.json")).write_text(json.dumps(report, indent=1))
        h = report[cls]["held_out"]
        fam = ", ".join(f"{f} {v['ratio_rms']:.2f}" for f, v in report[cls]["held_out_by_family"].items())
        print(f"{cls}: n2 {model.n2}, held-out RMS ratio {h['ratio_rms']:.3f} (per family: {fam}) -> {name}")
    print(json.dumps(report["shipped_by"]), file=sys.stderr)


if __name__ == "__main__":
    main()
