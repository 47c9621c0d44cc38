"""``prepare_column``: the paper's bed preparation (§2.1), resumable.

See :mod:`jaxwave.column` for the protocol. Each stage runs fixed-length
segments; after each one the state goes to the checkpoint file (if given)
and the stage's rest criterion is tested. A preparation that stops (killed,
or ``max_segments`` reached) continues from its checkpoint and reaches the
same column as an uninterrupted one: both run the same segments from the
same saved states.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .column import (HEIGHT, LL_CHONDRITE, PRECOMPRESSION, RADII, REST_FORCE, REST_PRESSURE, SETTLE_SPEED, WIDTH,
                     Column, lattice_bed, measure_column, piston_layer, residual_force)
from .engine.runs import run
from .material import Material, hertz_collision_time
from .scene import Scene, Slab

# Settling: dt (s), background damping (1/s), dashpot restitution, largest impact speed (m/s), steps per segment.
SETTLE_DT, SETTLE_DAMPING, SETTLE_RESTITUTION, SETTLE_IMPACT, SETTLE_STEPS = 8e-6, 4.0, 0.5, 4.0, 20_000
# Compression (FIRE): dt at 50 kPa (s), steps per segment, segments allowed per intermediate pressure and in all.
COMPRESS_DT, COMPRESS_STEPS, STAGE_SEGMENTS, MAX_SEGMENTS = 1e-5, 2_000, 40, 400


def compress_dt(pressure: float) -> float:
    """FIRE timestep (s) at piston pressure P: a static contact's stiffness
    grows as P^(1/3), its frequency as P^(1/6), so dt = 1e-5 s (50 kPa / P)^(1/6),
    at most 3e-5 s (stable with a margin of ~3 at every pressure; FIRE moves
    grains at mm/s, far below impact speeds)."""
    return min(3e-5, COMPRESS_DT * (5e4 / pressure) ** (1 / 6))


class PreparationInterrupted(RuntimeError):
    """Raised when ``max_segments`` is reached; the checkpoint holds the state."""


def compression_schedule(start: float, pressure: float) -> list[float]:
    """Piston pressures (Pa) of the compression stages: down by decades from
    ``start`` to ``pressure``, or ``pressure`` alone when it is not lower."""
    stages = []
    while start > pressure * (1 + 1e-9):
        stages.append(start)
        start /= 10.0
    return stages + [float(pressure)]


class _Checkpoint:
    """Stage, segment and state of a preparation, in one ``.npz``."""

    def __init__(self, path, args: dict):
        self.path = None if path is None else Path(path)
        self.args = json.dumps(args, sort_keys=True)

    def load(self):
        if self.path is None or not self.path.exists():
            return None
        with np.load(self.path, allow_pickle=False) as f:
            if str(f["args"]) != self.args:
                raise ValueError(f"checkpoint {self.path} was written for other arguments:\n"
                                 f"  {str(f['args'])}\nnow:\n  {self.args}\n(delete it to start over)")
            return {k: f[k] for k in f.files}

    def save(self, **state):
        if self.path is None:
            return
        tmp = self.path.with_name(self.path.name + ".tmp.npz")
        np.savez(tmp, args=self.args, **state)
        tmp.replace(self.path)


def prepare_column(pressure: float, *, height: float = HEIGHT, width: float = WIDTH, radii: str = "uniform",
                   r_min: float = RADII[0], r_max: float = RADII[1], fraction: float = 0.5, seed: int = 0,
                   material: Material | None = None, start: Column | None = None, checkpoint=None,
                   max_segments: int | None = None, progress: bool = True, n_grains: int | None = None) -> Column:
    """Prepare a column at confining pressure ``pressure`` (Pa, 0.1 to 1e6);
    see :mod:`jaxwave.column` for the protocol.

    Args:
      height: target packed bed height, m (sets N). width: L, m.
      radii: "uniform" in [r_min, r_max], "mono" (r_max) or "bi" (r_min with
        number ``fraction``, else r_max). seed: makes it reproducible.
      material: default LL chondrite (E 2.1e10 Pa, nu 0.25, 3200 kg/m^3);
        settling adds a restitution-0.5 dashpot, the column keeps this one.
      start: a prepared column to re-compress (skips bed and settling; its
        grains, radii and material are used, the bed arguments ignored).
      checkpoint: ``.npz`` path: state after every segment, resumed from.
      max_segments: stop with :class:`PreparationInterrupted` after this many
        segments in this call (the checkpoint holds the state).
      n_grains: the number of grains (default: what fills ``height``); an
        ensemble's members share member 0's, so that they batch together.
    """
    if not 0.1 <= pressure <= 1e6:
        raise ValueError(f"pressure must be in [0.1, 1e6] Pa, got {pressure}")
    if start is not None:
        material = start.material
    material = Material(**LL_CHONDRITE) if material is None else material
    args = dict(pressure=float(pressure), height=height, width=width, radii=radii, r_min=r_min, r_max=r_max,
                fraction=fraction, seed=seed, material=[float(material.youngs_modulus),
                                                        float(material.poisson_ratio), float(material.density)],
                start=None if start is None else hashlib.sha1(start.position.tobytes()).hexdigest())
    if n_grains is not None:
        args["n_grains"] = int(n_grains)
    ckpt = _Checkpoint(checkpoint, args)
    saved = ckpt.load()
    if start is None:
        position, velocity, radius = lattice_bed(height, width, radii, r_min, r_max, fraction, seed,
                                                 n_grains=n_grains)
        state = dict(stage="settle", position=position, velocity=velocity, radius=radius,
                     group=np.zeros(len(radius), np.int64))
        schedule = compression_schedule(max(PRECOMPRESSION, pressure), pressure)
    else:
        width, seed, radii = start.width, start.seed, start.info.get("radii", radii)
        state = dict(stage="compress", position=start.position, velocity=np.zeros_like(start.position),
                     radius=start.radius, group=start.group)
        schedule = compression_schedule(start.confining_pressure, pressure)
    state.update(segment=0, level=0, stage_segments=0, seconds=0.0, steps=0, settle_steps=0)
    if saved is not None:
        state.update({k: (str(v) if k == "stage" else v) for k, v in saved.items() if k != "args"})
    with tqdm(total=None, unit="segment", disable=not progress, leave=False) as bar:
        segments = _Segments(state, ckpt, max_segments, bar, checkpoint)
        if start is None:
            _settle(segments, material, width, float(position[:, 1].max() + 10 * r_max), r_min)
        # A fixed ceiling (it is part of the compiled engine's shape): 3 x the bed's height at the start.
        _compress(segments, material, width, schedule, 3.0 * float(height if start is None else start.bed_height),
                  pressure)

    measured = measure_column(state["position"], state["radius"], state["group"], width, material, pressure)
    info = dict(settle_steps=int(state["settle_steps"]), settle_dt=SETTLE_DT,
                compress_steps=int(state["steps"]) - int(state["settle_steps"]), compress_dt=compress_dt(pressure),
                compress_pressures=" -> ".join(f"{p:g}" for p in schedule), radii=radii,
                seconds=round(float(state["seconds"]), 1))
    if start is not None:
        info.update(start=f"{start.confining_pressure:g} Pa column", start_seconds=start.info.get("seconds"))
    return Column(position=state["position"], radius=state["radius"], group=state["group"], width=width,
                  confining_pressure=float(pressure), material=material, seed=seed, info=info, **measured)


class _Segments:
    """Runs a preparation's segments on its ``state`` (a dict, updated in
    place) and saves it after each stage test; at most ``max_segments`` in
    this call."""

    def __init__(self, state: dict, checkpoint: _Checkpoint, max_segments: int | None, bar, path):
        self.state, self.checkpoint, self.budget, self.bar, self.path = state, checkpoint, max_segments, bar, path
        self.clock = time.perf_counter() - float(state["seconds"])

    def run(self, scene, material, dt, n_steps, impact_speed=None):
        state = self.state
        if self.budget is not None:
            if self.budget <= 0:
                raise PreparationInterrupted(f"stopped after max_segments at stage {state['stage']} "
                                             f"segment {state['segment']}; checkpoint {self.path}")
            self.budget -= 1
        # Rows sized from the segment's own start (run's default): a resumed
        # preparation repeats the uninterrupted one's arithmetic exactly.
        res = run(scene, material, dt, n_steps, record_every=n_steps // 20, impact_speed=impact_speed,
                  progress=False)
        state.update(position=res.scene.position, velocity=res.scene.velocity, segment=int(state["segment"]) + 1,
                     steps=int(state["steps"]) + n_steps)
        self.bar.update(1)
        return res

    def save(self):
        self.state["seconds"] = time.perf_counter() - self.clock
        self.checkpoint.save(**self.state)


def _settle(segments: _Segments, material: Material, width: float, ceiling: float, r_min: float):
    """Settle the bed under gravity with damping, then add the piston layer."""
    state = segments.state
    settling = Material(material.youngs_modulus, material.poisson_ratio, material.density,
                        damping="coeff_restitution", damping_coefficient=SETTLE_RESTITUTION)
    while state["stage"] == "settle":
        radius = state["radius"]
        scene = Scene(state["position"], radius, state["velocity"], lateral_width=width, wall=True,
                      gravity=9.81, background_damping=SETTLE_DAMPING, height=ceiling)
        res = segments.run(scene, settling, SETTLE_DT, SETTLE_STEPS, SETTLE_IMPACT)
        speed = float(np.max(np.linalg.norm(res.scene.velocity, axis=1)))
        segments.bar.set_description(f"settle (max speed {speed:.2g} m/s)")
        if speed < SETTLE_SPEED:
            layer, rp = piston_layer(float(np.max(state["position"][:, 1] + radius)), r_min, width)
            state.update(stage="compress", settle_steps=int(state["steps"]),
                         position=np.concatenate([state["position"], layer]),
                         velocity=np.zeros((len(radius) + len(rp), 3)), radius=np.r_[radius, rp],
                         group=np.r_[np.zeros(len(radius), np.int64), np.ones(len(rp), np.int64)])
        elif int(state["segment"]) >= MAX_SEGMENTS:
            raise RuntimeError(f"bed did not settle in {MAX_SEGMENTS} segments (max speed {speed:.3g} m/s)")
        segments.save()


def _compress(segments: _Segments, material: Material, width: float, schedule, ceiling: float, pressure: float):
    """FIRE under a force-controlled piston, stage by stage down ``schedule``
    (Pa), until the wall and the piston carry P_c and the grains are at rest."""
    state = segments.state
    area = width**2
    elastic = Material(material.youngs_modulus, material.poisson_ratio, material.density)
    while state["stage"] == "compress":
        group, radius = state["group"], state["radius"]
        level = int(state["level"])
        target = schedule[level]
        scene = Scene(state["position"], radius, state["velocity"], group=group, lateral_width=width, wall=True,
                      groups=(Slab(force=-target * area),), height=ceiling, minimize=True)
        dt = compress_dt(target)
        t_c = float(hertz_collision_time(elastic, 2 * radius[group == 0].min(), 1.0))
        res = segments.run(scene, elastic, dt, COMPRESS_STEPS, impact_speed=min(1.0, 0.9 * (t_c / (10 * dt)) ** 5))
        state["stage_segments"] = int(state["stage_segments"]) + 1
        grains = group == 0
        residual = residual_force(np.asarray(res.state.force)[: int(grains.sum())], radius[grains], target)
        wall, piston = res.wall_force[-1] / (target * area), res.body_force[-1, 0] / (target * area)
        segments.bar.set_description(f"compress {target:g} Pa (wall {wall:.4f}, piston {piston:.4f} P, "
                                     f"residual {residual:.1e})")
        final = level == len(schedule) - 1
        balanced = (abs(wall - 1) < REST_PRESSURE and abs(piston - 1) < REST_PRESSURE
                    and residual < (1 if final else 10) * REST_FORCE)
        if final and balanced:
            state.update(stage="done", velocity=np.zeros_like(state["velocity"]))
        elif not final and (balanced or int(state["stage_segments"]) >= STAGE_SEGMENTS):
            state.update(level=level + 1, stage_segments=0)
        elif int(state["segment"]) >= MAX_SEGMENTS:
            raise RuntimeError(f"column did not come to rest at {pressure} Pa in {MAX_SEGMENTS} segments "
                               f"(wall {wall:.4f}, piston {piston:.4f} P_c, residual {residual:.2e})")
        segments.save()
