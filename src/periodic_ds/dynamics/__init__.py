"""The original system ``o(x)``, its correction ``u(x)`` (paper section III.C) and the phase law."""

from ._correction import project_velocity
from ._gp import GPVelocityField
from ._phase import (
                     LoopGeometry,
                     PhaseRate,
                     arc_at_times,
                     fit_phase_rate,
                     follow_loop,
                     loop_geometry,
                     loop_lap_time,
                     loop_phase,
                     loop_point,
                     loop_speed_torch,
                     nearest_on_loop,
                     node_speeds,
                     resample_loop,
)
from ._tangential import tangent_directions, tangential_floor

__all__ = ["GPVelocityField", "project_velocity", "tangent_directions", "tangential_floor", "LoopGeometry",
           "PhaseRate", "fit_phase_rate", "follow_loop", "loop_geometry", "loop_lap_time", "loop_phase",
           "loop_speed_torch", "loop_point", "arc_at_times", "nearest_on_loop", "node_speeds", "resample_loop"]
