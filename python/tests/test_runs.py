"""The runs against the CLI on shipped configs: report.json's numbers bit for bit, arrays in
memory equal to the file, bad input as KincalError subclasses with the CLI's messages."""

import csv
import json
import subprocess

import numpy as np
import pytest

import kincal

NUMBERS = ("initial_cost", "final_cost", "iterations", "status", "estimated", "condition_number")


def same_numbers(a, b):
    for k in NUMBERS:
        assert a[k] == b[k], k
    assert len(a["parameters"]) == len(b["parameters"])
    for p, q in zip(a["parameters"], b["parameters"]):
        for k in ("name", "nominal", "start", "estimate", "std", "status"):
            assert p[k] == q[k], (p["name"], k)  # exact: floats compared bit for bit


@pytest.fixture(scope="module")
def cli_report(tmp_path_factory):
    from conftest import ROOT
    b = ROOT / "target" / "release" / "kincal"
    if not b.exists():
        pytest.skip("no kincal binary")
    out = tmp_path_factory.mktemp("cli") / "out"
    subprocess.run([str(b), "--quiet", "calibrate", str(ROOT / "configs" / "ur10e-fixed-point.yaml"),
                    "--out", str(out)], check=True)
    return json.loads((out / "report.json").read_text())


def probe_columns(root):
    """configs/data/ur10e-probe.csv read with the csv module and float() (correctly rounded)."""
    with open(root / "configs" / "data" / "ur10e-probe.csv") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    head, body = rows[0], rows[1:]
    cols = {}
    for i, h in enumerate(head):
        v = [r[i] for r in body]
        cols[h] = v if h == "series" else np.array([float(x) for x in v])
    return cols


def config_dict(root, table):
    return {
        "robot": {"dh": "robots/ur10e.dh.yaml"},
        "model": "dh",
        "units": {"length": "mm", "angle": "deg"},
        "tool": {"init": "pivot"},
        "parameters": [{"match": "*", "status": "identify"}],
        "measurements": [{"name": "points", "type": "probe-point", "file": table}],
        "solver": {"method": "lm", "max_iterations": 100},
    }


def test_calibrate_equals_the_cli(root, cli_report, tmp_path):
    out = tmp_path / "py"
    r = kincal.calibrate(root / "configs" / "ur10e-fixed-point.yaml", out=out)
    same_numbers(r.report, cli_report)
    assert r.dir == str(out) and (out / "report.json").is_file()
    same_numbers(json.loads((out / "report.json").read_text()), cli_report)
    assert r.status == "converged" and r.final_cost < 0.1 * r.initial_cost
    est = {p.name: p for p in r.parameters}
    assert est["tool.z"].status == "estimated" and est["tool.z"].std > 0
    assert "<robot" in r.to_urdf() and "joints:" in r.to_dh()
    # the calibrated model's FK is the calibrated table's
    cal = kincal.Robot.from_dh(str(out / "calibrated.dh.yaml"))
    q = np.random.default_rng(0).uniform(-3, 3, (20, 6))
    assert np.max(np.abs(cal.fk(q) - r.robot.fk(q))) < 1e-12
    # nothing written without `out`, the same numbers
    mem = kincal.calibrate(root / "configs" / "ur10e-fixed-point.yaml")
    assert mem.dir is None
    same_numbers(mem.report, cli_report)


def test_a_config_without_a_model_is_chosen_as_the_cli_chooses(root, cli, tmp_path):
    """No `model:`: `model: auto`, as in `kincal calibrate` (the candidates, the choice and the
    fit of the winner), not the stated default."""
    cfg = config_dict(root, "configs/data/ur10e-probe.csv")
    del cfg["model"]
    cfg["robot"]["dh"] = str(root / "robots" / "ur10e.dh.yaml")
    cfg["measurements"][0]["file"] = str(root / "configs" / "data" / "ur10e-probe.csv")
    path = tmp_path / "auto.json"  # YAML is a superset of JSON
    path.write_text(json.dumps(cfg))
    out = tmp_path / "cli"
    subprocess.run([cli, "--quiet", "calibrate", str(path), "--out", str(out)], check=True)
    want = json.loads((out / "report.json").read_text())
    r = kincal.calibrate(cfg, base_dir=root)
    sel = r.report["model_selection"]
    assert sel["chosen"] == want["model_selection"]["chosen"]
    assert [c["candidate"] for c in sel["candidates"]] == \
        [c["candidate"] for c in want["model_selection"]["candidates"]]
    same_numbers(r.report, want)
    # the same warnings (the selection's among them), as the CLI's report lists them
    assert sorted(r.warnings) == sorted(want["warnings"])


def test_arrays_equal_the_file(root, cli_report):
    cols = probe_columns(root)
    a = kincal.calibrate(config_dict(root, cols), base_dir=root)
    same_numbers(a.report, cli_report)
    b = kincal.calibrate(config_dict(root, "configs/data/ur10e-probe.csv"), base_dir=root)
    same_numbers(b.report, cli_report)
    pd = pytest.importorskip("pandas")
    c = kincal.calibrate(config_dict(root, pd.DataFrame(cols)), base_dir=root)
    same_numbers(c.report, cli_report)


