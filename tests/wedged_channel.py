"""A pool task that leaves its worker in the state of a worker killed inside pebble's task hand-over.

A pebble worker takes a task and sends its acknowledgement inside the channel lock, so the parent
may see the task running before the worker has released that lock. A worker killed then leaves the
lock held by a dead process. The task below takes the lock itself (run in a spawned worker, where the
worker's channel is the one ``WorkerChannel`` alive) and marks that it holds it, so a test can kill
the worker in exactly that state instead of hoping to hit a window of microseconds.
"""

from __future__ import annotations

import gc
import time
from pathlib import Path


def hold_the_channel_lock(mark: Path) -> None:
    from pebble.pool.channel import WorkerChannel

    (channel,) = [o for o in gc.get_objects() if isinstance(o, WorkerChannel)]
    channel.mutex.acquire()
    mark.touch()
    time.sleep(3600.0)  # until the test kills this worker
