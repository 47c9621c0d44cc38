"""Sweeps: batched = one at a time, sharding over two devices, resume."""

import importlib
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import jaxwave as jw
from jaxwave.pulse import pulses
from jaxwave.sweep import as_structured, read_table

from conftest import FakePulse



OPTIONS = dict(duration=1.5e-3)


@pytest.mark.slow
def test_batched_pulses_equal_one_at_a_time(chains):
    amplitudes = [3e-6, 1e-5, 3e-5]
    batched = pulses(chains, "P", amplitudes, **OPTIONS)
    single = pulses(chains, "P", amplitudes, batched=False, **OPTIONS)
    for b, s in zip(batched, single):
        np.testing.assert_allclose(b.bins.tke, s.bins.tke, rtol=1e-12, atol=1e-15 * s.bins.tke.max())
        np.testing.assert_array_equal(b.arrival_times(), s.arrival_times())
        assert b.wave_speed_fit() == s.wave_speed_fit()


def test_sweep_table_and_resume(chains, tmp_path, monkeypatch):
    table = tmp_path / "sweep.csv"
    first = jw.sweep([chains], [1e-5], ["P"], table=table, progress=False, **OPTIONS)
    assert len(first) == 1 and len(read_table(table)) == 1
    calls = []
    sweep_module = importlib.import_module("jaxwave.sweep")   # (jaxwave.sweep is also the function)
    original = sweep_module.pulses
    monkeypatch.setattr(sweep_module, "pulses", lambda c, k, a, **o: calls.append(list(a)) or original(c, k, a, **o))
    rows = jw.sweep([chains], [1e-5, 3e-5], ["P"], table=table, progress=False, **OPTIONS)
    assert calls == [[3e-5]]                    # the finished row is not run again
    assert [r["amplitude"] for r in rows] == [1e-5, 3e-5]
    assert len(read_table(table)) == 2
    assert rows[0]["wave_speed_fit"] == pytest.approx(first[0]["wave_speed_fit"], rel=1e-12)
    array = as_structured(read_table(table))
    assert array["kind"].tolist() == ["P", "P"] and np.all(array["wave_speed_fit"] > 100)


