"""The corners of the paper's space: P_c = 0.1 Pa, 100 Pa and 50 kPa x
A = 0.01 mm and 10 mm x P and S, each at the largest timestep it accepts.
Every run finishes finite with no grain lost (a lost grain or a NaN raises
SimulationError), the energy books close, and runs that leave Hertz
validity say so."""

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.pulse import largest_timestep
from jaxwave.engine.runs import HERTZ_STRAIN

CORNERS = [(c, k, a) for c in ("seed-0.1Pa", "seed-100Pa", "seed-50000Pa") for k in ("P", "S") for a in (1e-5, 1e-2)]
DURATION = 3e-4


def bed_energy(res):
    return res.bin_kinetic_energy.sum(1) + res.run.pair_energy + res.run.wall_energy


def piston_work(res, amplitude):
    """J done on the bed by the P piston up to each record (trapezoid in its displacement)."""
    t, period = res.time, res.period
    y = -amplitude * np.sin(2 * np.pi * np.minimum(t, period) / period)
    f = res.piston_force
    return np.r_[0.0, np.cumsum(-0.5 * (f[1:] + f[:-1]) * np.diff(y))]


@pytest.mark.slow
@pytest.mark.parametrize("name, kind, amplitude", CORNERS)
def test_corner_run_is_finite_conserves_energy_and_reports_validity(name, kind, amplitude):
    column = jw.load_column(name)
    dt = largest_timestep(column, kind, amplitude)
    res = jw.pulse(column, kind, amplitude, duration=DURATION, dt=dt, record_every=1)
    assert np.all(np.isfinite(res.bin_kinetic_energy)) and np.all(np.isfinite(res.piston_force))
    y = res.run.scene.position[:, 1]
    assert y.min() >= 0 and y[column.group == 0].max() < res.run.scene.height
    # once the drive has stopped (piston held, S layer released) the energy is conserved
    energy = bed_energy(res)
    after = res.time > res.period + 2 * dt
    assert np.ptp(energy[after]) < 1e-3 * energy[after].mean()
    strained = res.max_strain > HERTZ_STRAIN
    assert strained == any("Hertz contact holds" in w for w in res.warnings)
    if amplitude == 1e-5:
        assert not res.warnings
    elif kind == "P":
        assert strained            # a 10 mm piston stroke at 1.5 km/s drives overlaps far beyond Hertz


@pytest.mark.slow
@pytest.mark.parametrize("name, amplitude", [(c, a) for c, k, a in CORNERS if k == "P"])
def test_piston_work_equals_the_bed_energy_change(name, amplitude):
    # At dt = 1 us the books close to 1 %; at the largest accepted dt the
    # work's trapezoid estimate over the impulsive piston contacts is off by
    # up to ~10 % (measured at 0.1 Pa, 0.01 mm), though the energy after the
    # pulse is conserved to 2e-4 there.
    res = jw.pulse(name, "P", amplitude, duration=DURATION, dt=1e-6, record_every=1)
    work = piston_work(res, amplitude)
    energy = bed_energy(res)
    assert np.max(np.abs(energy - energy[0] - work)) < 0.01 * np.max(np.abs(work))
