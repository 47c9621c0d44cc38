"""Constant-velocity compression (paper Fig. 2): the front-crossing arrival
rule, the linear chain's sound speed, momentum balance and the Sánchez trend."""

import importlib
import os

import numpy as np
import pytest

import jaxwave as jw
from jaxwave import tables
from jaxwave.column import chain_sound_speed
from jaxwave.compression import (bulk_density, compression_study, fit_sanchez_prefactor, run_duration,
                                 sanchez_speed)
from jaxwave.wavespeed import arrival_times, front_crossing


def test_front_crossing_interpolates_between_records():
    time = np.linspace(0.0, 1.0, 11)
    onset = np.array([0.6, 0.3, 0.05])                       # ramps 0 -> 1 over 0.2 s starting here
    energy = np.clip((time[:, None] - onset) / 0.2, 0.0, 1.0)
    np.testing.assert_allclose(front_crossing(time, energy, 0.5), onset + 0.1, atol=1e-12)
    # never reaching the level, or above it from the first record: not reached
    assert np.isnan(front_crossing(time, energy, 2.0)).all()
    assert np.isnan(front_crossing(time, energy + 1.0, 0.5)).all()
    # as arrivals: the front walks down from the top bin
    np.testing.assert_allclose(arrival_times(time, energy, "front", level=0.5), onset + 0.1, atol=1e-12)
    with pytest.raises(ValueError, match="level"):
        arrival_times(time, energy, "front")



@pytest.mark.slow
def test_slow_piston_front_travels_at_the_chain_sound_speed_and_conserves_momentum(chains):
    # u = 1e-4 m/s strains the chain by u / c = 5e-7, far below the static
    # 3e-5: the linear regime. The half-plateau crossing of a discrete chain's
    # step lags the c t point by a distance growing as t^(1/3), which
    # slows the measured front by about 2 %.
    c = chain_sound_speed(1000.0)
    u = 1e-4
    res = jw.pulse(chains, "compression", u, duration=0.8 * chains.bed_height / c, record_every=2, n_bins=20)
    assert res.wave_speed_fit() == pytest.approx(c, rel=0.03)
    assert res.wave_speed() == pytest.approx(c, rel=0.03)
    # before the front reaches the wall, d(momentum)/dt = F_piston - F_wall = rho_b L^2 v u
    mass = chains.material.density * 4 / 3 * np.pi * chains.radius[0] ** 3
    spacing = chains.position[1, 1] - chains.position[0, 1]
    rho_b = mass / ((2.2 * chains.radius[0]) ** 2 * spacing)
    late = res.time > res.time[-1] / 2
    net = np.mean((res.piston_force - res.wall_force)[late]) / chains.width**2
    assert net == pytest.approx(rho_b * res.wave_speed_fit() * u, rel=0.03)
    np.testing.assert_allclose(res.bin_mass[:-1], 9 * 3 * mass)          # 3 layers of 9 chains per bin


def test_sanchez_speed_solves_its_equation_and_has_the_right_limits():
    p = np.array([0.1, 1e3, 5e4, 1e9])
    u, rho, c = 1.0, 2000.0, 26.0
    v = sanchez_speed(p, u, rho, c)
    np.testing.assert_allclose(v, c * (p + rho * v * u) ** (1 / 6), rtol=1e-12)
    assert v[-1] == pytest.approx(c * 1e9 ** (1 / 6), rel=1e-3)           # P_c dominates (P_ind 0.2 %)
    # P_c -> 0: v^(5/6) = C (rho u)^(1/6)
    assert sanchez_speed(0.0, u, rho, c) == pytest.approx((c * (rho * u) ** (1 / 6)) ** 1.2, rel=1e-12)
    ind = rho * v * u
    assert fit_sanchez_prefactor(p, ind, v) == pytest.approx(c, rel=1e-12)
    assert fit_sanchez_prefactor(p, ind, v * 1.1) == pytest.approx(1.1 * c, rel=1e-12)


def test_run_duration_and_bad_speeds():
    column = jw.load_column("seed-1000Pa")
    assert bulk_density(column) == pytest.approx(0.6384 * 3200, rel=1e-3)
    # the front (about 225 m/s at 1 m/s) must pass bin 6 of 25: 1.4 m
    assert 6e-3 < run_duration(column, 1.0) < 9e-3
    assert run_duration(column, 10.0) < run_duration(column, 1.0) < run_duration(column, 0.1)
    with pytest.raises(ValueError, match="piston speeds"):
        compression_study(["seed-1000Pa"], [0.0])


def test_a_study_holds_its_table_locked_from_first_run_to_last(tmp_path, monkeypatch):
    table = tmp_path / "compression.csv"
    runs = []

    def fake_sweep(columns, amplitudes, kinds, *, table, progress, duration, **options):
        assert isinstance(table, tables.Table) and (not runs or table is runs[0])
        with pytest.raises(tables.TableLocked, match=f"pid {os.getpid()} on "):
            tables.open_table(table.path)               # what a second process gets, at once
        runs.append(table)
        return [dict(amplitudes=amplitudes, wave_speed_fit=200.0)]
    monkeypatch.setattr(importlib.import_module("jaxwave.sweep"), "sweep", fake_sweep)
    rows = compression_study(["seed-1000Pa"], [1.0, 10.0], table=table, progress=False)
    assert len(runs) == 2 and [r["induced_pressure_momentum"] for r in rows] == pytest.approx(
        [bulk_density(jw.load_column("seed-1000Pa")) * u * 200.0 for u in (1.0, 10.0)], rel=1e-12)
    assert not table.with_name("compression.csv.lock").exists()
    with tables.open_table(table):
        with pytest.raises(tables.TableLocked):
            compression_study(["seed-1000Pa"], [1.0], table=table, progress=False)
    assert len(runs) == 2


@pytest.mark.slow
def test_seed_column_fronts_fall_in_the_lammps_reference_ranges_and_balance_momentum(tmp_path):
    # The ranges LAMMPS gave on seed-like columns (docs/design.md §5): fronts of 215-230 m/s at
    # u = 1 m/s and 370-385 m/s at 10 m/s, for P_c = 100 Pa - 10 kPa.
    rows = compression_study(["seed-1000Pa"], [1.0, 10.0], table=tmp_path / "c.csv", progress=False)
    v = {r["amplitude"]: r["wave_speed_fit"] for r in rows}
    assert 205 < v[1.0] < 240 and 360 < v[10.0] < 395
    for r in rows:
        assert r["induced_pressure"] == pytest.approx(r["induced_pressure_momentum"], rel=0.1)
