"""What a batch job runs in the worker pool: engine.batch on the worker's cores (or on Ray), as the job's summary JSON.

The batch runs in one pool worker, which computes its walks on a local process pool of its
own (engine.batch.executor.LocalExecutor: the worker is not daemonic, its children die with
it) or on the Ray cluster of ``settings.ray_address``. Progress (rows done of the batch) and
cancellation go through the job's queue and cancel token (app.worker): a cancelled batch stops
at its next row, keeps the rows already computed, and can be resumed by the same spec into the
same folder.
"""

from __future__ import annotations

from app.worker import Paths, _guarded, _progress, _started, dumps


def run_batch_job(spec_source: dict, out: str, paths: Paths, ray_address: str | None, seq: int | None = None) -> tuple:
    """("ok", the batch summary JSON bytes) | ("error", the EngineError) | ("crash", text)."""

    def work() -> bytes:
        from engine.batch.command import make_executor
        from engine.batch.runner import run_batch
        from engine.batch.spec import parse_spec
        from engine.models.store import ModelStore

        _started(seq)
        spec = parse_spec(spec_source)
        report = _progress(seq)
        executor = make_executor(ray_address, None)
        try:
            summary = run_batch(
                spec,
                out,
                executor,
                models=ModelStore(paths.model_dir),
                data_dir=paths.data_dir,
                cache_dir=paths.cache_dir,
                progress=lambda done, total: report(done / total, f"{done}/{total} walks"),
            )
        finally:
            executor.close()
        return dumps(summary.to_json())

    return _guarded(work)
