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



OPTIONS = dict(duration=1.5e-3)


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
