"""Input checks of the public entry points, run before anything compiles.

Each check raises a ``ValueError`` that names the argument, its valid values
and the value given (the CLI prints it as one line), or issues a
:class:`ResolutionWarning` where a value is valid but gives dubious numbers.
"""

from __future__ import annotations

import json
import numbers
import os
import warnings
from pathlib import Path

import numpy as np

from .material import Material

PRECISIONS = ("f64", "f32")
# Travel per step: two grains closing at the impact speed may approach by at
# most this fraction of the smallest radius in one step (beyond it they
# overlap by R_eff within a step, or pass through each other).
MAX_STEP_TRAVEL = 0.5
# A bin thinner than this many mean grain diameters holds too few grains:
# per-bin energies and stresses jump as single centres cross its edges.
MIN_BIN_DIAMETERS = 1.0
# A run longer than this many steps, or estimated (at the fastest particle-steps/s
# measured on this machine) to take longer than this, says so first.
MAX_STEPS = 10**6
MAX_SECONDS = 3600.0
THROUGHPUT_FILE = "throughput.json"    # beside the compilation cache: {"<backend> <precision>": particle-steps/s}


class ResolutionWarning(UserWarning):
    """A valid setting that resolves the physics poorly (the message says how)."""


class CostWarning(UserWarning):
    """A run of more than ``MAX_STEPS`` steps, or estimated to take more than ``MAX_SECONDS``."""


def number(name: str, value, unit: str = "") -> float:
    """``value`` as a float: a real, finite number (not a string or a bool)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray, np.generic)):
        raise ValueError(f"{name} must be a number{_unit(unit)}, got {value!r} ({type(value).__name__})")
    array = np.asarray(value)
    if array.shape != () or not np.issubdtype(array.dtype, np.number) or np.iscomplexobj(array):
        raise ValueError(f"{name} must be a real number{_unit(unit)}, got {value!r}")
    result = float(array)
    if not np.isfinite(result):
        raise ValueError(f"{name} must be finite{_unit(unit)}, got {result}")
    return result


def positive(name: str, value, unit: str = "") -> float:
    """A finite number > 0."""
    result = number(name, value, unit)
    if not result > 0:
        raise ValueError(f"{name} must be > 0{_unit(unit)}, got {result}")
    return result


def non_negative(name: str, value, unit: str = "") -> float:
    """A finite number >= 0."""
    result = number(name, value, unit)
    if result < 0:
        raise ValueError(f"{name} must be >= 0{_unit(unit)}, got {result}")
    return result


def positive_int(name: str, value) -> int:
    """An integer >= 1 (Python or numpy; not a bool, not 2.0)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def one_of(name: str, value, choices):
    """``value`` if it is one of ``choices``."""
    if not isinstance(value, (str, type(None))) or value not in choices:
        raise ValueError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return value


def material_or_none(value, name: str = "material"):
    """A :class:`Material` or None (the column's)."""
    if value is not None and not isinstance(value, Material):
        raise ValueError(f"{name} must be a jaxwave.Material or None (the column's), got {value!r} "
                         f"({type(value).__name__})")
    return value


def integer_ids(name: str, value, n: int) -> np.ndarray:
    """(n,) int64 ids from integer-valued numbers; a fractional id is an error, not truncated."""
    array = np.asarray(value)
    if array.shape != (n,):
        raise ValueError(f"{name} must have shape {(n,)}, got {array.shape}")
    if array.dtype == bool or not np.issubdtype(array.dtype, np.number) or np.iscomplexobj(array):
        raise ValueError(f"{name} must hold integers, got dtype {array.dtype}")
    if not np.issubdtype(array.dtype, np.integer):
        bad = ~np.isfinite(array) | (array != np.round(array))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{name} must hold integers, got {array[i].item()!r} at index {i}")
    return array.astype(np.int64)


def step_travel(radius: float, speed: float, dt: float, source: str):
    """Refuse a step in which two grains closing at ``speed`` (m/s) move more
    than ``MAX_STEP_TRAVEL`` of the smallest ``radius`` (m): they would
    overlap far beyond Hertz within one step or tunnel through each other."""
    travel = speed * dt
    if travel > MAX_STEP_TRAVEL * radius:
        raise ValueError(
            f"dt must be <= {MAX_STEP_TRAVEL} R_min / v = {MAX_STEP_TRAVEL * radius / speed:.3g} s: grains closing "
            f"at {speed:.3g} m/s ({source}) travel {travel:.3g} m per step of {dt:.3g} s, more than "
            f"{MAX_STEP_TRAVEL} x the smallest radius {radius:.3g} m, so they can pass through each other; "
            "reduce dt or the speeds")


