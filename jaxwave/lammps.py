"""LAMMPS as the reference peer (docs/design.md §8): the same P pulse on a
jaxwave column in LAMMPS and in jaxwave.

LAMMPS runs ``pair_style granular`` ``hertz/material`` (frictionless or
Mindlin, undamped or ``damping viscoelastic``), a ``wall/gran`` plane at
y = 0, the piston moved as one body by ``fix move variable`` with all three
axes given (a NULL axis would let each piston sphere be pushed sideways by
the grains), and per-bin translational + rotational KE from ``compute
chunk/atom bin/1d`` + ``fix ave/chunk``. Both codes take a damped contact's
m_eff from each atom's own mass, the piston's spheres (on ``fix move``)
included. Needs the PyPI ``lammps`` and ``mpich`` packages (the ``test``
extra).
"""

from __future__ import annotations

import ctypes
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .io import write_lammps_data
from .material import Material
from .pulse import pulse
from .wavespeed import arrival_times, speed_between, speed_fit


def load_lammps():
    """Import the PyPI ``lammps`` module, loading the ``mpich`` wheel's libmpi first."""
    for lib in Path(sys.prefix, "lib").glob("libmpi.so.12*"):
        ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
        break
    from lammps import lammps
    return lammps


def lammps_pulse(column, amplitude, period, duration, dt=1e-6, record_every=4, n_bins=25, friction=0.0,
                 damping=0.0, threads=1, workdir=None):
    """Per-bin translational (+ rotational) KE (T, n_bins) J and times (T,) s
    of a LAMMPS P pulse, with the wall seconds of the run."""
    work = Path(workdir or tempfile.mkdtemp(prefix="jaxwave-lammps-"))
    m = column.material
    e, nu = float(m.youngs_modulus), float(m.poisson_ratio)
    tangential = (f"tangential mindlin NULL 1.0 {friction}" if friction > 0
                  else "tangential linear_nohistory 0.0 0.0")
    model = f"hertz/material {e!r} {float(damping)!r} {nu!r} {tangential} damping viscoelastic"
    (times, energy), seconds = run_pulse_deck(column, f"pair_style granular\npair_coeff * * {model}",
                                              f"granular {model}", float(amplitude), float(period), duration, dt,
                                              record_every, n_bins, work, threads)
    return (times, energy), seconds, work


def run_pulse_deck(column, pair: str, wall: str, amplitude: float, period: float, duration: float, dt: float,
                   record_every: int, n_bins: int, work: Path, threads: int = 1):
    """Run the P pulse in LAMMPS on ``column`` (written to ``work``) with the
    pair commands ``pair`` and the wall model ``wall``: ((times, bin KE), wall
    seconds of the run)."""
    data = write_lammps_data(column, work / "column.data")
    height = float(column.bed_height)
    n_steps = int(round(duration / dt / record_every)) * record_every
    args = ["-log", str(work / "log.lammps"), "-screen", "none"]
    if threads > 1:
        args += ["-sf", "omp", "-pk", "omp", str(threads)]
    lmp = load_lammps()(cmdargs=args)
    lmp.commands_string(f"""
units si
atom_style sphere
atom_modify map array
boundary p f p
comm_modify vel yes
read_data {data}
group bed type 1
group piston type 2
{pair}
neighbor {float(0.2 * column.radius[column.group == 0].max())!r} bin
neigh_modify delay 0 every 1 check yes exclude type 2 2
timestep {dt!r}
fix wall bed wall/gran {wall} yplane 0.0 NULL
fix integrate bed nve/sphere
variable dy equal "(time*{1 / period!r} < 1) * (-{amplitude!r}*sin(2*PI*time/{period!r}))"
variable vy equal "(time*{1 / period!r} < 1) * (-{amplitude!r}*2*PI/{period!r}*cos(2*PI*time/{period!r}))"
variable zero equal 0.0
fix drive piston move variable v_zero v_dy v_zero v_zero v_vy v_zero
compute bins bed chunk/atom bin/1d y 0.0 {height / n_bins!r} bound y 0.0 {height!r} discard no units box
compute ke bed ke/atom
compute rke bed erotate/sphere/atom
fix perbin bed ave/chunk {record_every} 1 {record_every} bins c_ke c_rke norm none file {work / 'bins.txt'}
thermo 1000
""")
    start = time.perf_counter()
    lmp.command(f"run {n_steps}")
    seconds = time.perf_counter() - start
    lmp.close()
    return read_ave_chunk(work / "bins.txt", n_bins, dt), seconds


def read_ave_chunk(path, n_bins, dt):
    """(times (T,), KE (T, n_bins)) from a ``fix ave/chunk ... norm none``
    file: per bin, the sums of c_ke and c_rke over its atoms."""
    steps, rows, block = [], [], None
    for line in Path(path).read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        words = line.split()
        if len(words) == 3:                  # "step n_chunks total_count"
            steps.append(int(words[0]))
            block = np.zeros(n_bins)
            rows.append(block)
        else:                                # "chunk coord count ke rke"
            chunk, ke, rke = int(words[0]), float(words[3]), float(words[4])
            block[chunk - 1] = ke + rke
    return np.asarray(steps) * dt, np.asarray(rows)


def pulse_material(column, friction=0.0, damping=0.0):
    """The column's material with Mindlin ``friction`` and viscoelastic ``damping`` (1/(m s)) if > 0."""
    m = column.material
    options = dict(friction=friction) if friction > 0 else {}
    if damping > 0:
        options.update(damping="viscoelastic", damping_coefficient=damping)
    return Material(m.youngs_modulus, m.poisson_ratio, m.density, **options)


def compare(column, amplitude, period, duration, friction=0.0, damping=0.0, threads=1):
    """Both runs; the per-bin table, the speeds and the whole-bed KE, as a dict."""
    material = pulse_material(column, friction, damping)
    (t_l, ke_l), lammps_seconds, work = lammps_pulse(column, amplitude, period, duration, friction=friction,
                                                     damping=damping, threads=threads)
    ours = pulse(column, "P", amplitude, period=period, duration=duration, material=material)
    ke_j = ours.bin_kinetic_energy
    a_l, a_j = np.asarray(arrival_times(t_l, ke_l)), ours.arrival_times()
    h = column.bed_height
    common, in_l, in_j = np.intersect1d(np.round(t_l / 1e-9), np.round(ours.time / 1e-9), return_indices=True)
    bed_l, bed_j = ke_l[in_l].sum(1), ke_j[in_j].sum(1)
    return {"arrival_lammps": a_l, "arrival_jaxwave": a_j,
            "speed_lammps": float(speed_between(a_l, h)), "speed_jaxwave": ours.wave_speed(),
            "fit_lammps": float(speed_fit(a_l, h)), "fit_jaxwave": ours.wave_speed_fit(),
            "peak_ke_lammps": ke_l.max(0), "peak_ke_jaxwave": ke_j.max(0),
            "time": common * 1e-9, "bed_ke_lammps": bed_l, "bed_ke_jaxwave": bed_j,
            "bed_ke_error": float(np.max(np.abs(bed_j - bed_l)) / bed_l.max()),
            "seconds_lammps": lammps_seconds, "seconds_jaxwave": ours.wall_seconds,
            "n_particles": column.n_particles, "workdir": str(work)}
