"""The persistent compilation cache: where it lives, how it is turned off, and
that a second process reuses the first one's programs with the same results."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from jaxwave.compile_cache import cache_directory

TWO_SPHERES = """
import numpy as np, jaxwave as jw
import collections, jax.monitoring
events = collections.Counter()
jax.monitoring.register_event_listener(lambda name, **_: events.update([name]))
scene = jw.Scene(position=np.array([[0.0, 0.05, 0.0], [0.0, 0.0699, 0.0]]), radius=np.array([0.01, 0.01]),
                 velocity=np.array([[0.0, 0.1, 0.0], [0.0, -0.1, 0.0]]), wall=False, height=1.0)
result = jw.run(scene, jw.Material(youngs_modulus=2.1e10, poisson_ratio=0.25, density=3200.0), dt=1e-7,
                n_steps=200, record_every=50, progress=False)
print(events["/jax/compilation_cache/cache_hits"], events["/jax/compilation_cache/cache_misses"])
print(repr(result.kinetic_energy.tolist()))
"""


def test_the_cache_directory_follows_xdg_and_jaxwave_cache():
    assert cache_directory({"XDG_CACHE_HOME": "/x"}) == Path("/x/jaxwave")
    assert cache_directory({}) == Path.home() / ".cache" / "jaxwave"
    assert cache_directory({"JAXWAVE_CACHE": "/y/z", "XDG_CACHE_HOME": "/x"}) == Path("/y/z")
    for off in ("0", "off", "false"):
        assert cache_directory({"JAXWAVE_CACHE": off}) is None


def _run(environ):
    """(cache hits, cache misses, the run's kinetic energies as text, stderr) of a new process."""
    out = subprocess.run([sys.executable, "-c", TWO_SPHERES], env=environ, capture_output=True, text=True,
                         check=True)
    counts, energies = out.stdout.strip().splitlines()[-2:]
    hits, misses = (int(n) for n in counts.split())
    return hits, misses, energies, out.stderr


@pytest.mark.slow
def test_a_second_process_compiles_nothing_and_gets_the_same_bits(tmp_path):
    environ = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
    environ["JAXWAVE_CACHE"] = str(tmp_path / "cache")
    first = _run(environ)
    entries = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert any(name.startswith("jit_chunk") for name in entries)
    assert first[0] == 0 and first[1] > 0
    second = _run(environ)
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == entries
    assert second[:2] == (first[1], 0)          # every program loaded from the cache, none compiled
    # XLA's CPU loader's false alarm on every load (jaxwave.compile_cache) is not shown
    assert "AOT" not in second[3]
    uncached = _run(dict(environ, JAXWAVE_CACHE="0"))
    assert uncached[:2] == (0, 0)
    assert first[2] == second[2] == uncached[2]