def test_bad_input_raises_kincal_errors(root):
    cols = probe_columns(root)
    nan = dict(cols)
    nan["elbow_joint"] = cols["elbow_joint"].copy()
    nan["elbow_joint"][4] = np.nan
    with pytest.raises(kincal.DataError, match=r"measurements\[0\]\.file \(array\):6:.*elbow_joint"):
        kincal.calibrate(config_dict(root, nan), base_dir=root)
    renamed = {("elbow" if k == "elbow_joint" else k): v for k, v in cols.items()}
    with pytest.raises(kincal.DataError, match="elbow_joint"):
        kincal.calibrate(config_dict(root, renamed), base_dir=root)
    cplx = dict(cols, x=np.zeros(len(cols["series"]), dtype=complex))
    with pytest.raises(kincal.DataError, match="column `x`: dtype complex128"):
        kincal.calibrate(config_dict(root, cplx), base_dir=root)
    short = dict(cols, wrist_3_joint=cols["wrist_3_joint"][:-1])
    with pytest.raises(kincal.DataError, match="has 62 rows"):
        kincal.calibrate(config_dict(root, short), base_dir=root)
    with pytest.raises(kincal.DataError, match="no column names"):
        kincal.calibrate(config_dict(root, np.zeros((5, 6))), base_dir=root)
    cfg = dict(config_dict(root, cols), nmae=1)
    with pytest.raises(kincal.ConfigError, match=r"^<dict>: unknown field `nmae`"):
        kincal.calibrate(cfg, base_dir=root)
    with pytest.raises(kincal.ConfigError, match="cannot read"):
        kincal.calibrate(root / "configs" / "missing.yaml")
    with pytest.raises(kincal.ModelError):
        kincal.calibrate(dict(config_dict(root, cols), robot={"dh": "robots/none.dh.yaml"}),
                         base_dir=root)


def test_cli_messages(root, cli, tmp_path):
    """The exception's message is the CLI's `error: ` line."""
    bad = tmp_path / "bad.yaml"
    bad.write_text((root / "configs" / "ur10e-fixed-point.yaml").read_text()
                   .replace("../robots", str(root / "robots")).replace("data/ur10e", str(root / "configs/data/ur10e"))
                   .replace("max_iterations: 100", "max_iterations: 0"))
    p = subprocess.run([cli, "calibrate", str(bad)], capture_output=True, text=True)
    assert p.returncode == 1
    with pytest.raises(kincal.ConfigError) as e:
        kincal.calibrate(bad)
    assert p.stderr.strip() == f"error: {e.value}"


def test_check_score_plan_cross_validate_simulate(root, cli, tmp_path):
    cfg = root / "configs" / "ur10e-fixed-point.yaml"
    c = kincal.check(cfg)
    assert c["estimated"] > 0 and any(p["name"] == "tool.z" for p in c["parameters"])
    cli_check = json.loads(subprocess.run([cli, "--json", "check", str(cfg)], capture_output=True,
                                          text=True, check=True).stdout)
    assert c == cli_check
    s = kincal.score(cfg, [f"nominal={root / 'robots' / 'ur10e.dh.yaml'}"])
    cli_s = json.loads(subprocess.run([cli, "--json", "score", str(cfg), "--model",
                                       f"nominal={root / 'robots' / 'ur10e.dh.yaml'}"],
                                      capture_output=True, text=True, check=True).stdout)
    assert s == cli_s
    p = kincal.plan(root / "configs" / "plan-ur10e.yaml", out=tmp_path / "plan")
    cli_p = json.loads(subprocess.run([cli, "--json", "plan", str(root / "configs" / "plan-ur10e.yaml"),
                                       "--out", str(tmp_path / "plan-cli")], capture_output=True,
                                      text=True, check=True).stdout)
    assert p == cli_p and (tmp_path / "plan" / "plan.json").is_file()
    tracker = root / "configs" / "ur10e-tracker.yaml"
    cv = kincal.cross_validate(tracker, by="pose=3", out=tmp_path / "cv")
    cli_cv = json.loads(subprocess.run([cli, "--json", "cross-validate", str(tracker), "--by", "pose=3",
                                        "--out", str(tmp_path / "cv-cli")], capture_output=True,
                                       text=True, check=True).stdout)
    assert cv == cli_cv and (tmp_path / "cv" / "crossval.json").is_file()
    sim = kincal.simulate(root / "configs" / "sim" / "ur10e-paper.yaml", tmp_path / "sim")
    assert sim["rows"] > 0 and (tmp_path / "sim" / "config.yaml").is_file()
    r = kincal.calibrate(sim["config"])
    assert r.status.startswith("converged")
    with pytest.raises(kincal.ConfigError, match="--by"):
        kincal.cross_validate(cfg, by="nope")


def test_rejections_and_output_errors(root, tmp_path):
    cols = probe_columns(root)
    stopped = dict(config_dict(root, cols), solver={"max_iterations": 1})
    with pytest.raises(kincal.SolveError) as e:
        kincal.calibrate(stopped, base_dir=root)
    assert str(e.value) == "the solve did not converge (status max-iterations)"
    assert e.value.result.status == "max-iterations" and e.value.result.dir is None
    out = tmp_path / "out"
    with pytest.raises(kincal.SolveError) as e:
        kincal.calibrate(stopped, out=out, base_dir=root)
    assert e.value.result.dir == str(tmp_path / "out.failed")
    assert (tmp_path / "out.failed" / "report.json").is_file() and not out.exists()
    assert "outputs for inspection written to" in str(e.value)
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(kincal.OutputError, match="notes.txt"):
        kincal.calibrate(config_dict(root, cols), out=foreign, base_dir=root)
    assert (foreign / "notes.txt").read_text() == "mine"
    plugin = dict(config_dict(root, cols), plugins=["no/such/libplugin.so"])
    with pytest.raises(kincal.PluginError, match="plugins: "):
        kincal.calibrate(plugin, base_dir=root)
