"""inverse.invert_material: recover Young's modulus through the simulator."""

import dataclasses
import json
import math

import numpy as np
import pytest

from inverse.inversion import Target, invert_material, parameter_name, read_targets
from jaxwave.cli import main as cli
from jaxwave.column import chain_column
from jaxwave.differentiable import arrival_times_fn, wave_speed_fn
from jaxwave.tables import TornRowWarning
from inverse.coverage import t_interval

OPTIONS = dict(duration=1.5e-3, n_bins=10)


@pytest.fixture(scope="module")
def column(seed_top):
    return seed_top


@pytest.mark.slow
def test_recovers_youngs_modulus_from_a_speed_and_arrival_times(column):
    # Noiseless targets at E = 2.1e10 Pa: a wave speed at A = 0.1 mm and the
    # per-bin arrival times at 0.2 mm (one batched program over the two).
    truth = column.material
    f = arrival_times_fn(column, "P", 2e-4, **OPTIONS)
    times = np.asarray(f(truth))
    program = f.program
    speed = float(program.speed_of(arrival_times_fn(column, "P", 1e-4, **OPTIONS)(truth), (9, 6)))
    targets = [dict(kind="P", amplitude=1e-4, wave_speed=speed), dict(kind="P", amplitude=2e-4, arrival_times=times)]
    start = dataclasses.replace(truth, youngs_modulus=5e9)
    res = invert_material(column, targets, ("E",), start, bins=(9, 6), steps=12, progress=False, **OPTIONS)
    assert res.converged and len(res.history) <= 12
    assert res.values["youngs_modulus"] == pytest.approx(2.1e10, rel=1e-3)
    assert res.material.youngs_modulus == res.values["youngs_modulus"]
    assert res.loss_history[0] > 1e-2 > res.loss_history[-1]
    # curvature: v ~ E^0.6, so 1 % noise in the targets gives E to about 1-2 %
    assert 0.003 < res.std_per_percent["youngs_modulus"] < 0.03
    assert json.loads(json.dumps(res.to_dict()))["values"]["youngs_modulus"] == pytest.approx(2.1e10, rel=1e-3)


@pytest.mark.slow
def test_a_target_past_what_dt_resolves_stops_the_fit_naming_the_bound(column):
    # 1e6 m/s asks for E far beyond what dt = 1 us resolves for these grains at a 0.1 mm P pulse
    with pytest.raises(ValueError, match=r"the fit's step \d+ took youngs_modulus = \S+ Pa, outside what dt = "
                                         r"1e-06 s resolves: .*\(youngs_modulus <= \S+ Pa\): dt must be <= t_c/10"):
        invert_material(column, [dict(kind="P", amplitude=1e-4, wave_speed=1e6)], ("E",), bins=(9, 6), steps=30,
                        progress=False, **OPTIONS)


@pytest.mark.slow
def test_ensemble_targets_carry_their_degrees_of_freedom_into_the_interval():
    # Fit on three chains (900, 1000, 1100 Pa: three speeds, 2 dof) against their
    # own mean speed at the truth, given a 1 % standard error from 4 packings (3
    # dof). The inversion returns the truth, and E's dof is the Welch-Satterthwaite
    # of the two relative variances, worked out here by hand.
    members = [chain_column(p, n_layers=24) for p in (900.0, 1000.0, 1100.0)]
    options = dict(duration=1.5e-3, n_bins=8)
    truth = members[0].material
    speeds = np.array([float(wave_speed_fn(m, "P", 1e-5, bins=(7, 5), **options)(truth)) for m in members])
    mean = speeds.mean()
    target = dict(kind="P", amplitude=1e-5, wave_speed=mean, wave_speed_error=0.01 * mean, wave_speed_n=4)
    start = dataclasses.replace(truth, youngs_modulus=1.8e10)
    res = invert_material(members, [target], ("E",), start, bins=(7, 5), steps=12, progress=False, **options)
    assert res.values["youngs_modulus"] == pytest.approx(2.1e10, rel=1e-4)
    measured, simulated = 0.01**2, speeds.var(ddof=1) / 3 / mean**2
    welch = (measured + simulated) ** 2 / (measured**2 / 3 + simulated**2 / 2)
    assert 2 < welch < 5 and res.dof["youngs_modulus"] == pytest.approx(welch, rel=1e-6)
    low, high = res.interval(0.95)["youngs_modulus"]     # +- t sigma in ln E, where the fit ran
    value, std = res.values["youngs_modulus"], res.std["youngs_modulus"]
    assert math.log(high / low) / 2 == pytest.approx(t_interval(0.95, welch) * std / value, rel=1e-6)
    assert math.sqrt(low * high) == pytest.approx(value, rel=1e-12)
    record = json.loads(json.dumps(res.to_dict()))
    assert record["interval_95"]["youngs_modulus"] == pytest.approx([low, high])


