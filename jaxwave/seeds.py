"""Shipped seed columns (package data) and ``load_column``.

``seed-100Pa``, ``seed-1000Pa``, ``seed-10000Pa``, ``seed-50000Pa`` (and
``seed-0.1Pa``, for the constant-velocity compression validation): the
paper's full-size column (0.15 x 0.15 m, bed about 1.82 m, radii uniform in
[0.01, 0.015] m, LL chondrite, seed 0), prepared by
``examples/prepare_seed_columns.py``; each is compressed from the previous,
higher pressure (see :mod:`jaxwave.column`).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .column import Column
from .io import read_column, read_lammps_data

SEED_PRESSURES = (50_000, 10_000, 1_000, 100)   # Pa, in the order they are prepared


def seed_name(pressure: float) -> str:
    return f"seed-{pressure:g}Pa"


def shipped_columns() -> list[str]:
    """Names of the columns shipped with the package."""
    data = resources.files("jaxwave") / "data"
    return sorted(p.name[:-4] for p in data.iterdir() if p.name.startswith("seed-") and p.name.endswith(".npz"))


def load_column(name_or_path, *, piston_type: int = 2, confining_pressure: float | None = None) -> Column:
    """A shipped column by name (e.g. ``"seed-1000Pa"``), a ``.npz`` written by
    :func:`jaxwave.io.save_column`, or a LAMMPS data file, measured as it loads
    (:func:`jaxwave.io.read_lammps_data`: atom type ``piston_type`` is the
    piston; P_c is ``confining_pressure``, Pa, or else the measured piston
    pressure)."""
    name = str(name_or_path)
    shipped = resources.files("jaxwave") / "data" / f"{name}.npz"
    if not name.endswith(".npz") and shipped.is_file():
        with resources.as_file(shipped) as path:
            return read_column(path)
    path = Path(name)
    if not path.exists():
        raise ValueError(f"no column {name!r}: not a shipped name ({', '.join(shipped_columns()) or 'none'}) "
                         f"and no such file")
    if path.suffix == ".npz":
        return read_column(path)
    return read_lammps_data(path, confining_pressure=confining_pressure, piston_type=piston_type)
