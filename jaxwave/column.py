"""A prepared granular column (paper §2.1) and its preparation protocol.

Protocol (``prepare_column``), each stage a sequence of fixed-length
segments with a checkpoint after each one (so an interrupted preparation
resumes and reaches the same column, bit for bit):

1. **Bed**: radii uniform in [r_min, r_max] (or mono-/bidisperse); grains on
   a rectangular lattice, 1.01 max diameters apart along y and L/n_x (>= 1.01
   max diameters) across, in the periodic L x L cross-section; random
   velocities up to 1 m/s. N is chosen so the packed bed is about ``height``
   at packing fraction 0.64.
2. **Settling** under gravity with viscous background damping and a normal
   dashpot, until every grain is slower than ``SETTLE_SPEED`` (m/s).
3. **Compression**: gravity and damping off; a rough piston, one dense
   square layer of spheres of radius r_min/4, is put just above the bed and
   pushed along y as one rigid slab with force P_c L^2. The grains and the
   slab are relaxed by FIRE (``Scene(minimize=True)``) at ``PRECOMPRESSION``
   first (it compacts the bed; at low P_c dynamics alone keeps creeping),
   then at pressures down by decades to P_c, until at rest: wall and piston
   pressures within ``REST_PRESSURE`` of P_c and no grain with a net force
   above ``REST_FORCE`` P_c d_mean^2.
4. **Quench**: velocities set to zero; the residual force on the grains and
   the pressures are measured on the final positions.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .engine.contact_law import hertz_force
from .engine.runs import HERTZ_STRAIN
from .material import Material, effective_modulus, effective_radius
from .scene import near_pairs

WIDTH = 0.15            # m, the paper's cross-section
HEIGHT = 1.82           # m, the paper's packed bed
RADII = (0.01, 0.015)   # m
LL_CHONDRITE = dict(youngs_modulus=2.1e10, poisson_ratio=0.25, density=3200.0)

SETTLE_SPEED = 0.1      # m/s: settled when every grain is slower (compression brings it to rest)
REST_FORCE = 2e-2       # compressed when no grain has a net force above this x P_c d_mean^2 ...
REST_PRESSURE = 0.01    # ... and wall and piston pressures are within 1 % of P_c
PRECOMPRESSION = 5e4    # Pa: a fresh bed is first compacted at this pressure (if P_c is lower)
# A column file whose particles overlap by more than this x R_eff is refused as it loads
# (Hertz contact holds below it; the shipped columns overlap by at most 0.02 R_eff).
MAX_OVERLAP = HERTZ_STRAIN


@dataclasses.dataclass(frozen=True, eq=False)
class Column:
    """A column at rest under a piston (SI units).

    position (N, 3) m, radius (N,) m, group (N,) int: 0 bed, 1 piston;
    width: L, m (x and z periodic); confining_pressure: the target P_c, Pa;
    wall_pressure, piston_pressure: measured at rest, Pa; packing_fraction
    and bed_height (m) of the bed under the piston; coordination: mean
    grain-grain contacts per grain; residual_force: largest net force on a
    grain over P_c d_mean^2; material; seed; info: how it was prepared.
    """

    position: np.ndarray
    radius: np.ndarray
    group: np.ndarray
    width: float
    confining_pressure: float
    wall_pressure: float
    piston_pressure: float
    packing_fraction: float
    bed_height: float
    coordination: float
    residual_force: float
    material: Material
    seed: int
    info: dict = dataclasses.field(default_factory=dict)

    @property
    def n_particles(self) -> int:
        return len(self.radius)

    @property
    def n_grains(self) -> int:
        return int(np.sum(self.group == 0))

    def summary(self) -> str:
        piston = self.group == 1
        source = {"measured piston pressure": "measured piston pressure", "argument": "given"}.get(
            self.info.get("confining_pressure_source"), "target")
        lines = [
            f"confining pressure  {self.confining_pressure:g} Pa ({source})",
            f"wall pressure       {self.wall_pressure:.6g} Pa",
            f"piston pressure     {self.piston_pressure:.6g} Pa",
            f"grains              {self.n_grains} (radii {self.radius[~piston].min():.4g}-"
            f"{self.radius[~piston].max():.4g} m), piston spheres {int(piston.sum())}",
            f"cross-section       {self.width:g} x {self.width:g} m (periodic)",
            f"bed height          {self.bed_height:.4f} m",
            f"packing fraction    {self.packing_fraction:.4f}",
            f"coordination        {self.coordination:.3f}",
            f"residual force      {self.residual_force:.2e} P_c d^2",
            f"material            E = {self.material.youngs_modulus:g} Pa, nu = {self.material.poisson_ratio:g}, "
            f"rho = {self.material.density:g} kg/m^3",
            f"seed                {self.seed}",
        ]
        for key, value in self.info.items():
            lines.append(f"{key:<19} {value}")
        return "\n".join(lines)


def check_geometry(source, position, radius, width: float, ids=None, what: str = "atom"):
    """Refuse (``ValueError``) particles that no run could use: non-finite
    coordinates or radii, radii <= 0, repeated ``ids``, or two particles
    overlapping by more than ``MAX_OVERLAP`` R_eff (x and z periodic with
    ``width``, m). The message names ``source`` (the file), the particles by
    their ``ids`` (default: their index) and the value."""
    position, radius = np.asarray(position, float), np.asarray(radius, float)
    ids = np.arange(len(radius)) if ids is None else np.asarray(ids)
    if not (np.isfinite(width) and width > 0):
        raise ValueError(f"{source}: the lateral width must be > 0 m and finite, got {width}")
    bad = ~np.isfinite(position)
    if bad.any():
        i, axis = np.argwhere(bad)[0]
        raise ValueError(f"{source}: {what} {ids[i]} has the non-finite coordinate {'xyz'[axis]} = {position[i, axis]}"
                         f"{_and_more(bad.any(1).sum())}")
    bad = ~(np.isfinite(radius) & (radius > 0))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{source}: {what} {ids[i]} has the radius {radius[i]} m (radii must be > 0 and finite)"
                         f"{_and_more(bad.sum())}")
    values, counts = np.unique(ids, return_counts=True)
    if (counts > 1).any():
        raise ValueError(f"{source}: {what} id {values[counts > 1][0]} appears {counts[counts > 1][0]} times (ids must "
                         f"be unique){_and_more((counts > 1).sum(), 'repeated ids')}")
    a, b, strain = overlaps(position, radius, width)
    worst = np.flatnonzero(strain > MAX_OVERLAP)
    if len(worst):
        k = worst[np.argmax(strain[worst])]
        i, j = sorted((a[k], b[k]))
        apart = radius[i] + radius[j] - strain[k] * radius[i] * radius[j] / (radius[i] + radius[j])
        raise ValueError(f"{source}: {what} {ids[i]} and {what} {ids[j]} overlap by {strain[k]:.3g} R_eff "
                         f"(centres {apart:.3g} m apart), more than the {MAX_OVERLAP:g} R_eff a Hertz contact holds"
                         f"{_and_more(len(worst), 'such pairs')}")


def check_inside(source, position, radius, group, ids=None, what: str = "atom"):
    """Refuse (``ValueError``) a particle outside the column's box: one whose
    centre is below ``(1 - MAX_OVERLAP) r`` (it overlaps the wall, the plane
    y = 0, by more than a Hertz contact holds), or a bed grain (group 0) whose
    centre is above the piston's lowest point, the top of the bed (m). The
    message names ``source``, the particle by its ``ids`` (default: index)
    and the bound."""
    position, radius, group = np.asarray(position, float), np.asarray(radius, float), np.asarray(group)
    ids = np.arange(len(radius)) if ids is None else np.asarray(ids)
    lowest = (1 - MAX_OVERLAP) * radius
    below = np.flatnonzero(position[:, 1] < lowest)
    if len(below):
        i = below[0]
        raise ValueError(f"{source}: {what} {ids[i]} has its centre at y = {position[i, 1]:.4g} m, below the wall: "
                         f"with radius {radius[i]:.4g} m its centre must be at y >= {lowest[i]:.4g} m (the wall is "
                         f"the plane y = 0; a Hertz contact holds overlaps up to {MAX_OVERLAP:g} R)"
                         f"{_and_more(len(below))}")
    piston = np.flatnonzero(group == 1)
    if not len(piston):
        return
    k = piston[np.argmin(position[piston, 1] - radius[piston])]
    top = position[k, 1] - radius[k]
    above = np.flatnonzero((group == 0) & (position[:, 1] > top))
    if len(above):
        i = above[0]
        raise ValueError(f"{source}: {what} {ids[i]}, a bed grain, has its centre at y = {position[i, 1]:.4g} m, "
                         f"above the piston's lowest point y = {top:.4g} m ({what} {ids[k]}): bed grains must lie "
                         f"between the wall (y = 0) and the piston{_and_more(len(above), 'such grains')}")


def _and_more(count: int, things: str = "such particles") -> str:
    return f" ({count} {things} in all)" if count > 1 else ""


def overlaps(position, radius, width: float):
    """(a, b, overlap / R_eff) of every pair of particles within reach of
    touching (each pair once), x and z periodic with ``width`` (m): scipy cKDTree searches
    over the particles and their periodic images near the x and z faces, one
    per pair of radius classes (radii within a factor 2), so that a layer of
    small spheres is not searched at the reach of the largest."""
    from scipy.spatial import cKDTree
    wrapped = position.copy()
    wrapped[:, [0, 2]] %= width
    size_class = np.floor(np.log2(radius.max() / radius)).astype(int)
    members = [np.flatnonzero(size_class == c) for c in np.unique(size_class)]
    pairs = [np.zeros((0, 2), np.int64)]
    for i, first in enumerate(members):
        for second in members[i:]:
            reach = radius[first].max() + radius[second].max()
            points, origin = _with_images(wrapped[first], reach, width)
            tree = cKDTree(points, balanced_tree=False)
            if second is first:    # pairs of a particle and an image of another, each once (lower index first)
                found = tree.query_pairs(reach, output_type="ndarray").reshape(-1, 2)
                found = origin[found[(found[:, 0] < len(first)) & (found[:, 0] < origin[found[:, 1]])]]
            else:
                found = tree.sparse_distance_matrix(cKDTree(wrapped[second], balanced_tree=False), reach,
                                                    output_type="ndarray")
                found = np.stack([origin[found["i"]], found["j"]], -1)
            pairs.append(np.stack([first[found[:, 0]], second[found[:, 1]]], -1))
    a, b = np.concatenate(pairs).T
    dr = position[a] - position[b]
    dr[:, [0, 2]] -= width * np.round(dr[:, [0, 2]] / width)
    r_eff = radius[a] * radius[b] / (radius[a] + radius[b])
    return a, b, (radius[a] + radius[b] - np.linalg.norm(dr, axis=1)) / r_eff


def _with_images(points, reach: float, width: float):
    """(``points`` then their periodic images in x and z within ``reach`` of
    the cell [0, width)^2, the index in ``points`` of each)."""
    index = np.arange(len(points))
    out, origin = [points], [index]
    for dx in (-width, 0.0, width):
        for dz in (-width, 0.0, width):
            if dx or dz:
                shifted = points + np.array([dx, 0.0, dz])
                near = np.all((shifted[:, [0, 2]] > -reach) & (shifted[:, [0, 2]] < width + reach), axis=1)
                out.append(shifted[near])
                origin.append(index[near])
    return np.concatenate(out), np.concatenate(origin)


def draw_radii(n: int, rng, radii="uniform", r_min=RADII[0], r_max=RADII[1], fraction=0.5):
    """Radii (n,) m: "uniform" in [r_min, r_max], "mono" (all r_max), or "bi"
    (r_min with number fraction ``fraction``, else r_max)."""
    if not 0 < r_min <= r_max:
        raise ValueError(f"radii must satisfy 0 < r_min <= r_max, got {r_min}, {r_max}")
    if radii == "uniform":
        return rng.uniform(r_min, r_max, n)
    if radii == "mono":
        return np.full(n, r_max)
    if radii == "bi":
        if not 0 <= fraction <= 1:
            raise ValueError(f"fraction must be in [0, 1], got {fraction}")
        return np.where(rng.uniform(size=n) < fraction, r_min, r_max)
    raise ValueError(f"radii must be 'uniform', 'mono' or 'bi', got {radii!r}")


def lattice_bed(height=HEIGHT, width=WIDTH, radii="uniform", r_min=RADII[0], r_max=RADII[1],
                fraction=0.5, seed=0, packing_fraction=0.64, n_grains=None):
    """Stage 1: positions, velocities (N, 3) and radii (N,) on the lattice.
    N is ``n_grains`` if given, else what fills ``height`` at ``packing_fraction``."""
    if not height > 0:
        raise ValueError(f"height must be > 0 m, got {height}")
    if width < 3 * 2.02 * r_max:
        raise ValueError(f"width must be at least 3 lattice spacings ({6.06 * r_max:.4g} m), got {width}")
    rng = np.random.default_rng(seed)
    mean_volume = 4 / 3 * np.pi * np.mean(draw_radii(100_000, np.random.default_rng(seed + 1), radii,
                                                     r_min, r_max, fraction) ** 3)
    n = int(round(packing_fraction * width**2 * height / mean_volume)) if n_grains is None else int(n_grains)
    spacing = 1.01 * 2 * r_max
    per_side = int(width // spacing)
    layers = -(-n // per_side**2)
    across = (np.arange(per_side) + 0.5) * width / per_side
    up = 1.01 * r_max + np.arange(layers) * spacing
    grid = np.stack(np.meshgrid(across, up, across, indexing="ij"), -1)
    grid = grid.transpose(1, 0, 2, 3).reshape(-1, 3)[:n]        # fill bottom layers first
    radius = draw_radii(n, rng, radii, r_min, r_max, fraction)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    velocity = direction * rng.uniform(0, 1, (n, 1))
    return grid, velocity, radius


def piston_layer(bed_top: float, r_min: float, width: float):
    """One dense square layer of spheres of radius r_min/4 with its lowest
    point 1e-4 m above ``bed_top`` (m)."""
    rp = r_min / 4
    per_side = int(round(width / (2 * rp)))
    across = (np.arange(per_side) + 0.5) * width / per_side
    layer = np.stack(np.meshgrid(across, [bed_top + rp + 1e-4], across, indexing="ij"), -1).reshape(-1, 3)
    return layer, np.full(len(layer), rp)


def measure_column(position, radius, group, width, material, pressure=None):
    """Pressures (Pa), packing fraction, bed height (m), coordination and
    residual force of a column at rest (velocities zero), from its Hertz
    contacts (eq. 4; numpy, no compilation). The residual force is over
    ``pressure`` d_mean^2 (Pa; default the measured piston pressure)."""
    area = width**2
    grains = group == 0
    x, r = position[grains], radius[grains]
    piston_bottom = float(np.min(position[~grains, 1] - radius[~grains]))
    force, contacts = _grain_contact_forces(x, r, width, material)
    wall = np.asarray(hertz_force(r - x[:, 1], r, effective_modulus(material)))
    force[:, 1] += wall
    on_grains = _piston_contact_forces(x, r, position[~grains], radius[~grains], width, material)
    force += on_grains
    piston_pressure = float(-on_grains[:, 1].sum() / area)
    pressure = piston_pressure if pressure is None else pressure
    return dict(wall_pressure=float(wall.sum() / area), piston_pressure=piston_pressure, bed_height=piston_bottom,
                packing_fraction=float(np.sum(4 / 3 * np.pi * r**3) / (area * piston_bottom)),
                coordination=2.0 * contacts / len(r),
                residual_force=residual_force(force, r, pressure) if pressure > 0 else np.nan)


def _hertz_pair_forces(dr, r_a, r_b, material):
    """(n, 3) Hertz force (N) on a from b for separations ``dr`` = x_a - x_b."""
    dist = np.linalg.norm(dr, axis=-1)
    magnitude = np.asarray(hertz_force(r_a + r_b - dist, r_a * r_b / (r_a + r_b), effective_modulus(material)))
    return (magnitude / dist)[..., None] * dr


def _grain_contact_forces(position, radius, width, material):
    """Net grain-grain contact force on each grain (n, 3) N, and the number of contacts."""
    first, second = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    for a, b, dist in near_pairs(position, radius, width):
        touching = dist < radius[a] + radius[b]
        first.append(a[touching])
        second.append(b[touching])
    a, b = np.concatenate(first), np.concatenate(second)
    dr = position[a] - position[b]
    dr[:, [0, 2]] -= width * np.round(dr[:, [0, 2]] / width)
    f = _hertz_pair_forces(dr, radius[a], radius[b], material)
    force = np.zeros_like(position)
    np.add.at(force, a, f)
    np.add.at(force, b, -f)
    return force, len(a)


def _piston_contact_forces(position, radius, piston, piston_radius, width, material):
    """(n, 3) N: the piston spheres' contact force on each grain."""
    force = np.zeros_like(position)
    near = np.flatnonzero(position[:, 1] + radius > np.min(piston[:, 1] - piston_radius))
    dr = position[near, None, :] - piston[None, :, :]
    dr[..., [0, 2]] -= width * np.round(dr[..., [0, 2]] / width)
    f = _hertz_pair_forces(dr, radius[near, None], piston_radius[None, :], material)
    force[near] = f.sum(1)
    return force


