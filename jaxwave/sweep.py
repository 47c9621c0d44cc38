"""``sweep``: every (column, amplitude, kind) pulse of a parameter study, as
batched programs, into a results table that an interrupted sweep resumes.

Pulses of one kind on one column run as one ``vmap``-batched, device-sharded
program (:func:`jaxwave.pulse.pulses`), ``batch_size`` at a time. Each
finished batch is appended to the CSV table (if ``table`` is given) before
the next starts; rerunning the same call skips the rows already there.
With a Dask ``client``, each batch is a task on the cluster's workers and
this process appends its rows as it finishes (:mod:`jaxwave.cluster`).

A row is identified by (column, member, kind, amplitude) and records every
setting that changes its result (``SETTINGS``). A table row with the same
identity but other settings is refused with a message (never mixed in); a
setting missing from an older table reads as its default. A last line cut
short by an interrupted write is dropped with a warning, and run again.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import os
import warnings
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
from tqdm.auto import tqdm

from . import checks
from .column import Column
from .ensemble import ensemble_rows
from .pulse import check_pulse_on_column, pulses
from .pulse_spec import PulseSpec, pulse_spec

RESULTS = ("column", "confining_pressure", "amplitude", "kind", "wave_speed", "wave_speed_fit", "speed_below_top",
           "bins_below_top", "vy_over_vx", "induced_pressure", "induced_pressure_piston", "stable_pressure",
           "n_particles", "n_steps", "seconds", "arrival_times")
# Settings that change a row's result; a table written without one of them
# reads as its default (FALLBACK_DEFAULTS).
FLOAT_SETTINGS = ("duration", "dt", "period", "shear_depth", "friction")
INT_SETTINGS = ("n_periods", "record_every", "n_bins", "member")
TEXT_SETTINGS = ("precision", "material", "binning", "subtract_control")
SETTINGS = ("duration", "dt", "period", "n_periods", "record_every", "precision", "material", "n_bins", "binning",
            "subtract_control", "friction", "shear_depth", "member")
COLUMNS = RESULTS + SETTINGS
TEXT = ("column", "kind") + TEXT_SETTINGS
FALLBACK_DEFAULTS = {"binning": "eulerian", "subtract_control": False, "member": 0}
PER_PULSE = ("kind", "amplitude")      # PulseSpec fields the sweep sets itself


class TornRowWarning(UserWarning):
    """A table's last line was cut short (an interrupted write) and is dropped."""


def result_row(name: str, res, settings: dict | None = None) -> dict:
    """The table row of one pulse on the column called ``name``, with its
    ``settings`` (default: read from the result)."""
    s = res.summary()
    row = {key: (np.nan if s[key] is None and key not in TEXT else s[key]) for key in RESULTS if key in s}
    row.update(column=name, seconds=s["wall_seconds"], arrival_times=res.arrival_times())
    row.update(settings if settings is not None else result_settings(res))
    return row


def result_settings(res) -> dict:
    """The ``SETTINGS`` of a finished pulse result (from its ``spec``)."""
    options = {f.name: getattr(res.spec, f.name) for f in dataclasses.fields(PulseSpec)}
    return pulse_settings(res.column, {**options, "material": res.material})


def pulse_settings(column: Column, options: dict) -> dict:
    """The ``SETTINGS`` of pulses on ``column`` with these options
    (:class:`~jaxwave.pulse_spec.PulseSpec` fields and ``material``)."""
    defaults = {f.name: f.default for f in dataclasses.fields(PulseSpec)}
    value = {**FALLBACK_DEFAULTS, **defaults, "material": None, **options}
    material = column.material if value["material"] is None else value["material"]
    value.update(material=material_text(material), friction=float(material.friction))
    return {key: value[key] for key in SETTINGS}


def material_text(material) -> str:
    """A material as one table cell (every field, exactly)."""
    return " ".join(f"{f}={getattr(material, f)!r}" if f == "damping" else f"{f}={float(getattr(material, f))!r}"
                    for f in ("youngs_modulus", "poisson_ratio", "density", "friction", "damping",
                              "damping_coefficient", "tangential_damping"))


def setting_text(key: str, value) -> str:
    """One setting as the text compared on resume (None and NaN read as "")."""
    if value is None or value == "" or (isinstance(value, float) and np.isnan(value)):
        return ""
    if key in INT_SETTINGS:
        return str(int(value))
    return repr(float(value)) if key in FLOAT_SETTINGS else str(value)


