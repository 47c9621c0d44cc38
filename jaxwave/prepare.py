"""``prepare_column``: the paper's bed preparation (§2.1), resumable.

WORK IN PROGRESS (issue 3): the stages run, but on a 0.3 m test column the
compression stage has not yet reached its rest criterion: after settling,
the frictionless bed keeps creeping under the piston (KE ~ 3e-2 of the
elastic energy, piston descending ~1 um per 4000 steps) even though wall
and piston pressures are within 1 % of P_c. Pre-compressing at 10 kPa and
unloading to P_c brings the pressures there in ~2 segments; the creep is
what remains. Not exported from ``jaxwave`` until it converges.

See :mod:`jaxwave.column` for the protocol. Each stage runs fixed-length
segments; after each one the state goes to the checkpoint file (if given)
and the stage's rest criterion is tested. A preparation that stops (killed,
or ``max_segments`` reached) continues from its checkpoint and reaches the
same column as an uninterrupted one: both run the same segments from the
same saved states.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .column import (HEIGHT, LL_CHONDRITE, RADII, REST_ENERGY, REST_PRESSURE, SETTLE_SPEED, WIDTH, Column,
                     lattice_bed, measure_column, piston_layer)
from .material import Material
from .scene import Scene, Slab
from .simulate import run

# Settling: dt, background damping (1/s), dashpot restitution, largest impact speed (m/s).
SETTLE_DT, SETTLE_DAMPING, PREP_RESTITUTION, SETTLE_IMPACT = 5e-6, 4.0, 0.5, 10.0
COMPRESS_DT = 5e-6
SEGMENT_STEPS = 20_000
MAX_SEGMENTS = 400


class PreparationInterrupted(RuntimeError):
    """Raised when ``max_segments`` is reached; the checkpoint holds the state."""


def _prep_material(material: Material) -> Material:
    return Material(material.youngs_modulus, material.poisson_ratio, material.density,
                    damping="coeff_restitution", damping_coefficient=PREP_RESTITUTION)


def compression_damping(pressure: float, height: float) -> float:
    """Background damping (1/s) near critical for the column's slowest mode:
    2 omega_1, omega_1 = pi c / (2 H), with c = 64 m/s (P / 100 Pa)^(1/6)
    (the sound speed of a packed column, DESIGN.md §5)."""
    c = 64.0 * (pressure / 100.0) ** (1 / 6)
    return 2 * np.pi * c / (2 * height)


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
                   material: Material | None = None, checkpoint=None, max_segments: int | None = None,
                   segment_steps: int = SEGMENT_STEPS, progress: bool = True) -> Column:
    """Prepare a column at confining pressure ``pressure`` (Pa); see
    :mod:`jaxwave.column` for the protocol.

    Args:
      height: target packed bed height, m (sets N). width: L, m.
      radii: "uniform" in [r_min, r_max], "mono" (r_max) or "bi" (r_min with
        number ``fraction``, else r_max). seed: makes it reproducible.
      material: default LL chondrite (E 2.1e10 Pa, nu 0.25, 3200 kg/m^3);
        preparation adds a restitution-0.5 dashpot, the column keeps this one.
      checkpoint: ``.npz`` path: state after every segment, resumed from.
      max_segments: stop with :class:`PreparationInterrupted` after this many
        segments in this call (the checkpoint holds the state).
    """
    if not 0 < pressure <= 1e6:
        raise ValueError(f"pressure must be in (0, 1e6] Pa, got {pressure}")
    material = Material(**LL_CHONDRITE) if material is None else material
    args = dict(pressure=float(pressure), height=height, width=width, radii=radii, r_min=r_min, r_max=r_max,
                fraction=fraction, seed=seed, material=[float(material.youngs_modulus),
                                                        float(material.poisson_ratio), float(material.density)],
                segment_steps=segment_steps)
    position, velocity, radius = lattice_bed(height, width, radii, r_min, r_max, fraction, seed)
    ckpt = _Checkpoint(checkpoint, args)
    saved = ckpt.load()
    state = dict(stage="settle", segment=0, position=position, velocity=velocity,
                 group=np.zeros(len(radius), np.int64), radius=radius, seconds=0.0, steps=0)
    if saved is not None:
        state.update({k: (str(v) if k == "stage" else v) for k, v in saved.items() if k != "args"})
    budget = [max_segments]
    start = time.perf_counter() - float(state["seconds"])
    bar = tqdm(total=None, unit="segment", disable=not progress, leave=False)

    def segment(scene, mat, dt, impact_speed=None):
        if budget[0] is not None:
            if budget[0] <= 0:
                bar.close()
                raise PreparationInterrupted(f"stopped after max_segments at stage {state['stage']} "
                                             f"segment {state['segment']}; checkpoint {checkpoint}")
            budget[0] -= 1
        res = run(scene, mat, dt, segment_steps, record_every=segment_steps // 20, impact_speed=impact_speed)
        state["segment"] = int(state["segment"]) + 1
        state["steps"] = int(state["steps"]) + segment_steps
        bar.set_description(f"{state['stage']} {state['segment']}")
        bar.update(1)
        return res

    prep = _prep_material(material)
    if state["stage"] == "settle":
        while True:
            scene = Scene(state["position"], radius, state["velocity"], lateral_width=width, wall=True,
                          gravity=9.81, background_damping=SETTLE_DAMPING,
                          height=float(np.max(position[:, 1]) + 10 * r_max))
            res = segment(scene, prep, SETTLE_DT, SETTLE_IMPACT)
            state.update(position=res.scene.position, velocity=res.scene.velocity)
            settled = np.max(np.linalg.norm(res.scene.velocity, axis=1)) < SETTLE_SPEED
            if settled:
                layer, rp = piston_layer(float(np.max(res.scene.position[:, 1] + radius)), r_min, width)
                state.update(stage="compress", segment=0, position=np.concatenate([res.scene.position, layer]),
                             velocity=np.zeros((len(radius) + len(rp), 3)),
                             group=np.r_[np.zeros(len(radius), np.int64), np.ones(len(rp), np.int64)])
                state["radius"] = radius = np.r_[radius, rp]
            state["seconds"] = time.perf_counter() - start
            ckpt.save(**state)
            if settled:
                break
            if int(state["segment"]) >= MAX_SEGMENTS:
                raise RuntimeError(f"bed did not settle in {MAX_SEGMENTS} segments")
        settle_steps = int(state["steps"])
    else:
        settle_steps = int(saved.get("settle_steps", 0))
    state["settle_steps"] = settle_steps

    area = width**2
    group, radius = state["group"], state["radius"]
    top = float(np.max(state["position"][:, 1] + state["radius"]))
    damping = compression_damping(pressure, height)
    while state["stage"] == "compress":
        scene = Scene(state["position"], radius, state["velocity"], group=group, lateral_width=width, wall=True,
                      background_damping=damping, groups=(Slab(force=-pressure * area),),
                      height=top + 2 * height)
        res = segment(scene, prep, COMPRESS_DT)
        state.update(position=res.scene.position, velocity=res.scene.velocity)
        elastic = res.pair_energy[-1] + res.wall_energy[-1]
        at_rest = (res.kinetic_energy[-1] < REST_ENERGY * elastic
                   and abs(res.wall_force[-1] / (pressure * area) - 1) < REST_PRESSURE
                   and abs(res.body_force[-1, 0] / (pressure * area) - 1) < REST_PRESSURE)
        if at_rest:
            state.update(stage="done", velocity=np.zeros_like(state["velocity"]))
        state["seconds"] = time.perf_counter() - start
        ckpt.save(**state)
        if int(state["segment"]) >= MAX_SEGMENTS:
            raise RuntimeError(f"column did not come to rest at {pressure} Pa in {MAX_SEGMENTS} segments")
    bar.close()

    measured = measure_column(state["position"], state["radius"], state["group"], width, material, pressure)
    info = dict(settle_steps=settle_steps, settle_dt=SETTLE_DT, compress_steps=int(state["steps"]) - settle_steps,
                compress_dt=COMPRESS_DT, compress_damping=round(damping, 3), radii=radii,
                seconds=round(float(state["seconds"]), 1))
    return Column(position=state["position"], radius=state["radius"], group=state["group"], width=width,
                  confining_pressure=float(pressure), material=material, seed=seed, info=info, **measured)
