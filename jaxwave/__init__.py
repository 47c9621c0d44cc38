"""jaxwave: differentiable DEM of P and S wave pulses in lightly confined granular columns.

float64 is enabled on import (docs/design.md §3: at P_c = 0.1 Pa overlaps are ~1e-9 m);
``precision="f32"`` is a per-run opt-in.
"""

import warnings

from .starting import command_starting

with command_starting(command=False):
    from .compile_cache import enable_compilation_cache, quiet_cached_loads

    quiet_cached_loads()   # before jax loads XLA: see jaxwave.compile_cache

    import jax

    jax.config.update("jax_enable_x64", True)
    # jax-md's O(N^2) neighbour search scatters int64 ids into int32 (its code, harmless).
    warnings.filterwarnings("ignore", message="scatter inputs have incompatible types", category=FutureWarning)

    enable_compilation_cache()

    from .checks import CostWarning, ResolutionWarning
    from .column import Column
    from .engine.contact_law import hertz_energy, hertz_force
    from .material import (Material, effective_modulus, effective_radius, effective_shear_modulus,
                           hertz_collision_time)
    from .prepare import PreparationInterrupted, prepare_column
    from .pulse import PulseResult, pulse
    from .pulse_spec import PulseSpec
    from .scene import Kinematic, Scene, Slab
    from .io import load_column, load_ensemble, shipped_columns
    from .sweep import sweep
    from .tables import StaleLockWarning, TableLocked, TornRowWarning
    from .engine.runs import RunResult, SimulationError, check_timestep, run, run_batch

__all__ = [
    "Material", "hertz_collision_time", "effective_modulus", "effective_shear_modulus",
    "effective_radius", "hertz_energy", "hertz_force", "Scene", "Kinematic", "Slab", "run", "run_batch",
    "RunResult", "SimulationError", "check_timestep", "Column", "prepare_column", "PreparationInterrupted",
    "load_column", "load_ensemble", "shipped_columns", "pulse", "PulseResult", "PulseSpec", "sweep", "ResolutionWarning",
    "CostWarning", "TornRowWarning", "StaleLockWarning", "TableLocked",
]
__version__ = "0.1.0"
