"""Survivors of the seed-11 sample of stratum A (docs/results.md "tests", session 11, tri11a): each test states the
contract a surviving mutant broke and no test noticed (the triage is /work/ctx/triage-a11.txt)."""

from __future__ import annotations

import concurrent.futures as cf
import io
import threading

import numpy as np
import pyarrow.parquet as pq
import pytest

import engine.batch.executor as executor_mod
from engine.batch.dataset import PART_ROWS, PART_SCHEMA, open_dataset, rows_table, write_part
from engine.batch.spec import parse_spec
from engine.engines import online2 as online2_mod
from engine.engines.divergence import ZMP_BOUND
from engine.errors import DivergenceError, ParameterError, PromotionRefusedError
from engine.generate import make_stepper
from engine.models.store import COM_HEIGHT_TOL, ModelStore, ModelVersion
from engine.robots.params import TALOS


@pytest.fixture(scope="module")
def paper():
    return ModelStore(None).require("talos", 0.005, TALOS.com_height, "paper")


def test_a_walk_count_that_is_not_an_integer_is_refused_in_words():
    """The batch spec's integer fields say "must be an integer" and what they got (the finite-number wording is
    another refusal's)."""
    with pytest.raises(ParameterError) as e:
        parse_spec({"walks": [{"walk": {"steps": 2.5}}]})
    assert e.value.field == "walks[0].walk.steps"
    assert e.value.message == "walks[0].walk.steps must be an integer, got 2.5"


def test_an_empty_data_set_reads_as_no_rows_of_the_data_sets_columns(tmp_path):
    """open_dataset of a folder with no part yet (a batch just started) still has the data set's columns."""
    table = open_dataset(tmp_path).to_table(columns=["engine", "verdict"])
    assert table.num_rows == 0 and table.column_names == ["engine", "verdict"]


def test_a_rollback_with_nothing_to_undo_names_the_robot(tmp_path):
    with pytest.raises(PromotionRefusedError) as e:
        ModelStore(tmp_path).rollback("talos")
    assert e.value.robot == "talos" and "talos" in e.value.message


def test_two_model_versions_share_a_key_only_within_the_com_height_tolerance():
    v = ModelVersion("talos", "v1", 0.005, 0.8, "paper", 12)
    near = ModelVersion("talos", "v2", 0.005, 0.8 + COM_HEIGHT_TOL / 2, "paper", 12)
    far = ModelVersion("talos", "v3", 0.005, 0.8 + 2 * COM_HEIGHT_TOL, "paper", 12)
    assert v.same_key(near) and near.same_key(v)
    assert not v.same_key(far) and not far.same_key(v)


def test_online1_resumed_at_sample_k_names_sample_k_when_it_diverges_there(paper):
    """resume(..., k) hands over before sample k: a reference it cannot follow at once is refused at sample k."""
    st = make_stepper("online1", TALOS, 0.005, model=paper)
    n2 = paper.model.n2
    st.resume(np.zeros(2), np.zeros(6), np.zeros(n2), np.zeros(n2), k=7)
    ref = np.full((st.horizon, 2), 5 * ZMP_BOUND)
    with pytest.raises(DivergenceError) as e:
        st.step(ref)
    assert e.value.sample == 7


def test_online2_forgets_what_a_rewind_no_longer_needs_as_it_steps(paper):
    """Sample by sample, every pass trims the states it keeps every FORGET_EVERY samples (a stream's memory
    stays bounded: SlidingWindow.push does not grow)."""
    st = make_stepper("online2", TALOS, 0.005, model=paper)
    k = 2 * online2_mod.FORGET_EVERY
    ref = np.zeros((st.horizon, 2))
    for _ in range(k):
        st.step(ref)
    for ps in st._passes:
        assert ps.state_first == k  # the states before the last trim are dropped


def test_a_full_part_file_is_written_in_several_row_groups():
    """A lazy reader of the data set loads a row group, not a whole part: a part of PART_ROWS rows has several."""
    table = rows_table([{"row": i, "walk": i, "verdict": "ok"} for i in range(PART_ROWS)], PART_SCHEMA)
    buf = io.BytesIO()
    write_part(table, buf)
    meta = pq.ParquetFile(io.BytesIO(buf.getvalue())).metadata
    assert meta.num_rows == PART_ROWS and meta.num_row_groups > 1


def test_a_local_run_closed_early_does_not_compute_the_tasks_still_queued(monkeypatch):
    """A batch stopped after its first row (the consumer closes the run) cancels what no worker has started: only
    the task already running is finished. A thread pool of one stands in for the process pool (the same
    concurrent.futures shutdown), so no process starts."""
    started = []
    release = threading.Event()

    class Worker:
        def run(self, task):
            started.append(task)
            if task:
                release.wait(0.02)  # still running when the run is closed
            return task

    monkeypatch.setattr(executor_mod, "_WORKER", Worker())
    ex = executor_mod.LocalExecutor(workers=2)
    monkeypatch.setattr(ex, "_pool", lambda ctx: cf.ThreadPoolExecutor(1))
    run = ex.run(None, iter(range(10)))
    assert next(run) == 0
    run.close()
    # 2 x workers tasks were sent; those no thread had picked up are cancelled, never computed (at most the
    # one running when the run closed, task 1, is finished)
    assert started in ([0], [0, 1])
