"""Files: jaxwave columns (``.npz``), LAMMPS data files (``atom_style
sphere``), LAMMPS text dump files (which OVITO opens), and the columns
shipped as package data (``load_column``, ``load_ensemble``).

Every reader checks what it reads and raises a ``ValueError`` that names the
file and what is wrong with it; a column is checked as it loads
(:func:`jaxwave.column.check_geometry`: finite coordinates and radii, unique
atom ids, no two particles overlapping by more than
``jaxwave.column.MAX_OVERLAP`` R_eff; :func:`jaxwave.column.check_inside`:
no particle below the wall, no bed grain above the piston), before anything
is measured on it.
"""

from __future__ import annotations

import dataclasses
import json
from importlib import resources
from pathlib import Path

import numpy as np

from .column import Column, check_geometry, check_inside, measured_column
from .material import Material

FORMAT_VERSION = 1
ZIP_SIGNATURE = b"PK\x03\x04"   # the first bytes of every .npz (a zip archive)


def save_column(column: Column, path) -> Path:
    """Write ``column`` to an ``.npz`` file (format version 1)."""
    path = Path(path)
    m = column.material
    np.savez(path, format_version=FORMAT_VERSION, position=column.position, radius=column.radius,
             group=column.group, width=column.width, confining_pressure=column.confining_pressure,
             wall_pressure=column.wall_pressure, piston_pressure=column.piston_pressure,
             packing_fraction=column.packing_fraction, bed_height=column.bed_height,
             coordination=column.coordination, residual_force=column.residual_force, seed=column.seed,
             material=json.dumps(dict(youngs_modulus=float(m.youngs_modulus), poisson_ratio=float(m.poisson_ratio),
                                      density=float(m.density), friction=float(m.friction), damping=m.damping,
                                      damping_coefficient=float(m.damping_coefficient),
                                      tangential_damping=float(m.tangential_damping))),
             info=json.dumps(column.info))
    return path if path.suffix == ".npz" else path.with_suffix(path.suffix + ".npz")


