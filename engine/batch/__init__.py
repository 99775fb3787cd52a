"""Batches: many walks computed on an executor into one Parquet data set.

- :mod:`engine.batch.spec`: what a batch is (a list of ``/walks`` bodies, or a generator of
  plan families with ranges, a count and a seed, times engines) and the tasks it expands to;
- :mod:`engine.batch.plans`: the generator's random plans;
- :mod:`engine.batch.work`: one task computed in a worker (the robot and models loaded once);
- :mod:`engine.batch.executor`: the executor interface and the local process pool;
- :mod:`engine.batch.ray_executor`: the same interface on a Ray cluster;
- :mod:`engine.batch.dataset`: the Parquet data set (schema, crash-safe writer, lazy reader);
- :mod:`engine.batch.runner`: a batch run, resumed where it stopped.
"""
