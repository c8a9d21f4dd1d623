"""Untidy recordings: lead-ins, tails, drift, laps that do not meet, two uneven laps (datasets.loop_span, the fit).

The recordings are :func:`periodic_ds.datasets.synthetic_recordings` (the
faults of issue 26, with their truth in ``meta``), or made here.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial import cKDTree

from periodic_ds import PeriodicDS
from periodic_ds.datasets import (
    CLOSURE_TOL,
    DRIFT_TOL,
    Demonstration,
    estimate_period,
    loop_span,
    synthetic_recordings,
    winding_laps,
)
from periodic_ds.errors import DemonstrationError, RecordingWarning
from periodic_ds.fit._screen import screen
from periodic_ds.fit._steps import select_laps


@pytest.fixture(scope="module")
def recordings():
    return synthetic_recordings(seed=0)


def _plane_diag(x):
    return float(np.linalg.norm(np.ptp(x[:, :2], axis=0)))


def _must_drop(x, loop_start, loop_stop, tol):
    """Samples before ``loop_start`` and after ``loop_stop`` farther than ``tol · diag`` (plane) from the loop."""
    loop = x[loop_start:loop_stop, :2]
    dist = cKDTree(loop).query(x[:, :2])[0] / _plane_diag(loop)
    far = dist > tol
    head = np.flatnonzero(far[:loop_start])
    tail = np.flatnonzero(far[loop_stop:])
    return (int(head[-1]) + 1 if head.size else 0), (len(x) - loop_stop - int(tail[0]) if tail.size else 0)


def test_lead_ins_and_tails_are_dropped_and_nothing_of_the_loop(recordings):
    """Whatever is farther from the loop than the widest on-loop tolerance (3 · CLOSURE_TOL) must go; no more than
    the fault itself plus the loop's ragged 5 % of a lap may."""
    for d in recordings[:5]:  # the five that close; their loop is horizontal, so x-y is their periodic plane
        truth = d.meta["truth"]
        lead, tail = int(round(truth["lead_in_s"] / d.dt)), int(round(truth["tail_s"] / d.dt))
        span = loop_span(d.positions)
        assert span.closes, (d.name, span.reason)
        lap = truth["period"] / d.dt
        low_lead, low_tail = _must_drop(np.asarray(d.positions), lead, d.n_points - tail, 3 * CLOSURE_TOL)
        assert low_lead <= span.lead_in <= lead + 0.05 * lap, (d.name, span.lead_in, low_lead, lead)
        assert low_tail <= span.tail <= tail + 0.05 * lap, (d.name, span.tail, low_tail, tail)
        if lead:
            assert span.lead_in >= 0.7 * lead  # the approach is mostly far from the loop: most of it goes
        else:
            assert span.lead_in == 0


def test_a_drifting_height_is_allowed_and_measured(recordings):
    d = recordings[3]  # drifts by 1.5 cm per lap, no lead-in or tail
    span = loop_span(d.positions)
    assert span.closes and (span.lead_in, span.tail) == (0, 0)
    diag = _plane_diag(np.asarray(d.positions))
    # the lap-to-lap change is the drift, plus the 1 cm height wave at a return's phase offset (within 5 % of the
    # loop's size: at most 2π · 0.05 · 2.5 diag / lap length ~ 0.3 rad of phase, 3 mm of the wave) and noise
    assert abs(span.drift * diag - d.meta["truth"]["drift_per_lap"]) <= 0.004
    assert span.drift < DRIFT_TOL


def test_drift_beyond_the_bound_and_a_vertical_approach(recordings):
    base = recordings[3].positions - [0, 0, 0.015 * recordings[3].times[-1] / recordings[3].meta["truth"]["period"]]
    diag = _plane_diag(np.asarray(base))
    period = recordings[3].meta["truth"]["period"]
    def drifting(per_lap):
        return base + np.column_stack([np.zeros((len(base), 2)), per_lap * recordings[3].times / period])

    span = loop_span(drifting(0.04))  # 4 cm per lap: 17 % of the loop's size, more than the bound
    assert not span.closes and "tracked coordinates that change by" in span.reason and span.drift > DRIFT_TOL
    with pytest.warns(RecordingWarning, match="learned as recorded, with nothing trimmed"):  # its plane still closes
        kept, record = screen([Demonstration(drifting(0.04), dt=0.01, name="drifts")], "pca")
    assert kept[0].n_points == len(base) and record["left_out"] == []
    with pytest.raises(DemonstrationError, match="'steep' cannot .*: it has tracked coordinates that change by"):
        screen([Demonstration(drifting(0.08), dt=0.01, name="steep")], "pca")  # the drift outgrows the loop
    # a straight descent onto the loop's first point: invisible in the plane, 20 cm in height
    drop = np.column_stack([np.repeat(base[:1, :2], 100, axis=0), base[0, 2] + np.linspace(0.2, 0.0, 101)[:-1]])
    span = loop_span(np.vstack([drop, base]))
    high = np.flatnonzero(drop[:, 2] - base[0, 2] > 1.1 * DRIFT_TOL * diag)  # 10 %: the span's own diagonal differs
    assert span.closes and high[-1] < span.lead_in <= 100 + 0.05 * period / 0.01


