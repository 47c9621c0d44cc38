"""Sweeps and studies on a real Dask cluster (a LocalCluster of 2 worker
processes, one thread each): the same rows as in-process, bit for bit; a
worker killed mid-sweep, its pulse rerun; a killed client resumed; a
failing pulse stopping the sweep with the pulse named. Starting the workers
and their first pulse takes tens of seconds, so these are slow tests; the
default suite checks the arguments, the missing-extra error, a refused
scheduler address and a scheduler process killed while a sweep waits on it."""

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

import jaxwave as jw
from jaxwave import cluster as jw_cluster
from jaxwave.cli import main
from jaxwave.compile_cache import cache_directory
from jaxwave.io import save_column
from jaxwave.sweep import RESULTS, SETTINGS, read_table, setting_text

from conftest import unmeasured_column

distributed = pytest.importorskip("distributed", reason="the dask extra is not installed")

OPTIONS = dict(duration=1e-4)                  # 100 steps of 1 us: each pulse takes a fraction of a second
AMPLITUDES = [1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3]
pytestmark = pytest.mark.filterwarnings("ignore::jaxwave.ResolutionWarning")   # 25 bins on a 0.26 m column


@pytest.fixture(scope="module")
def client():
    """A client of a LocalCluster of 2 worker processes, one thread each."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) \
            as local, distributed.Client(local) as c:
        yield c


@pytest.fixture(scope="module")
def in_process(seed_top):
    """The in-process sweep of every AMPLITUDES P pulse on the seed's top (rows by amplitude)."""
    return {row["amplitude"]: row for row in jw.sweep([seed_top], AMPLITUDES, ["P"], progress=False, **OPTIONS)}


def same_rows(rows, expected):
    """Every result of ``rows`` equals ``expected``'s (by amplitude) bit for bit (but the wall time)."""
    for row in rows:
        want = expected[row["amplitude"]]
        np.testing.assert_array_equal(row["arrival_times"], want["arrival_times"])
        for key in RESULTS[1:-2]:             # the column's name, the wall time and the arrival times left out
            assert row[key] == want[key] or (row[key] != row[key] and want[key] != want[key]), key
        assert [setting_text(k, row[k]) for k in SETTINGS] == [setting_text(k, want[k]) for k in SETTINGS]


def rows_in(path) -> int:
    """The rows of a table being written (its complete lines but the header)."""
    return max(path.read_bytes().count(b"\n") - 1, 0) if path.exists() else 0


def table_keys(path):
    return sorted((r["column"], r["member"], r["kind"], r["amplitude"]) for r in read_table(path))


@pytest.mark.slow
def test_a_sweep_on_workers_equals_the_in_process_sweep(client, seed_top, in_process, tmp_path, capsys):
    table = tmp_path / "sweep.csv"
    rows = jw.sweep([seed_top], AMPLITUDES[:4], ["P"], table=table, client=client, **OPTIONS)
    assert [r["amplitude"] for r in rows] == AMPLITUDES[:4]
    same_rows(rows, in_process)
    same_rows(read_table(table), in_process)                  # the table as written, read back
    shares = capsys.readouterr().err.rsplit("by worker ", 1)[1].split("]")[0]
    assert sum(int(part.split(": ")[1]) for part in shares.split(", ")) == 4     # each worker's share, summed
    cache = client.run(lambda: __import__("jax").config.jax_compilation_cache_dir)   # set by jaxwave's import
    assert set(cache.values()) == {str(cache_directory())}     # the workers use the persistent cache


@pytest.mark.slow
def test_a_killed_worker_s_pulse_is_rerun_and_each_row_written_once(client, seed_top, in_process, tmp_path):
    table, killed, finished = tmp_path / "sweep.csv", [], threading.Event()

    def kill_a_busy_worker():            # once a row is written, SIGKILL a worker that holds a pulse
        pids = client.run(os.getpid)
        while not (killed or finished.is_set()):
            busy = [address for address, keys in client.processing().items() if keys and address in pids]
            if rows_in(table) >= 1 and busy:
                os.kill(pids[busy[0]], signal.SIGKILL)
                killed.append(busy[0])
            time.sleep(0.005)
    killer = threading.Thread(target=kill_a_busy_worker, daemon=True)
    killer.start()
    try:
        rows = jw.sweep([seed_top], AMPLITUDES, ["P"], table=table, client=client, progress=False, **OPTIONS)
    finally:
        finished.set()
        killer.join()
    assert killed, "no worker was killed while it held a pulse"
    assert table_keys(table) == sorted(("P_c=1000", 0.0, "P", a) for a in AMPLITUDES)   # each row once
    same_rows(rows, in_process)
    client.wait_for_workers(2, timeout=60)                    # the nanny restarts the killed worker


