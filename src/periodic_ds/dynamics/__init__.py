"""The original system ``o(x)`` and its correction ``u(x)`` (paper section III.C)."""

from ._correction import project_velocity
from ._gp import GPVelocityField
from ._tangential import tangent_directions, tangential_floor

__all__ = ["GPVelocityField", "project_velocity", "tangent_directions", "tangential_floor"]
