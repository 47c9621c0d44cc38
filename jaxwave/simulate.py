"""``run``: a scene through time, in jitted ``lax.scan`` chunks driven from the host.

After each chunk the host checks the neighbour rows: on overflow it
reallocates them (larger) and re-runs that chunk from its start, so no
returned number was computed on an overflowed list. A NaN, or a grain that
left the domain (below the wall, above ``scene.height``), raises
:class:`SimulationError` naming the step and the grain.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import time as _time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from .integrate import (DTYPES, ERROR_NAN, Engine, State, allocate_body_rows, allocate_neighbors,
                        make_engine)
from .material import Material, hertz_collision_time
from .neighbors import neighbor_path, rebuild_body_pairs, rebuild_grain_rows, remap_history
from .observe import Bins, BinSpec
from .scene import Scene

# dt must resolve a collision: at least this many steps per Hertz contact.
STEPS_PER_COLLISION = 10
# After a run: warn below this many steps per contact at the peak speed, and
# above this overlap / R_eff (Hertz theory assumes small strains).
RESOLVED_STEPS = 20
HERTZ_STRAIN = 0.1


class SimulationError(RuntimeError):
    """A run produced a NaN or lost a grain; ``step`` and ``particle`` say where."""

    def __init__(self, message, step: int, particle: int, kind: str):
        super().__init__(message)
        self.step, self.particle, self.kind = step, particle, kind


@dataclasses.dataclass(frozen=True, eq=False)
class RunResult:
    """Records of a run (numpy, user particle order) and its final state.

    time (T,) s; kinetic_energy, rotational_energy, pair_energy, wall_energy,
    gravitational_energy (T,) J; wall_force (T,) N (grains on the wall);
    body_force (T, B) N (grains on each rigid body, along y). With
    ``trajectory=True``: position, velocity, angular_velocity (T, N, 3).
    With ``bins``: ``bins``, a :class:`~jaxwave.observe.Bins` of (T, n_bins)
    arrays.
    Record 0 is the initial state. ``scene``: the final state as a Scene (to
    continue a run); ``state``: the engine state (internal order).
    """

    time: np.ndarray
    kinetic_energy: np.ndarray
    rotational_energy: np.ndarray
    pair_energy: np.ndarray
    wall_energy: np.ndarray
    gravitational_energy: np.ndarray
    wall_force: np.ndarray
    body_force: np.ndarray
    position: np.ndarray | None
    velocity: np.ndarray | None
    angular_velocity: np.ndarray | None
    bins: Bins | None
    scene: Scene
    state: State
    n_steps: int
    wall_seconds: float
    neighbor_path: str
    reallocations: int
    max_strain: np.ndarray | None = None    # (T,) largest overlap / R_eff of any contact at each record

    @property
    def total_energy(self) -> np.ndarray:
        """Kinetic + rotational + pair + wall + gravitational energy, J."""
        return (self.kinetic_energy + self.rotational_energy + self.pair_energy + self.wall_energy
                + self.gravitational_energy)

    @property
    def particle_steps_per_second(self) -> float:
        return self.scene.n_particles * self.n_steps / self.wall_seconds


def check_timestep(scene: Scene, material: Material, dt: float, impact_speed: float | None = None):
    """Refuse ``dt`` above t_c / 10 (eq. 1) for the smallest free grain.

    ``impact_speed`` (m/s) defaults to the largest of 1 m/s, twice the
    fastest initial grain and the free-fall speed over the scene height.
    """
    if not dt > 0:
        raise ValueError(f"dt must be > 0 s, got {dt}")
    grains = ~scene.rigid_member
    radius = scene.radius[grains] if grains.any() else scene.radius
    if impact_speed is None:
        impact_speed = max(1.0, 2.0 * float(np.linalg.norm(scene.velocity, axis=1).max()),
                           float(np.sqrt(2.0 * scene.gravity * scene.height)))
    t_c = float(hertz_collision_time(material, 2.0 * radius.min(), impact_speed))
    if dt > t_c / STEPS_PER_COLLISION:
        raise ValueError(
            f"dt must be <= t_c/{STEPS_PER_COLLISION} = {t_c / STEPS_PER_COLLISION:.3g} s (Hertz collision time "
            f"t_c = {t_c:.3g} s for d = {2 * radius.min():.3g} m at {impact_speed:.3g} m/s), got {dt}")
    return t_c


def diagnose(result: RunResult, material: Material, dt: float, diameter: float, peak_speed: float) -> list[str]:
    """Warnings (strings) for a finished run: contacts strained beyond
    ``HERTZ_STRAIN`` (overlap / R_eff), and collisions at ``peak_speed`` (m/s,
    the fastest grain or drive) between grains of ``diameter`` (m) lasting
    fewer than ``RESOLVED_STEPS`` steps of ``dt`` (eq. 1)."""
    out = []
    if result.max_strain is not None and len(result.max_strain):
        k = int(np.argmax(result.max_strain))
        if result.max_strain[k] > HERTZ_STRAIN:
            out.append(f"contact overlap reached {result.max_strain[k]:.3g} R_eff at t = {result.time[k]:.4g} s: "
                       f"Hertz contact holds for overlaps below {HERTZ_STRAIN} R_eff")
    if peak_speed > 0:
        steps = float(hertz_collision_time(material, diameter, peak_speed)) / dt
        if steps < RESOLVED_STEPS:
            out.append(f"collisions at the peak speed {peak_speed:.3g} m/s last {steps:.1f} steps of {dt:.3g} s "
                       f"(fewer than {RESOLVED_STEPS}: under-resolved; reduce dt)")
    return out


def _chunk_plan(n_records: int, records_per_chunk: int):
    sizes = [records_per_chunk] * (n_records // records_per_chunk)
    if n_records % records_per_chunk:
        sizes.append(n_records % records_per_chunk)
    return sizes


def _overflowed(state: State) -> tuple[bool, bool]:
    """Did the grain rows / body rows overflow (in any member of a batch)?"""
    grains = bool(np.any(np.asarray(state.neighbors.did_overflow)))
    bodies = bool(np.any(np.asarray(state.body_pairs.overflow))) if state.body_pairs is not None else False
    return grains, bodies


def _bin_options(bins: BinSpec | None) -> dict:
    """The engine options of ``bins``."""
    if bins is None:
        return dict(n_bins=0)
    return dict(n_bins=bins.n_bins, binning=bins.binning, subtract_control=bins.subtract_control)


def _particles(engine: Engine, scene: Scene, bins: BinSpec | None):
    return engine.particles(scene) if bins is None else engine.particles(scene, bins.members,
                                                                          bins.height / bins.n_bins)


def _grow(engine: Engine, state: State, overflowed: State, radius, grains: bool, bodies: bool) -> State:
    """``state`` with larger neighbour rows (history carried over): sized for
    the denser of ``state`` and ``overflowed`` (where the chunk from ``state``
    ran out of room), and at least half as wide again as before, so repeated
    overflows always grow the rows and the jax-md cell capacity."""
    changes = {}
    if grains:
        old = state.neighbors
        n = engine.terms.n_grains
        width = old.idx.shape[1] + max(4, old.idx.shape[1] // 2)
        where = overflowed.position if bool(np.all(np.isfinite(np.asarray(overflowed.position)))) else state.position
        template = allocate_neighbors(engine, where, radius, capacity=width, extra=width)
        nbrs = rebuild_grain_rows(template, state.position[:n], radius[:n], engine.skin, engine.displacement)
        if bool(nbrs.did_overflow):       # denser at the start than where it overflowed
            nbrs = allocate_neighbors(engine, state.position, radius, capacity=width, extra=width)
        changes["neighbors"] = nbrs
        if state.history is not None:
            changes["history"] = remap_history(old.idx, nbrs.idx, state.history, engine.terms.n_grains)
    if bodies:
        old = state.body_pairs
        pairs = allocate_body_rows(engine, state.position, pool=2 * old.pool, width=2 * old.idx.shape[1])
        changes["body_pairs"] = pairs
        if state.body_history is not None:
            changes["body_history"] = remap_history(old.idx, pairs.idx, state.body_history,
                                                    engine.terms.n_grains)
    return dataclasses.replace(state, **changes)


def run(scene: Scene, material: Material, dt: float, n_steps: int, record_every: int = 1, *,
        trajectory: bool = False, precision: str = "f64", skin: float | None = None,
        neighbor_capacity: int | None = None, chunk_steps: int = 2000,
        impact_speed: float | None = None, bins: BinSpec | None = None, reuse_rows: bool = True,
        progress: bool | None = None) -> RunResult:
    """Integrate ``scene`` for ``n_steps`` steps of ``dt`` (s).

    Args:
      record_every: steps between records (``n_steps`` must be a multiple).
      trajectory: also record positions and velocities (T, N, 3).
      precision: "f64" (default) or "f32" (faster, see DESIGN.md §3).
      skin: neighbour skin, m (default 0.2 max radius); rows are rebuilt when
        a grain moved more than skin / 2.
      neighbor_capacity: force the initial row width (overflow is recovered).
      chunk_steps: steps per jitted chunk (between host checks).
      impact_speed: for the timestep check, m/s (see :func:`check_timestep`).
      bins: record per-bin observables (:mod:`jaxwave.observe`) at every record.
      reuse_rows: start from the neighbour-row shapes of the engine's last
        good run (no recompiling). False sizes them from this scene alone, so
        the result depends on nothing but the arguments, bit for bit (row
        widths change the order of the force sums).
      progress: a progress bar over the chunks (default: runs over 1e8
        particle-steps).
    """
    if precision not in DTYPES:
        raise ValueError(f"precision must be one of {tuple(DTYPES)}, got {precision!r}")
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 0:
        raise ValueError(f"n_steps must be a non-negative integer, got {n_steps!r}")
    if not isinstance(record_every, (int, np.integer)) or record_every < 1:
        raise ValueError(f"record_every must be a positive integer, got {record_every!r}")
    if n_steps % record_every:
        raise ValueError(f"n_steps ({n_steps}) must be a multiple of record_every ({record_every})")
    if skin is not None and not skin > 0:
        raise ValueError(f"skin must be > 0 m, got {skin}")
    check_timestep(scene, material, dt, impact_speed)
    if bins is not None and bins.subtract_control:
        raise ValueError("bins.subtract_control needs a control in the same program: use run_batch "
                         "with the control as its first scene")

    engine = make_engine(scene, material, dt, record_every=record_every, trajectory=trajectory,
                         precision=precision, skin=skin, **_bin_options(bins))
    material = material.astype(engine.dtype)
    particles = _particles(engine, scene, bins)
    start = _time.perf_counter()
    nbrs = allocate_neighbors(engine, particles.reference, particles.radius, capacity=neighbor_capacity,
                              fresh=not reuse_rows)
    pairs = allocate_body_rows(engine, particles.reference, fresh=not reuse_rows)
    reallocations = 0
    while True:
        state, first = engine.init(material, particles, nbrs, pairs)
        grains, bodies = _overflowed(state)
        if not (grains or bodies):
            break
        reallocations += 1
        state = _grow(engine, state, state, particles.radius, grains, bodies)
        nbrs, pairs = state.neighbors, state.body_pairs

    records = [jax.tree_util.tree_map(lambda x: np.asarray(x)[None], first)]
    if progress is None:
        progress = scene.n_particles * n_steps > 1e8
    bar = tqdm(total=n_steps, unit="step", disable=not progress, leave=False)
    for n_records in _chunk_plan(n_steps // record_every, max(1, chunk_steps // record_every)):
        while True:
            new_state, rec = engine.chunk(state, material, particles, n_records=n_records)
            grains, bodies = _overflowed(new_state)
            if not (grains or bodies):
                break
            reallocations += 1
            state = _grow(engine, state, new_state, particles.radius, grains, bodies)
        state = new_state
        _raise_on_error(state, engine, scene)
        records.append(jax.tree_util.tree_map(np.asarray, rec))
        bar.update(n_records * record_every)
    bar.close()
    jax.block_until_ready(state.position)
    wall = _time.perf_counter() - start
    _keep_rows(engine, state, particles)
    return _result(engine, scene, state, records, n_steps, wall, reallocations)


def _keep_rows(engine: Engine, state: State, particles):
    """Keep a good run's rows as the shapes of the engine's next runs. The
    first time, also compile their rebuild here, so that no later run of
    the engine compiles anything (it cost the second run 1.2 s)."""
    first = "grains" not in engine.rows
    engine.rows["grains"] = state.neighbors
    if state.body_pairs is not None:
        engine.rows["bodies"] = state.body_pairs
    if first:
        jax.block_until_ready((allocate_neighbors(engine, state.position, particles.radius),
                               allocate_body_rows(engine, state.position)))


def _raise_on_error(state: State, engine: Engine, scene: Scene):
    step, particle, kind = (int(v) for v in np.asarray(state.error))
    if step < 0:
        return
    user = int(engine.order[particle])
    what = "a non-finite position or velocity" if kind == ERROR_NAN else "left the domain"
    where = (f"y must stay in [0, {scene.height:.4g}] m" if scene.wall
             else f"y must stay below {scene.height:.4g} m")
    raise SimulationError(f"particle {user} {what} at step {step} (t = {step * engine.dt:.6g} s; {where}). "
                          "Check dt, overlaps and drive amplitudes.", step, user, what)


def _result(engine: Engine, scene: Scene, state: State, records, n_steps, wall, reallocations) -> RunResult:
    rec = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *records)
    inverse = np.argsort(engine.order)
    per_particle = {}
    for name in ("position", "velocity", "angular_velocity"):
        value = getattr(rec, name)
        per_particle[name] = None if value is None else value[:, inverse]
    final = np.asarray(state.position, np.float64)[inverse]
    final_v = np.asarray(state.velocity, np.float64)[inverse]
    omega = (np.asarray(state.angular_velocity, np.float64)[inverse]
             if state.angular_velocity is not None else None)
    # The final state as a Scene, not validated again: a violent drive may
    # leave overlaps beyond Hertz (a Scene built from it with ``replace`` checks).
    scene = copy.copy(scene)
    for name, value in (("position", final), ("velocity", final_v), ("angular_velocity", omega)):
        object.__setattr__(scene, name, value)
    return RunResult(rec.time, rec.kinetic_energy, rec.rotational_energy, rec.pair_energy,
                     rec.wall_energy, rec.gravitational_energy, rec.wall_force, rec.body_force,
                     per_particle["position"], per_particle["velocity"], per_particle["angular_velocity"],
                     rec.bins, scene, state, n_steps, wall, neighbor_path(state.neighbors), reallocations,
                     rec.max_strain)


BATCH = "batch"   # the vmap axis of a batched run


def run_batch(scenes, material: Material, dt: float, n_steps: int, record_every: int = 1, *,
              precision: str = "f64", bins: BinSpec | None = None, impact_speed: float | None = None,
              chunk_steps: int = 2000, progress: bool | None = None) -> list[RunResult]:
    """Run scenes of one structure (same N, groups, boundaries: e.g. one column
    under pulses of different amplitudes) as one ``vmap``-batched program,
    sharded over all local devices along the batch. Each result is what
    :func:`run` gives for that scene (to rounding); ``bins`` applies to all
    (with ``bins.subtract_control``, scene 0 is the control the others are
    measured against). The members share neighbour-row shapes and rebuild
    together."""
    scenes = list(scenes)
    if not scenes:
        raise ValueError("scenes must hold at least one scene")
    if precision not in DTYPES:
        raise ValueError(f"precision must be one of {tuple(DTYPES)}, got {precision!r}")
    if n_steps < 0 or n_steps % record_every:
        raise ValueError(f"n_steps ({n_steps}) must be a non-negative multiple of record_every ({record_every})")
    for scene in scenes:
        check_timestep(scene, material, dt, impact_speed)
    options = _bin_options(bins)
    engine = make_engine(scenes[0], material, dt, record_every=record_every, precision=precision, **options)
    for scene in scenes[1:]:
        if make_engine(scene, material, dt, record_every=record_every, precision=precision,
                       **options) is not engine:
            raise ValueError("scenes of a batch must share one structure (N, groups, boundaries, dt)")
    material = material.astype(engine.dtype)
    members = [_particles(engine, s, bins) for s in scenes]
    particles = shard_batch(jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *members))
    size = particles.radius.shape[0]

    start = _time.perf_counter()
    reallocations = 0
    nbrs, pairs = _batch_rows(engine, particles, None, None, True, True)
    compiled = engine.rows.setdefault("batch", {})   # batched programs, compiled once per engine
    if "init" not in compiled:
        compiled["init"] = jax.jit(jax.vmap(functools.partial(engine.init, axis_name=BATCH),
                                            in_axes=(None, 0, 0, 0 if pairs is not None else None), axis_name=BATCH))
    init = compiled["init"]
    while True:
        state, first = init(material, particles, nbrs, pairs)
        grains, bodies = _overflowed(state)
        if not (grains or bodies):
            break
        reallocations += 1
        state = _batch_rows(engine, particles, state, state, grains, bodies)
        nbrs, pairs = state.neighbors, state.body_pairs

    records = [jax.tree_util.tree_map(lambda x: np.asarray(x)[:, None], first)]
    if progress is None:
        progress = size * scenes[0].n_particles * n_steps > 1e8
    bar = tqdm(total=n_steps, unit="step", disable=not progress, leave=False)
    for n_records in _chunk_plan(n_steps // record_every, max(1, chunk_steps // record_every)):
        if n_records not in compiled:
            compiled[n_records] = jax.jit(jax.vmap(
                functools.partial(engine.chunk, n_records=n_records, axis_name=BATCH),
                in_axes=(0, None, 0), axis_name=BATCH))
        while True:
            new_state, rec = compiled[n_records](state, material, particles)
            grains, bodies = _overflowed(new_state)
            if not (grains or bodies):
                break
            reallocations += 1
            state = _batch_rows(engine, particles, state, new_state, grains, bodies)
        state = new_state
        for k, scene in enumerate(scenes):
            _raise_on_error(jax.tree_util.tree_map(lambda x, k=k: x[k], state), engine, scene)
        records.append(jax.tree_util.tree_map(lambda x: np.asarray(x), rec))
        bar.update(n_records * record_every)
    bar.close()
    jax.block_until_ready(state.position)
    wall = _time.perf_counter() - start
    out = []
    for k, scene in enumerate(scenes):
        member = jax.tree_util.tree_map(lambda x, k=k: x[k], state)
        mine = [jax.tree_util.tree_map(lambda x, k=k: x[k], r) for r in records]
        out.append(_result(engine, scene, member, mine, n_steps, wall / len(scenes), reallocations))
    return out


def shard_batch(tree):
    """A pytree of stacked members (leading axis), padded with copies of its
    last member to a multiple of the local devices and sharded along them
    (the ``BATCH`` axis)."""
    devices = jax.local_devices()
    n = jax.tree_util.tree_leaves(tree)[0].shape[0]
    extra = -(-n // len(devices)) * len(devices) - n

    def pad(x):
        x = jnp.asarray(x)
        return jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)]) if extra else x

    mesh = jax.sharding.Mesh(np.array(devices), (BATCH,))
    return jax.device_put(jax.tree_util.tree_map(pad, tree),
                          jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(BATCH)))


def _batch_rows(engine: Engine, particles, at: State | None, overflowed: State | None, grains: bool,
                bodies: bool) -> State | tuple:
    """Batched neighbour rows with shapes shared by all members. Without
    ``at``: fresh rows at the start positions, sized from member 0; returns
    ``(rows, body_rows)``. With ``at`` (a batched state whose chunk
    ``overflowed``): ``at`` with the overflowing rows regrown (sized from the
    first member that overflowed, half as wide again) and rebuilt at each
    member's positions, contact history carried over."""
    n = engine.terms.n_grains
    position = particles.reference if at is None else at.position
    first = 0
    if overflowed is not None:
        flags = np.asarray(overflowed.neighbors.did_overflow) if grains else np.zeros(1, bool)
        first = int(np.argmax(flags)) if flags.any() else 0

    def member(tree, k=first):
        return jax.tree_util.tree_map(lambda x: x[k], tree)

    nbrs = None if at is None else at.neighbors
    if at is None or grains:
        if at is None:
            template = allocate_neighbors(engine, position[0], particles.radius[0], fresh=True)
        else:
            width = at.neighbors.idx.shape[-1]
            width += max(4, width // 2)
            where = np.asarray(overflowed.position[first])
            where = where if np.all(np.isfinite(where)) else np.asarray(position[first])
            template = allocate_neighbors(engine, where, particles.radius[first], capacity=width, extra=width)
        nbrs = jax.jit(jax.vmap(lambda x, r: rebuild_grain_rows(template, x[:n], r[:n], engine.skin,
                                                                engine.displacement)))(position, particles.radius)
    pairs = None if at is None else at.body_pairs
    if engine.terms.n_bodies and (at is None or bodies):
        if at is None:
            template = allocate_body_rows(engine, position[0], fresh=True)
        else:
            old = member(at.body_pairs)
            template = allocate_body_rows(engine, position[first], pool=2 * old.pool, width=2 * old.idx.shape[1])
        pairs = jax.jit(jax.vmap(lambda x: rebuild_body_pairs(template, engine.displacement, x[:n], x[n:],
                                                              engine.body_reach)))(position)
    if at is None:
        return nbrs, pairs
    changes = {"neighbors": nbrs, "body_pairs": pairs}
    remap = jax.vmap(lambda old, new, h: remap_history(old, new, h, n))
    if grains and at.history is not None:
        changes["history"] = remap(at.neighbors.idx, nbrs.idx, at.history)
    if bodies and at.body_history is not None:
        changes["body_history"] = remap(at.body_pairs.idx, pairs.idx, at.body_history)
    return dataclasses.replace(at, **changes)
