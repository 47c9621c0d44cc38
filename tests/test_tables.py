"""Result tables: one reader, rows keyed by their whole identity, one writer at
a time (a real second process is refused, a killed writer's lock is taken
over), repeated pulses refused and repaired, and, for any interleaving of
sweeps, intruding sweeps and kills (torn writes, stale locks), a table that
holds each pulse at most once."""

import importlib
import os
import signal
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import jaxwave as jw
from jaxwave import checks, tables
from jaxwave.tables import (IDENTITY, StaleLockWarning, TableLocked, TornRowWarning, duplicate_rows, read_table,
                            repair, row_key)

from conftest import FakePulse, unmeasured_column

TESTS = os.path.dirname(__file__)


@pytest.fixture(scope="module")
def stub():
    return unmeasured_column()


@pytest.fixture
def fake_pulses(monkeypatch):
    """The sweep module's pulses replaced by FakePulse; returns the list of (kind, amplitudes) run."""
    calls = []

    def fake(column, kind, amplitudes, **options):
        calls.append((kind, list(amplitudes)))
        return [FakePulse(kind, a) for a in amplitudes]
    monkeypatch.setattr(importlib.import_module("jaxwave.sweep"), "pulses", fake)
    return calls


def test_one_reader_reads_blanks_text_and_numbers_alike(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("column,kind,amplitude,wave_speed,note,n_steps,arrival_times\n"
                    "seed-1000Pa,P,0.001,,a note,4000,1e-4 2e-4\n"
                    "1000,S,1e-3,250.5,,4000,\n")
    rows = read_table(path)
    assert [r["column"] for r in rows] == ["seed-1000Pa", "1000"]           # a text column stays text
    assert np.isnan(rows[0]["wave_speed"]) and rows[1]["wave_speed"] == 250.5
    assert rows[0]["note"] == "a note" and rows[1]["note"] == ""              # a text column's blank is ""
    assert rows[0]["n_steps"] == 4000 and isinstance(rows[0]["n_steps"], int)
    np.testing.assert_array_equal(rows[0]["arrival_times"], [1e-4, 2e-4])
    assert len(rows[1]["arrival_times"]) == 0
    from jaxwave.powerlaw import read_table as fit_reader
    from jaxwave.sweep import read_table as sweep_reader
    assert fit_reader is read_table and sweep_reader is read_table
    path.write_text("kind,amplitude\nP,1e-3,7\n")
    with pytest.raises(ValueError, match="t.csv: row 1 has 3 cells, the header 2"):
        read_table(path)


def test_ensemble_and_demo_tables_have_one_writer_that_replaces_the_file_in_one_step(tmp_path, monkeypatch):
    from jaxwave import demo
    from jaxwave.sweep import write_ensemble_table
    assert write_ensemble_table is tables.write_ensemble_table
    path = tmp_path / "ensemble.csv"
    means = [dict(column="seed-1000Pa", kind="P", amplitude=1e-3, subtract_control=False, n_members=3,
                  wave_speed=250.5, wave_speed_error=float("nan")),
             dict(column="seed-1000Pa", kind="S", amplitude=1e-3, subtract_control=False, n_members=3,
                  wave_speed=None, wave_speed_error=2.0)]
    tables.write_ensemble_table(path, means)
    rows = read_table(path)
    assert list(rows[0]) == list(means[0])                                   # the first row's keys, in order
    assert [r["kind"] for r in rows] == ["P", "S"] and rows[0]["subtract_control"] == "False"
    assert rows[0]["wave_speed"] == 250.5 and np.isnan(rows[0]["wave_speed_error"])
    assert np.isnan(rows[1]["wave_speed"]) and rows[1]["wave_speed_error"] == 2.0

    def killed(fd):
        raise KeyboardInterrupt
    monkeypatch.setattr(tables.os, "fsync", killed)                         # killed before the new text is on disk
    with pytest.raises(KeyboardInterrupt):
        tables.write_ensemble_table(path, means[:1])
    monkeypatch.undo()
    assert len(read_table(path)) == 2                                        # the table it replaces is intact

    pulses = tmp_path / "pulses.csv"
    demo.write_rows(pulses, [{k: 1.0 for k in demo.PULSE_FIELDS} | {"column": "seed-100Pa", "kind": "S",
                                                                     "wave_speed": 3.0}])
    (row,) = read_table(pulses)
    assert tuple(row) == demo.PULSE_FIELDS and row["kind"] == "S" and row["speed_below_top"] == 1.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ensemble.csv", "ensemble.csv.partial", "pulses.csv"]


def test_a_row_is_keyed_by_numbers_and_every_setting():
    row = dict(column="c", member=0.0, kind="P", amplitude=0.001, duration=8e-3, dt=1e-6, n_bins=25.0)
    assert row_key(row) == row_key(dict(row, amplitude=1e-3, member=0, n_bins=25, duration=0.008))
    assert row_key(dict(row, member="")) == row_key(row)                      # a blank member is member 0
    assert row_key(dict(row, dt=2e-6)) != row_key(row) and row_key(dict(row, kind="S")) != row_key(row)
    assert len(IDENTITY) == 4 + len(tables.SETTINGS) - 1
    assert duplicate_rows([row, dict(row, kind="S"), dict(row, amplitude=1e-3)]) == [[1, 3]]


def test_repeated_grid_values_run_once_and_count_once(stub, tmp_path, fake_pulses, capsys):
    table = tmp_path / "sweep.csv"
    rows = jw.sweep([stub, stub], [1e-3, 0.001, 2e-3], ["P", "P"], table=table)
    assert fake_pulses == [("P", [1e-3]), ("P", [2e-3])] and len(rows) == 2
    err = capsys.readouterr().err
    assert err.startswith("2 pulses to run\n") and "2/2" in err and "/4" not in err and "/8" not in err
    assert len(read_table(table)) == 2
    jw.sweep(["seed-1000Pa", "seed-1000Pa"], [1e-3, 0.001], ["P", "P"], table=table, progress=False)
    assert fake_pulses[2:] == [("P", [1e-3])] and len(read_table(table)) == 3
    other = unmeasured_column(n_layers=50)       # another column at the same P_c: the same name
    with pytest.raises(ValueError, match="columns: two different columns are both named 'P_c=1000'"):
        jw.sweep([stub, other], [1e-3], ["P"], progress=False)


def test_the_cli_sweep_counts_the_pulses_that_run(tmp_path, fake_pulses, capsys):
    from jaxwave.cli import main as cli
    from jaxwave.io import save_column
    path = save_column(unmeasured_column(), tmp_path / "c.npz")
    cli(["sweep", "--columns", f"{path},{path}", "--kinds", "P,P", "--amplitudes", "1e-3,0.001",
         "--out", str(tmp_path / "A")])
    assert capsys.readouterr().out == f"1 pulses in {tmp_path / 'A' / 'sweep.csv'}\n"
    assert len(read_table(tmp_path / "A" / "sweep.csv")) == 1


def test_a_table_holding_a_pulse_twice_is_refused_by_sweep_study_and_fit_and_repaired(stub, tmp_path, fake_pulses,
                                                                                      capsys):
    from jaxwave.cli import main as cli
    from jaxwave.study import study
    table = tmp_path / "frictionless" / "sweep.csv"
    table.parent.mkdir()
    jw.sweep([stub], [1e-3, 2e-3, 3e-3, 4e-3], ["P"], table=table, progress=False)
    lines = table.read_text().splitlines(keepends=True)
    table.write_text("".join(lines + [lines[1], lines[2]]))                   # rows 1 and 2 again, as rows 5, 6
    message = (r"sweep.csv: the table holds a pulse more than once: rows 1 and 5 are P_c=1000, member 0, P, "
               r"amplitude 0.001; rows 2 and 6 are P_c=1000, member 0, P, amplitude 0.002; .*keep the first of "
               r"each with `jaxwave repair .*sweep.csv`")
    with pytest.raises(ValueError, match=message):
        jw.sweep([stub], [1e-3], ["P"], table=table, progress=False)
    with pytest.raises(ValueError, match=message):
        study(tmp_path, frictions=("frictionless",), progress=False)
    with pytest.raises(SystemExit):
        cli(["fit", str(table), "--by", "kind", "--pressure", "confining_pressure"])
    assert "the table holds a pulse more than once: rows 1 and 5" in capsys.readouterr().err
    assert len(fake_pulses) == 4                                              # nothing ran on the bad table
    cli(["repair", str(table)])
    assert capsys.readouterr().out == (f"{table}: kept the first row of each of 2 repeated pulses and removed rows "
                                       "5, 6 (2 rows)\n")
    assert table.read_text() == "".join(lines)
    assert repair(table) == tables.Repaired([]) and not table.with_name("sweep.csv.lock").exists()


def test_the_lock_is_exclusive_released_on_any_exit_and_a_stale_one_taken_over(stub, tmp_path, fake_pulses):
    table = tmp_path / "sweep.csv"
    lock = tmp_path / "sweep.csv.lock"
    with tables.open_table(table) as held:
        assert lock.read_text().startswith(f"pid {os.getpid()} on ")
        with pytest.raises(TableLocked, match=rf"table '{table}' is being written by another process "
                                              rf"\(pid {os.getpid()} on .*; lock file {lock}\)"):
            jw.sweep([stub], [1e-3], ["P"], table=table, progress=False)
        with pytest.raises(TableLocked):
            tables.open_table(table)
        tables.append_rows(held, [jw.sweep([stub], [1e-3], ["P"], progress=False)[0]])
        with pytest.raises(ValueError, match="already holds the pulse P_c=1000, P, amplitude 0.001"):
            tables.append_rows(held, [held.rows[0]])
        with pytest.raises(TableLocked):
            repair(table)
    assert not lock.exists()
    with pytest.raises(KeyboardInterrupt):
        with tables.open_table(table):
            raise KeyboardInterrupt
    assert not lock.exists()
    lock.write_text(f"pid {dead_pid()} on elsewhere\n")                      # left by a killed writer
    with pytest.warns(StaleLockWarning, match=rf"took over the lock left by pid {dead_pid()} on elsewhere"):
        jw.sweep([stub], [1e-3, 2e-3], ["P"], table=table, progress=False)
    assert [r["amplitude"] for r in read_table(table)] == [1e-3, 2e-3] and not lock.exists()


def dead_pid(cache={}) -> int:
    """The pid of a process that has exited."""
    if "pid" not in cache:
        child = subprocess.Popen([sys.executable, "-c", "pass"])
        child.wait()
        cache["pid"] = child.pid
    return cache["pid"]


RACE_SCRIPT = """
import importlib, sys, time
sys.path.insert(0, {tests!r})
from conftest import FakePulse
from jaxwave.cli import main
def slow(column, kind, amplitudes, **options):
    print("running", flush=True)
    time.sleep(0.05)
    return [FakePulse(kind, a) for a in amplitudes]
importlib.import_module("jaxwave.sweep").pulses = slow
main(["sweep", "--columns", {column!r}, "--amplitudes", {amplitudes!r}, "--kinds", "P,S", "--out", {out!r}])
"""


@pytest.fixture
def no_estimates(monkeypatch):
    """No record of this machine's speed (no cost estimate, here or in the processes started)."""
    monkeypatch.setenv("JAXWAVE_CACHE", "0")


def _race(tmp_path, n_amplitudes):
    """(column file, amplitudes, script) of a sweep process into ``tmp_path/A``."""
    from jaxwave.io import save_column
    column = str(save_column(unmeasured_column(), tmp_path / "c.npz"))
    amplitudes = [float(f"{a:g}") for a in np.geomspace(1e-5, 1e-2, n_amplitudes)]
    script = RACE_SCRIPT.format(tests=TESTS, column=column, amplitudes=",".join(map(repr, amplitudes)),
                                out=str(tmp_path / "A"))
    return column, amplitudes, script


def test_two_sweep_processes_on_one_table_one_is_refused_and_a_killed_one_is_taken_over(tmp_path, fake_pulses,
                                                                                        no_estimates):
    import socket
    column, amplitudes, script = _race(tmp_path, 200)
    first = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                             text=True)
    assert first.stdout.readline().strip() == "running"                      # holds the lock, writing
    second = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert second.returncode == 2 and "running" not in second.stdout
    table = tmp_path / "A" / "sweep.csv"
    assert second.stderr.strip().splitlines()[-1] == (
        f"jaxwave sweep: error: table '{table}' is being written by another process (pid {first.pid} on "
        f"{socket.gethostname()}; lock file {table}.lock): one process writes a table at a time; wait for it to "
        "finish, or write to another table")
    first.send_signal(signal.SIGKILL)
    first.wait()
    first.stdout.close()
    assert (tmp_path / "A" / "sweep.csv.lock").read_text().startswith(f"pid {first.pid} ")   # left behind
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TornRowWarning)                       # if the kill tore a row
        assert 0 < len(read_table(table)) < 400
        with pytest.warns(StaleLockWarning, match=f"left by pid {first.pid} "):
            rows = jw.sweep([column], amplitudes, ["P", "S"], table=table, progress=False, duration=8e-3)
    assert len(rows) == 400 and len(read_table(table)) == 400 and duplicate_rows(read_table(table)) == []


