"""Result tables (CSV): the one reader and writer of sweep tables, their
ensemble tables and the tables ``jaxwave fit`` reads.

* Reading (:func:`read_table`): a header line, then one row per line. A
  text column (``TEXT``, or any column with a cell that is not a number)
  reads as str, a blank cell as ""; every other column as floats, a blank
  cell as NaN; ``arrival_times`` as an array (s), ``n_particles`` and
  ``n_steps`` as ints. A last line cut short by an interrupted write is
  dropped with a :class:`TornRowWarning`.
* Sweep tables: a table of pulses with every result column (``RESULTS``);
  one without a result column is refused, since its rows would count as
  done without that result (``jaxwave repair`` removes them to be run
  again). Columns a user added (a ``note``) are kept, blank in new rows.
* Identity (:func:`row_key`): a row is the pulse (column, member, kind,
  amplitude, every setting of ``SETTINGS``), numbers compared as numbers
  (``1e-3`` and ``0.001`` are one amplitude). A table holds each pulse at
  most once: :func:`check_unique` refuses one that does not, naming the
  rows, and :func:`repair` (``jaxwave repair TABLE``) keeps the first of
  each (and drops a torn last line, and the rows of a sweep table that
  lacks a result column), saying what it did.
* Writing sweep tables (:func:`open_table`, :func:`append_rows`, or
  :func:`writing` for a ``with`` block that takes a path or an open
  :class:`Table`): one writer at a time. The table is the file a path
  resolves to (a symlink's target): a writer holds an exclusive lock on
  ``TABLE.lock`` beside that file (its pid and host written in it) for as
  long as it writes; the operating system releases it on any exit, so a lock
  file left by a killed writer is taken over. A second writer, by any path
  to the file, is refused at once with a :class:`TableLocked` naming the
  holder. Each append is one write, flushed to disk. A lock file that its
  folder does not let the writer remove is emptied instead.
* Writing whole tables (:func:`write_table` for sweep rows,
  :func:`write_ensemble_table` for ensemble means and standard errors,
  :func:`write_rows` for chosen columns): the table is written beside the
  file (``TABLE.partial``), flushed, and replaces it in one step, so a
  reader sees the old table or the new one, never part of one.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import io
import os
import socket
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from . import checks

RESULTS = ("column", "confining_pressure", "amplitude", "kind", "wave_speed", "wave_speed_fit", "speed_below_top",
           "bins_below_top", "vy_over_vx", "induced_pressure", "induced_pressure_piston", "stable_pressure",
           "n_particles", "n_steps", "seconds", "arrival_times")
# Settings that change a row's result; a table written without one of them
# reads as its default (FALLBACK_DEFAULTS).
FLOAT_SETTINGS = ("duration", "dt", "period", "shear_depth", "friction")
INT_SETTINGS = ("n_periods", "record_every", "n_bins", "member")
TEXT_SETTINGS = ("precision", "material", "binning", "subtract_control", "method")
SETTINGS = ("duration", "dt", "period", "n_periods", "record_every", "precision", "material", "n_bins", "binning",
            "subtract_control", "method", "friction", "shear_depth", "member")
COLUMNS = RESULTS + SETTINGS
TEXT = ("column", "kind") + TEXT_SETTINGS
INTEGERS = ("n_particles", "n_steps")
FALLBACK_DEFAULTS = {"binning": "eulerian", "subtract_control": False, "method": "", "member": 0}
IDENTITY = ("column", "member", "kind", "amplitude") + tuple(k for k in SETTINGS if k != "member")
NAMED = ("column", "kind", "amplitude")     # a table with these columns holds pulses (and so unique rows)
PER_MEMBER = ("n_particles", "n_steps", "arrival_times")   # results only a sweep table (not an ensemble's) has
LOCK_WAIT = 0.5                             # s: how long to wait for a new holder to write its pid


class TornRowWarning(UserWarning):
    """A table's last line was cut short (an interrupted write) and is dropped."""


class StaleLockWarning(UserWarning):
    """A table's lock file was left by a writer that no longer holds it (killed) and is taken over."""


class TableLocked(ValueError):
    """Another process is writing the table."""


def setting_text(key: str, value) -> str:
    """One setting or identity cell as the text compared (None, "" and NaN read as "")."""
    if value is None or value == "" or (isinstance(value, float) and np.isnan(value)):
        return ""
    if key in INT_SETTINGS:
        return str(int(float(value)))
    return repr(float(value)) if key in FLOAT_SETTINGS or key == "amplitude" else str(value)


