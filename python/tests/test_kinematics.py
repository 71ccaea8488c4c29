"""Robot.fk / tip / parameter_jacobian against an independent numpy DH implementation, finite
differences, and the library's own URDF path (kincal convert's URDF of the same table)."""

import subprocess

import numpy as np
import pytest

import kincal

# robots/ur10e.dh.yaml (mm, deg): standard DH, Rz(q + theta) Tz(d) Tx(a) Rx(alpha)
UR10E = [(0.0, 0.1807, 0.0, np.pi / 2), (0.0, 0.0, -0.6127, 0.0), (0.0, 0.0, -0.5715, 0.0),
         (0.0, 0.1741, 0.0, np.pi / 2), (0.0, 0.1198, 0.0, -np.pi / 2), (0.0, 0.1165, 0.0, 0.0)]


def dh_fk(q, rows, tool=(0.0, 0.0, 0.0)):
    """numpy-only standard DH FK of (N, 6) joint rows -> (N, 4, 4) and tool points (N, 3)."""
    q = np.atleast_2d(q)
    T = np.broadcast_to(np.eye(4), (len(q), 4, 4)).copy()
    for j, (th, d, a, al) in enumerate(rows):
        t = q[:, j] + th
        c, s = np.cos(t), np.sin(t)
        ca, sa = np.cos(al), np.sin(al)
        A = np.zeros((len(q), 4, 4))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 0, 3] = c, -s * ca, s * sa, a * c
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = s, c * ca, -c * sa, a * s
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3] = sa, ca, d
        A[:, 3, 3] = 1.0
        T = T @ A
    p = T[:, :3, :3] @ np.asarray(tool) + T[:, :3, 3]
    return T, p


@pytest.fixture
def ur10e(root):
    return kincal.Robot.from_dh(str(root / "robots" / "ur10e.dh.yaml"))


def qs(n=50, seed=3):
    return np.random.default_rng(seed).uniform(-3, 3, (n, 6))


def test_fk_equals_numpy_dh(ur10e):
    assert ur10e.joint_names[0] == "shoulder_pan_joint" and len(ur10e.limits) == 6
    q = qs()
    T = ur10e.fk(q)
    assert T.shape == (50, 4, 4)
    ref, _ = dh_fk(q, UR10E)
    assert np.max(np.abs(T - ref)) < 1e-12
    one = ur10e.fk(q[0])
    assert one.shape == (4, 4) and np.array_equal(one, T[0])
    tool = (0.01, -0.02, 0.15)
    p = ur10e.tip(q, tool)
    assert p.shape == (50, 3)
    assert np.max(np.abs(p - dh_fk(q, UR10E, tool)[1])) < 1e-12


def test_fk_equals_the_converted_urdf(ur10e, root, cli, tmp_path):
    """The DH model and the library's URDF of the same table: two code paths, one FK."""
    urdf = tmp_path / "ur10e.urdf"
    subprocess.run([cli, "--quiet", "convert", str(root / "robots" / "ur10e.dh.yaml"), "--to",
                    "urdf", "--output", str(urdf)], check=True)
    r = kincal.Robot.from_urdf(str(urdf))
    q = qs()
    assert np.max(np.abs(r.fk(q) - ur10e.fk(q))) < 1e-12
    from_text = kincal.Robot.from_urdf(urdf.read_text())
    assert np.array_equal(from_text.fk(q), r.fk(q))


def test_parameter_jacobian_against_finite_differences(ur10e):
    q = qs(8)
    tool = (0.0, 0.0, 0.15)
    J, names = ur10e.parameter_jacobian(q, model="dh", tool=tool)
    assert J.shape == (8, 6, 27) and names[-3:] == ["tool.x", "tool.y", "tool.z"]
    h = 1e-6
    for k, name in enumerate(names):
        plus, minus = [list(r) for r in UR10E], [list(r) for r in UR10E]
        tp, tm = list(tool), list(tool)
        if name.startswith("tool."):
            c = "xyz".index(name[-1])
            tp[c] += h
            tm[c] -= h
        else:
            j = k // 4
            c = k % 4
            plus[j][c] += h
            minus[j][c] -= h
        fd = (dh_fk(q, plus, tp)[1] - dh_fk(q, minus, tm)[1]) / (2 * h)
        # central differences of a smooth FK: truncation ~h^2, roundoff ~1e-16/h
        assert np.max(np.abs(J[:, :3, k] - fd)) < 2e-9, name
    Jf, full = ur10e.parameter_jacobian(q[0], model="full", tool=tool)
    assert Jf.shape == (6, len(full)) and "shoulder_pan_joint.offset" in full
    # a joint zero offset moves the tool like the joint itself: equal to the DH theta column
    k_dh, k_full = names.index("elbow_joint.theta"), full.index("elbow_joint.offset")
    assert np.max(np.abs(J[0, :, k_dh] - Jf[:, k_full])) < 1e-12


def test_bad_joint_arrays_raise_data_errors(ur10e):
    with pytest.raises(kincal.DataError, match=r"q: 5 values per row, the robot has 6 joints"):
        ur10e.fk(np.zeros((3, 5)))
    bad = np.zeros((4, 6))
    bad[2, 3] = np.nan
    with pytest.raises(kincal.DataError, match=r"q\[2, 3\] \(`wrist_1_joint`\): NaN is not a finite"):
        ur10e.fk(bad)
    with pytest.raises(kincal.DataError, match="dtype complex128"):
        ur10e.fk(np.zeros(6, dtype=complex))
    with pytest.raises(kincal.DataError, match="not a real number type"):
        ur10e.tip(np.array(["a"] * 6))
    with pytest.raises(kincal.DataError, match="shape"):
        ur10e.fk(np.zeros((2, 3, 6)))
    with pytest.raises(kincal.ConfigError, match="unknown `nope`"):
        ur10e.parameter_jacobian(np.zeros(6), model="nope")
    with pytest.raises(kincal.ModelError, match="cannot read"):
        kincal.Robot.from_dh("no/such.dh.yaml")
    assert issubclass(kincal.DataError, kincal.KincalError)
