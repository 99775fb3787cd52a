"""The ``batch`` command of the command line: a spec file computed into a Parquet data set, with a progress bar.

``quadgait batch SPEC --out DIR`` (app.cli gives it the model store and the mesh cache of its
settings, as for ``walk``). Running it again with the same spec and folder resumes the batch.
``--ray ADDRESS`` (or the environment's ``QUADGAIT_RAY_ADDRESS``, read by app.cli) runs it on
a Ray cluster instead of this machine's process pool (``local``: a Ray instance started here).
The progress bar is tqdm's: rows done of the batch, rate, time left.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from engine.models.store import ModelStore


def add_batch_arguments(b: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The arguments of ``batch`` on the (sub)parser ``b``."""
    b.add_argument("spec", help="the batch spec, JSON: a list of /walks bodies or a generator (docs/batch.md)")
    b.add_argument(
        "--out", required=True, help="the data set folder (Parquet); an existing one of the same spec is resumed"
    )
    b.add_argument("--workers", type=int, default=None, help="local processes (default: one per core)")
    b.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run on Ray: 'local' (a Ray instance here, --workers CPUs), 'auto' (this machine's cluster) or ray://host:port",
    )
    b.add_argument("--part-rows", type=int, default=None, help="rows of one Parquet part file (default 256)")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    return b


def make_executor(ray: str | None, workers: int | None):
    """The executor of ``--ray`` / ``--workers``."""
    if ray:
        from engine.batch.ray_executor import RayExecutor

        return RayExecutor(ray, num_cpus=workers)
    from engine.batch.executor import LocalExecutor

    return LocalExecutor(workers)


def batch(
    args: argparse.Namespace, models: ModelStore, cache_dir: Path | None = None, data_dir: Path | None = None
) -> int:
    """Compute the batch of ``args``; print its summary (JSON) on stdout."""
    from tqdm import tqdm

    from engine.batch.dataset import PART_ROWS
    from engine.batch.runner import run_batch
    from engine.batch.spec import load_spec

    spec = load_spec(args.spec)
    executor = make_executor(args.ray, args.workers)
    bar = None

    def progress(done: int, total: int) -> None:
        nonlocal bar
        if args.no_progress:
            return
        if bar is None:  # at the start: a resumed batch's bar starts at the rows already there
            bar = tqdm(total=total, initial=done, unit="walk", file=sys.stderr, dynamic_ncols=True, smoothing=0.1)
        else:
            bar.update(done - bar.n)

    try:
        summary = run_batch(
            spec,
            args.out,
            executor,
            models=models,
            data_dir=data_dir,
            cache_dir=cache_dir,
            progress=progress,
            part_rows=args.part_rows or PART_ROWS,
        )
    finally:
        if bar is not None:
            bar.close()
        executor.close()
    out = summary.to_json()
    out.pop("files")
    print(json.dumps(out))
    return 0
