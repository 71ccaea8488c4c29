"""robot.fk on 100k UR10e poses (one vectorised call) vs numpy-only DH FK in the same run.
Not in CI: `python python/benches/fk.py` (the Rust baseline: `cargo bench --bench kinematics --
ur10e_dh27/fk_pose`)."""

import pathlib
import sys
import time

import numpy as np

import kincal

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from test_kinematics import UR10E, dh_fk  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]


def best(f, n=7):
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return min(t)


robot = kincal.Robot.from_dh(str(ROOT / "robots" / "ur10e.dh.yaml"))
q = np.random.default_rng(42).uniform(-3, 3, (100_000, 6))
assert np.max(np.abs(robot.fk(q) - dh_fk(q, UR10E)[0])) < 1e-12
tk = best(lambda: robot.fk(q))
tn = best(lambda: dh_fk(q, UR10E))
print(f"kincal robot.fk: {tk * 1e3:.1f} ms / 100k = {tk * 10:.3f} us per pose")
print(f"numpy DH FK:     {tn * 1e3:.1f} ms / 100k = {tn * 10:.3f} us per pose ({tn / tk:.1f}x slower)")