# SIGINT delivered and handled as from a shell: a test worker's own SIGINT
# disposition or mask (left by whatever ran in it before) is inherited across
# exec, and an ignored or blocked SIGINT would never reach the sweep.
CTRL_C_AS_FROM_A_SHELL = """
import signal
signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
signal.signal(signal.SIGINT, signal.default_int_handler)
"""


def test_a_real_ctrl_c_keeps_the_finished_rows_says_how_to_resume_and_frees_the_table(tmp_path, fake_pulses,
                                                                                       no_estimates):
    column, amplitudes, script = _race(tmp_path, 100)
    child = subprocess.Popen([sys.executable, "-c", CTRL_C_AS_FROM_A_SHELL + script], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    for _ in range(3):
        assert child.stdout.readline().strip() == "running"
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=60)
    table = tmp_path / "A" / "sweep.csv"
    assert child.returncode == 130 and "Traceback" not in err
    assert err.splitlines()[-1] == (f"jaxwave sweep: interrupted: the pulses finished so far are kept in {table}; "
                                    "run the same command again to resume")
    kept = read_table(table)
    assert 2 <= len(kept) < 200 and not table.with_name("sweep.csv.lock").exists()
    rows = jw.sweep([column], amplitudes, ["P", "S"], table=table, progress=False, duration=8e-3)
    assert len(fake_pulses) == 200 - len(kept) and len(rows) == len(read_table(table)) == 200


