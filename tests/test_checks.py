"""Bad input is a clear ValueError (or a ResolutionWarning) before anything compiles or runs."""

import re
import warnings

import numpy as np
import pytest

import jaxwave as jw
from jaxwave import checks
from jaxwave.io import read_column
from jaxwave.sweep import check_sweep_pulses

from conftest import unmeasured_column

@pytest.fixture(scope="module")
def chains():
    return unmeasured_column()


@pytest.mark.parametrize("options, message", [
    (dict(record_every=0), "record_every must be a positive integer, got 0"),
    (dict(record_every=2.0), "record_every must be a positive integer, got 2.0"),
    (dict(duration=1e-6), r"duration must hold at least one record \(record_every x dt = 4e-06 s\), got 1e-06 s"),
    (dict(n_bins=0), "n_bins must be a positive integer, got 0"),
    (dict(material="LL"), r"material must be a jaxwave.Material or None \(the column's\), got 'LL' \(str\)"),
    (dict(kind="s"), r"kind must be one of \('P', 'S', 'compression'\), got 's'"),
    (dict(dt="1e-6"), r"dt must be a number \(s\), got '1e-6' \(str\)"),
    (dict(amplitude=float("nan")), r"amplitude must be finite"),
    (dict(precision="f16"), "precision must be one of"),
    (dict(n_periods=1.5), "n_periods must be a positive integer, got 1.5"),
])
def test_pulse_arguments_are_checked_before_the_run(chains, no_runs, options, message):
    with pytest.raises(ValueError, match=message):
        jw.pulse(chains, **options)


def test_too_few_bins_for_the_default_speed_bins_say_why(chains, no_runs, tmp_path):
    with pytest.raises(ValueError, match="n_bins must be >= 16: the summary's wave speed is measured between bins "
                                         r"16 and 7 and its induced pressure over bins 7\.\.16; got 5"):
        jw.sweep([chains], [1e-5], ["P"], table=tmp_path / "t.csv", progress=False, n_bins=5)
    from jaxwave.engine.observers import Bins
    from jaxwave.pulse import PulseResult
    zeros = np.zeros((3, 5))
    result = PulseResult("P", 1e-5, 42e-6, 1, chains, np.arange(3.0), Bins(zeros, zeros, zeros, zeros, zeros,
                         np.zeros((3, 5, 3)), np.zeros((3, 5, 3))), np.zeros(3), np.zeros(3), chains.bed_height, chains.material, None)
    with pytest.raises(ValueError, match=r"the default bins \(16, 7\) need n_bins >= 16; this pulse has n_bins=5: "
                                         r"pass bins=\(a, b\) with a, b in 1\.\.5"):
        result.wave_speed()


def test_bins_thinner_than_a_grain_warn(chains):
    with pytest.warns(checks.ResolutionWarning, match=r"n_bins=1000 makes bins .* thinner than 1 mean grain "
                                                       r"diameter .*use n_bins <= \d+"):
        check_sweep_pulses(chains, ["P"], [1e-5], dict(n_bins=1000))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_sweep_pulses(chains, ["P"], [1e-5], dict(n_bins=25))


@pytest.mark.parametrize("value", ["2.1e10", True, [2.1e10], 2.1e10 + 1j, np.array(["2.1e10"])])
def test_material_refuses_values_that_are_not_numbers(value):
    with pytest.raises(ValueError, match="youngs_modulus must be a number, > 0 Pa, got"):
        jw.Material(value, 0.25, 3200.0)


def test_material_still_takes_arrays_and_jax_placeholders():
    import jax
    import jax.numpy as jnp
    m = jw.Material(np.array([1e9, 2e9]), 0.25, 3200.0)
    assert m.youngs_modulus.shape == (2,)
    with pytest.raises(ValueError, match="poisson_ratio must be in"):
        jw.Material(2.1e10, np.array([0.25, 0.7]), 3200.0)
    grad = jax.grad(lambda mat: mat.youngs_modulus * mat.density)(jw.Material(2.1e10, 0.25, 3200.0).astype(jnp.float64))
    assert float(grad.youngs_modulus) == 3200.0


@pytest.mark.parametrize("name", ["gravity", "background_damping"])
@pytest.mark.parametrize("value", [float("nan"), float("inf"), -1.0, "9.8"])
def test_scene_refuses_nan_negative_and_text_gravity_and_damping(name, value):
    with pytest.raises(ValueError, match=name):
        jw.Scene(np.array([[0.0, 0.1, 0.0]]), [0.01], **{name: value})


def test_fractional_group_ids_are_refused_not_truncated():
    spec = jw.Kinematic(lambda t: np.zeros(3))
    with pytest.raises(ValueError, match=r"group must hold integers, got 0\.5 at index 1"):
        jw.Scene(np.array([[0.0, 0.1, 0.0], [0.1, 0.1, 0.0]]), [0.01, 0.01], group=[1, 0.5], groups=(spec,))
    scene = jw.Scene(np.array([[0.0, 0.1, 0.0], [0.1, 0.1, 0.0]]), [0.01, 0.01], group=[1.0, 0.0], groups=(spec,))
    assert scene.group.tolist() == [1, 0]


def test_a_free_scene_has_lateral_bounds_from_its_extent():
    scene = jw.Scene(np.array([[0.0, 0.1, 0.0], [1.0, 0.1, 0.5]]), [0.01, 0.01])
    assert scene.lateral_bounds == ((-1.0, 2.0), (-0.5, 1.0))      # the extent widened by itself on each side
    assert jw.Scene(np.array([[0.0, 0.1, 0.0]]), [0.01], lateral_width=0.1).lateral_bounds is None
    with pytest.raises(ValueError, match="lateral_bounds must hold every grain"):
        jw.Scene(np.array([[0.0, 0.1, 0.0]]), [0.01], lateral_bounds=((0.5, 1.0), (-1.0, 1.0)))


