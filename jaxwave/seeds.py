"""Shipped seed columns (package data), ``load_column`` and ``load_ensemble``.

``seed-100Pa``, ``seed-1000Pa``, ``seed-10000Pa``, ``seed-50000Pa`` (and
``seed-0.1Pa``, for the constant-velocity compression validation): the
paper's full-size column (0.15 x 0.15 m, bed about 1.82 m, radii uniform in
[0.01, 0.015] m, LL chondrite, seed 0), prepared by
``examples/prepare_seed_columns.py``; each is compressed from the previous,
higher pressure (see :mod:`jaxwave.column`). Ensemble member k > 0 of a
pressure (``seed-1000Pa-1``, ...) is the same protocol from its own bed and
settling (seed k): an independent packing; ``seed-1000Pa`` is member 0.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .column import Column
from .io import read_column, read_lammps_data

SEED_PRESSURES = (50_000, 10_000, 1_000, 100)   # Pa, in the order they are prepared


def seed_name(pressure: float, member: int = 0) -> str:
    """The shipped name of ensemble member ``member`` at ``pressure`` (Pa)."""
    return f"seed-{pressure:g}Pa" + (f"-{member}" if member else "")


def shipped_columns() -> list[str]:
    """Names of the columns shipped with the package."""
    data = resources.files("jaxwave") / "data"
    return sorted(p.name[:-4] for p in data.iterdir() if p.name.startswith("seed-") and p.name.endswith(".npz"))


def ensemble_names(name: str) -> list[str]:
    """The shipped members of the ensemble ``name`` (e.g. "seed-1000Pa"):
    ``name`` itself, then ``name-1``, ``name-2``, ... as far as they are shipped."""
    shipped = set(shipped_columns())
    if name not in shipped:
        raise ValueError(f"no shipped ensemble {name!r}; shipped: "
                         f"{', '.join(n for n in sorted(shipped) if not _is_member(n)) or 'none'}")
    names = [name]
    while f"{name}-{len(names)}" in shipped:
        names.append(f"{name}-{len(names)}")
    return names


def _is_member(name: str) -> bool:
    """Whether a shipped name is an ensemble member k > 0 (``seed-1000Pa-2``)."""
    return name.rsplit("-", 1)[-1].isdigit()


def load_ensemble(name, size: int | None = None) -> list[Column]:
    """The columns of a shipped ensemble (``"seed-1000Pa"``: member 0 is
    ``load_column("seed-1000Pa")``, then the independent packings shipped as
    ``seed-1000Pa-1``, ...), its first ``size`` members if given; or, for a
    list of names, files or Columns, those columns."""
    if isinstance(name, (list, tuple)):
        columns = [c if isinstance(c, Column) else load_column(c) for c in name]
    else:
        columns = [load_column(n) for n in ensemble_names(str(name))]
    if size is not None:
        if not (isinstance(size, int) and 1 <= size <= len(columns)):
            raise ValueError(f"size must be an integer in 1..{len(columns)} (the members of {name!r}), got {size!r}")
        columns = columns[:size]
    return columns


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