class Killed(BaseException):
    """A sweep's process dying (SIGKILL: no handler runs in the real thing)."""


AMPLITUDES = (1e-5, 0.00001, 2e-5, 3e-5, 3.0e-5, 4e-5)       # repeats as numbers, written two ways
SWEEPS = st.lists(st.fixed_dictionaries(dict(
    amplitudes=st.lists(st.sampled_from(AMPLITUDES), min_size=1, max_size=6),
    kinds=st.lists(st.sampled_from(("P", "S")), min_size=1, max_size=3),
    duration=st.sampled_from((4e-3, 8e-3)),
    batch_size=st.integers(1, 3),
    kill_at=st.one_of(st.none(), st.integers(0, 5)),           # the batch during which it dies
    torn=st.booleans(),                                         # ... halfway through writing a row
    stale=st.booleans(),                                        # ... leaving its lock file behind
    intrude_at=st.one_of(st.none(), st.integers(0, 5)),        # a second sweep starts during this batch
)), min_size=1, max_size=5)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sweeps=SWEEPS, cut=st.floats(0.05, 0.95))
def test_any_interleaving_of_sweeps_and_kills_holds_each_pulse_at_most_once(sweeps, cut, stub, tmp_path_factory,
                                                                            monkeypatch):
    table = tmp_path_factory.mktemp("property") / "sweep.csv"
    sweep_module = importlib.import_module("jaxwave.sweep")
    for plan in sweeps:
        batches = []

        def fake(column, kind, amplitudes, **options):
            batches.append(kind)
            if plan["intrude_at"] == len(batches) - 1:
                with pytest.raises(TableLocked):
                    jw.sweep([stub], AMPLITUDES, ["P", "S"], table=table, progress=False)
            if plan["kill_at"] == len(batches) - 1:
                if plan["torn"]:
                    row = dict(column="P_c=1000", kind=kind, amplitude=amplitudes[0], arrival_times=np.ones(25),
                               **sweep_module.pulse_settings(stub, dict(duration=options["duration"])))
                    text = tables.rows_text([row], header=not table.exists() or table.stat().st_size == 0)
                    with open(table, "a") as f:
                        f.write(text[:max(1, int(cut * len(text)))])
                raise Killed
            return [FakePulse(kind, a) for a in amplitudes]
        monkeypatch.setattr(sweep_module, "pulses", fake)
        options = dict(table=table, progress=False, duration=plan["duration"], batch_size=plan["batch_size"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", TornRowWarning)
            warnings.simplefilter("ignore", StaleLockWarning)
            try:
                rows = jw.sweep([stub], plan["amplitudes"], plan["kinds"], **options)
            except Killed:
                if plan["stale"]:
                    table.with_name("sweep.csv.lock").write_text(f"pid {dead_pid()} on elsewhere\n")
            except ValueError as refused:      # a pulse of the grid is in the table with another duration
                assert "was made with duration=" in str(refused)
            else:
                expected = {(k, float(a)) for k in plan["kinds"] for a in plan["amplitudes"]}
                assert sorted((r["kind"], r["amplitude"]) for r in rows) == sorted(expected)
            held = read_table(table) if table.exists() else []
        assert duplicate_rows(held) == []
        assert len({(r["kind"], r["amplitude"]) for r in held}) == len(held)


def test_the_table_and_cost_warnings_and_the_lock_error_are_exported():
    exported = {"CostWarning": checks.CostWarning, "TornRowWarning": TornRowWarning,
                "StaleLockWarning": StaleLockWarning, "TableLocked": TableLocked}
    assert set(exported) <= set(jw.__all__)
    assert all(getattr(jw, name) is cls for name, cls in exported.items())
    assert issubclass(jw.TableLocked, ValueError) and issubclass(jw.CostWarning, UserWarning)


def test_a_torn_last_line_is_dropped_with_a_warning_and_rerun(stub, tmp_path, fake_pulses):
    table = tmp_path / "sweep.csv"
    jw.sweep([stub], [1e-5, 2e-5, 3e-5], ["P"], table=table, progress=False)
    text = table.read_bytes()
    table.write_bytes(text[:-40])                                  # cut inside the last row's arrival times
    with pytest.warns(TornRowWarning, match="sweep.csv: dropped row 3, its last line, cut short by an interrupted"):
        assert len(read_table(table)) == 2
    with pytest.warns(UserWarning, match="dropped row 3"):
        rows = jw.sweep([stub], [1e-5, 2e-5, 3e-5], ["P"], table=table, progress=False)
    assert fake_pulses[-1] == ("P", [3e-5]) and len(rows) == 3
    assert table.read_bytes() == text                              # rewritten intact, row 3 once


FAULT_SCRIPT = """
import importlib, sys, numpy as np
sys.path.insert(0, {tests!r})
import jaxwave as jw
from conftest import unmeasured_column
from conftest import FakePulse
sweep_module = importlib.import_module("jaxwave.sweep")
sweep_module.pulses = lambda column, kind, amplitudes, **o: [FakePulse(kind, a) for a in amplitudes]
print("ready", flush=True)
jw.sweep([unmeasured_column()], {amplitudes!r}, ["P", "S"], table={table!r}, progress=False)
"""


def test_a_sweep_killed_while_writing_resumes_with_an_intact_table(stub, tmp_path, fake_pulses):
    import signal
    import time
    table = tmp_path / "sweep.csv"
    amplitudes = [float(a) for a in np.linspace(1e-5, 1e-2, 60)]
    script = FAULT_SCRIPT.format(tests=os.path.dirname(__file__), amplitudes=amplitudes, table=str(table))
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "ready"
    deadline = time.monotonic() + 60
    while (not table.exists() or table.stat().st_size < 10_000) and time.monotonic() < deadline:
        time.sleep(0.005)
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert child.returncode == -signal.SIGKILL
    written = len(table.read_text().splitlines()) - 1
    assert 0 < written < 120                                       # killed mid-sweep
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)               # the torn line, if the kill tore one
        rows = jw.sweep([stub], amplitudes, ["P", "S"], table=table, progress=False)
    assert len(rows) == 120
    table_rows = read_table(table)
    keys = [(r["kind"], r["amplitude"]) for r in table_rows]
    assert sorted(keys) == sorted((k, a) for k in ("P", "S") for a in amplitudes)      # each row once
    assert all(len(r["arrival_times"]) == 25 for r in table_rows)


HELD_SCRIPT = """
import importlib, os, sys, time
sys.path.insert(0, {tests!r})
import jaxwave as jw
from conftest import FakePulse, unmeasured_column
def held(column, kind, amplitudes, **options):
    print("running", flush=True)
    while not os.path.exists({go!r}):
        time.sleep(0.01)
    return [FakePulse(kind, a) for a in amplitudes]
importlib.import_module("jaxwave.sweep").pulses = held
jw.sweep([unmeasured_column()], {amplitudes!r}, ["P"], table={table!r}, progress=False)
"""


def test_a_table_reached_through_a_symlink_is_locked_and_written_as_its_file(stub, tmp_path, fake_pulses):
    table, alias, go = tmp_path / "sweep.csv", tmp_path / "alias.csv", tmp_path / "go"
    jw.sweep([stub], [1e-5, 2e-5], ["P"], table=table, progress=False)
    table.write_bytes(table.read_bytes()[:-30])                   # a torn last row: the child rewrites the table
    alias.symlink_to(table.name)
    script = HELD_SCRIPT.format(tests=TESTS, go=str(go), amplitudes=[1e-5, 2e-5, 3e-5], table=str(alias))
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        assert child.stdout.readline().strip() == "running"      # the child holds the table, by its symlink
        with pytest.raises(TableLocked, match=rf"is being written by another process \(pid {child.pid} on .*; "
                                              rf"lock file {table}.lock\)"):
            jw.sweep([stub], [1e-5, 2e-5, 3e-5], ["P"], table=table, progress=False)
        with pytest.raises(TableLocked):
            repair(table)
    finally:
        go.touch()
        out, err = child.communicate(timeout=60)
    assert child.returncode == 0, err
    assert alias.is_symlink() and os.readlink(alias) == "sweep.csv"       # the rewrite went to the file
    rows = read_table(alias)
    assert [r["amplitude"] for r in rows] == [1e-5, 2e-5, 3e-5] and duplicate_rows(rows) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alias.csv", "go", "sweep.csv"]   # no lock file left
    assert len(fake_pulses) == 2


def _without_column(table, key):
    """Remove the column ``key`` from the CSV ``table`` by hand."""
    lines = [line.split(",") for line in table.read_text().splitlines()]
    drop = lines[0].index(key)
    table.write_text("".join(",".join(c for i, c in enumerate(cells) if i != drop) + "\n" for cells in lines))


def test_columns_a_user_added_are_kept_through_a_rewrite_and_new_rows(stub, tmp_path, fake_pulses):
    table = tmp_path / "sweep.csv"
    jw.sweep([stub], [1e-5, 2e-5], ["P"], table=table, progress=False)
    lines = table.read_text().splitlines()
    table.write_text("\n".join([lines[0] + ",note", lines[1] + ",checked by hand", lines[2] + ",7"]) + "\n")
    _without_column(table, "member")                             # an older header: rewritten when opened
    jw.sweep([stub], [1e-5, 2e-5, 3e-5], ["P"], table=table, progress=False)
    header = table.read_text().splitlines()[0].split(",")
    assert header == list(tables.COLUMNS) + ["note"]
    rows = read_table(table)
    assert [(r["amplitude"], r["note"]) for r in rows] == [(1e-5, "checked by hand"), (2e-5, "7"), (3e-5, "")]
    jw.sweep([stub], [4e-5], ["P"], table=table, progress=False)              # a full header: appended as it is
    assert [r["note"] for r in read_table(table)] == ["checked by hand", "7", "", ""]
    assert fake_pulses == [("P", [1e-5]), ("P", [2e-5]), ("P", [3e-5]), ("P", [4e-5])]


def test_a_table_without_a_result_column_is_refused_and_repair_removes_its_rows_to_run_again(stub, tmp_path,
                                                                                           fake_pulses, capsys):
    from jaxwave.cli import main as cli
    from jaxwave.io import save_column
    column = str(save_column(stub, tmp_path / "c.npz"))
    table = tmp_path / "A" / "sweep.csv"
    sweep = ["sweep", "--columns", column, "--kinds", "P", "--amplitudes", "1e-5,2e-5", "--out", str(tmp_path / "A")]
    cli(sweep)
    for key in ("wave_speed_fit", "arrival_times"):
        kept = table.read_text()
        _without_column(table, key)
        capsys.readouterr()
        with pytest.raises(SystemExit) as refused:
            cli(sweep)
        assert refused.value.code == 2
        assert capsys.readouterr().err == (
            f"jaxwave sweep: error: {table}: the table has no result column {key}: its 2 rows would count as done "
            f"without it; restore the column, or remove those rows with `jaxwave repair {table}` (the sweep then "
            "runs them again)\n")
        with pytest.raises(ValueError, match=f"no result column {key}"):
            jw.sweep([column], [1e-5], ["P"], table=table, progress=False)
        table.write_text(kept)
    _without_column(table, "vy_over_vx")
    assert len(fake_pulses) == 2                                  # nothing ran on the table without its results
    cli(["repair", str(table)])
    assert capsys.readouterr().out == (f"{table}: removed its 2 rows, which had no vy_over_vx (no such column), "
                                       "and gave the header every column: a sweep runs them again\n")
    assert table.read_text().splitlines() == [",".join(tables.COLUMNS)]
    cli(sweep)
    assert fake_pulses[2:] == [("P", [1e-5]), ("P", [2e-5])] and len(read_table(table)) == 2


def test_repair_says_it_dropped_a_torn_last_row(stub, tmp_path, fake_pulses, capsys):
    from jaxwave.cli import main as cli
    table = tmp_path / "sweep.csv"
    jw.sweep([stub], [1e-5, 2e-5, 3e-5], ["P"], table=table, progress=False)
    whole = table.read_bytes()
    lines = whole.splitlines(keepends=True)
    table.write_bytes(b"".join(lines[:3]) + lines[3][:50])        # row 3 cut short
    cli(["repair", str(table)])
    captured = capsys.readouterr()
    assert captured.out == f"{table}: dropped row 3, its last line, cut short by an interrupted write\n"
    assert captured.err == ""                                    # said once, not also as a warning
    assert table.read_bytes() == b"".join(lines[:3])
    table.write_bytes(b"".join(lines[:3] + lines[1:2]) + lines[3][:50])   # a repeat and a torn row
    assert repair(table).report(table) == (f"{table}: dropped row 4, its last line, cut short by an interrupted "
                                           "write; kept the first row of each of 1 repeated pulses and removed "
                                           "rows 3 (1 rows)")
    cli(["repair", str(table)])
    assert capsys.readouterr().out == f"{table}: each pulse once, every line whole; nothing to repair\n"
    assert table.read_bytes() == b"".join(lines[:3])


def _as_a_user() -> list[str]:
    """The command prefix that runs a child as any user meets file permissions:
    as root, without root's overrides of them (``setpriv``), so that a
    read-only folder is read-only to it; skips the test where it cannot."""
    if os.geteuid() != 0:
        return []
    import shutil
    if shutil.which("setpriv") is None:
        pytest.skip("running as root, and no setpriv to run a child without root's file overrides")
    prefix = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search,-fowner", "--inh-caps=-all"]
    if subprocess.run(prefix + ["true"]).returncode != 0:
        pytest.skip("running as root, and setpriv cannot drop root's file overrides here")
    return prefix


def test_a_sweep_that_completes_in_a_read_only_folder_succeeds_though_its_lock_file_stays(stub, tmp_path,
                                                                                          fake_pulses, no_estimates):
    column, _, script = _race(tmp_path, 2)
    folder = tmp_path / "A"
    folder.mkdir()
    jw.sweep([column], [1e-5], ["P", "S"], table=folder / "sweep.csv", progress=False, duration=8e-3)
    lock = folder / "sweep.csv.lock"
    lock.write_text(f"pid {dead_pid()} on elsewhere\n")            # writable, left by a killed writer
    prefix = _as_a_user()
    folder.chmod(0o555)
    try:
        child = subprocess.run(prefix + [sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    finally:
        folder.chmod(0o755)
    assert child.returncode == 0, child.stderr
    assert child.stdout.splitlines()[-1] == f"4 pulses in {folder / 'sweep.csv'}"
    assert "Traceback" not in child.stderr and "error" not in child.stderr
    assert len(read_table(folder / "sweep.csv")) == 4
    assert lock.read_text() == ""                        # emptied: the next writer finds no holder named
    with warnings.catch_warnings():
        warnings.simplefilter("error", StaleLockWarning)
        assert len(jw.sweep([column], [1e-5, 1e-2], ["P", "S"], table=folder / "sweep.csv", progress=False,
                            duration=8e-3)) == 4


def test_fit_refuses_rows_of_one_pulse_made_with_different_settings_unless_by_separates_them(tmp_path, capsys):
    import json
    from jaxwave.cli import main as cli
    from jaxwave.powerlaw import fit_table
    table = tmp_path / "sweep.csv"
    lines = ["column,member,kind,amplitude,duration,stable_pressure,wave_speed_fit"]
    for duration, scale in ((0.008, 1.0), (0.004, 1.1)):
        for pressure in (100, 1000, 10000):
            lines += [f"seed-{pressure}Pa,0,{kind},0.001,{duration},{pressure},{scale * a * pressure ** 0.25}"
                      for kind, a in (("P", 20.0), ("S", 12.0))]
    table.write_text("\n".join(lines) + "\n")
    with pytest.raises(SystemExit) as refused:
        cli(["fit", str(table), "--by", "kind"])
    assert refused.value.code == 2
    assert capsys.readouterr().err == (
        f"jaxwave fit: error: {table}: rows 1 and 7 are one pulse (seed-100Pa, member 0, P, amplitude 0.001) made "
        "with different settings (duration 0.008 and 0.004): one fit would mix them; fit each setting apart with "
        "by=['kind', 'duration'] (`jaxwave fit --by kind,duration`), or fit a table of one setting\n")
    with pytest.raises(ValueError, match=r"fit each setting apart with by=\['duration'\]"):
        fit_table(table, by=None)
    cli(["fit", str(table), "--by", "kind,duration", "--json", "-"])
    result = json.loads(capsys.readouterr().out)
    fits = result["fit"]["fits"]
    assert result["by"] == ["kind", "duration"] and sorted(fits) == [
        "P duration=0.004", "P duration=0.008", "S duration=0.004", "S duration=0.008"]
    assert all(f["n"] == 3 and f["b"] == pytest.approx(0.25, abs=1e-9) for f in fits.values())
    assert fits["P duration=0.004"]["a"] == pytest.approx(1.1 * fits["P duration=0.008"]["a"], rel=1e-9)
    assert fit_table(table, by="duration", speed_key="wave_speed_fit")["fit"]["kinds"] == ["0.004", "0.008"]
    from jaxwave.powerlaw import _check_one_setting_per_pulse
    for setting in ("frictionless", "mindlin"):                  # a study's tables: each pulse with one setting
        for name in ("sweep.csv", "ensemble.csv"):
            shipped = os.path.join(TESTS, "..", "docs", "results", setting, name)
            _check_one_setting_per_pulse(shipped, read_table(shipped), [])
