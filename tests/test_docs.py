"""The Python examples of the README and the guide run as printed.

Each document's ``python`` blocks run in order in one namespace. After each
block the name ``column`` is bound to the small Hertz-chain column (549
particles), so the examples load a shipped column as a reader would but
pulse a column that runs in seconds.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def python_blocks(path):
    return BLOCK.findall(path.read_text())


def run_blocks(path, column, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    namespace = {}
    blocks = python_blocks(path)
    for i, block in enumerate(blocks):
        exec(compile(block, f"{path.name} block {i + 1}", "exec"), namespace)
        namespace["column"] = column
    return namespace


@pytest.mark.parametrize("name, at_least", [("README.md", 1), ("docs/guide.md", 8)])
def test_documents_have_their_examples(name, at_least):
    assert len(python_blocks(ROOT / name)) >= at_least


def test_readme_quickstart_runs(chains, monkeypatch, tmp_path):
    namespace = run_blocks(ROOT / "README.md", chains, monkeypatch, tmp_path)
    assert namespace["res"].wave_speed_fit() > 0
    assert namespace["dv"].youngs_modulus > 0          # stiffer grains carry the pulse faster


def test_guide_examples_run(chains, monkeypatch, tmp_path):
    namespace = run_blocks(ROOT / "docs" / "guide.md", chains, monkeypatch, tmp_path)
    assert (tmp_path / "sweep.csv").exists() and (tmp_path / "column.dump").exists()
    assert namespace["found"].values["youngs_modulus"] == pytest.approx(namespace["truth"].youngs_modulus, rel=1e-3)