def read_table(path) -> list[dict]:
    """The rows of a sweep table (numbers as floats, arrival_times as an
    array, missing settings as ""); a torn last line is dropped with a
    :class:`TornRowWarning`."""
    return _read(path)[0]


def _read(path) -> tuple[list[dict], int]:
    """(rows, the byte length of the table's intact lines)."""
    path = Path(path)
    data = path.read_bytes()
    intact = len(data) if data.endswith(b"\n") else data.rfind(b"\n") + 1
    lines = data[:intact].decode().splitlines()
    if intact < len(data):
        what = f"row {len(lines)}" if lines else "the header"
        warnings.warn(f"{path}: dropped {what}, its last line, cut short by an interrupted write: "
                      f"{data[intact:intact + 60].decode(errors='replace')!r}...", TornRowWarning, stacklevel=3)
    if not lines:
        return [], 0
    reader = csv.DictReader(lines)
    rows = []
    for number, raw in enumerate(reader, start=1):
        if None in raw or None in raw.values():
            raise ValueError(f"{path}: row {number} has {len(raw) - (None in raw)} cells, the header "
                             f"{len(reader.fieldnames)}: not a sweep table, or edited by hand")
        rows.append(_parse_row(path, number, raw))
    return rows, intact


def _parse_row(path, number: int, raw: dict) -> dict:
    row = {}
    try:
        for key, value in raw.items():
            if key in TEXT:
                row[key] = value
            elif key == "arrival_times":
                row[key] = np.array([float(v) for v in value.split()])
            else:
                row[key] = float(value) if value not in ("", "None") else float("nan")
        row["n_particles"], row["n_steps"] = int(row["n_particles"]), int(row["n_steps"])
    except (KeyError, ValueError) as err:
        raise ValueError(f"{path}: row {number} is not a sweep row ({err})") from err
    return row


def as_structured(rows: list[dict]) -> np.ndarray:
    """The table as a numpy structured array (arrival times left out)."""
    def cell(row, key):
        value = row.get(key)
        if key in TEXT:
            return "" if value is None else str(value)
        return np.nan if value is None or value == "" else float(value)

    keys = [k for k in COLUMNS if k != "arrival_times"]
    width = max([len(cell(r, k)) for r in rows for k in TEXT if k in keys] + [1])
    fields = [(k, f"U{width}" if k in TEXT else "f8") for k in keys]
    return np.array([tuple(cell(r, k) for k, _ in fields) for r in rows], dtype=fields)


def check_sweep_pulses(column, kinds, amplitudes, options: dict):
    """Check every pulse of a sweep on ``column`` (``options``: PulseSpec
    fields and ``material``) before the first runs."""
    settings = {k: v for k, v in options.items() if k != "material"}
    specs = [pulse_spec(kind=kind, amplitude=checks.number("amplitude", a, "m, or m/s for a compression"), **settings)
             for kind in kinds for a in amplitudes]
    for spec in specs[:1]:
        check_pulse_on_column(column, spec, options.get("material"), summarised=True)


def named_columns(columns, ensemble: bool | int = False) -> list[tuple[str, int, Column]]:
    """(table name, member, Column) of each entry of ``columns``: a shipped
    name, a file path or a Column (member 0), or a list of those (an ensemble
    named after its first entry, members 0, 1, ...). With ``ensemble``, a
    shipped name stands for its shipped ensemble (its first ``ensemble``
    members if an int; :func:`jaxwave.load_ensemble`)."""
    from .io import load_column, load_ensemble

    def name_of(c):
        return f"P_c={c.confining_pressure:g}" if isinstance(c, Column) else str(c)

    out = []
    for entry in columns:
        if isinstance(entry, (list, tuple)):
            members = load_ensemble(list(entry))
            out += [(name_of(entry[0]), k, c) for k, c in enumerate(members)]
        elif ensemble and isinstance(entry, str) and not entry.endswith(".npz") and not Path(entry).exists():
            size = None if ensemble is True else int(ensemble)
            out += [(entry, k, c) for k, c in enumerate(load_ensemble(entry, size))]
        else:
            out.append((name_of(entry), 0, entry if isinstance(entry, Column) else load_column(entry)))
    return out


def ensemble_table(rows: list[dict]) -> list[dict]:
    """One row per (column, kind, amplitude, settings) of a sweep's per-member
    ``rows``: means, standard errors (``<q>_error``) and member counts
    (:func:`jaxwave.ensemble.ensemble_rows`)."""
    return ensemble_rows(rows, ("column", "kind", "amplitude") + tuple(k for k in SETTINGS if k != "member"))