def read_column(path) -> Column:
    """Read a column written by :func:`save_column`; a truncated or corrupt
    file, or another format version, is a clear ``ValueError``."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            signature = f.read(4)
    except OSError as err:
        raise ValueError(f"{path}: cannot read the column file: {err}") from err
    if signature != ZIP_SIGNATURE:
        raise ValueError(f"{path}: not a readable jaxwave column (.npz): it does not start with the zip signature "
                         "of an .npz archive (a corrupt file, or another format under an .npz name)")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as err:   # zipfile.BadZipFile, EOFError, OSError, ValueError of a damaged archive
        reason = ("it holds pickled Python objects, which jaxwave never writes" if "allow_pickle" in str(err)
                  else str(err))
        raise ValueError(f"{path}: not a readable jaxwave column (.npz): {reason}") from err
    if "format_version" not in data:
        raise ValueError(f"{path}: no format_version: not a jaxwave column file")
    version = int(data["format_version"])
    if version != FORMAT_VERSION:
        raise ValueError(f"{path}: column format version {version}; this jaxwave reads version {FORMAT_VERSION}")
    required = ["position", "radius", "group", "width", "confining_pressure", "bed_height", "material"]
    missing = [k for k in required if k not in data]
    if missing:
        raise ValueError(f"{path}: missing fields {missing}")
    n = len(data["radius"])
    if data["position"].shape != (n, 3) or data["group"].shape != (n,):
        raise ValueError(f"{path}: inconsistent shapes position {data['position'].shape}, "
                         f"radius {data['radius'].shape}, group {data['group'].shape}")
    check_geometry(path, data["position"], data["radius"], float(data["width"]), what="particle index")
    check_inside(path, data["position"], data["radius"], data["group"], what="particle index")
    if not (np.isfinite(data["bed_height"]) and data["bed_height"] > 0):
        raise ValueError(f"{path}: bed_height must be > 0 m and finite, got {data['bed_height']}")
    scalar = lambda k, default=np.nan: float(data[k]) if k in data else default  # noqa: E731
    return Column(position=data["position"], radius=data["radius"], group=data["group"].astype(np.int64),
                  width=float(data["width"]), confining_pressure=float(data["confining_pressure"]),
                  wall_pressure=scalar("wall_pressure"), piston_pressure=scalar("piston_pressure"),
                  packing_fraction=scalar("packing_fraction"), bed_height=scalar("bed_height"),
                  coordination=scalar("coordination"), residual_force=scalar("residual_force"),
                  material=_material(path, str(data["material"])),
                  seed=int(data["seed"]) if "seed" in data else -1,
                  info=json.loads(str(data["info"])) if "info" in data else {})


def _material(path: Path, text: str) -> Material:
    """The :class:`Material` of a column file's ``material`` JSON; bad JSON, a
    missing or unknown field or a value out of range is a ``ValueError`` naming it."""
    try:
        fields = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: the material is not JSON ({err}): {text[:60]!r}") from None
    if not isinstance(fields, dict):
        raise ValueError(f"{path}: the material must be a JSON object of Material fields, got {text[:60]!r}")
    names = [f.name for f in dataclasses.fields(Material)]
    required = [f.name for f in dataclasses.fields(Material) if f.default is dataclasses.MISSING]
    missing = [name for name in required if name not in fields]
    if missing:
        raise ValueError(f"{path}: the material has no {', '.join(missing)} (a column's material needs "
                         f"{', '.join(required)})")
    unknown = sorted(set(fields) - set(names))
    if unknown:
        raise ValueError(f"{path}: the material has the unknown field(s) {', '.join(unknown)}; Material's fields "
                         f"are {', '.join(names)}")
    try:
        return Material(**fields)
    except ValueError as err:
        raise ValueError(f"{path}: material: {err}") from None



def write_lammps_data(column: Column, path, velocity=None) -> Path:
    """Write ``column`` as a LAMMPS data file, ``atom_style sphere``.

    Atoms: ``id type diameter density x y z`` with type 1 the bed and type 2
    the piston; the box is periodic x and z in [0, L), y from 0 (the wall)
    to twice the column top. ``velocity`` (N, 3) m/s adds a Velocities section.
    """
    path = Path(path)
    pos, rad, group = column.position, column.radius, column.group
    top = float(np.max(pos[:, 1] + rad))
    density = float(column.material.density)
    lines = ["LAMMPS data file written by jaxwave (atom_style sphere, SI units; "
             f"P_c = {column.confining_pressure:g} Pa)", "",
             f"{len(rad)} atoms", "2 atom types", "",
             f"0 {float(column.width)!r} xlo xhi", f"0 {float(2 * top)!r} ylo yhi", f"0 {float(column.width)!r} zlo zhi", "",
             "Atoms # sphere", ""]
    for i in range(len(rad)):
        lines.append(f"{i + 1} {int(group[i]) + 1} {float(2 * rad[i])!r} {float(density)!r} "
                     f"{float(pos[i, 0])!r} {float(pos[i, 1])!r} {float(pos[i, 2])!r}")
    if velocity is not None:
        lines += ["", "Velocities", ""]
        for i in range(len(rad)):
            v = velocity[i]
            lines.append(f"{i + 1} {float(v[0])!r} {float(v[1])!r} {float(v[2])!r} 0 0 0")
    path.write_text("\n".join(lines) + "\n")
    return path


def _lammps_sections(lines):
    """A data file's header ({"atoms": N, "x"/"y"/"z": (lo, hi)}) and sections
    ({name: {"style": text after '#', "rows": [words]}})."""
    header, sections, current = {}, {}, None
    for raw in lines[1:]:
        line = raw.split("#")[0].strip()
        words = line.split()
        if not words:
            continue
        if line in ("Atoms", "Velocities", "Masses") or line.startswith("Atoms"):
            current = line.split()[0]
            sections[current] = {"style": raw.split("#")[1].strip() if "#" in raw else "", "rows": []}
        elif current is None:
            if line.endswith("atoms"):
                header["atoms"] = int(words[0])
            for axis in "xyz":
                if line.endswith(f"{axis}lo {axis}hi"):
                    header[axis] = (float(words[0]), float(words[1]))
        elif words[0].isalpha():
            current = words[0]
            sections[current] = {"style": "", "rows": []}
        else:
            sections[current]["rows"].append(words)
    return header, sections


def _atoms_table(path, header: dict, sections: dict) -> np.ndarray:
    """(N, 7) id, type, diameter, density, x, y, z of the Atoms section, by id."""
    if "atoms" not in header or "Atoms" not in sections:
        raise ValueError(f"{path}: not a LAMMPS data file (no atom count or no Atoms section)")
    style, rows = sections["Atoms"]["style"], sections["Atoms"]["rows"]
    if style and style != "sphere":
        raise ValueError(f"{path}: Atoms section is atom_style {style!r}; jaxwave needs atom_style sphere "
                         "(id type diameter density x y z), which carries the radii")
    if len(rows) != header["atoms"]:
        raise ValueError(f"{path}: header says {header['atoms']} atoms, Atoms section has {len(rows)} (truncated?)")
    widths = {len(r) for r in rows}
    if not widths or min(widths) < 7:
        raise ValueError(f"{path}: Atoms rows have {min(widths) if widths else 0} columns; atom_style sphere "
                         "needs 7 (id type diameter density x y z): a data file without radii")
    try:
        table = np.array([[float(v) for v in r[:7]] for r in rows])
    except ValueError as err:
        raise ValueError(f"{path}: unreadable number in the Atoms section: {err}") from err
    return table[np.argsort(table[:, 0])]


def _ids(column) -> np.ndarray:
    """Atom ids as the file writes them (integers as ints)."""
    whole = np.isfinite(column) & (column == np.round(column))
    return column.astype(np.int64) if whole.all() else column


def read_lammps_data(path, material: Material | None = None, confining_pressure: float | None = None,
                     piston_type: int = 2) -> Column:
    """Read a LAMMPS data file (``atom_style sphere``) into a :class:`Column`,
    measured as it loads (:func:`jaxwave.column.measured_column`): bed height
    (the piston's lowest point), wall and piston pressures, packing fraction,
    coordination and residual force, on the file's positions at rest.

    Atom type ``piston_type`` is the piston (group 1), every other type the
    bed; the wall is the plane y = 0. The lateral width is the x extent of the
    box (it must equal the z extent). P_c is ``confining_pressure`` (Pa) if
    given, else the measured piston pressure (``info["confining_pressure_source"]``
    says which). A Velocities section is not used (a column starts at rest);
    its largest speed is kept as ``info["file_max_speed"]`` (m/s).
    ``material`` defaults to the paper's LL chondrite with the file's density.
    """
    path = Path(path)
    try:
        text = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: cannot read LAMMPS data file: {err}") from err
    header, sections = _lammps_sections(text)
    table = _atoms_table(path, header, sections)
    if "x" not in header or "z" not in header:
        raise ValueError(f"{path}: box bounds xlo xhi / zlo zhi missing")
    width = header["x"][1] - header["x"][0]
    if abs((header["z"][1] - header["z"][0]) - width) > 1e-12 * width:
        raise ValueError(f"{path}: x and z extents differ; jaxwave columns have a square cross-section")
    position = table[:, 4:7] - np.array([header["x"][0], 0.0, header["z"][0]])
    radius = table[:, 2] / 2
    check_geometry(path, position, radius, width, ids=_ids(table[:, 0]))
    types = table[:, 1].astype(int)
    if not np.any(types == piston_type) or np.all(types == piston_type):
        raise ValueError(f"{path}: atom types {sorted(set(types.tolist()))}, and piston_type = {piston_type} "
                         f"{'is every atom' if np.all(types == piston_type) else 'has no atoms'}: name the type "
                         f"of the piston spheres, e.g. load_column(path, piston_type={types.max()}) or "
                         f"--piston-type {types.max()}")
    group = (types == piston_type).astype(np.int64)
    check_inside(path, position, radius, group, ids=_ids(table[:, 0]))
    if material is None:
        material = Material(2.1e10, 0.25, float(np.median(table[:, 3])))
    info = {"source": str(path)}
    velocities = sections.get("Velocities", {"rows": []})["rows"]
    if velocities:
        speeds = np.linalg.norm(np.array([[float(v) for v in r[1:4]] for r in velocities]), axis=1)
        info["file_max_speed"] = float(speeds.max())
    return measured_column(position, radius, group, width, material, confining_pressure, info)


def write_lammps_dump(path, position, radius, velocity=None, group=None, width: float | None = None,
                      timesteps=None) -> Path:
    """Write a LAMMPS text dump (``ITEM: ATOMS id type radius x y z vx vy vz``)
    that OVITO reads: one frame per leading index of ``position`` (T, N, 3)
    or a single frame (N, 3)."""
    path = Path(path)
    position = np.asarray(position)
    frames = position[None] if position.ndim == 2 else position
    velocity = np.zeros_like(frames) if velocity is None else np.asarray(velocity).reshape(frames.shape)
    n = frames.shape[1]
    types = np.ones(n, int) if group is None else np.asarray(group) + 1
    timesteps = range(len(frames)) if timesteps is None else timesteps
    radius = np.asarray(radius)
    with path.open("w") as f:
        for step, x, v in zip(timesteps, frames, velocity):
            lo = x.min(0) - radius.max()
            hi = x.max(0) + radius.max()
            if width is not None:
                lo[[0, 2]], hi[[0, 2]] = 0.0, width
            bounds = "pp ff pp" if width is not None else "ff ff ff"
            f.write(f"ITEM: TIMESTEP\n{int(step)}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS {bounds}\n")
            for a in range(3):
                f.write(f"{float(lo[a])!r} {float(hi[a])!r}\n")
            f.write("ITEM: ATOMS id type radius x y z vx vy vz\n")
            for i in range(n):
                f.write(f"{i + 1} {types[i]} {float(radius[i])!r} {float(x[i, 0])!r} {float(x[i, 1])!r} {float(x[i, 2])!r} "
                        f"{float(v[i, 0])!r} {float(v[i, 1])!r} {float(v[i, 2])!r}\n")
    return path


# Shipped columns. ``seed-100Pa``, ``seed-1000Pa``, ``seed-10000Pa``, ``seed-50000Pa`` (and
# ``seed-0.1Pa``, for the constant-velocity compression validation): the
# paper's full-size column (0.15 x 0.15 m, bed about 1.82 m, radii uniform in
# [0.01, 0.015] m, LL chondrite, seed 0), prepared by
# ``examples/prepare_seed_columns.py``; each is compressed from the previous,
# higher pressure (see :mod:`jaxwave.column`). Ensemble member k > 0 of a
# pressure (``seed-1000Pa-1``, ...) is the same protocol from its own bed and
# settling (seed k): an independent packing; ``seed-1000Pa`` is member 0.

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
