"""The command line: an input error is one line naming the argument and its valid values, exit 2;
a pulse writes its summary as JSON and its plots."""

import json
import signal
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

from jaxwave.cli import _joined_negatives, main as cli


def error_of(argv, capsys, code=2) -> str:
    with pytest.raises(SystemExit) as stop:
        cli(argv)
    assert stop.value.code == code
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()


@pytest.mark.parametrize("argv, message", [
    (["sweep", "--kinds", "P,s"],
     "jaxwave sweep: error: argument --kinds: invalid choice 's' (choose from P, S, compression)"),
    (["sweep", "--amplitudes", "1e-3,x"], "argument --amplitudes: expected a float, got 'x'"),
    (["pulse", "seed-1000Pa", "--record-every", "0"], "argument --record-every: must be an integer >= 1, got 0"),
    (["pulse", "seed-1000Pa", "--amplitude", "-1e-3"], "argument --amplitude: must be > 0 and finite, got -1e-3"),
    (["pulse", "seed-1000Pa", "--kind", "s"], "argument --kind: invalid choice: 's'"),
    (["pulse", "seed-1000Pa", "--dt", "nan"], "argument --dt: must be > 0 and finite, got nan"),
])
def test_argument_errors_are_one_line(argv, message, capsys, no_runs):
    assert message in error_of(argv, capsys)


def test_library_errors_name_the_option(capsys, no_runs, tmp_path):
    err = error_of(["pulse", "seed-1000Pa", "--n-periods", "1", "--duration", "1e-7"], capsys)
    assert err.startswith("jaxwave pulse: error: argument --duration: duration must hold at least one record")
    err = error_of(["pulse", "seed-1000Pa", "--period", "1e-6"], capsys)
    assert "argument --period: period must be at least 10 dt" in err
    err = error_of(["pulse", "seed-1000Pa", "--kind", "compression", "--amplitude", "1", "--method", "momentum"],
                   capsys)
    assert "method (of a compression pulse) must be one of ('front',), got 'momentum'" in err
    assert "no column 'nonsense'" in error_of(["info", "nonsense"], capsys)
    table = tmp_path / "targets.csv"
    table.write_text("column,kind,amplitude,wave_speed\nseed-1000Pa,P,1e-3,200\n")
    err = error_of(["invert", str(table), "--n-bins", "5"], capsys)
    assert err == ("jaxwave invert: error: argument --bins: bins must be two or more bin numbers in 1..5 "
                   "(--n-bins) or 'fit', got 16,7")


