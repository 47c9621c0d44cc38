"""``sweep``: every (column, amplitude, kind) pulse of a parameter study, as
batched programs, into a results table that an interrupted sweep resumes.

Pulses of one kind on one column run as one ``vmap``-batched, device-sharded
program (:func:`jaxwave.pulse.pulses`), ``batch_size`` at a time. Each
finished batch is appended to the CSV table (if ``table`` is given) before
the next starts; rerunning the same call skips the rows already there.
With a Dask ``client``, each batch is a task on the cluster's workers and
this process appends its rows as it finishes (:mod:`jaxwave.cluster`).

A row is a pulse: (column, member, kind, amplitude) and every setting that
changes its result (``SETTINGS``); the table (:mod:`jaxwave.tables`) holds
each at most once, and one process writes it at a time (a second sweep on it
is refused). A repeated value in the grid runs once. A table row with the
same (column, member, kind, amplitude) but other settings is refused with a
message (never mixed in); a setting missing from an older table reads as its
default (a refusal says the table does not record it). A table without a
result column is refused, and keeps the columns a user added
(:mod:`jaxwave.tables`). A last line cut short by an interrupted write is
dropped with a warning, and run again.
"""

from __future__ import annotations

import dataclasses
import sys
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
from tqdm.auto import tqdm

from . import checks, tables
from .column import Column
from .ensemble import ensemble_rows
from .pulse import check_drive_timestep, check_pulse_on_column, pulses
from .pulse_spec import PulseSpec, pulse_spec
from .tables import (COLUMNS, FALLBACK_DEFAULTS, FLOAT_SETTINGS, INT_SETTINGS, RESULTS, SETTINGS,  # noqa: F401
                     TEXT, TEXT_SETTINGS, TornRowWarning, read_table, setting_text, write_ensemble_table,
                     write_table)

PER_PULSE = ("kind", "amplitude")      # PulseSpec fields the sweep sets itself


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
    value.update(material=material_text(material), friction=float(material.friction),
                 method=value["method"] or "")          # "": the kind's default (peak KE; a compression's front)
    return {key: value[key] for key in SETTINGS}


def material_text(material) -> str:
    """A material as one table cell (every field, exactly)."""
    return " ".join(f"{f}={getattr(material, f)!r}" if f == "damping" else f"{f}={float(getattr(material, f))!r}"
                    for f in ("youngs_modulus", "poisson_ratio", "density", "friction", "damping",
                              "damping_coefficient", "tangential_damping"))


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
    for kind in kinds:
        largest = max(s.amplitude for s in specs if s.kind == kind)
        check_drive_timestep(column, spec.replace(kind=kind), largest, options.get("material"))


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


CPU_BATCH, ACCELERATOR_BATCH = 1, 16   # pulses per program: on CPU one by one is faster (docs/performance.md)


def sweep(columns, amplitudes, kinds=("P", "S"), *, table=None, batch_size: int | None = None,
          progress: bool = True, ensemble: bool | int = False, client=None, **pulse_options) -> list[dict]:
    """Run every (column, member, amplitude, kind) pulse; returns the table rows.

    Every argument is checked before the first pulse runs; a value repeated
    in ``columns``, ``amplitudes`` or ``kinds`` runs once.

    Args:
      columns: shipped names, file paths or :class:`Column` objects, or
        lists of them (ensembles; see :func:`named_columns`).
      amplitudes: m (piston speeds in m/s for "compression").
      kinds: "P", "S", "compression".
      table: CSV path (or a :class:`jaxwave.tables.Table` open for writing):
        locked for the sweep (another process writing it is refused); rows
        are appended as batches finish; existing rows (same column, member,
        kind, amplitude and settings) are not run again, and a row of the
        same pulse made with other settings, or a table that holds a pulse
        twice, is a ``ValueError`` (module docstring).
      batch_size: pulses per batched program (memory grows with it); default
        1 on CPU, where one-by-one runs are faster (docs/performance.md),
        16 on accelerators (with ``client``: the workers').
      ensemble: run each shipped name's ensemble (True: every shipped member;
        an int: the first that many); one row per member, which
        :func:`ensemble_table` reduces to means and standard errors.
      client: a ``distributed.Client``: each batch is a task on its cluster's
        workers, and this process writes the rows as tasks finish
        (:mod:`jaxwave.cluster`); None runs in-process.
      pulse_options: as :func:`jaxwave.pulse` (duration, dt, period,
        binning, subtract_control, method, ...).
    """
    named, kinds, amplitudes = _grid(columns, kinds, amplitudes, ensemble, batch_size, client, pulse_options)
    settings = {(name, k): {**pulse_settings(column, pulse_options), "member": k} for name, k, column in named}
    defaults = {(name, k): {**pulse_settings(column, {}), "member": k} for name, k, column in named}
    requested = {(kind, a) for kind in kinds for a in amplitudes}
    order = [(name, k, kind, a) for name, k, _ in named for kind in kinds for a in amplitudes]
    with _writing(table) as handle:
        done = _resume(handle, settings, defaults, requested) if handle is not None else {}
        _announce(named, kinds, amplitudes, done, handle, progress, pulse_options)
        units = _units(named, kinds, amplitudes, settings, done, batch_size or _default_batch(client))

        def record(unit, rows):
            done.update({(unit.name, unit.member, unit.kind, row["amplitude"]): row for row in rows})
            if handle is not None:
                tables.append_rows(handle, rows)

        with tqdm(total=len(order), initial=sum(key in done for key in order), unit="pulse",
                  disable=not progress) as bar:
            if client is None:
                for unit, column in units:
                    record(unit, unit_rows(unit, column, pulse_options))
                    bar.update(len(unit.amplitudes))
            else:
                from .cluster import run_units
                run_units(client, units, partial(unit_rows, options=pulse_options), record, bar)
    return [done[key] for key in order]