def row_key(row: dict, keys=IDENTITY) -> tuple:
    """The identity of a row: its ``keys`` cells as compared text (a blank member is member 0)."""
    return tuple(setting_text(k, row.get(k)) or ("0" if k == "member" else "") for k in keys)


def identity_keys(header) -> tuple:
    """The identity columns a table with this ``header`` has (empty if it does not name pulses)."""
    return tuple(k for k in IDENTITY if k in header) if set(NAMED) <= set(header) else ()


def read_table(path) -> list[dict]:
    """The rows of a CSV table (module docstring for how cells read)."""
    path = Path(path)
    return _rows(path, *_lines(path)[:2])


def _rows(path: Path, header: list[str], cells: list[list[str]]) -> list[dict]:
    """The rows of the table ``path`` of this ``header`` and these cells, each column typed."""
    columns = {key: [row[i] for row in cells] for i, key in enumerate(header)}
    typed = {key: _typed(path, key, values) for key, values in columns.items()}
    return [{key: typed[key][n] for key in header} for n in range(len(cells))]


def _lines(path: Path) -> tuple[list[str], list[list[str]], int]:
    """(header, each row's cells, the byte length of the intact lines) of a CSV table."""
    data = path.read_bytes()
    intact = len(data) if data.endswith(b"\n") else data.rfind(b"\n") + 1
    lines = data[:intact].decode().splitlines()
    if intact < len(data):
        what = f"row {len(lines)}" if lines else "the header"
        warnings.warn(f"{path}: dropped {what}, its last line, cut short by an interrupted write: "
                      f"{data[intact:intact + 60].decode(errors='replace')!r}...", TornRowWarning, stacklevel=4)
    if not lines:
        return [], [], 0
    parsed = list(csv.reader(lines))
    header = [key.strip() for key in parsed[0]]
    for number, cells in enumerate(parsed[1:], start=1):
        if len(cells) != len(header):
            raise ValueError(f"{path}: row {number} has {len(cells)} cells, the header {len(header)}: "
                             "not a table jaxwave wrote, or edited by hand")
    return header, parsed[1:], intact


def _typed(path: Path, key: str, values: list[str]) -> list:
    """One column's cells as text ("" blank), arrays, ints or floats (NaN blank)."""
    if key == "arrival_times":
        return [_times(path, number, cell) for number, cell in enumerate(values, start=1)]
    numbers = None if key in TEXT else _numbers(values)
    if numbers is None:
        return [cell.strip() for cell in values]
    if key in INTEGERS:
        return [int(v) if np.isfinite(v) and v == int(v) else v for v in numbers]
    return numbers


def _times(path: Path, number: int, cell: str) -> np.ndarray:
    """An ``arrival_times`` cell (row ``number`` of ``path``) as an array (s)."""
    try:
        return np.array([float(v) for v in cell.split()])
    except ValueError:
        raise ValueError(f"{path}: row {number}: arrival_times {cell!r} is not space-separated numbers "
                         "(s)") from None


def _numbers(values: list[str]) -> list[float] | None:
    """The cells as floats (blank and "None": NaN), or None if one is not a number."""
    try:
        return [float("nan") if v.strip() in ("", "None") else float(v) for v in values]
    except ValueError:
        return None


def duplicate_rows(rows: list[dict], keys=IDENTITY) -> list[list[int]]:
    """Row numbers (from 1) of each pulse that ``rows`` hold more than once, first row first."""
    seen = {}
    for number, row in enumerate(rows, start=1):
        seen.setdefault(row_key(row, keys), []).append(number)
    return [numbers for numbers in seen.values() if len(numbers) > 1]


def check_unique(path, rows: list[dict]) -> None:
    """Refuse (``ValueError``) a table whose ``rows`` (read from ``path``) hold
    a pulse twice: the message names the rows and the command that repairs it."""
    keys = identity_keys(rows[0] if rows else ())
    if not keys:
        return
    repeats = duplicate_rows(rows, keys)
    if repeats:
        shown = "; ".join(_repeat_text(rows, numbers) for numbers in repeats[:3])
        more = f"; and {len(repeats) - 3} more pulses" if len(repeats) > 3 else ""
        raise ValueError(f"{path}: the table holds a pulse more than once: {shown}{more}; a table holds each "
                         f"pulse once (a repeat would count twice in fits): keep the first of each with "
                         f"`jaxwave repair {path}`")


