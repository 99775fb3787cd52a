"""The batch's data set on disk: Apache Parquet (pyarrow), one row per walk, crash-safe.

Layout of a data set folder::

    _batch.json                     the manifest: spec, its digest, rows, model versions
    _staging/row-0000042.arrow      a finished row (Arrow IPC, cheap to write), the moment its walk came back
    engine=cart_table/part-0000000-0000255.parquet   compacted rows, hive-partitioned by engine

``pyarrow.dataset.dataset(folder, partitioning="hive")`` (:func:`open_dataset`) reads it
lazily: files and columns are read only as a scan needs them (a 10,000-walk set is a few
dozen part files), and a filter on ``engine`` skips whole folders. Names that begin with
``_`` or ``.`` (the manifest, the staging folder, files being written) are not part of the
data set for pyarrow.

Crash safety (a SIGKILL at any instruction, or a power cut): every file is written under a
``.``-name and renamed into place, so a file either is whole or is not there; the manifest and
the part files are flushed to disk (fsync) before. A row is staged as its own file as soon as
it is computed, so that no finished walk of a killed run is lost (staged files are not fsynced:
one a power cut tore is dropped, and its walk computed again); staged rows are compacted into part files (``part_rows`` per engine, and at the end),
and a staged row already in a part (a crash between the part's rename and the staging clean-up)
is dropped when the data set is opened again, so no row is ever there twice.

Arrays are list columns: ``t`` (N,) [s], ``com`` (N, 3) [m], ``zmp_reference``, ``zmp``,
``zmp_multibody`` (N, 2) [m], ``jerk`` (N, 2) [m/s^3], ``joint_q`` (N, nq) (free flyer first,
engine.pattern.Joints; the joint names are in the manifest); a part not computed is null.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from engine.errors import ParameterError

FORMAT = 1
MANIFEST = "_batch.json"
STAGING = "_staging"
PART_ROWS = 256  # rows of one part file: a few MB with the multi-body arrays
_F64 = pa.float64()
SCHEMA = pa.schema(
    [
        ("row", pa.int64()),
        ("walk", pa.int64()),
        ("engine", pa.string()),
        ("family", pa.string()),
        ("robot", pa.string()),
        ("plan", pa.string()),  # the footstep plan's JSON (FootstepPlan.to_dict)
        ("sampling_period", _F64),
        ("include", pa.list_(pa.string())),
        ("options", pa.string()),  # JSON
        ("n_samples", pa.int64()),
        ("model_version", pa.string()),
        ("model_class", pa.string()),
        ("verdict", pa.string()),
        ("error_type", pa.string()),
        ("error", pa.string()),
        ("error_field", pa.string()),
        ("zmp_error_max", _F64),
        ("zmp_error_rms", _F64),
        ("support_margin_min", _F64),
        ("multibody_zmp_error_max", _F64),
        ("multibody_zmp_error_rms", _F64),
        ("multibody_support_margin_min", _F64),
        ("compute_seconds", _F64),
        ("metrics", pa.string()),  # every metric of the pattern, JSON
        ("simulation", pa.string()),  # the simulation part (engine.simulation.pipeline), JSON
        ("t", pa.list_(_F64)),
        ("com", pa.list_(pa.list_(_F64, 3))),
        ("zmp_reference", pa.list_(pa.list_(_F64, 2))),
        ("zmp", pa.list_(pa.list_(_F64, 2))),
        ("zmp_multibody", pa.list_(pa.list_(_F64, 2))),
        ("jerk", pa.list_(pa.list_(_F64, 2))),
        ("joint_q", pa.list_(pa.list_(_F64))),
    ]
)
ARRAY_COLUMNS = ("t", "com", "zmp_reference", "zmp", "zmp_multibody", "jerk", "joint_q")
# the part files hold every column but the partition key (it is their folder's name)
PART_SCHEMA = pa.schema([f for f in SCHEMA if f.name != "engine"])
# dictionary encoding only where values repeat (names, verdicts, error classes): pyarrow tries it on
# every column by default, and on the float arrays (distinct values, the bulk of a part) it is half of
# the writing's CPU and ends in a larger file (bench_batch's parent; docs/results.md "scale")
DICTIONARY_COLUMNS = [f.name for f in PART_SCHEMA if f.name not in ARRAY_COLUMNS and f.type != _F64]


def _matrix_column(values: list, field: pa.Field) -> pa.Array:
    """A list column of (N,) or (N, k) arrays (None: a null row), built from flat buffers, not Python lists."""
    inner = field.type.value_type
    present = [v for v in values if v is not None]
    offsets = np.zeros(len(values) + 1, dtype=np.int32)
    offsets[1:] = np.cumsum([0 if v is None else len(v) for v in values])
    mask = pa.array([v is None for v in values])
    flat = pa.array(np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in present]) if present else [], _F64)
    if pa.types.is_fixed_size_list(inner):
        items = pa.FixedSizeListArray.from_arrays(flat, inner.list_size)
    elif pa.types.is_list(inner):  # (N, nq): nq per row
        widths = [v.shape[1] for v in present]
        lengths = np.repeat(widths, [len(v) for v in present]) if present else np.zeros(0, dtype=np.int32)
        inner_offsets = np.zeros(len(lengths) + 1, dtype=np.int32)
        inner_offsets[1:] = np.cumsum(lengths)
        items = pa.ListArray.from_arrays(pa.array(inner_offsets), flat)
    else:
        items = flat
    return pa.ListArray.from_arrays(pa.array(offsets), items, type=field.type, mask=mask)


def rows_table(rows: list[dict], schema: pa.Schema = SCHEMA) -> pa.Table:
    """The table of rows (engine.batch.work's dicts; a key not in a row is null)."""
    cols = []
    for f in schema:
        values = [r.get(f.name) for r in rows]
        cols.append(_matrix_column(values, f) if f.name in ARRAY_COLUMNS else pa.array(values, f.type))
    return pa.Table.from_arrays(cols, schema=schema)


def _write_atomic(path: Path, write, durable: bool = True) -> None:
    """``write(file)`` into a hidden sibling, flushed to disk (``durable``), then renamed onto ``path``."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        write(f)
        if durable:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_ipc(f, batch: pa.RecordBatch) -> None:
    with pa.ipc.new_file(f, SCHEMA) as w:
        w.write_batch(batch)


def write_part(table: pa.Table, f) -> None:
    """One part file (Parquet): row groups of 64 rows, dictionary encoding on DICTIONARY_COLUMNS only."""
    pq.write_table(table, f, row_group_size=64, use_dictionary=DICTIONARY_COLUMNS)


def _read_ipc(path: Path) -> pa.Table:
    with pa.memory_map(str(path)) as src:
        return pa.ipc.open_file(src).read_all()


@dataclass(frozen=True)
class Manifest:
    """The data set's ``_batch.json``: what was asked, so that a resume checks it is the same batch."""

    digest: str
    rows: int
    spec: dict
    robot: str
    models: dict  # "Ts/class" -> the model version's JSON (or its absence) every quadratic row used
    joint_names: list
    created: float

    def to_json(self) -> dict:
        return {"format": FORMAT, **self.__dict__}


class BatchDataset:
    """A data set folder being written (or resumed): staged rows, part files, the manifest.

    Args:
        root: the folder (created).
        part_rows: rows of one part file.
    """

    def __init__(self, root: str | Path, part_rows: int = PART_ROWS) -> None:
        self.root = Path(root)
        self.part_rows = part_rows
        self.staging = self.root / STAGING  # made by start() or the first stage(), never in a folder start() refuses
        self._staged: dict[int, tuple[str, Path]] = {}  # row -> (engine, staged file)
        self._parts: set[int] = set()

    # ----------------------------------------------------------------- manifest
    def manifest(self) -> dict | None:
        path = self.root / MANIFEST
        return json.loads(path.read_text()) if path.is_file() else None

    def start(self, manifest: Manifest) -> dict:
        """Write the manifest of a new data set, or check the folder's is the same batch; returns the one in force."""
        old = self.manifest()
        if old is None and self.root.is_dir() and any(p.name != STAGING for p in self.root.iterdir()):
            raise ParameterError(
                f"{self.root} is not empty and holds no batch data set: give an empty or a new --out folder",
                field="out",
            )
        self.staging.mkdir(parents=True, exist_ok=True)
        if old is None:
            _write_atomic(self.root / MANIFEST, lambda f: f.write(json.dumps(manifest.to_json(), indent=1).encode()))
            return manifest.to_json()
        if old.get("digest") != manifest.digest:
            raise ParameterError(
                f"{self.root} holds the data set of another batch spec (digest {old.get('digest', '?')[:12]},"
                f" this spec's {manifest.digest[:12]}): give another --out folder, or the same spec to resume",
                field="spec",
            )
        return old

    # ----------------------------------------------------------------- rows
    def recover(self) -> set[int]:
        """After a stop of any kind: the rows on disk (parts and staged), each once; half-written files removed."""
        for p in self.root.rglob(".*.tmp"):
            p.unlink()
        self._parts = set(self._part_rows())
        self._staged = {}
        for p in sorted(self.staging.glob("row-*.arrow")):
            row = int(p.stem.split("-")[1])
            if row in self._parts:  # compacted before the stop, its staging file not yet removed
                p.unlink()
                continue
            try:
                engine = _read_ipc(p).column("engine")[0].as_py()
            except (OSError, pa.ArrowInvalid):  # torn by a power cut (staged files are not fsynced)
                p.unlink()
                continue
            self._staged[row] = (engine, p)
        return self._parts | set(self._staged)

    def _part_rows(self) -> list[int]:
        if not any(self.root.glob("engine=*/part-*.parquet")):
            return []
        return open_dataset(self.root).to_table(columns=["row"]).column("row").to_pylist()

    def stage(self, row: dict) -> None:
        """Keep a finished row on disk at once (its own file); compact when an engine has ``part_rows`` staged."""
        n = int(row["row"])
        if n in self._parts or n in self._staged:
            raise ValueError(f"row {n} is already in the data set")  # a runner bug: never a duplicate row
        self.staging.mkdir(parents=True, exist_ok=True)
        path = self.staging / f"row-{n:07d}.arrow"
        batch = rows_table([row]).to_batches()[0]
        # not fsynced: a killed process's files are whole (the kernel has them); after a power cut a
        # staged file may be lost or torn, and recover() then drops it: that row is computed again
        _write_atomic(path, lambda f: _write_ipc(f, batch), durable=False)
        self._staged[n] = (row["engine"], path)
        if sum(1 for e, _ in self._staged.values() if e == row["engine"]) >= self.part_rows:
            self.compact(row["engine"])

    def compact(self, engine: str | None = None) -> None:
        """Staged rows (of ``engine``, None: all) into part files of at most ``part_rows`` rows, in row order."""
        engines = sorted({e for e, _ in self._staged.values()} if engine is None else {engine})
        for e in engines:
            rows = sorted(r for r, (en, _) in self._staged.items() if en == e)
            for i in range(0, len(rows), self.part_rows):
                chunk = rows[i : i + self.part_rows]
                table = pa.concat_tables([_read_ipc(self._staged[r][1]) for r in chunk])
                folder = self.root / f"engine={e}"
                folder.mkdir(exist_ok=True)
                part = table.drop_columns(["engine"]).cast(PART_SCHEMA)
                path = folder / f"part-{chunk[0]:07d}-{chunk[-1]:07d}.parquet"
                _write_atomic(path, lambda f, part=part: write_part(part, f))
                for r in chunk:  # after the part is in place: a stop here leaves staged copies recover() drops
                    self._parts.add(r)
                    self._staged.pop(r)[1].unlink()

    def done(self) -> int:
        return len(self._parts) + len(self._staged)

    def files(self) -> list[dict]:
        """The part files: path (relative to the root), engine, rows, bytes."""
        out = []
        for p in sorted(self.root.glob("engine=*/part-*.parquet")):
            out.append(
                {
                    "path": str(p.relative_to(self.root)),
                    "engine": p.parent.name.split("=", 1)[1],
                    "rows": pq.ParquetFile(p).metadata.num_rows,
                    "bytes": p.stat().st_size,
                }
            )
        return out


def open_dataset(root: str | Path) -> ds.Dataset:
    """The data set for lazy reading (pyarrow.dataset; ``engine`` is the hive partition key)."""
    schema = pa.schema([*PART_SCHEMA, pa.field("engine", pa.string())])
    return ds.dataset(str(root), format="parquet", partitioning="hive", schema=schema)


def array(table: pa.Table, column: str, i: int) -> np.ndarray | None:
    """Row ``i``'s array ``column`` of a table read from the data set, as numpy ((N,) or (N, k)); None if null."""
    v = table.column(column)[i]
    if not v.is_valid:
        return None
    values = v.values
    if pa.types.is_fixed_size_list(values.type):
        k = values.type.list_size
        return values.flatten().to_numpy(zero_copy_only=False).reshape(-1, k)
    if pa.types.is_list(values.type):
        return np.array([x.values.to_numpy(zero_copy_only=False) for x in values])
    return values.to_numpy(zero_copy_only=False)