def test_bad_parameters_and_targets(tmp_path, column):
    assert parameter_name("E") == "youngs_modulus"
    with pytest.raises(ValueError, match="unknown material parameter 'G'"):
        invert_material(column, [dict(kind="P", amplitude=1e-4, wave_speed=200.0)], ("G",))
    with pytest.raises(ValueError, match="frictional initial material"):
        invert_material(column, [dict(kind="P", amplitude=1e-4, wave_speed=200.0)], ("mu",))
    with pytest.raises(ValueError, match="kind must be one of"):
        Target(column, "Q", 1e-4, 200.0)
    with pytest.raises(ValueError, match="wave_speed, arrival_times or observables"):
        Target(column, "P", 1e-4)
    with pytest.raises(ValueError, match="wave_speed_n must be an integer >= 2"):
        Target(column, "P", 1e-4, 200.0, wave_speed_error=2.0, wave_speed_n=1)
    with pytest.raises(ValueError, match="needs a wave_speed_error"):
        Target(column, "P", 1e-4, 200.0, wave_speed_n=4)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ValueError, match="no rows"):
        read_targets(empty, "seed-1000Pa")
    wrong = tmp_path / "wrong.csv"
    wrong.write_text("kind,speed\nP,200\n")
    with pytest.raises(ValueError, match="needs columns kind, amplitude and wave_speed"):
        read_targets(wrong, "seed-1000Pa")
    corrupt = tmp_path / "corrupt.csv"
    corrupt.write_text("column,kind,amplitude,wave_speed\nseed-1000Pa,P,1e-3,fast\n")
    with pytest.raises(ValueError, match="line 2"):
        read_targets(corrupt)
    with pytest.raises(ValueError, match="does not exist"):
        read_targets(tmp_path / "missing.csv")
    with pytest.raises(SystemExit):
        cli(["invert", str(corrupt), "--params", "E"])


def test_targets_read_from_a_sweep_table_with_blank_cells_and_a_torn_last_line(tmp_path):
    table = tmp_path / "ensemble.csv"
    table.write_text("column,kind,amplitude,wave_speed,wave_speed_error,wave_speed_n,arrival_times\n"
                     "seed-1000Pa,P,1e-3,210.5,2.5,4,\n"
                     ",S,0.001,,,,1e-3 2e-3 3e-3\n"
                     "seed-1000Pa,P,3e-")
    with pytest.warns(TornRowWarning, match="ensemble.csv: dropped row 3"):
        first, second = read_targets(table, "seed-100Pa")
    assert (first.column, first.kind, first.amplitude, first.wave_speed) == ("seed-1000Pa", "P", 1e-3, 210.5)
    assert (first.wave_speed_error, first.wave_speed_n, first.arrival_times) == (2.5, 4, None)
    assert (second.column, second.kind, second.amplitude, second.wave_speed) == ("seed-100Pa", "S", 1e-3, None)
    assert second.wave_speed_error is None and second.wave_speed_n is None
    np.testing.assert_array_equal(second.arrival_times, [1e-3, 2e-3, 3e-3])
    table.write_text("column,kind,amplitude,arrival_times\nseed-1000Pa,P,1e-3,1e-3 soon\n")
    with pytest.raises(ValueError, match=r"ensemble.csv: row 1: arrival_times '1e-3 soon' is not space-separated"):
        read_targets(table)
    table.write_text("column,kind,amplitude,wave_speed\nseed-1000Pa,P,,210\n")
    with pytest.raises(ValueError, match=r"target file .*ensemble.csv, line 2: target amplitude must be > 0, got nan"):
        read_targets(table)


def test_a_blank_column_cell_is_named_with_its_line(tmp_path, capsys):
    table = tmp_path / "targets.csv"
    table.write_text("column,kind,amplitude,wave_speed\nseed-1000Pa,P,1e-3,210\n,P,2e-3,220\n")
    blank = r"targets.csv, line 3: the column cell is blank: name the column there, or pass it"
    with pytest.raises(ValueError, match=blank):
        read_targets(table)
    with pytest.raises(SystemExit) as stop:
        cli(["invert", str(table)])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and len(err.strip().splitlines()) == 1 and "None" not in err
    assert err.strip().endswith("line 3: the column cell is blank: name the column there, or pass it "
                                "(read_targets(path, column), jaxwave invert --column)")
    assert read_targets(table, "seed-100Pa")[1].column == "seed-100Pa"
    with pytest.raises(ValueError, match=r"a target needs a column \(a shipped name, a file or a Column, or a list "
                                         r"of them\), got None"):
        Target(None, "P", 1e-3, 210.0)
