"""Pose files: quaternion and roll-pitch-yaw columns in CSV and NPZ load as pose demonstrations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from periodic_ds import datasets
from periodic_ds.datasets import load_file
from periodic_ds.errors import DemonstrationError

U = np.finfo(float).eps


@pytest.fixture(scope="module")
def pose():
    """Two laps of the wiping motion, the tool turning about all three axes: times (n,), positions (n, 3),
    quaternions (n, 4) scalar-last."""
    demo = datasets.synthetic_wiping(n_laps=2, n_per_lap=100, period=2.0)
    th = np.pi * np.asarray(demo.times)
    turn = Rotation.from_euler("xyz", np.column_stack([np.pi + 0.2 * np.sin(th), 0.15 * np.cos(th),
                                                       0.5 + 0.1 * np.sin(2 * th)]))
    return np.asarray(demo.times), np.asarray(demo.positions), turn.as_quat()


def _csv(path, header, columns):
    np.savetxt(path, np.column_stack(columns), delimiter=",", header=header, comments="")
    return path


def _angle(q, r):
    return (Rotation.from_quat(q).inv() * Rotation.from_quat(r)).magnitude()


def test_quaternion_columns_are_read_by_name_in_any_order(tmp_path, pose):
    t, p, q = pose
    a = load_file(_csv(tmp_path / "a.csv", "t,x,y,z,qx,qy,qz,qw", [t, p, q]))
    b = load_file(_csv(tmp_path / "b.csv", "x,y,z,qw,qx,qy,qz", [p, q[:, [3, 0, 1, 2]]]), dt=0.02)
    for d in (a, b):
        assert d.dim == 3 and d.dt == pytest.approx(0.02)
        np.testing.assert_array_equal(d.positions, p)  # the orientation columns are not positions
        np.testing.assert_allclose(d.orientations, q, rtol=0, atol=4 * U)  # renormalised: a rounding
    assert a.meta["orientation"] == "quaternions (qx, qy, qz, qw)" and a.meta["time_column"] == 0
    assert load_file(tmp_path / "a.csv", orientation=False).orientations is None


def test_roll_pitch_yaw_columns_follow_the_stated_convention(tmp_path, pose):
    t, p, q = pose
    rpy = Rotation.from_quat(q).as_euler("xyz")  # ROS's roll-pitch-yaw: about the fixed x, y, z axes
    d = load_file(_csv(tmp_path / "rpy.csv", "t,x,y,z,roll,pitch,yaw", [t, p, rpy]))
    assert d.meta["orientation"] == "roll-pitch-yaw, euler='xyz', radians"
    assert _angle(d.orientations, q).max() < 64 * U  # an Euler round trip: a few roundings of a unit quaternion
    same = load_file(tmp_path / "rpy.csv", euler="ZYX")  # the same rotation about the turning axes
    assert _angle(same.orientations, q).max() < 64 * U
    other = load_file(tmp_path / "rpy.csv", euler="XYZ")  # another convention: another rotation
    assert _angle(other.orientations, q).max() > 0.01
    deg = _csv(tmp_path / "deg.csv", "t,x,y,z,roll,pitch,yaw", [t, p, np.degrees(rpy)])
    with pytest.raises(DemonstrationError, match=r"beyond 2π: they look like degrees; pass degrees=True"):
        load_file(deg)
    assert _angle(load_file(deg, degrees=True).orientations, q).max() < 64 * U
    with pytest.raises(DemonstrationError, match="euler must name the axes x, y, z once each"):
        load_file(tmp_path / "rpy.csv", euler="xyx")


def test_npz_pose_files_in_both_layouts(tmp_path, pose):
    t, p, q = pose
    np.savez(tmp_path / "a.npz", positions=p, orientations=q, times=t)
    np.savez(tmp_path / "b.npz", x=p[:, 0], y=p[:, 1], z=p[:, 2], qx=q[:, 0], qy=q[:, 1], qz=q[:, 2], qw=q[:, 3], t=t)
    np.savez(tmp_path / "c.npz", positions=p, orientations=q[:, [3, 0, 1, 2]], times=t)
    for d in (load_file(tmp_path / "a.npz"), load_file(tmp_path / "b.npz"),
              load_file(tmp_path / "c.npz", scalar_first=True)):
        np.testing.assert_array_equal(d.positions, p)
        np.testing.assert_allclose(d.orientations, q, rtol=0, atol=4 * U)
    np.savez(tmp_path / "bad.npz", positions=p, orientations=q[:-1])
    with pytest.raises(DemonstrationError, match=r"orientations must have shape \(200, 4\)"):
        load_file(tmp_path / "bad.npz")


def test_quaternion_columns_that_do_not_name_the_scalar_need_it_said(tmp_path, pose):
    t, p, q = pose
    path = _csv(tmp_path / "q.csv", "t,x,y,z,q0,q1,q2,q3", [t, p, q[:, [3, 0, 1, 2]]])
    with pytest.raises(DemonstrationError, match="do not say which is the scalar.*scalar-first.*scalar_first="):
        load_file(path)
    np.testing.assert_allclose(load_file(path, scalar_first=True).orientations, q, rtol=0, atol=4 * U)
    wrong = load_file(path, scalar_first=False)  # read the other way: valid quaternions of other rotations
    assert _angle(wrong.orientations, q).max() > 1.0
    with pytest.raises(DemonstrationError, match="without a w component"):
        load_file(_csv(tmp_path / "three.csv", "t,x,y,z,qx,qy,qz", [t, p, q[:, :3]]))
    with pytest.raises(DemonstrationError, match="not unit quaternions"):
        load_file(_csv(tmp_path / "norm.csv", "t,x,y,z,qx,qy,qz,qw", [t, p, 2 * q]))


def test_fortran_ordered_arrays_read_as_saved(tmp_path, pose):
    """``np.save`` of a transposed or column-indexed array writes it column by column (``fortran_order``)."""
    t, p, q = pose
    columns = np.asfortranarray(np.column_stack([t, p]))
    assert np.isfortran(columns)
    np.save(tmp_path / "f.npy", columns)
    np.savez(tmp_path / "f.npz", positions=np.asfortranarray(p), orientations=q[:, [3, 0, 1, 2]], times=t)
    np.testing.assert_array_equal(load_file(tmp_path / "f.npy").positions, p)
    d = load_file(tmp_path / "f.npz", scalar_first=True)
    np.testing.assert_array_equal(d.positions, p)
    np.testing.assert_allclose(d.orientations, q, rtol=0, atol=4 * U)
