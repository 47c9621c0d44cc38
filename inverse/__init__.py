"""inverse: fits of wave-speed laws and material parameters through gradients."""

from .coverage import Coverage, coverage, split_sigmas
from .inversion import InversionResult, Target, invert_material, read_targets
from jaxwave.powerlaw import (JointPowerLawFit, PowerLawFit, SharedExponentFit, fit_power_law, fit_power_law_by_kind,
                       fit_power_law_traced, fit_table, read_table)

__all__: list[str] = ["JointPowerLawFit", "PowerLawFit", "SharedExponentFit", "fit_power_law",
                      "fit_power_law_by_kind", "fit_power_law_traced", "fit_table", "read_table",
                      "InversionResult", "Target", "invert_material", "read_targets",
                      "Coverage", "coverage", "split_sigmas"]
