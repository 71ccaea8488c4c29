"""Notebook-style example: load the shipped UR10e probe data with numpy, calibrate from the
arrays, plot the tool points per fixed point before and after (matplotlib optional).
Run from the repository root: `python python/examples/ur10e.py`."""

import csv
import pathlib

import numpy as np

import kincal

ROOT = pathlib.Path(__file__).resolve().parents[2]

with open(ROOT / "configs" / "data" / "ur10e-probe.csv") as f:
    rows = list(csv.reader(f))
head, body = rows[0], rows[1:]
table = {h: [r[i] for r in body] for i, h in enumerate(head)}
for h in head:
    if h != "series":
        table[h] = np.array(table[h], dtype=float)

config = {
    "robot": {"dh": "robots/ur10e.dh.yaml"},
    "model": "dh",
    "units": {"length": "mm", "angle": "deg"},
    "tool": {"init": "pivot"},
    "parameters": [{"match": "*", "status": "identify"}],
    "measurements": [{"name": "points", "type": "probe-point", "file": table}],
}
result = kincal.calibrate(config, base_dir=ROOT)
print(result)
for p in result.parameters:
    if p.status == "estimated":
        print(f"{p.name:28s} {p.nominal:+.6f} -> {p.estimate:+.6f} {p.unit} (std {p.std:.2e})")

nominal = kincal.Robot.from_dh(str(ROOT / "robots" / "ur10e.dh.yaml"))
q = np.column_stack([table[j] for j in nominal.joint_names])
tcp = [next(p.estimate for p in result.parameters if p.name == f"tool.{c}") for c in "xyz"]
before, after = nominal.tip(q, tcp), result.robot.tip(q, tcp)
series = np.array(table["series"])
for s in dict.fromkeys(series):
    b, a = before[series == s], after[series == s]
    print(f"{s}: RMS distance from the mean {np.sqrt(((b - b.mean(0)) ** 2).sum(1).mean()) * 1e3:.3f} mm"
          f" -> {np.sqrt(((a - a.mean(0)) ** 2).sum(1).mean()) * 1e3:.3f} mm")

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:
    print("matplotlib is not installed: no plot (pip install matplotlib)")
else:
    fig, ax = plt.subplots()
    for s in dict.fromkeys(series):
        b, a = before[series == s], after[series == s]
        ax.scatter(*(b - b.mean(0))[:, :2].T * 1e3, marker="x", label=f"{s} nominal")
        ax.scatter(*(a - a.mean(0))[:, :2].T * 1e3, marker="o", label=f"{s} calibrated")
    ax.set_xlabel("x from the series mean (mm)")
    ax.set_ylabel("y from the series mean (mm)")
    ax.legend()
    fig.savefig("ur10e-calibration.png", dpi=100)
    print("wrote ur10e-calibration.png")
