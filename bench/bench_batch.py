"""Batch throughput: a bare loop over `generate`, the local process pool and a local Ray cluster, side by side.

One spec (``--walks`` random walks of the six envelope families in turn, the cart-table with
the multi-body ZMP: the issue's "cart_table + multi-body, mixed families") computed

1. by a bare loop over ``engine.generate.generate`` in this process (the first ``--bare-walks``
   of them: the per-walk cost, no batch machinery, no data set), then by ``--workers`` bare loops
   at once (forked, the same walks shared): what a walk costs when every core computes one, which
   tells the pool's own cost (task and row transfer, the data set) from the machine's (two busy
   cores share caches and memory bandwidth: each walk then costs more CPU, with or without a pool);
2. by ``run_batch`` on the local process pool (``--workers`` processes), writing the data set;
3. by ``run_batch`` on a local Ray instance of the same CPUs (started here on loopback; its
   start-up is printed apart, the actors' start is inside the run as for any batch).

Per-core throughput = walks/s / processes. Printed beside the targets of issue 14: Ray at no less
than 90 % of the local pool's per-core throughput, the pool within 10 % of the bare loop. Wall
clock on a shared machine is an upper bound (the load average is printed); CPU time of the bare
loop and of the pool's workers (RUSAGE_CHILDREN) per walk is printed too, load-independent.
Writes the figures into docs/results.md (section ``scale``) with ``--write``.

    ./dev run python bench/bench_batch.py                       # 1,000 walks (minutes on 2 cores)
    ./dev run python bench/bench_batch.py --walks 60 --bare-walks 20   # a quick look

And a 10,000-row data set read lazily (``--lazy-rows``): open, one column of every row, one row.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

from common import write_section

from engine.batch.executor import LocalExecutor
from engine.batch.runner import run_batch
from engine.batch.spec import parse_spec, tasks
from engine.generate import generate
from engine.robots.registry import load_robot


def load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


def say(lines: list[str], text: str) -> None:
    """One line of the report: printed now, and kept for docs/results.md."""
    lines.append(text)
    print(text)


def meets(ratio: float) -> str:
    """The verdict of a throughput ratio against the issue's target (at least 0.90)."""
    return "met" if ratio >= 0.9 else "not met"


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _loop(sample, robot) -> None:
    for t in sample:
        generate(t.plan, robot, t.engine, include=t.include)


def bare_on_every_core(sample, robot, workers: int) -> tuple[float, float]:
    """(wall [s], CPU [s]) of ``workers`` bare loops at once, forked processes sharing the sample (no pool, no data set).

    The reference the pool's own cost is measured against: the same walks on the same cores at
    once, without the executor's task and row transfer or the parent's data-set writing. Against
    one bare loop (the other cores idle on a quiet machine), it is what running a walk on every
    core costs on this machine (shared caches and memory bandwidth), which no executor avoids.
    """
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    c0, t0 = children_cpu(), time.perf_counter()
    procs = [ctx.Process(target=_loop, args=(sample[k::workers], robot)) for k in range(workers)]
    for p in procs:
        p.start()
    for p in procs:
        p.join()
    return time.perf_counter() - t0, children_cpu() - c0


