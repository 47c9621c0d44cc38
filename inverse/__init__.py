"""inverse: fits of wave-speed laws and material parameters through gradients.

Filled by the sweep (power-law fits) and inversion issues.
"""

from .powerlaw import (JointPowerLawFit, PowerLawFit, SharedExponentFit, fit_power_law, fit_power_law_by_kind,
                       fit_table, read_table)

__all__: list[str] = ["JointPowerLawFit", "PowerLawFit", "SharedExponentFit", "fit_power_law",
                      "fit_power_law_by_kind", "fit_table", "read_table"]
