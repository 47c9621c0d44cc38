"""inverse: fits of wave-speed laws and material parameters through gradients.

Filled by the sweep (power-law fits) and inversion issues.
"""

__all__: list[str] = []