def _repeat_text(rows, numbers) -> str:
    row = rows[numbers[0] - 1]
    member = f", member {setting_text('member', row.get('member')) or 0}" if "member" in row else ""
    where = ", ".join(map(str, numbers[:-1])) + f" and {numbers[-1]}"
    return f"rows {where} are {row['column']}{member}, {row['kind']}, amplitude {float(row['amplitude']):g}"


class Table:
    """A table open for writing: its lock is held until :meth:`close` (or the
    end of a ``with`` block). ``rows``: the rows it holds (read when opened,
    then each appended row)."""

    def __init__(self, path, name: str = "table"):
        self.path = checks.file_path(path, name)
        self.file = self.path.resolve()               # the file itself, by whichever path (symlink) it is named
        self.lock_path = _lock_path(self.file)
        self._fd = _lock(self.path, self.lock_path, name)
        try:
            checks.writable_file(self.file, name)     # tried under the lock: the try may create and remove it
            self.rows, self.fields = _prepared(self.file)
        except BaseException:
            self.close()
            raise
        self._keys = {row_key(row) for row in self.rows}

    def close(self) -> None:
        """Release the lock (:func:`_release`)."""
        if self._fd is not None:
            _release(self._fd, self.lock_path)
            self._fd = None

    def __enter__(self) -> "Table":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_table(path, name: str = "table") -> Table:
    """``path`` open for appending sweep rows (:class:`Table`): the file it
    resolves to locked, its rows read and checked (every result column,
    :func:`check_unique`), a torn last line cut off and an older header
    brought up to ``COLUMNS`` (columns a user added kept after them).
    ``name``: the argument that gave the path, for messages."""
    return Table(path, name)


@contextlib.contextmanager
def writing(table, name: str = "table"):
    """The :class:`Table` of ``table`` for a ``with`` block: a path is opened
    (:func:`open_table`) and locked for the block, closed on any exit; an
    open Table is used as given (its holder closes it); None gives None."""
    if table is None or isinstance(table, Table):
        yield table
        return
    with open_table(table, name) as handle:
        yield handle


def append_rows(table: Table, rows: list[dict]) -> None:
    """Append ``rows`` (and the header, to a new file) to the open ``table``
    in one write, flushed to disk; a pulse the table holds already is a ValueError."""
    if table._fd is None:
        raise ValueError(f"{table.path}: the table is closed")
    keys = [row_key(row) for row in rows]
    again = [row for row, key in zip(rows, keys) if key in table._keys]
    if again or len(set(keys)) < len(keys):
        first = again[0] if again else rows[0]
        raise ValueError(f"{table.path}: already holds the pulse {first['column']}, {first['kind']}, amplitude "
                         f"{first['amplitude']:g} with these settings; a table holds each pulse once")
    _append(table.file, rows, table.fields)
    table.rows += rows
    table._keys.update(keys)


def write_table(path, rows: list[dict]) -> None:
    """Write sweep rows as a new CSV table (replacing ``path`` in one step)."""
    _replace(Path(path), rows_text(rows, header=True))


def write_rows(path, rows: list[dict], fields=None) -> None:
    """Write ``rows`` (dicts) as a CSV table of the columns ``fields``
    (default: the first row's keys; a cell a row lacks is blank), each cell as
    :func:`cell` gives it, replacing ``path`` in one step."""
    fields = list(fields if fields is not None else rows[0] if rows else ["column"])
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=fields)
    writer.writeheader()
    writer.writerows([{k: cell(row.get(k)) for k in fields} for row in rows])
    _replace(Path(path), text.getvalue())


def write_ensemble_table(path, rows: list[dict]) -> None:
    """Write ensemble rows (:func:`jaxwave.sweep.ensemble_table`: one per
    pulse, the members' means and standard errors) as a CSV table, replacing
    ``path`` in one step."""
    write_rows(path, rows)


def rows_text(rows: list[dict], header: bool, fields=COLUMNS) -> str:
    """Sweep rows as CSV lines of the columns ``fields`` (``COLUMNS``, and
    any a user added, blank; with the ``header`` line first)."""
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(fields), restval="")
    if header:
        writer.writeheader()
    for row in rows:
        cells = {key: setting_text(key, row.get(key)) for key in SETTINGS}
        times = " ".join(repr(float(t)) for t in row["arrival_times"])
        writer.writerow({**{k: cell(row.get(k)) for k in RESULTS}, **cells, "arrival_times": times})
    return text.getvalue()


