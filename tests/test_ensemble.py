"""Ensembles: a pulse on several columns, its statistics, batched members, sweeps."""

import importlib
import math

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.column import chain_column
from jaxwave.ensemble import ensemble_rows, mean_and_error
from jaxwave.sweep import ensemble_table, read_table

# the pulse of tests/test_differentiable.py on columns of its structure (one compiled engine)
OPTIONS = dict(duration=1.5e-3, n_bins=8, amplitude=1e-5, kind="P")


@pytest.fixture(scope="module")
def members():
    """Three columns of one structure (N, groups, width): chains at 1.0, 1.1 and 1.2 kPa,
    so their bed heights and contacts differ."""
    return [chain_column(p, n_layers=24) for p in (1000.0, 1100.0, 1200.0)]


def test_mean_and_error_are_numpys_over_the_finite_values():
    values = [250.0, 262.0, None, 255.5, np.nan, 259.0]
    finite = np.array([250.0, 262.0, 255.5, 259.0])
    mean, error, n = mean_and_error(values)
    assert n == 4 and mean == pytest.approx(finite.mean(), rel=1e-15)
    assert error == pytest.approx(np.std(finite, ddof=1) / 2.0, rel=1e-15)
    assert math.isnan(mean_and_error([3.0, np.nan])[1]) and mean_and_error([np.nan])[2] == 0


def test_rows_group_by_their_settings_compared_as_numbers():
    """A row read back from a table (floats) and one just computed (ints,
    another spelling of the amplitude) are one pulse; another setting is not."""
    read = dict(column="c", kind="P", amplitude=0.001, n_periods=1.0, record_every=4.0, speed_below_top=100.0)
    fresh = dict(column="c", kind="P", amplitude=1e-3, n_periods=1, record_every=4, speed_below_top=110.0)
    other = dict(fresh, record_every=2)
    keys = ("column", "kind", "amplitude", "n_periods", "record_every")
    one, two = ensemble_rows([read, fresh, other], keys)
    assert one["n_members"] == 2 and one["speed_below_top"] == pytest.approx(105.0)
    assert two["n_members"] == 1 and two["speed_below_top"] == 110.0


def test_ensemble_pulse_is_its_members_pulses_with_their_statistics(members):
    ensemble = jw.pulse(members, **OPTIONS, batched=False)
    single = [jw.pulse(column, **OPTIONS) for column in members]
    assert ensemble.n_members == 3 and ensemble.kind == "P"
    for got, alone in zip(ensemble.members, single):
        np.testing.assert_array_equal(got.bins.tke, alone.bins.tke)
    speeds = np.array([s.wave_speed_fit() for s in single])
    assert np.ptp(speeds) > 0                                  # the members differ
    assert ensemble.mean("wave_speed_fit") == pytest.approx(speeds.mean(), rel=1e-14)
    assert ensemble.error("wave_speed_fit") == pytest.approx(np.std(speeds, ddof=1) / math.sqrt(3), rel=1e-12)
    summary = ensemble.summary()
    assert summary["wave_speed_fit_members"] == pytest.approx(list(speeds), rel=1e-15)
    pressures = [s.stable_pressure for s in single]
    assert summary["stable_pressure"] == pytest.approx(np.mean(pressures), rel=1e-14)
    with pytest.raises(ValueError, match="quantity must be one of"):
        ensemble.values("speed")


@pytest.mark.slow
def test_members_batched_in_one_program_equal_one_after_another(members):
    batched = jw.pulse(members, **OPTIONS, batched=True)
    apart = jw.pulse(members, **OPTIONS, batched=False)
    for b, a in zip(batched.members, apart.members):
        np.testing.assert_allclose(b.bins.tke, a.bins.tke, rtol=1e-10, atol=1e-12 * a.bins.tke.max())
        np.testing.assert_array_equal(b.arrival_times(), a.arrival_times())


def test_sweep_of_an_ensemble_has_a_row_per_member_and_resumes_by_member(members, tmp_path, monkeypatch):
    table = tmp_path / "sweep.csv"
    sweep_module = importlib.import_module("jaxwave.sweep")
    original, calls = sweep_module.pulses, []
    monkeypatch.setattr(sweep_module, "pulses", lambda c, k, a, **o: calls.append(c.confining_pressure)
                        or original(c, k, a, **o))
    options = dict(duration=OPTIONS["duration"], n_bins=16)
    jw.sweep([members[:2]], [1e-5], ["P"], table=table, progress=False, **options)
    rows = jw.sweep([members], [1e-5], ["P"], table=table, progress=False, **options)
    assert calls == [1000.0, 1100.0, 1200.0]                   # member 2 is the only new pulse
    assert [r["member"] for r in rows] == [0, 1, 2] and len(read_table(table)) == 3
    assert {r["column"] for r in rows} == {"P_c=1000"}
    (mean,) = ensemble_table(read_table(table))
    speeds = np.array([r["wave_speed_fit"] for r in rows])
    assert mean["n_members"] == 3 and mean["wave_speed_fit_n"] == 3
    (resumed,) = ensemble_table(rows)     # two rows read back from the table and one just computed: one group
    assert resumed["n_members"] == 3 and resumed["wave_speed_fit"] == mean["wave_speed_fit"]
    assert mean["wave_speed_fit"] == pytest.approx(speeds.mean(), rel=1e-14)
    assert mean["wave_speed_fit_error"] == pytest.approx(np.std(speeds, ddof=1) / math.sqrt(3), rel=1e-12)
