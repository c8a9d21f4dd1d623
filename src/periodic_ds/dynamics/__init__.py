"""The original system ``o(x)``, its correction ``u(x)`` (paper section III.C), the phase law, its synchronised
form and the orientation of pose skills."""

from ._attitude import QUATERNION_NORM_TOL, OrientationTracker, as_rotation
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
                     nearest_segment_torch,
                     node_speeds,
                     resample_loop,
                     segment_times,
)
from ._sync import (
                    LoopClock,
                    PhaseClock,
                    clock_arc,
                    clock_phase,
                    fit_clock,
                    loop_clock,
                    reference_stages,
                    sync_speed_torch,
                    wrap_phase,
)
from ._tangential import tangent_directions, tangential_floor

__all__ = ["GPVelocityField", "OrientationTracker", "as_rotation", "QUATERNION_NORM_TOL",
           "project_velocity", "tangent_directions", "tangential_floor", "LoopGeometry",
           "PhaseRate", "fit_phase_rate", "follow_loop", "loop_geometry", "loop_lap_time", "loop_phase",
           "loop_speed_torch", "loop_point", "arc_at_times", "nearest_on_loop", "node_speeds", "resample_loop",
           "segment_times", "nearest_segment_torch", "LoopClock", "PhaseClock", "clock_arc", "clock_phase", "fit_clock",
           "loop_clock", "reference_stages", "sync_speed_torch", "wrap_phase"]
