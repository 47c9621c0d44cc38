"""``sweep``: every (column, amplitude, kind) pulse of a parameter study, as
batched programs, into a results table that an interrupted sweep resumes.

Pulses of one kind on one column run as one ``vmap``-batched, device-sharded
program (:func:`jaxwave.pulse.pulses`), ``batch_size`` at a time. Each
finished batch is appended to the CSV table (if ``table`` is given) before
the next starts; rerunning the same call skips the rows already there.
"""

from __future__ import annotations

import csv
from pathlib import Path

import jax
import numpy as np
from tqdm.auto import tqdm

from .column import Column
from .pulse import pulses

COLUMNS = ("column", "confining_pressure", "amplitude", "kind", "wave_speed", "wave_speed_fit",
           "induced_pressure", "induced_pressure_piston", "stable_pressure", "n_particles", "n_steps", "seconds",
           "arrival_times")


def result_row(name: str, res) -> dict:
    """The table row of one pulse on the column called ``name``."""
    s = res.summary()
    row = {key: s.get(key) for key in COLUMNS if key in s}
    row.update(column=name, seconds=s["wall_seconds"], arrival_times=res.arrival_times())
    return row


def read_table(path) -> list[dict]:
    """The rows of a sweep table (numbers as floats, arrival_times as an array)."""
    rows = []
    with open(path, newline="") as f:
        for raw in csv.DictReader(f):
            row = {}
            for key, value in raw.items():
                if key in ("column", "kind"):
                    row[key] = value
                elif key == "arrival_times":
                    row[key] = np.array([float(v) for v in value.split()])
                else:
                    row[key] = float(value) if value not in ("", "None") else float("nan")
            row["n_particles"], row["n_steps"] = int(row["n_particles"]), int(row["n_steps"])
            rows.append(row)
    return rows


def as_structured(rows: list[dict]) -> np.ndarray:
    """The table as a numpy structured array (arrival times left out)."""
    fields = [(k, "U32" if k in ("column", "kind") else "f8") for k in COLUMNS if k != "arrival_times"]
    return np.array([tuple(r[k] if r[k] is not None else np.nan for k, _ in fields) for r in rows], dtype=fields)


def named_columns(columns) -> list[tuple[str, Column]]:
    """(table name, Column) of each shipped name, file path or Column."""
    from .seeds import load_column
    return [(f"P_c={c.confining_pressure:g}", c) if isinstance(c, Column) else (str(c), load_column(c))
            for c in columns]


CPU_BATCH, ACCELERATOR_BATCH = 1, 16   # measured: on CPU a batch runs 0.43x as fast as single pulses


def sweep(columns, amplitudes, kinds=("P", "S"), *, table=None, batch_size: int | None = None,
          progress: bool = True, **pulse_options) -> list[dict]:
    """Run every (column, amplitude, kind) pulse; returns the table rows.

    Args:
      columns: shipped names, file paths or :class:`Column` objects.
      amplitudes: m (piston speeds in m/s for "compression").
      kinds: "P", "S", "compression".
      table: CSV path: rows are appended as batches finish; existing rows
        (same column, kind and amplitude) are not run again.
      batch_size: pulses per batched program (memory grows with it); default
        1 on CPU, where one-by-one runs are faster (examples/bench_sweep.py),
        16 on accelerators.
      pulse_options: as :func:`jaxwave.pulse` (duration, dt, period,
        binning, subtract_control, ...).
    """
    if batch_size is None:
        batch_size = CPU_BATCH if jax.default_backend() == "cpu" else ACCELERATOR_BATCH
    named = named_columns(columns)
    amplitudes = [float(a) for a in amplitudes]
    done = {}
    if table is not None and Path(table).exists():
        for row in read_table(table):
            done[(row["column"], row["kind"], row["amplitude"])] = row
    todo = [(name, column, kind, [a for a in amplitudes if (name, kind, a) not in done])
            for name, column in named for kind in kinds]
    bar = tqdm(total=len(named) * len(kinds) * len(amplitudes), initial=len(done), unit="pulse",
               disable=not progress)
    for name, column, kind, missing in todo:
        for start in range(0, len(missing), batch_size):
            batch = missing[start:start + batch_size]
            results = pulses(column, kind, batch, batched=len(batch) > 1, **pulse_options)
            rows = [result_row(name, res) for res in results]
            for row in rows:
                done[(name, kind, row["amplitude"])] = row
            if table is not None:
                _append(table, rows)
            bar.update(len(batch))
    bar.close()
    order = {(name, kind, a): i for i, (name, kind, a) in
             enumerate((n, k, a) for n, _ in named for k in kinds for a in amplitudes)}
    return sorted((r for key, r in done.items() if key in order), key=lambda r: order[(r["column"], r["kind"],
                                                                                         r["amplitude"])])


def write_table(path, rows):
    """Write sweep rows as a new CSV table."""
    Path(path).unlink(missing_ok=True)
    _append(path, rows)


def _append(path, rows):
    path = Path(path)
    new = not path.exists()
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        if new:
            writer.writeheader()
        for row in rows:
            writer.writerow({**row, "arrival_times": " ".join(repr(float(t)) for t in row["arrival_times"])})