@pytest.mark.slow
def test_a_killed_client_resumes_where_its_table_ends(client, seed_top, in_process, tmp_path, monkeypatch):
    column, table = save_column(seed_top, tmp_path / "top.npz"), tmp_path / "sweep.csv"
    script = textwrap.dedent(f"""
        import os, threading, time, warnings
        import distributed, jaxwave as jw
        warnings.simplefilter("ignore")

        def die_after_two_rows():          # the client is killed (no clean exit) once two rows are in
            while not (os.path.exists({str(table)!r}) and open({str(table)!r}, "rb").read().count(b"\\n") >= 3):
                time.sleep(0.005)
            os.kill(os.getpid(), 9)
        threading.Thread(target=die_after_two_rows, daemon=True).start()
        with distributed.Client({client.scheduler.address!r}) as client:
            jw.sweep([{str(column)!r}], {AMPLITUDES!r}, ["P"], table={str(table)!r}, client=client,
                     progress=False, duration={OPTIONS['duration']!r})
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert out.returncode == -signal.SIGKILL, out.stderr
    kept = table_keys(table)
    assert 2 <= len(kept) < len(AMPLITUDES) and len(set(kept)) == len(kept)
    submitted = []
    run_units = jw_cluster.run_units
    monkeypatch.setattr(jw_cluster, "run_units", lambda c, units, *a: submitted.append(len(units)) or
                        run_units(c, units, *a))
    rows = jw.sweep([str(column)], AMPLITUDES, ["P"], table=table, client=client, progress=False, **OPTIONS)
    assert submitted == [len(AMPLITUDES) - len(kept)]         # only the missing pulses ran
    assert len(table_keys(table)) == len(set(table_keys(table))) == len(AMPLITUDES)
    same_rows(rows, in_process)


def overlapping(column):
    """``column`` with its highest grain moved deep into its nearest neighbour (refused when its run starts)."""
    position = column.position.copy()
    top = int(np.argmax(np.where(column.group == 0, position[:, 1], -np.inf)))
    nearest = np.argsort(np.linalg.norm(position - position[top], axis=1))[1]
    position[top] = position[nearest] + 0.3 * (position[top] - position[nearest])
    return dataclasses.replace(column, position=position)


@pytest.mark.slow
def test_a_failing_pulse_stops_the_sweep_naming_it_and_writes_no_row(client, seed_top, tmp_path):
    table = tmp_path / "sweep.csv"
    with pytest.raises(ValueError, match=r"P_c=1000 member 0, P pulse at amplitude 0\.000[12]: initial overlap"):
        jw.sweep([overlapping(seed_top)], [1e-4, 2e-4], ["P"], table=table, client=client, progress=False,
                 **OPTIONS)
    assert not table.exists() or read_table(table) == []


@pytest.mark.slow
def test_the_cli_runs_a_sweep_on_a_scheduler(client, seed_top, in_process, tmp_path, capsys):
    column = save_column(seed_top, tmp_path / "top.npz")
    main(["sweep", "--columns", str(column), "--amplitudes", "1e-4,2e-4", "--kinds", "P", "--duration", "1e-4",
          "--out", str(tmp_path / "out"), "--scheduler", client.scheduler.address])
    err = capsys.readouterr().err
    assert f"running on the 2 worker(s) of the Dask scheduler {client.scheduler.address}" in err
    rows = read_table(tmp_path / "out" / "sweep.csv")
    assert sorted(r["amplitude"] for r in rows) == [1e-4, 2e-4]          # in the order their tasks finished
    same_rows(rows, in_process)


ONE_THREAD = """
import hashlib, os, sys, warnings
os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})      # before jax sizes its thread pool
import numpy as np, jaxwave as jw
from jaxwave.pulse import pulses
warnings.simplefilter("ignore")
res = pulses(jw.load_column(sys.argv[1]), "P", [float(sys.argv[2])], duration=float(sys.argv[3]))[0]
print(len(os.sched_getaffinity(0)), hashlib.sha256(np.ascontiguousarray(res.bins.tke).tobytes()).hexdigest())
"""


@pytest.mark.slow
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 cores to change XLA's thread count")
def test_a_pulse_on_one_xla_thread_equals_it_on_every_core(seed_top, tmp_path):
    import hashlib
    from jaxwave.pulse import pulses
    column = save_column(seed_top, tmp_path / "top.npz")
    out = subprocess.run([sys.executable, "-c", ONE_THREAD, str(column), "1e-3", "3e-4"], capture_output=True,
                         text=True, check=True, env=dict(os.environ, JAXWAVE_CACHE="0"))   # compiled for 1 thread
    cores, one_thread = out.stdout.split()
    tke = pulses(seed_top, "P", [1e-3], duration=3e-4)[0].bins.tke
    assert cores == "1" and one_thread == hashlib.sha256(np.ascontiguousarray(tke).tobytes()).hexdigest()


@pytest.mark.slow
def test_a_study_on_workers_resumes_in_process(client, tmp_path, monkeypatch):
    import importlib
    from jaxwave.study import study
    options = dict(pressures=(1000,), amplitudes=(1e-3,), kinds=("P",), frictions=("frictionless",),
                   ensemble=2, duration=2e-4, progress=False)
    first = study(tmp_path, client=client, **options)["frictionless"]
    assert [r["member"] for r in first["rows"]] == [0, 1]
    assert len(read_table(tmp_path / "frictionless" / "sweep.csv")) == 2
    monkeypatch.setattr(importlib.import_module("jaxwave.sweep"), "pulses",
                        lambda *a, **k: pytest.fail("a pulse finished on the cluster ran again"))
    again = study(tmp_path, **options)["frictionless"]
    for resumed, ran in zip(again["rows"], first["rows"]):          # as written by the client, read back
        for key in ("arrival_times", "induced_pressure", "stable_pressure", "n_steps"):
            np.testing.assert_array_equal(resumed[key], ran[key])
    assert (tmp_path / "claims.md").exists()


@pytest.mark.slow
def test_the_cli_starts_its_own_local_cluster(seed_top, in_process, tmp_path, capsys):
    column = save_column(seed_top, tmp_path / "top.npz")
    main(["sweep", "--columns", str(column), "--amplitudes", "1e-4", "--kinds", "P", "--duration", "1e-4",
          "--out", str(tmp_path / "out"), "--workers", "2"])
    assert "running on the 2 worker(s)" in capsys.readouterr().err
    same_rows(read_table(tmp_path / "out" / "sweep.csv"), in_process)


def test_without_distributed_the_error_names_the_extra(monkeypatch, tmp_path, capsys, no_runs):
    monkeypatch.setitem(sys.modules, "distributed", None)      # import distributed raises ModuleNotFoundError
    with pytest.raises(ModuleNotFoundError, match=r"pip install 'jaxwave\[dask\]'"):
        jw.sweep(["seed-1000Pa"], [1e-3], ["P"], client=object())
    with pytest.raises(SystemExit) as exit_:
        main(["sweep", "--columns", "seed-1000Pa", "--out", str(tmp_path), "--workers", "2"])
    assert exit_.value.code == 1
    assert capsys.readouterr().err.strip().endswith("needs distributed, the dask extra: pip install 'jaxwave[dask]'")


def test_a_client_must_be_a_dask_client(no_runs):
    with pytest.raises(ValueError, match="client must be a distributed.Client"):
        jw.sweep(["seed-1000Pa"], [1e-3], ["P"], client="tcp://127.0.0.1:8786")


def test_scheduler_and_workers_exclude_each_other(capsys):
    with pytest.raises(SystemExit):
        main(["sweep", "--scheduler", "tcp://127.0.0.1:8786", "--workers", "2"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_a_refused_scheduler_address_fails_at_once_in_one_line(tmp_path, capsys, no_runs):
    with socket.socket() as closed:                   # a localhost port that nothing listens on
        closed.bind(("127.0.0.1", 0))
        port = closed.getsockname()[1]
    start = time.perf_counter()
    with pytest.raises(SystemExit) as stop:
        main(["sweep", "--columns", "seed-1000Pa", "--amplitudes", "1e-4", "--kinds", "P", "--out", str(tmp_path),
              "--scheduler", f"tcp://127.0.0.1:{port}"])
    assert time.perf_counter() - start < 10                # a client would retry for its 30 s timeout
    err = capsys.readouterr().err.strip()
    assert stop.value.code == 2 and len(err.splitlines()) == 1
    assert err == (f"jaxwave sweep: error: no Dask scheduler at tcp://127.0.0.1:{port}: port {port} of 127.0.0.1 "
                   "refused the connection (start one with `dask scheduler`, or check the address)")


FAKE_PULSES = """
import time
import jaxwave.sweep
from conftest import FakePulse