def _append(path: Path, rows: list[dict], fields) -> None:
    """Append ``rows`` as cells of ``fields`` (after the header, to a new or
    empty file) in one write, flushed to disk."""
    new = not path.exists() or path.stat().st_size == 0
    _flushed(path, rows_text(rows, header=new, fields=fields), "a")


def _cells_text(fields, rows: list[dict]) -> str:
    """CSV text of ``rows`` (dicts of cell text) as the columns ``fields``, a cell a row lacks blank."""
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(fields), restval="")
    writer.writeheader()
    writer.writerows(rows)
    return text.getvalue()


def _replace(path: Path, text: str) -> None:
    """Write ``text`` as the file ``path`` in one step: to ``PATH.partial``
    beside it, flushed to disk, then renamed over ``path``."""
    partial = path.with_name(path.name + ".partial")
    _flushed(partial, text, "w")
    os.replace(partial, path)


def _flushed(path: Path, text: str, mode: str) -> None:
    with open(path, mode, newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def cell(value):
    """A result as a table cell: "" for None and NaN (read back as NaN)."""
    return "" if value is None or (isinstance(value, float) and np.isnan(value)) else value


def _prepared(path: Path) -> tuple[list[dict], list[str]]:
    """(rows, columns) of the sweep table ``path`` (none and ``COLUMNS`` if
    there is no file yet), checked, with a torn last line cut off and a
    header that lacks a column of ``COLUMNS`` rewritten (:func:`sweep_fields`)."""
    if not path.exists():
        return [], list(COLUMNS)
    header, cells, intact = _lines(path)
    if cells:
        _check_sweep_columns(path, header, len(cells))
    rows = _rows(path, header, cells)
    check_unique(path, rows)
    fields = sweep_fields(header)
    if intact < path.stat().st_size or fields != header:
        _replace(path, _cells_text(fields, [dict(zip(header, c)) for c in cells]))
    return rows, fields


def sweep_fields(header) -> list[str]:
    """The columns of a sweep table whose header is ``header``: as they are if
    it has every column of ``COLUMNS``, else ``COLUMNS`` and then the others
    (added by a user), in their order."""
    header = list(header)
    return header if set(COLUMNS) <= set(header) else list(COLUMNS) + [k for k in header if k not in COLUMNS]


def is_sweep_table(header) -> bool:
    """Whether a table of this header is a sweep table: it names pulses and
    has a per-member result (``PER_MEMBER``), which an ensemble table has not."""
    return set(NAMED) <= set(header) and any(k in header for k in PER_MEMBER)


def missing_results(header) -> list[str]:
    """The result columns (``RESULTS``) a table of this header lacks."""
    return [k for k in RESULTS if k not in header]


def _check_sweep_columns(path: Path, header, n_rows: int) -> None:
    """Refuse (ValueError) a table with ``n_rows`` rows to resume unless it is
    a sweep table with every result column."""
    if not is_sweep_table(header):
        absent = [k for k in NAMED + PER_MEMBER if k not in header]
        raise ValueError(f"{path}: not a sweep table (no column {', '.join(absent)})")
    missing = missing_results(header)
    if missing:
        them = "it" if len(missing) == 1 else "them"
        raise ValueError(f"{path}: the table has no result column {', '.join(missing)}: its {n_rows} rows would "
                         f"count as done without {them}; restore the column, or remove those rows with `jaxwave "
                         f"repair {path}` (the sweep then runs them again)")


def _lock_path(file: Path) -> Path:
    """The lock file of the table ``file`` (a resolved path): ``TABLE.lock`` beside it."""
    return file.with_name(file.name + ".lock")


def _release(fd: int, lock_path: Path) -> None:
    """Release the lock held on ``fd``: its file removed, or emptied where its
    folder forbids removing it (a later writer then finds no holder named)."""
    try:
        lock_path.unlink(missing_ok=True)
    except OSError:
        os.ftruncate(fd, 0)
    os.close(fd)


def _lock(path: Path, lock_path: Path, name: str) -> int:
    """Hold the exclusive lock of ``lock_path`` (its file descriptor), with this process's pid and host in it."""
    while True:
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise ValueError(f"{name} {str(path)!r} is not writable: cannot make its lock file {lock_path}: "
                             f"{err.strerror or err}") from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise TableLocked(f"{name} {str(path)!r} is being written by another process ({holder}; lock file "
                              f"{lock_path}): one process writes a table at a time; wait for it to finish, or "
                              "write to another table") from None
        if _is_current(fd, lock_path):   # not a lock file that its last holder removed as we opened it
            break
        os.close(fd)
    left = os.pread(fd, 200, 0).decode(errors="replace").strip()
    if left:
        warnings.warn(f"{lock_path}: took over the lock left by {left}, which no longer holds it (a writer "
                      "that was killed)", StaleLockWarning, stacklevel=4)
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
    return fd


def _holder(fd: int) -> str:
    """The holder a lock file names ("pid N on HOST"), waiting ``LOCK_WAIT`` s for a new holder to write it."""
    deadline = time.monotonic() + LOCK_WAIT
    while True:
        text = os.pread(fd, 200, 0).decode(errors="replace").strip()
        if text or time.monotonic() > deadline:
            return text or "pid not yet written"
        time.sleep(0.01)


def _is_current(fd: int, lock_path: Path) -> bool:
    try:
        return os.fstat(fd).st_ino == os.stat(lock_path).st_ino
    except FileNotFoundError:
        return False


class Repaired(NamedTuple):
    """What :func:`repair` did to a table. ``repeats``: the row numbers (from
    1) of each pulse it held more than once, the kept row first; ``torn``:
    the number of the row cut short (its last line) that was dropped, or 0;
    ``missing``: the result columns a sweep table lacked, and ``removed``:
    how many rows were removed for it (to be run again)."""
    repeats: list
    torn: int = 0
    missing: tuple = ()
    removed: int = 0

    def report(self, path) -> str:
        """What was done to the table ``path``, in one line."""
        done = []
        if self.torn:
            done.append(f"dropped row {self.torn}, its last line, cut short by an interrupted write")
        if self.missing:
            done.append(f"removed its {self.removed} rows, which had no {', '.join(self.missing)} (no such "
                        "column), and gave the header every column: a sweep runs them again")
        if self.repeats:
            dropped = sorted(n for numbers in self.repeats for n in numbers[1:])
            done.append(f"kept the first row of each of {len(self.repeats)} repeated pulses and removed rows "
                        f"{', '.join(map(str, dropped))} ({len(dropped)} rows)")
        return f"{path}: " + ("; ".join(done) or "each pulse once, every line whole; nothing to repair")


def repair(path) -> Repaired:
    """Make the table at ``path`` one that a sweep resumes: drop a last line
    cut short, remove the rows of a sweep table that lacks a result column (a
    sweep runs them again), and keep the first row of each pulse held more
    than once; other lines are kept as they are. The file ``path`` resolves
    to is locked meanwhile and replaced in one step."""
    path = checks.file_path(path)
    if not path.is_file():
        raise ValueError(f"no table {str(path)!r}")
    file = path.resolve()
    lock_path = _lock_path(file)
    fd = _lock(path, lock_path, "table")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", TornRowWarning)      # said in what repair returns
            header, cells, intact = _lines(file)
        return _mended(file, header, cells, intact)
    finally:
        _release(fd, lock_path)


def _mended(file: Path, header: list[str], cells: list[list[str]], intact: int) -> Repaired:
    """:func:`repair` of the table ``file`` of this header and these cells (its intact lines ``intact`` bytes)."""
    keys = identity_keys(header)
    if not keys:
        raise ValueError(f"{file}: the table names no pulses (it needs columns {', '.join(NAMED)})")
    torn = len(cells) + 1 if intact < file.stat().st_size else 0
    missing = tuple(missing_results(header)) if cells and is_sweep_table(header) else ()
    if missing:
        _replace(file, _cells_text(sweep_fields(header), []))
        return Repaired([], torn, missing, len(cells))
    repeats = duplicate_rows([dict(zip(header, c)) for c in cells], keys)
    dropped = {n for numbers in repeats for n in numbers[1:]}
    if repeats or torn:
        lines = file.read_bytes()[:intact].decode().splitlines(keepends=True)
        _replace(file, "".join(line for n, line in enumerate(lines) if n not in dropped))
    return Repaired(repeats, torn)