def test_laps_that_do_not_meet_are_named_and_the_others_fitted(recordings):
    span = loop_span(recordings[5].positions)
    assert not span.closes and "laps that do not meet" in span.reason
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingWarning)
        kept, record = screen(list(recordings), "pca")
    assert [d.name for d in kept] == [f"recording[{k}]" for k in range(5)]
    assert [r["name"] for r in record["left_out"]] == ["recording[5]"]
    assert "laps that do not meet" in record["left_out"][0]["reason"]
    assert {r["name"] for r in record["trimmed"]} == {"recording[0]", "recording[1]", "recording[2]", "recording[4]"}
    texts = [str(w.message) for w in caught]
    assert any("fitted 5 of 6 demonstrations; left out 'recording[5]'" in t for t in texts)
    assert any("'recording[4]': dropped its first" in t and "and its last" in t for t in texts)


def test_recordings_without_faults_are_left_alone():
    with warnings.catch_warnings():
        warnings.simplefilter("error", RecordingWarning)
        kept, record = screen(synthetic_recordings(3, faults=False, seed=1), "pca")
    assert len(kept) == 3 and record["trimmed"] == [] and record["left_out"] == []


def test_when_none_closes_the_fit_names_each(recordings):
    t = np.linspace(0, 3 * np.pi, 300)
    stroke = Demonstration(np.column_stack([np.cos(t / 3), np.sin(t / 3)]), dt=0.01, name="stroke")
    with pytest.raises(DemonstrationError, match="'stroke' cannot be encoded as a periodic loop: it does not close"):
        PeriodicDS(n_init=1, epochs=5).fit(stroke)
    moved = Demonstration(recordings[5].positions, dt=0.01, name="moved")
    with pytest.raises(DemonstrationError, match=r"none of the 2 demonstrations .*'stroke': it .*'moved': it has laps"):
        PeriodicDS(n_init=1, epochs=5).fit([Demonstration(np.column_stack([np.cos(t / 3), np.sin(t / 3),
                                                                           0 * t]), dt=0.01, name="stroke"), moved])


def test_two_uneven_laps_are_cut_by_the_winding_angle():
    """Laps of 2 s and 3.4 s: no lag repeats the path, so no period is found; the winding angle cuts them."""
    t1, t2 = np.linspace(0, 2 * np.pi, 200, endpoint=False), np.linspace(0, 2 * np.pi, 340, endpoint=False)
    theta = np.r_[t1, 2 * np.pi + t2, 4 * np.pi]
    y = np.column_stack([np.cos(theta), 0.6 * np.sin(theta), 0.05 * np.sin(2 * theta)])
    assert estimate_period(y[:, :2]) is None
    laps = winding_laps(y)
    assert [(s.start, s.stop) for s in laps] == [(0, 200), (200, 540)]
    keep, info = select_laps([y], "medoid")
    assert info["mode"] == "medoid" and info["n_laps"] == 2 and (info["start"], info["stop"]) in [(0, 200),
                                                                                                  (200, 540)]


def test_a_fit_of_untidy_recordings_learns_from_the_loops_only(recordings):
    demos = [recordings[0], recordings[3], recordings[5]]  # a lead-in, a drift, laps that do not meet
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingWarning)
        model = PeriodicDS(n_init=1, epochs=150, random_state=0, gp_max_points=150, track_max_points=400).fit(demos)
    screening = model.training_["screening"]
    assert [r["name"] for r in screening["left_out"]] == ["recording[5]"]
    lead = screening["trimmed"][0]
    assert lead["name"] == "recording[0]" and lead["lead_in_s"] > 1.0 and lead["tail"] == 0
    assert any("left out 'recording[5]'" in str(w.message) for w in caught)
    assert model.system_.attitude is not None and model.laps_["mode"] == "medoid"
    # the medoid lap is one of the kept recordings' loops, never the approach from the home pose
    learned = np.asarray(model.demonstrations_[0])
    home = np.asarray(recordings[0].positions[0])
    assert np.linalg.norm(learned - home, axis=1).min() > 0.1


def test_a_subsampled_search_keeps_every_sample_of_a_tidy_recording():
    """Longer recordings are searched on an even subsample; the samples after the last one stay in the span."""
    from periodic_ds.datasets import synthetic

    demo = synthetic("rose", n_loops=3, points_per_loop=333, noise=0.0)  # 999 samples, searched every 5th
    span = loop_span(demo.positions, max_points=200)
    assert span.closes and (span.start, span.stop) == (0, demo.n_points)
