"""Ctrl-C during a calibration: the solve stops between iterations (the library's cancel
flag), KeyboardInterrupt is raised from calibrate, nothing is published, and the process
exits long before the run would have ended (about 6 s uninterrupted on a 2-core machine: 126,000
rows; with 25,200 the solve stalled after 0.5 s, racing the signal)."""

import signal
import subprocess
import sys
import time

import pytest

CHILD = r"""
import sys, time, numpy as np, kincal
sys.path.insert(0, sys.argv[1])
from test_runs import probe_columns, config_dict
import pathlib
root = pathlib.Path(sys.argv[2])
cols = probe_columns(root)
k = 2000  # 126000 rows
big = {h: (v * k if h == "series" else np.tile(v, k)) for h, v in cols.items()}
rng = np.random.default_rng(0)
for h in big:
    if h != "series":
        big[h] = big[h] + rng.normal(0, 1e-3, len(big[h]))
cfg = config_dict(root, big)
cfg["model"] = "full"
cfg["solver"] = {"method": "lm", "max_iterations": 10000, "delta": 0.0, "x_tol": 0.0}
print("go", flush=True)
t = time.perf_counter()
try:
    kincal.calibrate(cfg, out=sys.argv[3], base_dir=root)
    print("finished", flush=True)
except KeyboardInterrupt:
    print("interrupted %.3f" % (time.perf_counter() - t), flush=True)
"""


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child process")
def test_ctrl_c_stops_a_calibration(root, tmp_path):
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-c", CHILD, str(root / "python" / "tests"), str(root),
                          str(out)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "go"
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    sent = time.perf_counter()
    rest, _ = p.communicate(timeout=60)
    waited = time.perf_counter() - sent
    assert rest.startswith("interrupted"), rest
    assert waited < 3.0, waited
    assert not out.exists() and not (tmp_path / "out.failed").exists()
