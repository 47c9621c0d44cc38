"""The sensitivity table's observables, on hand-built bins and on frictional Hertz chains."""

import math

import numpy as np
import pytest

from jaxwave.column import chain_column
from jaxwave.engine.observers import Bins
from jaxwave.material import Material
from jaxwave.sensitivity import (OBSERVABLES, central_differences, observables_of, packings_needed, sensitivity,
                                 sensitivity_markdown, sensitivity_rows)


def hand_built(n_bins=10, n_records=50, height=1.0, speed=200.0, decay=2.0):
    """Bins of a 1 m bed whose pulse arrives at ``speed`` from the top, with
    peak KE exp(-decay depth), a rotational fifth of the KE, |v_y| = 3 |v_x|
    and a stress rise of k Pa in bin k (numbered from 1)."""
    centres = (np.arange(n_bins) + 0.5) * height / n_bins
    depth = height - centres
    arrivals = depth / speed
    time = np.arange(n_records) * 1e-4
    shape = np.exp(-0.5 * ((time[:, None] - arrivals[None]) / 2e-4) ** 2)
    tke = 0.8 * shape * np.exp(-decay * depth)
    vmax = np.zeros((n_records, n_bins, 3))
    vmax[..., 0], vmax[..., 1] = shape, 3 * shape
    rise = np.exp(-0.5 * ((np.arange(n_records) - 25) / 3.0) ** 2)   # 0 at t = 0 (to 1e-15), 1 at record 25
    stress = 100.0 + rise[:, None] * np.arange(1, n_bins + 1)
    zeros = np.zeros_like(tke)
    return Bins(tke, 0.25 * tke, zeros, zeros, stress, vmax, np.zeros_like(vmax)), arrivals


def test_observables_of_hand_built_bins():
    bins, arrivals = hand_built()
    values = dict(zip(OBSERVABLES, np.asarray(observables_of(bins, arrivals, 1.0, top=0.3))))
    assert values["speed_bed"] == pytest.approx(200.0, rel=1e-12)
    assert values["speed_top"] == pytest.approx(200.0, rel=1e-12)      # bins 8-10 (centres above 0.7 m)
    assert values["rotational_share"] == pytest.approx(0.2, rel=1e-12)
    assert values["energy_decay"] == pytest.approx(2.0, rel=1e-9)
    assert values["vy_over_vx"] == pytest.approx(3.0, rel=1e-12)
    assert values["induced_pressure"] == pytest.approx(np.mean([7, 8, 9, 10]), rel=1e-9)  # the window's bins
    # unreached bins drop out: only bins 1-2 reached leaves no top section and the window's fallback
    partial = np.where(np.arange(10) < 2, arrivals, np.nan)
    values = dict(zip(OBSERVABLES, np.asarray(observables_of(bins, partial, 1.0, top=0.3))))
    assert np.isnan(values["speed_bed"]) and np.isnan(values["speed_top"]) and np.isnan(values["energy_decay"])
    assert values["induced_pressure"] == pytest.approx(1.5, rel=1e-9)


def test_packings_needed_for_an_interval_on_mu():
    # sd / slope = 0.1 in ln mu per packing: n = (1.96 x 0.1 / ln 1.2)^2 = 1.16 -> 2
    assert packings_needed(0.5, 0.05) == 2
    assert packings_needed(-0.5, 0.5) == math.ceil((1.959963984540054 * 1.0 / math.log(1.2)) ** 2)
    assert packings_needed(0.0, 0.1) == math.inf
    with pytest.raises(ValueError, match=r"tolerance must be in \(0, 1\)"):
        packings_needed(1.0, 0.1, tolerance=1.5)
    rows = sensitivity_rows("P 1 mm 1 kPa", {k: (1.0, 0.5, 0.2) for k in OBSERVABLES},
                            {k: (1.0, 0.05) for k in OBSERVABLES})
    table = sensitivity_markdown(rows)
    assert table.count("\n") == 2 + len(OBSERVABLES)
    assert "| P 1 mm 1 kPa | speed_bed | 1 | 0.5 | — | 0.2 | — | 0.05 | 2 |" in table
    # with central differences, the packings needed follow their slope (0.05: sd / slope = 1 -> 116)
    rows = sensitivity_rows("P 1 mm 1 kPa", {k: (1.0, 0.5, 0.2) for k in OBSERVABLES},
                            {k: (1.0, 0.05) for k in OBSERVABLES}, differences={k: (0.05, 0.3) for k in OBSERVABLES})
    assert rows[0]["packings"] == math.ceil((1.959963984540054 / math.log(1.2)) ** 2)
    assert "| P 1 mm 1 kPa | speed_bed | 1 | 0.5 | 0.05 | 0.2 | 0.3 | 0.05 | 116 |" in sensitivity_markdown(rows)


def test_sensitivity_needs_a_frictional_material(no_runs):
    chains = chain_column(1000.0, n_layers=12)
    with pytest.raises(ValueError, match="material.friction must be > 0"):
        sensitivity(chains, "P", 1e-5, material=chains.material)
    with pytest.raises(ValueError, match="material.friction must be > 0"):
        central_differences(chains, "P", 1e-5, material=chains.material)
    frictional = Material(2.1e10, 0.25, 3200.0, friction=0.5)
    with pytest.raises(ValueError, match=r"step must be in \(0, 1\)"):
        central_differences(chains, "P", 1e-5, material=frictional, step=0.0)


@pytest.mark.slow
def test_aligned_frictional_chains_do_not_feel_friction_and_their_speed_scales_as_root_e():
    # Aligned chains never shear a contact: no observable depends on mu. At
    # fixed positions every contact force, so the stiffness k, scales as E:
    # the weak, long pulse of tests/test_momentum.py travels at ~ sqrt(k / m),
    # d ln v / d ln E ~ 1/2 (less a few per cent from the lobe's shape), and
    # the forward-mode slope is that of a central difference of forward runs
    # (a step of 1e-4 in ln E: each lobe's vertex is smooth only while it
    # stays on its record, and at 1e-8 m the positions' rounding is small).
    chains = chain_column(1000.0, n_layers=60)
    material = Material(2.1e10, 0.25, 3200.0, friction=0.5)
    # 6 ms: the last bin reached (bin 4) arrives 0.1 ms before the last 5 % of the record
    options = dict(period=2e-3, duration=6e-3, dt=5e-6, record_every=2, n_bins=20)
    found = sensitivity(chains, "P", 1e-8, material=material, arrival="momentum", **options)
    for name, (value, d_mu, d_e) in found.items():
        if np.isfinite(value):
            assert abs(d_mu) <= 1e-9 * max(abs(value), abs(d_e)), name
    speed, _, d_e = found["speed_bed"]
    assert d_e / speed == pytest.approx(0.5, rel=0.05)
    assert found["rotational_share"][0] == pytest.approx(0.0, abs=1e-12)
    differences = central_differences(chains, "P", 1e-8, material=material, step=1e-4, method="momentum", **options)
    assert abs(differences["speed_bed"][0]) <= 1e-9 * abs(d_e)          # mu changes nothing
    assert d_e == pytest.approx(differences["speed_bed"][1], rel=1e-3)