def measured_column(position, radius, group, width, material, confining_pressure=None, info=None) -> Column:
    """A :class:`Column` of given particles at rest, measured on its positions
    (:func:`measure_column`). P_c is ``confining_pressure`` (Pa) if given,
    else the measured piston pressure; ``info["confining_pressure_source"]``
    says which ("argument" or "measured piston pressure")."""
    if not np.any(group == 1) or not np.any(group == 0):
        raise ValueError("a column needs bed grains (group 0) and piston spheres (group 1)")
    if confining_pressure is not None and not confining_pressure > 0:
        raise ValueError(f"confining_pressure must be > 0 Pa or None (the measured piston pressure), "
                         f"got {confining_pressure}")
    measured = measure_column(position, radius, group, width, material, confining_pressure)
    source = "argument"
    if confining_pressure is None:
        confining_pressure, source = measured["piston_pressure"], "measured piston pressure"
        if not confining_pressure > 0:
            raise ValueError(f"the piston carries no load (measured {confining_pressure:.3g} Pa): the column is "
                             "not compressed; give confining_pressure (Pa) to use it anyway")
    info = {**(info or {}), "confining_pressure_source": source}
    return Column(position=position, radius=radius, group=group, width=width,
                  confining_pressure=float(confining_pressure), material=material, seed=-1, info=info, **measured)


