"""Property-based input validation: random bad values of each public argument
get a ValueError (never another exception type), fast, before any compile."""

import math
import warnings
from datetime import timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxwave as jw
from jaxwave.cli import main as cli

from conftest import LL, unmeasured_column

FAST = settings(max_examples=40, deadline=timedelta(seconds=1),
                suppress_health_check=[HealthCheck.function_scoped_fixture])
COLUMN = unmeasured_column()

not_numbers = st.one_of(st.text(max_size=8), st.booleans(), st.lists(st.floats(), min_size=1, max_size=3),
                        st.complex_numbers(allow_nan=False).filter(lambda z: z.imag != 0), st.binary(max_size=4))
non_finite = st.sampled_from([math.nan, math.inf, -math.inf])
non_positive = st.one_of(st.floats(max_value=0.0, allow_nan=False), st.integers(max_value=0), non_finite, not_numbers)
negative = st.one_of(st.floats(max_value=-1e-300, allow_nan=False, allow_infinity=False), non_finite, not_numbers)
bad_counts = st.one_of(st.integers(max_value=0), st.floats(allow_nan=True), st.text(max_size=4), st.booleans(),
                       st.none())


MATERIAL_BAD = {
    "youngs_modulus": non_positive,
    "poisson_ratio": st.one_of(st.floats(min_value=0.5), st.floats(max_value=-1.0), non_finite, not_numbers),
    "density": non_positive,
    "friction": negative,
    "tangential_damping": negative,
    "damping_coefficient": negative,
}


@FAST
@given(st.sampled_from(sorted(MATERIAL_BAD)), st.data())
def test_bad_material_fields_are_value_errors(field, data):
    value = data.draw(MATERIAL_BAD[field])
    with pytest.raises(ValueError, match=field):
        jw.Material(**{**LL, field: value})


@FAST
@given(st.one_of(st.text(max_size=12).filter(lambda m: m not in jw.material.DAMPING_MODELS), st.integers(),
                st.booleans()), st.floats(max_value=0.0))
def test_bad_damping_models_and_restitutions_are_value_errors(model, restitution):
    with pytest.raises(ValueError, match="damping"):
        jw.Material(**LL, damping=model)
    with pytest.raises(ValueError, match="restitution coefficient in"):
        jw.Material(**LL, damping="tsuji", damping_coefficient=restitution)


def base_scene(**changes):
    position = np.array([[0.0, 0.02, 0.0], [0.05, 0.02, 0.0]])
    return jw.Scene(**{**dict(position=position, radius=[0.01, 0.01]), **changes})


SCENE_BAD = {
    "position": st.one_of(st.just(np.array([[0.0, math.nan, 0.0], [0.05, 0.02, 0.0]])),
                          st.lists(st.floats(allow_nan=False), max_size=5), st.text(max_size=3),
                          st.just(np.zeros((2, 2)))),
    "radius": st.one_of(st.lists(non_positive.filter(lambda v: isinstance(v, (int, float))), min_size=2,
                                 max_size=2), st.lists(st.floats(), min_size=3, max_size=3), st.text(max_size=3)),
    "velocity": st.one_of(st.just(np.full((2, 3), math.inf)), st.just(np.zeros((3, 3))), st.text(max_size=3)),
    "group": st.one_of(st.lists(st.floats(min_value=0.1, max_value=0.9), min_size=2, max_size=2),
                       st.lists(st.integers(min_value=1), min_size=2, max_size=2),
                       st.lists(st.integers(max_value=-1), min_size=2, max_size=2), st.text(max_size=3)),
    "lateral_width": non_positive,
    "gravity": negative,
    "background_damping": negative,
    "height": st.one_of(st.floats(max_value=0.02), non_finite, not_numbers),
}


@FAST
@given(st.sampled_from(sorted(SCENE_BAD)), st.data())
def test_bad_scene_arrays_are_value_errors(field, data):
    with pytest.raises(ValueError):
        base_scene(**{field: data.draw(SCENE_BAD[field])})


