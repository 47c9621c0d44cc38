"""``run`` and ``run_batch``: a scene (or a batch of scenes) through time.

Both run the engine's jitted ``lax.scan`` chunks through the one host loop
of :mod:`jaxwave.engine.loop`: on a neighbour-row overflow the rows grow and
the chunk runs again from its start, so no returned number was computed on
an overflowed list. A NaN, or a grain that left the domain (below the
wall, above ``scene.height``), raises :class:`SimulationError` naming the
step and the grain. A run's results depend only on its arguments: its
rows are sized from its own start, or from the ``rows`` it is given
(``RunResult.rows`` of another run), never from what ran before.
"""

from __future__ import annotations

import copy
import dataclasses
import time as _time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from .. import checks
from ..material import Material, hertz_collision_time
from ..scene import Scene
from .build import BATCH, DTYPES, Engine, EngineSpec, make_engine, scene_structure
from .loop import chunk_plan, drive
from .neighbors import grow, grow_batch, neighbor_path, start_batch_rows, start_rows
from .observers import BinSpec, Bins
from .verlet import ERROR_NAN, State

# dt must resolve a collision: at least this many steps per Hertz contact.
STEPS_PER_COLLISION = 10
# After a run: warn below this many steps per contact at the peak speed, and
# above this overlap / R_eff (Hertz theory assumes small strains).
RESOLVED_STEPS = 20
HERTZ_STRAIN = 0.1
# A conservative run (no drive, damping, friction, gravity or background
# damping) warns when its total energy drifts by more than this fraction of
# its largest value (mean of the last tenth of the records against the first;
# a resolved collision at dt = t_c / 10 drifts by 2e-3).
ENERGY_DRIFT = 1e-2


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
    With ``bins``: ``bins``, a :class:`~jaxwave.engine.observers.Bins` of (T, n_bins)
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
    warnings: tuple = ()                     # where the run left the model's validity (run_warnings)

    @property
    def total_energy(self) -> np.ndarray:
        """Kinetic + rotational + pair + wall + gravitational energy, J."""
        return (self.kinetic_energy + self.rotational_energy + self.pair_energy + self.wall_energy
                + self.gravitational_energy)

    @property
    def particle_steps_per_second(self) -> float:
        return self.scene.n_particles * self.n_steps / self.wall_seconds

    @property
    def rows(self) -> tuple:
        """The neighbour rows the run ended with, ``(grain rows, body rows or
        None)``: pass them as ``run(..., rows=)`` to start another run of the
        same structure with their shapes."""
        return self.state.contacts.grains, self.state.contacts.bodies


def check_timestep(scene: Scene, material: Material, dt: float, impact_speed: float | None = None):
    """Refuse ``dt`` above t_c / 10 (eq. 1) for the smallest free grain.

    ``impact_speed`` (m/s) defaults to the largest of 1 m/s, twice the
    fastest initial grain and the free-fall speed over the scene height.
    """
    dt = checks.positive("dt", dt, "s")
    grains = ~scene.rigid_member
    radius = scene.radius[grains] if grains.any() else scene.radius
    closing = 2.0 * float(np.linalg.norm(scene.velocity, axis=1).max())
    if impact_speed is None:
        impact_speed = max(1.0, closing, float(np.sqrt(2.0 * scene.gravity * scene.height)))
    impact_speed = checks.positive("impact_speed", impact_speed, "m/s")
    t_c = float(hertz_collision_time(material, 2.0 * radius.min(), impact_speed))
    if dt > t_c / STEPS_PER_COLLISION:
        raise ValueError(
            f"dt must be <= t_c/{STEPS_PER_COLLISION} = {t_c / STEPS_PER_COLLISION:.3g} s (Hertz collision time "
            f"t_c = {t_c:.3g} s for d = {2 * radius.min():.3g} m at {impact_speed:.3g} m/s), got {dt}")
    source = "twice the fastest initial grain speed" if closing >= impact_speed else "the impact speed"
    checks.step_travel(float(radius.min()), max(impact_speed, closing), dt, source)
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