def _grid(columns, kinds, amplitudes, ensemble, batch_size, client, pulse_options):
    """The sweep's (named columns, kinds, amplitudes as floats), each value
    once (first occurrence first), every pulse checked."""
    columns = [columns] if isinstance(columns, (str, Path, Column)) else list(columns)
    kinds = list(dict.fromkeys([kinds] if isinstance(kinds, str) else list(kinds)))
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
    named = _merged(named_columns(columns, ensemble))
    for _, _, column in named:
        check_sweep_pulses(column, kinds, amplitudes, pulse_options)
    return named, kinds, list(dict.fromkeys(float(a) for a in amplitudes))


def _merged(named) -> list:
    """``named`` columns with each (name, member) once; two different columns of one name are refused."""
    first = {}
    for name, k, column in named:
        other = first.setdefault((name, k), column)
        if other is not column and not _same_column(other, column):
            raise ValueError(f"columns: two different columns are both named {name!r} (member {k}): their "
                             "rows could not be told apart; pass them as files or shipped names")
    return [(name, k, column) for (name, k), column in first.items()]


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


def _same_column(a: Column, b: Column) -> bool:
    return (a.width == b.width and material_text(a.material) == material_text(b.material)
            and all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("position", "radius", "group")))


def _writing(table):
    """:func:`jaxwave.tables.writing`: a path locked for the sweep, a Table as given, None as None."""
    return tables.writing(table)


def _announce(named, kinds, amplitudes, done, handle, progress, pulse_options):
    """Say (with ``progress``) how many pulses will run, and warn of a costly sweep, before the first runs."""
    to_run = [(column, kind, a) for name, k, column in named for kind in kinds for a in amplitudes
              if (name, k, kind, a) not in done]
    spec = pulse_spec(**{key: v for key, v in pulse_options.items() if key != "material"})
    runs = 2 if spec.subtract_control else 1
    checks.run_cost(spec.n_steps, sum(c.n_particles for c, _, _ in to_run) * spec.n_steps * runs,
                    spec.precision, f"this sweep's {len(to_run)} pulses")
    if progress:
        kept = f" ({len(done)} already in {handle.path})" if done else ""
        print(f"{len(to_run)} pulses to run{kept}", file=sys.stderr)


def _resume(table: tables.Table, settings: dict, defaults: dict, requested: set) -> dict:
    """The rows of the open ``table`` made with ``settings`` (per (column
    name, member); a setting the table lacks reads as in ``defaults``), by
    (column, member, kind, amplitude), among the ``requested`` (kind,
    amplitude) pulses (other rows stay in the table, unchecked)."""
    done = {}
    for number, row in enumerate(table.rows, start=1):
        member = int(setting_text("member", row.get("member")) or 0)
        key = (row["column"], member)
        if key not in settings or (row["kind"], row["amplitude"]) not in requested:
            continue
        wanted, default = settings[key], defaults[key]
        got = {key: setting_text(key, row.get(key, "")) or setting_text(key, default[key]) for key in SETTINGS}
        differ = [key for key in SETTINGS if got[key] != setting_text(key, wanted[key])]
        if differ:
            raise ValueError(
                f"{table.path}: row {number} ({row['column']}, {row['kind']}, amplitude {row['amplitude']:g}) "
                + _made_with(row, differ, got) + "; this sweep asks "
                + ", ".join(f"{k}={setting_text(k, wanted[k]) or 'default'}" for k in differ)
                + ": a table resumes only rows of the same settings; write to another table or remove that row")
        done[(row["column"], member, row["kind"], row["amplitude"])] = row
    return done


def _made_with(row: dict, keys: list, got: dict) -> str:
    """What a table row says of its settings ``keys`` (``got``: as read, a
    setting it does not record as its default): "was made with k=v" for those
    it records, "does not record k (...)" for a column it lacks or a blank
    cell of a setting that a sweep never leaves blank (its default is a value)."""
    unrecorded = [k for k in keys if k not in row or (not setting_text(k, row[k]) and got[k])]
    said = [f"{k}={got[k] or 'default'}" for k in keys if k not in unrecorded]
    not_said = [f"{k} ({'its cell is blank' if k in row else f'the table has no {k} column'}; read as the "
                f"default{' ' + got[k] if got[k] else ''})" for k in unrecorded]
    return " and ".join((["was made with " + ", ".join(said)] if said else [])
                        + (["does not record " + ", ".join(not_said)] if not_said else []))