def test_random_bytes_named_npz_say_so_without_the_pickle_hint(tmp_path):
    path = tmp_path / "column.npz"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ValueError) as error:
        read_column(path)
    assert "not a readable jaxwave column (.npz): it does not start with the zip signature" in str(error.value)
    assert "pickle" not in str(error.value)


def test_sweep_checks_every_kind_before_the_first_pulse(chains, no_runs, tmp_path):
    with pytest.raises(ValueError, match=r"kind must be one of \('P', 'S', 'compression'\), got 's'"):
        jw.sweep([chains], [1e-5], ["P", "s"], table=tmp_path / "t.csv", progress=False)
    with pytest.raises(ValueError, match="unknown pulse option 'bins'; valid: period, duration"):
        jw.sweep([chains], [1e-5], ["P"], progress=False, bins=5)
    with pytest.raises(ValueError, match=r"kind must be one of .*, got 'x'"):
        jw.sweep(chains, 1e-5, "x", progress=False)                 # one column, amplitude and kind
    with pytest.raises(ValueError, match="batch_size must be a positive integer"):
        jw.sweep([chains], [1e-5], ["P"], progress=False, batch_size=0)
    assert not (tmp_path / "t.csv").exists()


def test_sweep_into_an_unwritable_place_fails_before_the_first_pulse(chains, no_runs, tmp_path):
    with pytest.raises(ValueError, match="table .*: folder .* does not exist"):
        jw.sweep([chains], [1e-5], ["P"], table=tmp_path / "missing" / "sweep.csv", progress=False)
    with pytest.raises(ValueError, match="table '/proc/sweep.csv' is not writable"):
        jw.sweep([chains], [1e-5], ["P"], table="/proc/sweep.csv", progress=False)


def test_an_amplitude_too_large_for_dt_says_that_it_sets_the_grain_speed(chains, no_runs):
    from jaxwave.engine.runs import check_timestep
    from jaxwave.pulse import drive_speed, largest_timestep
    message = (r"amplitude 0.5 m is too large for dt = 1e-06 s: the amplitude sets the grain speed \(the drive moves "
               r"grains at up to 7.48e\+04 m/s, so grains close at 1.5e\+05 m/s\), and dt must be <= (\S+) s at that "
               r"speed; use dt <= \S+ s, or an amplitude <= (\S+) m at this dt")
    with pytest.raises(ValueError, match=message) as refused:
        jw.pulse(chains, "P", 0.5)
    with pytest.raises(ValueError, match=message):
        jw.sweep([chains], [1e-5, 0.5], ["P"], progress=False)
    largest_dt, largest_amplitude = (float(v) for v in re.search(message, str(refused.value)).groups())
    # the engine's own timestep check (eq. 1 and the travel per step) agrees with both suggestions
    scene = jw.PulseSpec(amplitude=0.5, dt=largest_dt).scene(chains)
    check_timestep(scene, chains.material, largest_dt, 2 * drive_speed("P", 0.5))
    with pytest.raises(ValueError, match="dt must be <="):
        check_timestep(scene, chains.material, 1.01 * largest_dt, 2 * drive_speed("P", 0.5))
    assert largest_timestep(chains, "P", 0.999 * largest_amplitude) >= 1e-6 > largest_timestep(
        chains, "P", 1.001 * largest_amplitude)


def test_a_costly_run_says_so_before_it_starts(chains, no_runs, monkeypatch, tmp_path):
    monkeypatch.setenv("JAXWAVE_CACHE", str(tmp_path))
    with pytest.warns(checks.CostWarning, match=r"this run will take 1,500,000 steps per pulse \(more than "
                                                r"1,000,000\); a larger dt or a shorter duration costs less"):
        with pytest.raises(AssertionError, match="a pulse ran"):
            jw.pulse(chains, "P", 1e-6, dt=1e-9, duration=1.5e-3)
    checks.record_throughput(2e3, 2.0, "f64")             # 1e3 particle-steps/s, the fastest yet
    checks.record_throughput(2e2, 2.0, "f64")             # slower (a run that was mostly compilation): kept out
    assert checks.measured_throughput("f64") == 1e3 and checks.measured_throughput("f32") is None
    steps = chains.n_particles * 8000                     # 8 ms at 1 us: 4.4e6 particle-steps, 1.2 h
    expected = f"this run will take about 1.2 h ({steps:.3g} particle-steps at the 1e+03 particle-steps/s measured"
    with pytest.warns(checks.CostWarning, match=re.escape(expected)):
        with pytest.raises(AssertionError, match="a pulse ran"):
            jw.pulse(chains, "P", 1e-6, duration=8e-3)
    with pytest.warns(checks.CostWarning, match=r"this sweep's 2 pulses will take about 2.4 h"):
        with pytest.raises(AssertionError, match="a pulse ran"):
            jw.sweep([chains], [1e-6, 2e-6], ["P"], duration=8e-3, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(AssertionError, match="a pulse ran"):
            jw.pulse(chains, "P", 1e-6, duration=4e-3)     # 0.6 h: no word
        monkeypatch.setenv("JAXWAVE_CACHE", "0")          # no record: no estimate
        with pytest.raises(AssertionError, match="a pulse ran"):
            jw.pulse(chains, "P", 1e-6, duration=8e-3)
