"""Property-based checks: the controller is finite and within its bound for any finite state."""

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from periodic_ds.dynamics import project_velocity

finite = st.floats(min_value=-1e300, max_value=1e300, allow_nan=False, allow_infinity=False)
moderate = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(x=finite, y=finite)
def test_velocity_finite_and_bounded_for_any_finite_state(small_model, x, y):
    v = small_model.velocity(np.array([[x, y]]))
    assert np.isfinite(v).all()
    assert np.linalg.norm(v) <= small_model.max_speed_ * (1 + 1e-9)


@settings(max_examples=300, deadline=None)
@given(o=st.tuples(moderate, moderate), g=st.tuples(moderate, moderate), b=moderate,
       vmax=st.floats(min_value=1e-6, max_value=1e6))
def test_correction_finite_and_bounded(o, g, b, vmax):
    w, feasible = project_velocity(torch.tensor([o], dtype=torch.float64), torch.tensor([g], dtype=torch.float64),
                                   torch.tensor([b], dtype=torch.float64), vmax)
    assert torch.isfinite(w).all()
    assert float(w.norm()) <= vmax * (1 + 1e-9)
    if bool(feasible):
        # rounding of the projection scales with |o| |g| (cancellation in o - (o.g/|g|^2) g)
        scale = 1 + abs(b) + float(np.hypot(*o) * np.hypot(*g))
        assert abs(float((w * torch.tensor([g], dtype=torch.float64)).sum()) - b) <= 1e-12 * scale
