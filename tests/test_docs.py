"""The Python examples of the README and the guide run as printed.

Each document's ``python`` blocks run in order in one namespace, with
``jaxwave.load_column`` returning the small Hertz-chain column (549
particles) whatever it is asked for (and ``jaxwave.load_ensemble`` two
such columns): the examples read as a user would
write them on a shipped column. Running them compiles a dozen programs
(pulses, gradients, an inversion), so those two tests are slow ones; the
default suite checks that every block compiles.
"""

import re
from pathlib import Path

import pytest

import jaxwave
from jaxwave.column import chain_column

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def python_blocks(path):
    return BLOCK.findall(path.read_text())


def run_blocks(path, column, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(jaxwave, "load_column", lambda name: column)
    # an ensemble of two: the chains at P_c and at 1.2 P_c (one structure, different contacts)
    members = [column, chain_column(1.2 * column.confining_pressure, n_layers=60)]
    monkeypatch.setattr(jaxwave, "load_ensemble", lambda name, size=None: members[:size])
    namespace = {}
    for i, block in enumerate(python_blocks(path)):
        exec(compile(block, f"{path.name} block {i + 1}", "exec"), namespace)
    return namespace


@pytest.mark.parametrize("name, at_least", [("README.md", 1), ("docs/guide.md", 8)])
def test_documents_have_their_examples_and_they_compile(name, at_least):
    blocks = python_blocks(ROOT / name)
    assert len(blocks) >= at_least
    for i, block in enumerate(blocks):
        compile(block, f"{name} block {i + 1}", "exec")


@pytest.mark.docs
def test_readme_quickstart_runs(chains, monkeypatch, tmp_path):
    namespace = run_blocks(ROOT / "README.md", chains, monkeypatch, tmp_path)
    assert namespace["res"].wave_speed_fit() > 0
    assert namespace["dv"].youngs_modulus > 0          # stiffer grains carry the pulse faster


@pytest.mark.docs
def test_guide_examples_run(chains, monkeypatch, tmp_path):
    namespace = run_blocks(ROOT / "docs" / "guide.md", chains, monkeypatch, tmp_path)
    assert (tmp_path / "sweep.csv").exists() and (tmp_path / "column.dump").exists()
    assert namespace["found"].values["youngs_modulus"] == pytest.approx(namespace["truth"].youngs_modulus, rel=1e-2)
    assert namespace["ens"].n_members == 2 and namespace["means"][0]["n_members"] == 2
    assert namespace["fitted"].std["youngs_modulus"] > 0