def lazy_read(n_rows: int, lines: list[str]) -> None:
    """A data set of ``n_rows`` multi-body rows (copies of real rows: the reading is what is measured, not the walks),
    then what a lazy reader pays: opening it, one column of every row, one row with its arrays."""
    import pyarrow.dataset as pds

    from engine.batch.dataset import PART_ROWS, PART_SCHEMA, _write_atomic, array, open_dataset, rows_table, write_part
    from engine.batch.work import BatchContext, Worker

    spec = parse_spec({"generate": {"count": 6, "seed": 0}, "engines": ["cart_table"], "include": {"multibody": True}})
    worker = Worker(BatchContext("talos"))
    real = [worker.run(t) for t in tasks(spec, worker.robot.params)]
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d) / "engine=cart_table"
        folder.mkdir()
        for first in range(0, n_rows, PART_ROWS):
            rows = [{**real[i % len(real)], "row": i, "walk": i} for i in range(first, min(first + PART_ROWS, n_rows))]
            part = rows_table(rows).drop_columns(["engine"]).cast(PART_SCHEMA)
            _write_atomic(
                folder / f"part-{first:07d}-{first + len(rows) - 1:07d}.parquet", lambda f: write_part(part, f)
            )
        size = sum(p.stat().st_size for p in folder.iterdir())
        t0 = time.perf_counter()
        data = open_dataset(d)
        n = data.count_rows()
        t_open = time.perf_counter() - t0
        t0 = time.perf_counter()
        verdicts = data.to_table(columns=["verdict", "multibody_zmp_error_max"])
        t_col = time.perf_counter() - t0
        t0 = time.perf_counter()
        one = data.to_table(filter=pds.field("row") == n // 2)
        com = array(one, "com", 0)
        t_row = time.perf_counter() - t0
        say(
            lines,
            f"lazy reading of a {n:,}-row multi-body data set ({size / 1e9:.2f} GB in {len(list(folder.iterdir()))} part files):"
            f" open + count {t_open * 1e3:.0f} ms, two scalar columns of every row {t_col * 1e3:.0f} ms"
            f" ({verdicts.nbytes / 1e6:.1f} MB in memory), one row with its arrays {t_row * 1e3:.0f} ms (CoM {com.shape})",
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--walks", type=int, default=1000)
    ap.add_argument("--bare-walks", type=int, default=200, help="walks of the bare loop (a sample of the same spec)")
    ap.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--lazy-rows", type=int, default=10_000, help="rows of the lazy-reading data set (0: none)")
    ap.add_argument("--write", action="store_true", help="write the figures into docs/results.md (section scale)")
    args = ap.parse_args()

    spec = parse_spec(
        {"generate": {"count": args.walks, "seed": 0}, "engines": ["cart_table"], "include": {"multibody": True}}
    )
    robot = load_robot("talos")
    lines: list[str] = []
    say(lines, f"load average at start {load()} (1/5/15 min); {args.workers} processes; {args.walks} walks")

    sample = tasks(spec, robot.params)[: args.bare_walks]
    generate(sample[0].plan, robot, "cart_table", include=sample[0].include)  # warm: gains and IK built once
    t0, c0 = time.perf_counter(), time.process_time()
    for t in sample:
        generate(t.plan, robot, t.engine, include=t.include)
    bare_wall, bare_cpu = time.perf_counter() - t0, time.process_time() - c0
    every_wall, every_cpu = bare_on_every_core(sample, robot, args.workers)
    # walks differ in length (4 to 10 steps): the ratios are of samples per second, the same work unit
    bare_samples = sum(t.plan.n_samples() for t in sample)
    all_samples = sum(t.plan.n_samples() for t in tasks(spec, robot.params))
    bare = len(sample) / bare_wall
    bare_sps = bare_samples / bare_wall
    say(
        lines,
        f"bare loop over generate: {len(sample)} walks, {bare:.2f} walks/s on 1 process ({bare_cpu / len(sample) * 1e3:.0f} ms CPU/walk)",
    )
    every_sps = bare_samples / every_wall / args.workers
    say(
        lines,
        f"bare loops on every core at once ({args.workers} processes, the same {len(sample)} walks shared, no pool):"
        f" {len(sample) / every_wall / args.workers:.2f} walks/s per process ({every_cpu / len(sample) * 1e3:.0f} ms CPU/walk)",
    )

    with tempfile.TemporaryDirectory() as d:
        c0, p0 = children_cpu(), time.process_time()
        local = run_batch(spec, Path(d) / "local", LocalExecutor(args.workers))
        local_cpu, parent_cpu = children_cpu() - c0, time.process_time() - p0
        local_core = local.walks_per_second / local.workers
        local_sps = all_samples / local.seconds / local.workers
        say(
            lines,
            f"local pool: {local.computed} walks in {local.seconds:.1f} s, {local.walks_per_second:.2f} walks/s,"
            f" {local_core:.2f} walks/s per process ({local_cpu / max(local.computed, 1) * 1e3:.0f} ms CPU/walk in the workers),"
            f" {local.failed} failed",
        )
        ratio_pool = local_sps / bare_sps
        say(
            lines,
            f"pool per core / bare loop (samples/s, wall): {ratio_pool:.3f} (target >= 0.90: {meets(ratio_pool)})",
        )
        bare_k = bare_cpu / bare_samples * 1e3
        work_k, parent_k = local_cpu / all_samples * 1e3, parent_cpu / all_samples * 1e3
        say(
            lines,
            f"CPU per 1,000 samples: bare {bare_k * 1e3:.0f} ms, pool {(work_k + parent_k) * 1e3:.0f} ms (workers"
            f" {work_k * 1e3:.0f} + parent, the data set: {parent_k * 1e3:.0f}); bare/pool {bare_k / (work_k + parent_k):.3f}"
            " (the same target on CPU time: >= 0.90)",
        )
        every_k = every_cpu / bare_samples * 1e3
        say(
            lines,
            f"of which the machine (every core busy, no pool): CPU per 1,000 samples {every_k * 1e3:.0f} ms,"
            f" bare/every core {bare_k / every_k:.3f}, per-process samples/s every core/bare {every_sps / bare_sps:.3f};"
            f" the pool's own (pool / bare loops on every core): wall {local_sps / every_sps:.3f},"
            f" CPU {every_k / (work_k + parent_k):.3f}",
        )
        if not args.no_ray:
            from engine.batch.ray_executor import RayExecutor

            t0 = time.perf_counter()
            ray_ex = RayExecutor("local", num_cpus=args.workers)
            start = time.perf_counter() - t0
            try:
                on_ray = run_batch(spec, Path(d) / "ray", ray_ex)
            finally:
                ray_ex.close()
            ray_core = on_ray.walks_per_second / on_ray.workers
            ray_sps = all_samples / on_ray.seconds / on_ray.workers
            say(
                lines,
                f"Ray (local, {on_ray.workers} CPUs; start-up {start:.1f} s not counted): {on_ray.computed} walks in"
                f" {on_ray.seconds:.1f} s, {on_ray.walks_per_second:.2f} walks/s, {ray_core:.2f} walks/s per CPU, {on_ray.failed} failed",
            )
            ratio_ray = ray_sps / local_sps
            say(lines, f"Ray per core / local pool per core: {ratio_ray:.3f} (target >= 0.90: {meets(ratio_ray)})")
    if args.lazy_rows:
        lazy_read(args.lazy_rows, lines)
    say(lines, f"load average at end {load()}")
    if args.write:
        cmd = f"./dev run python bench/bench_batch.py --walks {args.walks} --bare-walks {args.bare_walks} --workers {args.workers}"
        write_section(
            "scale",
            "## Batches (issue 14, bench/bench_batch.py)\n\n`" + cmd + "`\n\n" + "\n".join(f"- {x}" for x in lines),
        )


if __name__ == "__main__":
    main()