def output_folder(path, name: str = "--out") -> Path:
    """``path`` made (with its parents) as a folder to write into, or a
    ValueError naming the argument ``name``."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{name} {str(path)!r} cannot be made a folder: {err.strerror or err}") from err
    return path


def file_path(path, name: str = "table") -> Path:
    """A file path in an existing folder (not itself a folder)."""
    path = Path(path)
    if not path.parent.is_dir():
        raise ValueError(f"{name} {str(path)!r}: folder {str(path.parent)!r} does not exist")
    if path.is_dir():
        raise ValueError(f"{name} {str(path)!r} is a folder, not a file")
    return path


def writable_file(path, name: str = "table") -> Path:
    """A file path the caller can append to (tried: opened for appending;
    a file created by the try is removed, so a table is tried only under
    its lock: :func:`jaxwave.tables.open_table`)."""
    path = file_path(path, name)
    existed = path.exists()
    try:
        with open(path, "a"):
            pass
    except OSError as err:
        raise ValueError(f"{name} {str(path)!r} is not writable: {err.strerror or err}") from err
    if not existed:
        path.unlink()
    return path


def n_bins_for_window(n_bins, highest: int, used: str) -> int:
    """``n_bins`` as a positive integer with at least ``highest`` bins
    (``used`` says which bins the results read)."""
    n_bins = positive_int("n_bins", n_bins)
    if n_bins < highest:
        raise ValueError(f"n_bins must be >= {highest}: {used}; got {n_bins}")
    return n_bins


def bin_resolution(n_bins: int, bed_height: float, mean_diameter: float):
    """Warn (``ResolutionWarning``) when bins are thinner than
    ``MIN_BIN_DIAMETERS`` mean grain diameters."""
    width = bed_height / n_bins
    if width < MIN_BIN_DIAMETERS * mean_diameter:
        most = int(bed_height / (MIN_BIN_DIAMETERS * mean_diameter))
        warnings.warn(f"n_bins={n_bins} makes bins {width:.3g} m thick, thinner than {MIN_BIN_DIAMETERS:g} mean grain "
                      f"diameter ({mean_diameter:.3g} m): a bin holds a few grains or none, and its energies and "
                      f"stresses follow single grains; use n_bins <= {most}", ResolutionWarning, stacklevel=4)


def run_cost(n_steps: int, particle_steps: float, precision: str, what: str = "this run"):
    """Warn (:class:`CostWarning`) before a run of ``n_steps`` steps per pulse
    and ``particle_steps`` in all that exceeds ``MAX_STEPS`` steps, or
    ``MAX_SECONDS`` at the fastest particle-steps/s measured on this machine
    (:func:`record_throughput`; none recorded: no estimate). A run's time
    includes its compilation, so the fastest run is the closest to the
    stepping speed, and the estimate errs short."""
    reasons = []
    if n_steps > MAX_STEPS:
        reasons.append(f"{n_steps:,} steps per pulse (more than {MAX_STEPS:,})")
    rate = measured_throughput(precision)
    if rate and particle_steps / rate > MAX_SECONDS:
        reasons.append(f"about {particle_steps / rate / 3600:.2g} h ({particle_steps:.3g} particle-steps at the "
                       f"{rate:.3g} particle-steps/s measured here)")
    if reasons:
        warnings.warn(f"{what} will take {' and '.join(reasons)}; a larger dt or a shorter duration costs less",
                      CostWarning, stacklevel=3)


def _throughput_path() -> Path | None:
    from .compile_cache import cache_directory
    directory = cache_directory()
    return None if directory is None else directory / THROUGHPUT_FILE


def _throughput_key(precision: str) -> str:
    import jax
    return f"{jax.default_backend()} {precision}"


def _recorded() -> dict:
    path = _throughput_path()
    try:
        return json.loads(path.read_text()) if path is not None else {}
    except (OSError, ValueError):
        return {}


def measured_throughput(precision: str) -> float | None:
    """The fastest particle-steps/s recorded on this machine for this backend and ``precision``, or None."""
    rate = _recorded().get(_throughput_key(precision))
    return float(rate) if isinstance(rate, (int, float)) and rate > 0 else None


def record_throughput(particle_steps: float, seconds: float, precision: str):
    """Record a finished run's particle-steps/s if it is the fastest yet (only
    for :func:`run_cost`'s estimates; nothing is recorded when the cache is
    off or unwritable)."""
    path = _throughput_path()
    if path is None or not seconds > 0 or particle_steps / seconds <= (measured_throughput(precision) or 0):
        return
    record = {**_recorded(), _throughput_key(precision): particle_steps / seconds}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{path.name}.{os.getpid()}.partial")
        partial.write_text(json.dumps(record))
        os.replace(partial, path)
    except OSError:
        pass


def _unit(unit: str) -> str:
    return f" ({unit})" if unit else ""