def run_warnings(result: RunResult, start: Scene, material: Material, dt: float) -> tuple[str, ...]:
    """:func:`diagnose` at the fastest grain speed the records show (from
    ``start``, the final state, trajectory, bin maxima), and, for a
    conservative scene, total energy drifting beyond ``ENERGY_DRIFT``."""
    speeds = [start.velocity, result.scene.velocity] + [v for v in (result.velocity,) if v is not None]
    peak = max(float(np.linalg.norm(v, axis=-1).max()) for v in speeds)
    if result.bins is not None:
        peak = max(peak, float(np.linalg.norm(result.bins.vmax, axis=-1).max()))
    grains = ~start.rigid_member
    radius = start.radius[grains] if grains.any() else start.radius
    out = diagnose(result, material, dt, 2 * float(radius.min()), peak)
    conservative = not (start.groups or start.gravity or start.background_damping or start.minimize
                        or material.damping is not None or material.frictional)
    energy = result.total_energy
    k = max(1, len(energy) // 10)
    scale = float(np.max(np.abs(energy)))
    drift = abs(float(np.mean(energy[-k:]) - np.mean(energy[:k]))) / scale if scale > 0 else 0.0
    if conservative and drift > ENERGY_DRIFT:
        out.append(f"total energy drifted by {drift:.3g} of its largest value in a scene that conserves it "
                   f"(no drive, damping, friction or gravity; tolerance {ENERGY_DRIFT}): collisions are "
                   "under-resolved or grains passed through each other; reduce dt")
    return tuple(out)


def _particles(engine: Engine, scene: Scene, bins: BinSpec | None):
    return engine.particles(scene) if bins is None else engine.particles(scene, bins.members,
                                                                          bins.height / bins.n_bins)


def _check_run_arguments(precision, n_steps, record_every, skin):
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


def _progress_bar(n_steps: int, particle_steps: float, progress: bool | None):
    """A progress bar over the steps (default: runs over 1e8 particle-steps)."""
    return tqdm(total=n_steps, unit="step", disable=not (particle_steps > 1e8 if progress is None else progress),
                leave=False)


def run(scene: Scene, material: Material, dt: float, n_steps: int, record_every: int = 1, *,
        trajectory: bool = False, precision: str = "f64", skin: float | None = None,
        neighbor_capacity: int | None = None, chunk_steps: int = 2000,
        impact_speed: float | None = None, bins: BinSpec | None = None, rows: tuple | None = None,
        progress: bool | None = None) -> RunResult:
    """Integrate ``scene`` for ``n_steps`` steps of ``dt`` (s).

    Args:
      record_every: steps between records (``n_steps`` must be a multiple).
      trajectory: also record positions and velocities (T, N, 3).
      precision: "f64" (default) or "f32" (faster, see docs/design.md §3).
      skin: neighbour skin, m (default 0.2 max radius); rows are rebuilt when
        a grain moved more than skin / 2.
      neighbor_capacity: force the initial row width (overflow is recovered).
      chunk_steps: steps per jitted chunk (between host checks).
      impact_speed: for the timestep check, m/s (see :func:`check_timestep`).
      bins: record per-bin observables (:mod:`jaxwave.engine.observers`) at every record.
      rows: start with the shapes of these neighbour rows (``RunResult.rows``
        of a run of the same structure: nothing recompiles); default: rows
        sized from this scene's start. Row widths change the order of the
        force sums, so results are the same bit for bit for the same
        ``rows`` (or none), whatever ran before.
      progress: a progress bar over the chunks (default: runs over 1e8
        particle-steps).
    """
    _check_run_arguments(precision, n_steps, record_every, skin)
    if rows is not None and neighbor_capacity is not None:
        raise ValueError("give rows or neighbor_capacity, not both")
    check_timestep(scene, material, dt, impact_speed)
    if bins is not None and bins.subtract_control:
        raise ValueError("bins.subtract_control needs a control in the same program: use run_batch "
                         "with the control as its first scene")

    spec = EngineSpec(dt, record_every, trajectory, precision, skin).with_bins(bins)
    engine = make_engine(scene, material, spec)
    material = material.astype(engine.dtype)
    p = _particles(engine, scene, bins)
    start = _time.perf_counter()
    with _progress_bar(n_steps, scene.n_particles * n_steps, progress) as bar:
        out = drive(lambda grains, bodies: engine.init(material, p, grains, bodies),
                    lambda state, n: engine.chunk(state, material, p, n_records=n),
                    lambda state, bad, grains, bodies: grow(engine.rows, state, bad, p.radius, grains, bodies),
                    lambda state: _raise_on_error(state, engine, scene),
                    start_rows(engine.rows, p.reference, p.radius, rows, neighbor_capacity),
                    chunk_plan(n_steps // record_every, max(1, chunk_steps // record_every)),
                    lambda n: bar.update(n * record_every))
    wall = _time.perf_counter() - start
    records = [jax.tree_util.tree_map(lambda x: np.asarray(x)[None], out.first)] + out.records
    return _result(engine, scene, material, out.state, records, n_steps, wall, out.reallocations)


def _raise_on_error(state: State, engine: Engine, scene: Scene):
    step, particle, kind = (int(v) for v in np.asarray(state.error))
    if step < 0:
        return
    user = int(engine.order[particle])
    what = "a non-finite position or velocity" if kind == ERROR_NAN else "left the domain"
    where = (f"y must stay in [0, {scene.height:.4g}] m" if scene.wall
             else f"y must stay below {scene.height:.4g} m")
    if scene.lateral_bounds is not None:
        (x_lo, x_hi), (z_lo, z_hi) = scene.lateral_bounds
        where += f", x in [{x_lo:.4g}, {x_hi:.4g}] m and z in [{z_lo:.4g}, {z_hi:.4g}] m (Scene.lateral_bounds)"
    raise SimulationError(f"particle {user} {what} at step {step} (t = {step * engine.dt:.6g} s; {where}). "
                          "Check dt, overlaps and drive amplitudes.", step, user, what)


def _result(engine: Engine, start: Scene, material: Material, state: State, records, n_steps, wall,
            reallocations) -> RunResult:
    """The RunResult of a finished run of the scene ``start``, with its :func:`run_warnings`."""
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
    scene = copy.copy(start)
    for name, value in (("position", final), ("velocity", final_v), ("angular_velocity", omega)):
        object.__setattr__(scene, name, value)
    result = RunResult(rec.time, rec.kinetic_energy, rec.rotational_energy, rec.pair_energy,
                       rec.wall_energy, rec.gravitational_energy, rec.wall_force, rec.body_force,
                       per_particle["position"], per_particle["velocity"], per_particle["angular_velocity"],
                       rec.bins, scene, state, n_steps, wall, neighbor_path(state.contacts.grains), reallocations,
                       rec.max_strain)
    return dataclasses.replace(result, warnings=run_warnings(result, start, material, engine.dt))


def _batch_engine(scenes, material: Material, spec: EngineSpec):
    """The one engine of a batch's scenes, built for their covering scene
    (:func:`covering_scene`); a ValueError if they differ in structure."""
    cover = covering_scene(scenes)
    engine = make_engine(cover, material, spec)
    structure, radii = scene_structure(cover, material)
    for scene in scenes:
        s, r = scene_structure(scene.with_height(cover.height), material)
        if s != structure or any(a > b for a, b in zip(r, radii)):
            raise ValueError("scenes of a batch must share one structure (N, groups, boundaries, dt)")
    return engine


def covering_scene(scenes) -> Scene:
    """The scene of ``scenes`` with the largest grains (its engine's neighbour
    cutoff, 2 r_max + skin, holds the contacts of every scene), with the
    highest domain top of all. Scenes of one column under several pulses
    are their own cover; the packings of an ensemble differ in radii and
    bed height."""
    first = scenes[0]
    if any(s.n_particles != first.n_particles for s in scenes):
        raise ValueError("scenes of a batch must share one structure (N, groups, boundaries, dt); "
                         f"their particle counts are {sorted({s.n_particles for s in scenes})}")
    if len(scenes) == 1:
        return first
    widest = max(scenes, key=lambda s: float(s.radius[~s.rigid_member].max()) if (~s.rigid_member).any()
                 else float(s.radius.max()))
    return widest.with_height(max(float(s.height) for s in scenes))


def _member(tree, k: int):
    return jax.tree_util.tree_map(lambda x: x[k], tree)


def run_batch(scenes, material: Material, dt: float, n_steps: int, record_every: int = 1, *,
              precision: str = "f64", bins=None, impact_speed: float | None = None,
              chunk_steps: int = 2000, progress: bool | None = None) -> list[RunResult]:
    """Run scenes of one structure (same N, groups, boundaries: one column
    under pulses of different amplitudes, or the same pulse on packings of one
    ensemble) as one ``vmap``-batched program, sharded over all local devices
    along the batch. Each result is what :func:`run` gives for that scene (to
    rounding). ``bins``: one :class:`BinSpec` for all, or one per scene (the
    same n_bins, binning and subtract_control; heights and grains may differ);
    with ``subtract_control``, scene 0 is the control the others are measured
    against. The members share neighbour-row shapes and rebuild together."""
    scenes = list(scenes)
    if not scenes:
        raise ValueError("scenes must hold at least one scene")
    _check_run_arguments(precision, n_steps, record_every, None)
    for scene in scenes:
        check_timestep(scene, material, dt, impact_speed)
    per_scene = list(bins) if isinstance(bins, (list, tuple)) else [bins] * len(scenes)
    spec = EngineSpec(dt, record_every, precision=precision)
    if len(per_scene) != len(scenes) or len({spec.with_bins(b) for b in per_scene}) != 1:
        raise ValueError("bins must be one BinSpec, or one per scene with the same n_bins, binning and "
                         "subtract_control")
    engine = _batch_engine(scenes, material, spec.with_bins(per_scene[0]))
    material = material.astype(engine.dtype)
    members = [_particles(engine, s, b) for s, b in zip(scenes, per_scene)]
    p = shard_batch(jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *members))

    def check(state):
        for k, scene in enumerate(scenes):
            _raise_on_error(_member(state, k), engine, scene)

    start = _time.perf_counter()
    with _progress_bar(n_steps, p.radius.shape[0] * scenes[0].n_particles * n_steps, progress) as bar:
        out = drive(lambda grains, bodies: engine.batch_init(material, p, grains, bodies),
                    lambda state, n: engine.batch_chunk(state, material, p, n_records=n),
                    lambda state, bad, grains, bodies: grow_batch(engine.rows, state, bad, p.radius, grains,
                                                                  bodies),
                    check, start_batch_rows(engine.rows, p.reference, p.radius),
                    chunk_plan(n_steps // record_every, max(1, chunk_steps // record_every)),
                    lambda n: bar.update(n * record_every))
    wall = _time.perf_counter() - start
    records = [jax.tree_util.tree_map(lambda x: np.asarray(x)[:, None], out.first)] + out.records
    return [_result(engine, scene, material, _member(out.state, k), [_member(r, k) for r in records], n_steps,
                    wall / len(scenes), out.reallocations) for k, scene in enumerate(scenes)]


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