@pytest.mark.slow
def test_sharding_over_two_cpu_devices_gives_the_same_table(chains, tmp_path):
    from jaxwave.io import save_column
    path = save_column(chains, tmp_path / "chains.npz")
    script = textwrap.dedent(f"""
        import jax, json, jaxwave as jw
        assert len(jax.local_devices()) == 2
        rows = jw.sweep([{str(path)!r}], [3e-6, 1e-5, 3e-5], ["P"], progress=False, duration=1.5e-3,
                        batch_size=16)
        print(json.dumps([r["wave_speed_fit"] for r in rows]))
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    sharded = [float(v) for v in out.stdout.strip().splitlines()[-1].strip("[]").split(",")]
    local = [p.wave_speed_fit() for p in pulses(chains, "P", [3e-6, 1e-5, 3e-5], **OPTIONS)]
    np.testing.assert_allclose(sharded, local, rtol=1e-12)


@pytest.fixture
def fake_pulses(monkeypatch):
    """The sweep module's pulses replaced by FakePulse; returns the list of (kind, amplitudes) run."""
    calls = []
    sweep_module = importlib.import_module("jaxwave.sweep")

    def fake(column, kind, amplitudes, **options):
        calls.append((kind, list(amplitudes)))
        return [FakePulse(kind, a) for a in amplitudes]
    monkeypatch.setattr(sweep_module, "pulses", fake)
    return calls


@pytest.fixture(scope="module")
def stub():
    from conftest import unmeasured_column
    return unmeasured_column()


def test_resume_refuses_rows_made_with_other_settings(stub, tmp_path, fake_pulses):
    table = tmp_path / "sweep.csv"
    jw.sweep([stub], [1e-5, 3e-5], ["P"], table=table, progress=False, duration=8e-3)
    jw.sweep([stub], [1e-5, 3e-5], ["P"], table=table, progress=False, duration=8e-3)
    assert fake_pulses == [("P", [1e-5]), ("P", [3e-5])]           # the second sweep reran nothing
    with pytest.raises(ValueError, match=r"sweep.csv: row 1 \(P_c=1000, P, amplitude 1e-05\) was made with "
                                         r"duration=0.008, dt=1e-06; this sweep asks duration=0.0003, dt=2e-06"):
        jw.sweep([stub], [1e-5], ["P"], table=table, progress=False, duration=3e-4, dt=2e-6)
    for options, setting in [(dict(period=50e-6), "period"), (dict(record_every=2), "record_every"),
                             (dict(precision="f32"), "precision"), (dict(n_bins=30), "n_bins"),
                             (dict(shear_depth=0.05), "shear_depth"), (dict(n_periods=2), "n_periods"),
                             (dict(binning="lagrangian"), "binning"), (dict(subtract_control=True), "subtract_control"),
                             (dict(method="momentum"), "method"),
                             (dict(material=jw.Material(2.1e10, 0.25, 3200.0, friction=0.5)), "material")]:
        with pytest.raises(ValueError, match=f"was made with {setting}="):
            jw.sweep([stub], [1e-5], ["P"], table=table, progress=False, duration=8e-3, **options)
    assert len(fake_pulses) == 2 and len(read_table(table)) == 2


def test_other_pulses_of_a_table_with_other_settings_are_left_alone(stub, tmp_path, fake_pulses):
    # compression_study writes one table with a duration per piston speed
    table = tmp_path / "sweep.csv"
    jw.sweep([stub], [1e-5], ["P"], table=table, progress=False, duration=8e-3)
    jw.sweep([stub], [3e-5], ["P"], table=table, progress=False, duration=4e-3)
    assert fake_pulses == [("P", [1e-5]), ("P", [3e-5])]
    assert [(r["amplitude"], r["duration"]) for r in read_table(table)] == [(1e-5, 8e-3), (3e-5, 4e-3)]


def test_settings_missing_from_an_older_table_read_as_the_defaults(stub, tmp_path, fake_pulses):
    from jaxwave.sweep import RESULTS, SETTINGS
    table = tmp_path / "sweep.csv"
    jw.sweep([stub], [1e-5], ["P"], table=table, progress=False)
    header, row = (line.split(",") for line in table.read_text().splitlines())
    keep = [i for i, key in enumerate(header) if key in RESULTS]
    table.write_text("\n".join(",".join(cells[i] for i in keep) for cells in (header, row)) + "\n")
    rows = jw.sweep([stub], [1e-5, 3e-5], ["P"], table=table, progress=False)
    assert fake_pulses == [("P", [1e-5]), ("P", [3e-5])] and len(rows) == 2
    assert table.read_text().splitlines()[0].split(",") == list(RESULTS + SETTINGS)
    with pytest.raises(ValueError, match=r"row 1 \(P_c=1000, P, amplitude 1e-05\) does not record duration \(its "
                                         r"cell is blank; read as the default 0.004\); this sweep asks duration=0.008"):
        jw.sweep([stub], [1e-5], ["P"], table=table, progress=False, duration=8e-3)


def test_a_refusal_says_a_removed_setting_column_is_missing_not_what_it_was(stub, tmp_path, fake_pulses):
    table = tmp_path / "sweep.csv"
    jw.sweep([stub], [1e-5], ["P"], table=table, progress=False, duration=8e-3, dt=2e-6)
    header, row = (line.split(",") for line in table.read_text().splitlines())
    keep = [i for i, key in enumerate(header) if key != "duration"]            # the column removed by hand
    table.write_text("\n".join(",".join(cells[i] for i in keep) for cells in (header, row)) + "\n")
    with pytest.raises(ValueError) as refused:
        jw.sweep([stub], [1e-5], ["P"], table=table, progress=False, duration=8e-3, dt=2e-6, period=50e-6)
    assert str(refused.value) == (
        f"{table}: row 1 (P_c=1000, P, amplitude 1e-05) was made with period=4.2e-05 and does not record duration "
        "(the table has no duration column; read as the default 0.004); this sweep asks duration=0.008, "
        "period=5e-05: a table resumes only rows of the same settings; write to another table or remove that row")
    assert "made with duration" not in str(refused.value) and fake_pulses == [("P", [1e-5])]


def test_a_result_row_records_the_settings_of_its_pulse(stub):
    from types import SimpleNamespace

    from jaxwave.pulse_spec import PulseSpec
    from jaxwave.sweep import SETTINGS, pulse_settings, result_row
    fake = FakePulse("P", 1e-5)
    spec = PulseSpec(duration=4e-4, dt=2e-6, precision="f32")
    res = SimpleNamespace(spec=spec, material=stub.material, column=stub, summary=fake.summary,
                          arrival_times=fake.arrival_times)
    row = result_row("c", res)
    expected = pulse_settings(stub, dict(duration=4e-4, dt=2e-6, record_every=4, precision="f32"))
    for key in SETTINGS:
        assert row[key] == (pytest.approx(expected[key]) if isinstance(expected[key], float) else expected[key])
