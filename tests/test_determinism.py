"""A run's numbers depend only on its arguments, whatever ran before it in the process."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jaxwave as jw
from conftest import jittered_lattice

ROOT = Path(__file__).resolve().parents[1]


def _gas(speed):
    pos, rad = jittered_lattice(shape=(5, 8, 5), seed=4)
    vel = np.random.default_rng(4).uniform(-speed, speed, pos.shape)
    return jw.Scene(pos + [0.0, 0.02, 0.0], rad, vel, lateral_width=0.12, wall=True)


def _fields(res):
    return [res.total_energy, res.pair_energy, res.wall_force, res.scene.position, res.scene.velocity]


@pytest.mark.slow
def test_a_run_is_bit_identical_after_a_run_that_grew_the_rows(material):
    quiet, violent = _gas(0.05), _gas(2.0)
    first = jw.run(quiet, material, 1e-6, 400, record_every=20)
    grown = jw.run(violent, material, 1e-6, 400, record_every=20, neighbor_capacity=1)
    again = jw.run(quiet, material, 1e-6, 400, record_every=20)
    assert grown.reallocations >= 1
    assert grown.rows[0].idx.shape[1] > first.rows[0].idx.shape[1]
    # the grown rows do not leak into the next run (their widths order the force sums)
    assert again.rows[0].idx.shape == first.rows[0].idx.shape
    for a, b in zip(_fields(first), _fields(again)):
        assert np.array_equal(a, b)
    # the rows a run ended with are an explicit input of the next one
    wide = jw.run(quiet, material, 1e-6, 400, record_every=20, rows=grown.rows)
    assert wide.rows[0].idx.shape[1] == grown.rows[0].idx.shape[1]
    np.testing.assert_allclose(wide.total_energy, first.total_energy, rtol=1e-12)


PULSE = dict(kind="P", amplitude=1e-3, duration=2e-4)
PULSE_SCRIPT = """
import json, sys
import jaxwave as jw
res = jw.pulse("seed-1000Pa", **json.loads(sys.argv[1]))
print(json.dumps([res.bins.tke.tolist(), res.bins.stress.tolist(), res.run.scene.position.tolist()]))
"""


@pytest.mark.slow
def test_a_pulse_is_bit_identical_in_a_fresh_process_and_after_a_row_growing_pulse():
    # A 10 mm P pulse on seed-1000Pa widens the grain rows (18 -> 27 slots).
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    fresh = subprocess.run([sys.executable, "-c", PULSE_SCRIPT, json.dumps(PULSE)], env=env, check=True,
                           capture_output=True, text=True).stdout
    tke, stress, position = (np.asarray(x) for x in json.loads(fresh.splitlines()[-1]))
    strong = jw.pulse("seed-1000Pa", "P", 1e-2, duration=6e-4)
    res = jw.pulse("seed-1000Pa", **PULSE)
    assert strong.run.rows[0].idx.shape[1] > res.run.rows[0].idx.shape[1]
    assert np.array_equal(res.bins.tke, tke) and np.array_equal(res.bins.stress, stress)
    assert np.array_equal(res.run.scene.position, position)