PULSE_BAD = {
    "kind": st.one_of(st.text(max_size=12).filter(lambda k: k not in ("P", "S", "compression")), st.integers()),
    "amplitude": non_positive,
    "period": non_positive,
    "duration": non_positive,
    "dt": non_positive,
    "record_every": bad_counts,
    "n_bins": bad_counts,
    "precision": st.one_of(st.text(max_size=4).filter(lambda p: p not in ("f64", "f32")), st.integers()),
    "material": st.one_of(st.text(max_size=4), st.integers(), st.dictionaries(st.text(max_size=2), st.floats())),
    "n_periods": bad_counts,
    "shear_depth": non_positive.filter(lambda v: v is not None),
}


@FAST
@given(st.sampled_from(sorted(PULSE_BAD)), st.data())
def test_bad_pulse_arguments_are_value_errors_before_the_run(no_runs, field, data):
    with pytest.raises(ValueError):
        jw.pulse(COLUMN, **{field: data.draw(PULSE_BAD[field])})


SWEEP_BAD = {
    "amplitudes": st.lists(non_positive, min_size=1, max_size=3),
    "kinds": st.lists(st.text(max_size=3).filter(lambda k: k not in ("P", "S", "compression")), min_size=1,
                      max_size=2),
    "batch_size": bad_counts.filter(lambda v: v is not None),
    "duration": non_positive,
    "dt": non_positive,
    "record_every": bad_counts,
    "n_bins": st.integers(min_value=-3, max_value=15),
}


@FAST
@given(st.sampled_from(sorted(SWEEP_BAD)), st.data())
def test_bad_sweep_arguments_are_value_errors_before_the_first_pulse(no_runs, field, data):
    arguments = dict(amplitudes=[1e-5], kinds=["P"])
    value = data.draw(SWEEP_BAD[field])
    if field in arguments:
        arguments[field] = value
        options = {}
    else:
        options = {field: value}
    with pytest.raises(ValueError):
        jw.sweep([COLUMN], arguments["amplitudes"], arguments["kinds"], progress=False, **options)


def not_positive(kind):
    """Text that ``kind`` (int or float) does not read as a finite number > 0."""
    def check(text):
        try:
            return not 0 < kind(text) < math.inf
        except ValueError:
            return True
    return check


CLI_BAD = {
    ("pulse", "--record-every"): st.one_of(st.integers(max_value=0).map(str),
                                           st.text(max_size=5).filter(not_positive(int))),
    ("pulse", "--amplitude"): st.one_of(st.floats(max_value=0.0).map(repr),
                                        st.text(max_size=5).filter(not_positive(float))),
    ("pulse", "--dt"): st.one_of(st.floats(max_value=0.0).map(repr), st.sampled_from(["nan", "inf", "-inf", "x"])),
    ("pulse", "--kind"): st.text(max_size=5).filter(lambda k: k not in ("P", "S", "compression")),
    ("pulse", "--precision"): st.text(max_size=5).filter(lambda k: k not in ("f64", "f32")),
    ("sweep", "--kinds"): st.text(max_size=6).filter(lambda k: set(k.split(",")) - {"P", "S", "compression"}),
    ("sweep", "--amplitudes"): st.lists(st.floats(max_value=0.0).map(repr), min_size=1, max_size=3).map(",".join),
    ("sweep", "--batch-size"): st.one_of(st.integers(max_value=0).map(str),
                                         st.text(max_size=4).filter(not_positive(int))),
}


@FAST
@given(st.sampled_from(sorted(CLI_BAD)), st.data())
def test_bad_cli_arguments_exit_2_with_one_line(no_runs, capsys, key, data):
    command, flag = key
    value = data.draw(CLI_BAD[key])
    argv = [command] + (["seed-1000Pa"] if command == "pulse" else []) + [f"{flag}={value}"]
    with pytest.raises(SystemExit) as stop, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cli(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
