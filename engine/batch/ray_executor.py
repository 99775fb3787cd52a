"""The executor interface on a Ray cluster (``ray`` from PyPI): the same rows as the local pool.

One Ray actor per CPU of the cluster, each built with the batch's context (its
:class:`~engine.batch.work.Worker` loads the robot and holds the models once), fed by Ray's
own :class:`ray.util.ActorPool`: tasks carry plans, rows come back. No scheduler or protocol of
our own: placement, transport and worker start-up are Ray's.

``address``: None or ``"local"`` starts a Ray instance on this machine, bound to the loopback
address (``num_cpus`` CPUs); ``"auto"`` joins the cluster this machine's ``ray start`` belongs
to; ``"ray://host:10001"`` a remote cluster through Ray Client (docs/batch.md).
"""

from __future__ import annotations

from typing import Any, Iterable, Iterator

from engine.batch.spec import WalkTask
from engine.batch.work import BatchContext, Worker


class RayExecutor:
    """Tasks on Ray actors (module docstring).

    Args:
        address: the cluster (module docstring).
        num_cpus: CPUs of a local instance (None: Ray's count of this machine's).
    """

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        import ray

        self._owns = False
        if not ray.is_initialized():
            if address in (None, "", "local"):
                ray.init(
                    num_cpus=num_cpus,
                    _node_ip_address="127.0.0.1",
                    include_dashboard=False,
                    log_to_driver=False,
                    configure_logging=False,
                )
            else:
                ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
            self._owns = True
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))

    def run(self, ctx: BatchContext, tasks: Iterable[WalkTask]) -> Iterator[dict]:
        import ray
        from ray.util import ActorPool

        remote: Any = ray.remote(num_cpus=1)(Worker)
        actors = [remote.remote(ctx) for _ in range(self.workers)]
        pool = ActorPool(actors)
        todo = iter(tasks)

        def submit(t: WalkTask) -> None:
            pool.submit(lambda a, v: a.run.remote(v), t)

        try:
            for i, t in enumerate(todo):
                submit(t)
                if i + 1 >= 2 * self.workers:
                    break
            while pool.has_next():
                row = pool.get_next_unordered()
                nxt = next(todo, None)
                if nxt is not None:
                    submit(nxt)
                yield row
        finally:
            for a in actors:
                ray.kill(a)

    def close(self) -> None:
        import ray

        if self._owns and ray.is_initialized():
            ray.shutdown()