def residual_force(force, radius, pressure) -> float:
    """Largest net force on a grain, ``force`` (n, 3) N, over P d_mean^2."""
    return float(np.max(np.linalg.norm(force, axis=1)) / (pressure * (2 * np.mean(radius)) ** 2))


def _hertz_overlap(force, r_eff, e_eff):
    """Overlap (m) at which a Hertz contact carries ``force`` (N), eq. (4)."""
    return (3 * force / (4 * e_eff * np.sqrt(r_eff))) ** (2 / 3)


def chain_column(pressure: float, n_layers: int = 40, n_side: int = 3, radius: float = 0.01,
                 material: Material | None = None) -> Column:
    """An exactly force-balanced column for validation: ``n_side`` x ``n_side``
    vertical chains of ``n_layers`` equal grains (2.2 radii apart across, so
    chains do not touch), on the wall, each under one piston sphere of radius
    r/4, every contact carrying P_c a^2 (a = L / n_side). A small-amplitude
    P pulse travels at :func:`chain_sound_speed`."""
    material = Material(**LL_CHONDRITE) if material is None else material
    e_eff = float(effective_modulus(material))
    a = 2.2 * radius
    width = n_side * a
    force = pressure * a**2
    rp = radius / 4
    step = 2 * radius - _hertz_overlap(force, radius / 2, e_eff)
    y = radius - _hertz_overlap(force, radius, e_eff) + step * np.arange(n_layers)
    y_piston = y[-1] + radius + rp - _hertz_overlap(force, effective_radius(radius, rp), e_eff)
    across = (np.arange(n_side) + 0.5) * a
    xs, zs = np.meshgrid(across, across, indexing="ij")
    xs, zs = xs.reshape(-1), zs.reshape(-1)
    grains = np.stack([np.repeat(xs, n_layers), np.tile(y, n_side**2), np.repeat(zs, n_layers)], -1)
    piston = np.stack([xs, np.full(n_side**2, y_piston), zs], -1)
    position = np.concatenate([grains, piston])
    radii = np.r_[np.full(len(grains), radius), np.full(len(piston), rp)]
    group = np.r_[np.zeros(len(grains), np.int64), np.ones(len(piston), np.int64)]
    measured = measure_column(position, radii, group, width, material, pressure)
    return Column(position=position, radius=radii, group=group, width=width, confining_pressure=float(pressure),
                  material=material, seed=0, info={"kind": f"{n_side}x{n_side} Hertz chains"}, **measured)