CPU_BATCH, ACCELERATOR_BATCH = 1, 16   # measured: on CPU a batch runs 0.43x as fast as single pulses


def sweep(columns, amplitudes, kinds=("P", "S"), *, table=None, batch_size: int | None = None,
          progress: bool = True, ensemble: bool | int = False, client=None, **pulse_options) -> list[dict]:
    """Run every (column, member, amplitude, kind) pulse; returns the table rows.

    Every argument is checked before the first pulse runs.

    Args:
      columns: shipped names, file paths or :class:`Column` objects, or
        lists of them (ensembles; see :func:`named_columns`).
      amplitudes: m (piston speeds in m/s for "compression").
      kinds: "P", "S", "compression".
      table: CSV path: rows are appended as batches finish; existing rows
        (same column, member, kind, amplitude and settings) are not run
        again, and a row of the same identity made with other settings is a
        ``ValueError`` (module docstring).
      batch_size: pulses per batched program (memory grows with it); default
        1 on CPU, where one-by-one runs are faster (examples/bench_sweep.py),
        16 on accelerators (with ``client``: the workers').
      ensemble: run each shipped name's ensemble (True: every shipped member;
        an int: the first that many); one row per member, which
        :func:`ensemble_table` reduces to means and standard errors.
      client: a ``distributed.Client``: each batch is a task on its cluster's
        workers, and this process writes the rows as tasks finish
        (:mod:`jaxwave.cluster`); None runs in-process.
      pulse_options: as :func:`jaxwave.pulse` (duration, dt, period,
        binning, subtract_control, ...).
    """
    columns = [columns] if isinstance(columns, (str, Path, Column)) else list(columns)
    kinds = [kinds] if isinstance(kinds, str) else list(kinds)
    amplitudes = [amplitudes] if np.ndim(amplitudes) == 0 else list(amplitudes)
    if batch_size is not None:
        checks.positive_int("batch_size", batch_size)
    if client is not None:
        from .cluster import check_client
        check_client(client)
    allowed = [f.name for f in dataclasses.fields(PulseSpec) if f.name not in PER_PULSE] + ["material"]
    unknown = sorted(set(pulse_options) - set(allowed))
    if unknown:
        raise ValueError(f"unknown pulse option {unknown[0]!r}; valid: {', '.join(allowed)}")
    named = named_columns(columns, ensemble)
    for _, _, column in named:
        check_sweep_pulses(column, kinds, amplitudes, pulse_options)
    amplitudes = [float(a) for a in amplitudes]
    settings = {(name, k): {**pulse_settings(column, pulse_options), "member": k} for name, k, column in named}
    defaults = {(name, k): {**pulse_settings(column, {}), "member": k} for name, k, column in named}
    requested = {(kind, a) for kind in kinds for a in amplitudes}
    done = _resume(table, settings, defaults, requested) if table is not None else {}
    order = [(name, k, kind, a) for name, k, _ in named for kind in kinds for a in amplitudes]
    units = _units(named, kinds, amplitudes, settings, done, batch_size or _default_batch(client))
    bar = tqdm(total=len(order), initial=sum(key in done for key in order), unit="pulse", disable=not progress)

    def record(unit, rows):
        done.update({(unit.name, unit.member, unit.kind, row["amplitude"]): row for row in rows})
        if table is not None:
            _append(table, rows)
    if client is None:
        for unit, column in units:
            record(unit, unit_rows(unit, column, pulse_options))
            bar.update(len(unit.amplitudes))
    else:
        from .cluster import run_units
        run_units(client, units, partial(unit_rows, options=pulse_options), record, bar)
    bar.close()
    return [done[key] for key in order]


class Unit(NamedTuple):
    """One unit of work of a sweep: the pulses of ``kind`` at ``amplitudes``
    (m) on member ``member`` of the column called ``name``, whose rows carry
    ``settings``."""
    name: str
    member: int
    kind: str
    amplitudes: tuple
    settings: dict

    def label(self) -> str:
        """The pulses, as an error names them."""
        return (f"{self.name} member {self.member}, {self.kind} pulse at amplitude "
                f"{', '.join(f'{a:g}' for a in self.amplitudes)}")