def test_unwritable_outputs_fail_before_the_run(capsys, no_runs, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    err = error_of(["sweep", "--columns", "seed-1000Pa", "--amplitudes", "1e-5", "--out", str(blocker / "out")],
                   capsys)
    assert err == f"jaxwave sweep: error: --out '{blocker / 'out'}' cannot be made a folder: Not a directory"
    err = error_of(["pulse", "seed-1000Pa", "--json", str(tmp_path / "missing" / "out.json")], capsys)
    assert "--json" in err and "does not exist" in err
    err = error_of(["pulse", "seed-1000Pa", "--plots", str(blocker / "plots")], capsys)
    assert err == f"jaxwave pulse: error: --plots '{blocker / 'plots'}' cannot be made a folder: Not a directory"
    err = error_of(["demo", "--out", str(blocker / "demo")], capsys)
    assert "--out" in err and "cannot be made a folder" in err


def test_negative_numbers_parse_as_values():
    assert _joined_negatives(["pulse", "c", "--amplitude", "-1e-3", "--dt", "1e-6"]) == [
        "pulse", "c", "--amplitude=-1e-3", "--dt", "1e-6"]
    assert _joined_negatives(["fit", "t.csv", "--shared", "--by", "kind"]) == ["fit", "t.csv", "--shared", "--by",
                                                                                  "kind"]


def test_ensemble_options(capsys, no_runs, tmp_path):
    err = error_of(["pulse", "nonsense", "--ensemble"], capsys)
    assert err.startswith("jaxwave pulse: error: no shipped ensemble 'nonsense'; shipped: ") and "seed-1000Pa" in err
    assert "must be an integer >= 1, got 0" in error_of(["sweep", "--ensemble", "0"], capsys)
    # fit --speed-err: the fit of jaxwave.powerlaw weighted by the standard errors
    import json
    from jaxwave.powerlaw import fit_power_law
    table = tmp_path / "ensemble.csv"
    table.write_text("kind,stable_pressure,wave_speed_fit,wave_speed_fit_error\n"
                     "P,100,100,1\nP,1000,150,1.5\nP,10000,300,30\nP,100000,338,3.4\n")
    cli(["fit", str(table), "--speed-err", "wave_speed_fit_error", "--json", "-"])
    fit = json.loads(capsys.readouterr().out)["fit"]
    weighted = fit_power_law([100, 1e3, 1e4, 1e5], [100, 150, 300, 338], speed_err=[1, 1.5, 30, 3.4])
    unweighted = fit_power_law([100, 1e3, 1e4, 1e5], [100, 150, 300, 338])
    assert fit["b"] == pytest.approx(weighted.b, rel=1e-12) and abs(weighted.b - unweighted.b) > 0.01
    assert fit["chi2_reduced"] == pytest.approx(weighted.chi2_reduced, rel=1e-12)


def interrupt(*args, **kwargs):
    raise KeyboardInterrupt


@pytest.mark.parametrize("argv, patched, kept", [
    (["study", "--pressures", "1000", "--ensemble", "1", "--frictions", "frictionless", "--out", "{out}"],
     ("jaxwave.sweep", "pulses"), "the pulses finished so far are kept in {out}/<setting>/sweep.csv; run the same "
                                  "command again to resume"),
    (["sweep", "--columns", "seed-1000Pa", "--amplitudes", "1e-5", "--out", "{out}"], ("jaxwave.sweep", "pulses"),
     "the pulses finished so far are kept in {out}/sweep.csv; run the same command again to resume"),
    (["prepare", "--pressure", "1000", "--out", "{out}.npz", "--checkpoint", "{out}.ckpt.npz"],
     ("jaxwave.prepare", "prepare_column"), "the preparation is kept in {out}.ckpt.npz; run the same command again "
                                            "to resume"),
    (["prepare", "--pressure", "1000", "--out", "{out}.npz"], ("jaxwave.prepare", "prepare_column"),
     "nothing was kept: give --checkpoint FILE to make a preparation resumable"),
    (["pulse", "seed-1000Pa"], ("jaxwave.pulse", "run"), "nothing was kept; run the command again"),
])
def test_ctrl_c_prints_one_line_of_what_was_kept_and_exits_130(argv, patched, kept, capsys, monkeypatch, tmp_path):
    import importlib
    out = tmp_path / "out"
    monkeypatch.setattr(importlib.import_module(patched[0]), patched[1], interrupt)
    with pytest.raises(SystemExit) as stop:
        cli([a.format(out=out) for a in argv])
    err = capsys.readouterr().err
    assert stop.value.code == 130 and "Traceback" not in err, err
    assert err.splitlines()[-1] == f"jaxwave {argv[0]}: interrupted: {kept.format(out=out)}"   # after the progress bar
    assert not list(tmp_path.rglob("*.lock"))                # the tables' locks are released


# A child that takes SIGINT as from a shell (a test worker's ignored or blocked
# SIGINT is inherited across exec), then runs the installed ``jaxwave`` script
# as its console entry point does; ``import jaxwave`` first when asked to.
EARLY_CTRL_C = """
import runpy, signal, sys
signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
signal.signal(signal.SIGINT, signal.default_int_handler)
if sys.argv[1] == "imported":
    import jaxwave
print("started", flush=True)
sys.argv = sys.argv[2:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""
SCRIPT = Path(sysconfig.get_path("scripts")) / "jaxwave"


@pytest.mark.skipif(not SCRIPT.is_file(), reason="the jaxwave script is not installed")
@pytest.mark.parametrize("start, delay", [("bare", 0.05), pytest.param("imported", 0.2, marks=pytest.mark.slow)])
# in the package's imports; in main (the second a slow validation: a child that imports everything first)
def test_ctrl_c_while_the_command_starts_is_one_line_and_exits_130(tmp_path, start, delay):
    out = tmp_path / "study"
    child = subprocess.Popen([sys.executable, "-c", EARLY_CTRL_C, start, str(SCRIPT), "study", "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "started"
    time.sleep(delay)
    child.send_signal(signal.SIGINT)
    _, err = child.communicate(timeout=60)
    assert child.returncode == 130 and "Traceback" not in err, err
    assert err.strip() == "jaxwave: interrupted while starting, before the command did anything; run it again"
    assert not out.exists()


def test_study_prints_each_settings_verdicts(capsys, monkeypatch, tmp_path):
    import importlib
    claims = [{"claim": "v grows with P", "verdict": "holds", "numbers": "b = 0.21"},
              {"claim": "one power law", "verdict": "fails", "numbers": "p = 0.001"}]
    results = {"frictionless": {"claims": claims}, "frictional": {"claims": claims[:1]}}
    monkeypatch.setattr(importlib.import_module("jaxwave.study"), "study", lambda out, **options: results)
    cli(["study", "--out", str(tmp_path)])
    assert capsys.readouterr().out == (
        "frictionless:\n  1. v grows with P: HOLDS\n     b = 0.21\n  2. one power law: FAILS\n     p = 0.001\n"
        "frictional:\n  1. v grows with P: HOLDS\n     b = 0.21\n"
        f"wrote {tmp_path}/<setting>/(sweep.csv, ensemble.csv, fits.json, claims.json, figures) and claims.md\n")


def test_cli_pulse_writes_json(chains, tmp_path, capsys):
    # the pulse of tests/test_pulse.py's arrivals test (one compiled engine)
    from jaxwave.io import save_column
    path = save_column(chains, tmp_path / "chains.npz")
    cli(["pulse", str(path), "--kind", "P", "--amplitude", "1e-5", "--duration", "2e-3", "--json", "-",
         "--plots", str(tmp_path)])
    out = json.loads(capsys.readouterr().out)
    for key in ("kind", "amplitude", "confining_pressure", "induced_pressure", "stable_pressure", "wave_speed",
                "wave_speed_fit", "arrival_times", "n_particles", "n_steps", "wall_seconds",
                "particle_steps_per_second"):
        assert key in out
    assert len(out["arrival_times"]) == 25 and out["arrival_times"][0] is None and out["arrival_times"][-1] > 0
    assert (tmp_path / "energies-P.png").stat().st_size > 10_000
    assert (tmp_path / "envelopes-P.png").stat().st_size > 10_000