def chain_sound_speed(pressure: float, radius: float = 0.01, material: Material | None = None) -> float:
    """Long-wavelength sound speed (m/s) of the chains of :func:`chain_column`:
    spacing x sqrt(k / m), with k = 3/2 F / delta the contact stiffness."""
    material = Material(**LL_CHONDRITE) if material is None else material
    a = 2.2 * radius
    force = pressure * a**2
    delta = _hertz_overlap(force, radius / 2, float(effective_modulus(material)))
    mass = float(material.density) * 4 / 3 * np.pi * radius**3
    return (2 * radius - delta) * np.sqrt(1.5 * force / delta / mass)


def top_of(column: Column, depth: float) -> Column:
    """The top ``depth`` m of ``column`` (its grains and the piston), lowered
    onto the wall: a short column for quick studies. Its bottom grains were
    resting on grains below, not on the wall, so it is not at rest at its
    bottom (the top bins, where pulses are measured, are as in ``column``)."""
    if not depth > 0:
        raise ValueError(f"depth must be > 0 m, got {depth}")
    keep = (column.group == 1) | (column.position[:, 1] > column.bed_height - depth)
    grains = keep & (column.group == 0)
    shift = (column.position[grains, 1] - column.radius[grains]).min()
    return dataclasses.replace(column, position=column.position[keep] - np.array([0.0, shift, 0.0]),
                               radius=column.radius[keep], group=column.group[keep],
                               bed_height=float(column.bed_height - shift))