def unit_rows(unit: Unit, column: Column, options: dict) -> list[dict]:
    """The table rows of ``unit``'s pulses on ``column`` (``options``: as
    :func:`sweep`'s ``pulse_options``): one batched program for several."""
    results = pulses(column, unit.kind, list(unit.amplitudes), batched=len(unit.amplitudes) > 1, **options)
    return [result_row(unit.name, res, unit.settings) for res in results]


def _units(named, kinds, amplitudes, settings: dict, done: dict, batch_size: int) -> list[tuple[Unit, Column]]:
    """(unit, column) of each batch of ``batch_size`` pulses not ``done``."""
    units = []
    for name, k, column in named:
        for kind in kinds:
            missing = [a for a in amplitudes if (name, k, kind, a) not in done]
            units += [(Unit(name, k, kind, tuple(missing[start:start + batch_size]), settings[(name, k)]), column)
                      for start in range(0, len(missing), batch_size)]
    return units


def _default_batch(client) -> int:
    """The default batch size: ``CPU_BATCH`` when every worker (in-process:
    this process) computes on CPU, else ``ACCELERATOR_BATCH``."""
    if client is None:
        backends = {jax.default_backend()}
    else:
        from .cluster import worker_backends
        backends = worker_backends(client)
    return CPU_BATCH if backends <= {"cpu"} else ACCELERATOR_BATCH


def _resume(table, settings: dict, defaults: dict, requested: set) -> dict:
    """The rows of ``table`` made with ``settings`` (per (column name,
    member); a setting the table lacks reads as in ``defaults``), by (column,
    member, kind, amplitude), among the ``requested`` (kind, amplitude)
    pulses (other rows stay in the table, unchecked); the table is made ready
    to append to (torn last line cut off, header brought up to ``COLUMNS``)."""
    table = checks.writable_file(table)
    if not table.exists():
        return {}
    rows, intact = _read(table)
    if intact < table.stat().st_size or (rows and set(rows[0]) != set(COLUMNS)):
        write_table(table, rows)
    done = {}
    for number, row in enumerate(rows, start=1):
        member = int(setting_text("member", row.get("member")) or 0)
        key = (row["column"], member)
        if key not in settings or (row["kind"], row["amplitude"]) not in requested:
            continue
        wanted, default = settings[key], defaults[key]
        got = {key: setting_text(key, row.get(key, "")) or setting_text(key, default[key]) for key in SETTINGS}
        differ = [key for key in SETTINGS if got[key] != setting_text(key, wanted[key])]
        if differ:
            raise ValueError(
                f"{table}: row {number} ({row['column']}, {row['kind']}, amplitude {row['amplitude']:g}) was made with "
                + ", ".join(f"{k}={got[k] or 'default'}" for k in differ) + "; this sweep asks "
                + ", ".join(f"{k}={setting_text(k, wanted[k]) or 'default'}" for k in differ)
                + ": a table resumes only rows of the same settings; write to another table or remove that row")
        done[(row["column"], member, row["kind"], row["amplitude"])] = row
    return done


def _cell(value):
    """A result as a table cell: "" for None and NaN (read back as NaN)."""
    return "" if value is None or (isinstance(value, float) and np.isnan(value)) else value


def write_ensemble_table(path, rows: list[dict]):
    """Write :func:`ensemble_table` rows as a CSV table (replacing ``path``)."""
    path = Path(path)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(rows[0]) if rows else ["column"])
    writer.writeheader()
    writer.writerows([{k: _cell(v) for k, v in row.items()} for row in rows])
    path.write_text(text.getvalue())


def write_table(path, rows):
    """Write sweep rows as a new CSV table (replacing ``path`` in one step)."""
    path = Path(path)
    partial = path.with_name(path.name + ".partial")
    partial.unlink(missing_ok=True)
    _append(partial, rows)
    os.replace(partial, path)


def _append(path, rows):
    """Append ``rows`` (and the header, to a new file) in one write, flushed to disk."""
    path = Path(path)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=COLUMNS)
    if not path.exists() or path.stat().st_size == 0:
        writer.writeheader()
    for row in rows:
        cells = {key: setting_text(key, row.get(key)) for key in SETTINGS}
        times = " ".join(repr(float(t)) for t in row["arrival_times"])
        writer.writerow({**{k: _cell(row.get(k)) for k in RESULTS}, **cells, "arrival_times": times})
    with open(path, "a", newline="") as f:
        f.write(text.getvalue())
        f.flush()
        os.fsync(f.fileno())