def slow_fakes(column, kind, amplitudes, **options):
    time.sleep(0.3)
    return [FakePulse(kind, a) for a in amplitudes]


jaxwave.sweep.pulses = slow_fakes
"""


def start_scheduler(folder):
    """(a real Dask scheduler process on localhost, its address)."""
    info = folder / "scheduler.json"
    process = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                "--port", "0", "--no-dashboard", "--scheduler-file", str(info)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not (info.exists() and info.stat().st_size) and time.monotonic() < deadline:
        time.sleep(0.05)
    return process, json.loads(info.read_text())["address"]


def lost_scheduler_line(address, table) -> str:
    return (f"jaxwave sweep: error: lost the Dask scheduler {address} mid-run: the pulses finished so far are kept in "
            f"{table}; run the same command again to resume")


def test_a_scheduler_killed_while_a_sweep_waits_on_it_is_one_line(tmp_path, capfd, monkeypatch):
    """A resumed sweep's two missing pulses wait on a real scheduler with no
    workers; the scheduler is SIGKILLed once it holds their tasks."""
    import importlib
    from conftest import FakePulse
    column, out = save_column(unmeasured_column(), tmp_path / "c.npz"), tmp_path / "out"
    sweep = ["sweep", "--columns", str(column), "--kinds", "P", "--duration", "8e-3", "--out", str(out)]
    with monkeypatch.context() as fake:                      # two rows finished in-process
        fake.setattr(importlib.import_module("jaxwave.sweep"), "pulses",
                     lambda column, kind, amplitudes, **options: [FakePulse(kind, a) for a in amplitudes])
        main(sweep + ["--amplitudes", "1e-5,2e-5"])
    scheduler, address = start_scheduler(tmp_path)

    def kill_once_it_holds_tasks():
        with distributed.Client(address, set_as_default=False) as monitor:
            deadline = time.monotonic() + 60
            while not monitor.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)) \
                    and time.monotonic() < deadline:
                time.sleep(0.01)
        scheduler.send_signal(signal.SIGKILL)
    killer = threading.Thread(target=kill_once_it_holds_tasks, daemon=True)
    killer.start()
    try:
        with pytest.raises(SystemExit) as stop:
            main(sweep + ["--amplitudes", "1e-5,2e-5,3e-5,4e-5", "--scheduler", address])
    finally:
        killer.join()
        scheduler.wait()
    err = capfd.readouterr().err
    assert stop.value.code == 1 and "Traceback" not in err and "NoneType" not in err
    assert err.strip().splitlines()[-1] == lost_scheduler_line(address, out / "sweep.csv")
    assert sorted(r["amplitude"] for r in read_table(out / "sweep.csv")) == [1e-5, 2e-5]


@pytest.mark.slow
def test_a_killed_scheduler_stops_the_sweep_in_one_line_and_the_table_keeps_the_finished_rows(tmp_path, capfd):
    """A real scheduler process and worker process (its pulses fakes of 0.3 s
    each): the scheduler SIGKILLed once two rows are written."""
    preload = tmp_path / "fake_pulses.py"
    preload.write_text(FAKE_PULSES)
    scheduler, address = start_scheduler(tmp_path)
    log = (tmp_path / "worker.log").open("w")
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                               "--no-nanny", "--no-dashboard", "--preload", str(preload)],
                              env=dict(os.environ, PYTHONPATH=os.path.dirname(os.path.abspath(__file__))),
                              stdout=log, stderr=log)
    column, table = save_column(unmeasured_column(), tmp_path / "c.npz"), tmp_path / "out" / "sweep.csv"
    amplitudes = [1e-5, 2e-5, 3e-5, 4e-5, 5e-5, 6e-5, 7e-5, 8e-5]

    def kill_after_two_rows():          # (or after a minute: the sweep then fails the test, not hangs it)
        deadline = time.monotonic() + 60
        while rows_in(table) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        scheduler.send_signal(signal.SIGKILL)
    killer = threading.Thread(target=kill_after_two_rows, daemon=True)
    killer.start()
    try:
        with pytest.raises(SystemExit) as stop:
            main(["sweep", "--columns", str(column), "--amplitudes", ",".join(map(str, amplitudes)), "--kinds", "P",
                  "--duration", "8e-3", "--out", str(tmp_path / "out"), "--scheduler", address])
    finally:
        killer.join()
        worker.kill()
        worker.wait()
        scheduler.wait()
        log.close()
    err = capfd.readouterr().err
    assert rows_in(table) >= 2, (tmp_path / "worker.log").read_text()
    assert stop.value.code == 1 and "Traceback" not in err and "NoneType" not in err
    assert err.strip().splitlines()[-1] == lost_scheduler_line(address, table)
    kept = read_table(table)
    assert 2 <= len(kept) < len(amplitudes) and {r["amplitude"] for r in kept} < set(amplitudes)
