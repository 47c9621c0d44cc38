"""PulseSpec: one object for a pulse's settings (no compilation here)."""

import pytest

from jaxwave.pulse_spec import PulseSpec, pulse_spec


def test_settings_replace_the_spec_and_duration_rounds_to_whole_records():
    spec = pulse_spec(PulseSpec(kind="S", amplitude=5e-4), duration=1.0023e-3, record_every=4)
    assert (spec.kind, spec.amplitude, spec.record_every) == ("S", 5e-4, 4)
    assert spec.n_steps == 1004                       # 1002.3 steps -> 250.6 records -> 251 records
    assert pulse_spec(spec, kind=None, amplitude=None) == spec


def test_unknown_settings_and_bad_values_are_named():
    with pytest.raises(TypeError, match="unknown pulse setting.*duraton.*the settings are"):
        pulse_spec(duraton=1e-3)
    with pytest.raises(ValueError, match="kind must be one of"):
        PulseSpec(kind="Q")
    with pytest.raises(ValueError, match="duration must be > 0"):
        pulse_spec(duration=0.0)
