"""A campaign's table: one row per run in ``DIR/runs.parquet``, written as the runs finish.

Each finished batch is written at once, whole, as a part of its own (``DIR/runs.parts/part-<first run>.parquet``,
under a temporary name and renamed): a campaign killed at any moment leaves every row it finished in a
readable file. When the campaign ends (completed, failed or interrupted) the parts are merged, sorted by
run, into ``runs.parquet`` (also written whole), and removed. ``read_table`` reads ``runs.parquet`` and any
parts beside it, so ``--resume`` and ``absim campaign report`` see every finished row, also after a SIGKILL.
The table's metadata (``absim.campaign``) holds the spec's fingerprint and the names of the varied keys.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from dbc.base.errors import ConfigError
from dbc.node.runtime import atomic_output, remove_partials
from tools.campaign.fingerprint import changed
from tools.campaign.runs import metrics
from tools.campaign.spec import ROAD_KEY, Spec

TABLE, PARTS = "runs.parquet", "runs.parts"
META = b"absim.campaign"


def schema(spec: Spec) -> pa.Schema:
    """The table's columns: run, point, scenario, firmware, the varied keys, seed, status, error, the figures."""
    fields = [
        pa.field("run", pa.int64()),
        pa.field("point", pa.int64()),
        pa.field("scenario", pa.string()),
        pa.field("firmware", pa.string()),
    ]
    for key, values in spec.grid.items():
        fields.append(pa.field(key, _type_of(values)))
    fields += [pa.field(key, pa.float64()) for key in spec.random]
    if spec.road is not None:
        fields.append(pa.field(ROAD_KEY, pa.string()))
    fields += [pa.field("seed", pa.int64()), pa.field("status", pa.string()), pa.field("error", pa.string())]
    fields += [pa.field(m, pa.float64()) for m in metrics([str(p) for _, p in spec.scenarios])]
    meta = {
        "fingerprint": spec.fingerprint,
        "inputs": spec.inputs,
        "name": spec.settings.name,
        "spec": str(spec.path),
        "varied": spec.varied,
        "firmwares": list(spec.settings.firmwares),
        "size": spec.size,
    }
    return pa.schema(fields, metadata={META: json.dumps(meta).encode()})


def _type_of(values: list) -> pa.DataType:
    if all(isinstance(v, bool) for v in values):
        return pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return pa.int64()
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return pa.float64()
    return pa.string()


def _to_table(rows: list[dict], sch: pa.Schema) -> pa.Table:
    cols = {f.name: [r.get(f.name) for r in rows] for f in sch}
    for f in sch:
        if pa.types.is_floating(f.type):
            cols[f.name] = [float(v) if v is not None else None for v in cols[f.name]]
        elif pa.types.is_string(f.type):
            cols[f.name] = [str(v) if v is not None else None for v in cols[f.name]]
    return pa.table(cols, schema=sch)


class TableWriter:
    """Writes each batch's rows as a part, at once; ``close`` merges the parts into runs.parquet."""

    def __init__(self, out: Path, sch: pa.Schema) -> None:
        self.out, self.schema = out, sch
        self.parts = out / PARTS
        self.parts.mkdir(parents=True, exist_ok=True)
        remove_partials(self.parts, [p.name for p in self.parts.glob("part-*.parquet")])

    def write(self, rows: list[dict]) -> None:
        if not rows:
            return
        first = min(r["run"] for r in rows)
        with atomic_output(self.parts / f"part-{first:09d}.parquet") as tmp:
            pq.write_table(_to_table(rows, self.schema), tmp)

    def close(self) -> pa.Table:
        """Merge what is written (runs.parquet and the parts) into runs.parquet, sorted by run; the table."""
        table = read_table(self.out, self.schema)
        if table.num_rows:
            with atomic_output(self.out / TABLE) as tmp:
                pq.write_table(table, tmp)
        else:  # a start that failed leaves no table, which would refuse the next start without --resume
            (self.out / TABLE).unlink(missing_ok=True)
        shutil.rmtree(self.parts, ignore_errors=True)
        return table


def read_table(out: Path, sch: pa.Schema | None = None) -> pa.Table:
    """Every finished row in ``out`` (runs.parquet and any parts), one per run, sorted by run. ``sch``, when
    given, is the schema the rows must have (a campaign resumed on another spec is refused)."""
    files = ([out / TABLE] if (out / TABLE).is_file() else []) + sorted((out / PARTS).glob("part-*.parquet"))
    if not files:
        if sch is None:
            raise ConfigError(f"{out}: no campaign table ({TABLE}) in it")
        return sch.empty_table()
    tables = []
    for f in files:
        try:
            t = pq.read_table(f)
        except (OSError, pa.ArrowException) as e:
            raise ConfigError(f"{f}: not a readable Parquet file: {e}") from None
        if sch is not None and (t.schema.metadata or {}).get(META) != sch.metadata[META]:
            raise ConfigError(
                f"{out} holds another campaign's table ({f.name}: {_what_changed(t, sch)}); choose "
                "another --out, or remove it"
            )
        tables.append(t)
    sch = sch or tables[0].schema
    table = pa.concat_tables([t.cast(sch) for t in tables])
    # one row per run (a part merged into runs.parquet and not yet removed when a campaign was killed)
    idx = table.column("run").to_pylist()
    first: dict[int, int] = {}
    for i, r in enumerate(idx):
        first.setdefault(r, i)
    order = sorted(first.values(), key=lambda i: idx[i])
    return table.take(pa.array(order, type=pa.int64())).replace_schema_metadata(sch.metadata)


def _what_changed(table: pa.Table, sch: pa.Schema) -> str:
    """What differs between the campaign ``table`` was written by and the one of ``sch``, in words."""
    try:
        old = json.loads((table.schema.metadata or {})[META])
    except (KeyError, ValueError):
        return "not an absim campaign table"
    new = json.loads(sch.metadata[META])
    said = changed(old.get("inputs") or {}, new["inputs"]) if isinstance(old.get("inputs"), dict) else []
    return ", ".join(said) if said else "another spec"


def campaign_meta(table: pa.Table) -> dict:
    """The table's ``absim.campaign`` metadata (``schema``)."""
    raw = (table.schema.metadata or {}).get(META)
    if raw is None:
        raise ConfigError("not an absim campaign table (no absim.campaign metadata)")
    return json.loads(raw)
