"""inverse.invert_material: recover Young's modulus through the simulator."""

import dataclasses
import json

import numpy as np
import pytest

from inverse.material import Target, invert_material, parameter_name, read_targets
from jaxwave.cli import main as cli
from jaxwave.differentiable import arrival_times_fn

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


def test_bad_parameters_and_targets(tmp_path, column):
    assert parameter_name("E") == "youngs_modulus"
    with pytest.raises(ValueError, match="unknown material parameter 'G'"):
        invert_material(column, [dict(kind="P", amplitude=1e-4, wave_speed=200.0)], ("G",))
    with pytest.raises(ValueError, match="frictional initial material"):
        invert_material(column, [dict(kind="P", amplitude=1e-4, wave_speed=200.0)], ("mu",))
    with pytest.raises(ValueError, match="kind must be one of"):
        Target(column, "Q", 1e-4, 200.0)
    with pytest.raises(ValueError, match="wave_speed or arrival_times"):
        Target(column, "P", 1e-4)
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
