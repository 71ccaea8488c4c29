"""kincal from Python: the kincal library's runs, forward kinematics and parameter Jacobians,
numpy arrays in and out. Every number comes from the Rust library (``kincal._kincal``); this
module only routes Python values to it.

>>> import kincal
>>> result = kincal.calibrate("configs/ur10e-fixed-point.yaml")  # doctest: +SKIP
>>> result.status, result.final_cost < result.initial_cost       # doctest: +SKIP
('converged', True)

A config is a path (relative paths in it are relative to the file, as for the CLI) or a dict
of the same schema (relative paths against ``base_dir``, default the working directory). In a
dict, a measurement's ``file:`` may be a table in memory instead of a path: a pandas
DataFrame, a dict of columns (name -> 1-D array or list of str labels) or a numpy structured
array, with the columns of the CSV layout (joint names, ``series``, ``x``, ``y``, ``z`` ...).
The table goes through the same CSV reader as a file (numbers written in their shortest
round-trip form: the same bits), so array input equals file input.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _kincal
from ._kincal import (
    ConfigError,
    DataError,
    KincalError,
    ModelError,
    OutputError,
    PluginError,
    PoorFitError,
    Robot,
    SolveError,
)

__version__ = _kincal.__version__
__all__ = [
    "Robot", "Parameter", "Result", "check", "calibrate", "simulate", "plan", "score",
    "cross_validate", "KincalError", "ConfigError", "DataError", "ModelError", "PluginError",
    "SolveError", "PoorFitError", "OutputError",
]

PathLike = Union[str, "os.PathLike[str]"]
Config = Union[PathLike, Mapping[str, Any]]


@dataclass(frozen=True)
class Parameter:
    """One row of report.json's ``parameters`` (SI units: m, rad)."""

    name: str
    unit: str
    nominal: float
    start: float
    estimate: float
    std: Optional[float]
    status: str
    reason: str


@dataclass
class Result:
    """A calibration: report.json's numbers, the calibrated model and the files of the set."""

    report: Dict[str, Any]
    """report.json's content (the same floats)."""
    robot: Robot
    """The calibrated model."""
    files: Dict[str, bytes]
    """The files of the output set by name (written into ``dir`` when ``out`` was given)."""
    dir: Optional[str]
    """Where the set was written (``out``, or ``out.failed`` for a result not to use)."""
    warnings: List[str] = field(default_factory=list)
    """The run's warnings, as the CLI prints them."""

    @property
    def status(self) -> str:
        return self.report["status"]

    @property
    def initial_cost(self) -> float:
        return self.report["initial_cost"]

    @property
    def final_cost(self) -> float:
        return self.report["final_cost"]

    @property
    def iterations(self) -> int:
        return self.report["iterations"]

    @property
    def parameters(self) -> List[Parameter]:
        return [
            Parameter(p["name"], p["unit"], p["nominal"], p["start"], p["estimate"], p["std"],
                      p["status"], p["reason"])
            for p in self.report["parameters"]
        ]

    def to_urdf(self) -> str:
        """calibrated.urdf."""
        return self.files["calibrated.urdf"].decode()

    def to_dh(self) -> Optional[str]:
        """calibrated.dh.yaml (a DH robot or error model), else None."""
        b = self.files.get("calibrated.dh.yaml")
        return None if b is None else b.decode()

    def __repr__(self) -> str:
        return (f"Result(status={self.status!r}, initial_cost={self.initial_cost:.6g}, "
                f"final_cost={self.final_cost:.6g}, iterations={self.iterations})")


def _columns(table: Any, where: str) -> List[Tuple[str, Any]]:
    """A table as ``[(column, float64 array | list of str)]``."""
    if hasattr(table, "columns") and hasattr(table, "to_numpy"):  # pandas DataFrame
        items = [(str(c), table[c].to_numpy()) for c in table.columns]
    elif isinstance(table, np.ndarray) and table.dtype.names:
        items = [(n, table[n]) for n in table.dtype.names]
    elif isinstance(table, Mapping):
        items = [(str(k), v) for k, v in table.items()]
    elif isinstance(table, np.ndarray):
        raise DataError(f"{where}: a {table.ndim}-D array has no column names: give a dict of "
                        "columns, a pandas DataFrame or a structured array")
    else:
        raise DataError(f"{where}: a {type(table).__name__} is not a table")
    out = []
    for name, v in items:
        a = np.asarray(v)
        if a.ndim != 1:
            raise DataError(f"{where}: column `{name}` has shape {a.shape}, not one value per row")
        if a.dtype.kind in "fiu":
            out.append((name, np.ascontiguousarray(a, dtype=np.float64)))
        elif a.dtype.kind in "USO":
            labels = [x if isinstance(x, str) else None for x in a.tolist()]
            if any(x is None for x in labels):
                bad = next(x for x in a.tolist() if not isinstance(x, str))
                raise DataError(f"{where}: column `{name}`: {bad!r} is neither a number "
                                "column nor a str label")
            out.append((name, labels))
        else:
            raise DataError(f"{where}: column `{name}`: dtype {a.dtype} is not a number or label "
                            "column (float, integer or str)")
    return out


def _split(config: Config) -> Tuple[Any, List[Tuple[str, List[Tuple[str, Any]]]]]:
    """The config with its in-memory tables replaced by their names, and the tables."""
    if not isinstance(config, Mapping):
        if isinstance(config, (str, os.PathLike)):
            return os.fspath(config), []
        raise ConfigError(f"config: a path or a dict, not {type(config).__name__}")
    tables = []
    blocks = config.get("measurements")
    if not isinstance(blocks, (list, tuple)):
        return dict(config), []
    new_blocks = []
    for i, b in enumerate(blocks):
        if isinstance(b, Mapping) and "file" in b and not isinstance(b["file"], (str, os.PathLike)):
            name = f"measurements[{i}].file (array)"
            tables.append((name, _columns(b["file"], name)))
            b = dict(b, file=name)
        new_blocks.append(b)
    return dict(config, measurements=new_blocks), tables


def _base(base_dir: Optional[PathLike]) -> Optional[str]:
    return None if base_dir is None else os.fspath(base_dir)


def check(config: Config, *, plan: Optional[PathLike] = None, target_std: Optional[float] = None,
          base_dir: Optional[PathLike] = None) -> Dict[str, Any]:
    """``kincal check --json``: identifiability and a trial fit (nothing written)."""
    cfg, tables = _split(config)
    return json.loads(_kincal.check(cfg, tables, _base(base_dir),
                                    None if plan is None else os.fspath(plan), target_std))


def calibrate(config: Config, out: Optional[PathLike] = None, *, accept_poor_fit: bool = False,
              base_dir: Optional[PathLike] = None) -> Result:
    """``kincal calibrate``: the same run and numbers. With ``out`` the output set is published
    as the CLI publishes it (atomically; a result not to use goes to ``<out>.failed``); without
    it nothing is written. A result not to use raises ``SolveError`` (``PoorFitError`` for a
    poor fit not accepted) with the result as ``error.result``."""
    cfg, tables = _split(config)
    d = _kincal.calibrate(cfg, tables, _base(base_dir), None if out is None else os.fspath(out),
                          accept_poor_fit)
    result = Result(json.loads(d["report"]), d["robot"], dict(d["files"]), d["dir"],
                    list(d["warnings"]))
    err = d["rejection"]
    if err is not None:
        err.result = result
        raise err
    return result


def simulate(spec: PathLike, out: PathLike) -> Dict[str, Any]:
    """``kincal simulate SPEC --out OUT``: writes the experiment; the ``--json`` summary."""
    return json.loads(_kincal.simulate(os.fspath(spec), os.fspath(out)))


def plan(spec: PathLike, out: Optional[PathLike] = None) -> Dict[str, Any]:
    """``kincal plan SPEC``: plan.json's content; with ``out`` the plan's files too."""
    return json.loads(_kincal.plan(os.fspath(spec), None if out is None else os.fspath(out)))


def score(config: Config, models: Sequence[str], out: Optional[PathLike] = None, *,
          base_dir: Optional[PathLike] = None) -> Dict[str, Any]:
    """``kincal score CONFIG --model M...`` (``NAME=PATH`` or ``PATH``): the ``--json``
    document; with ``out`` its files."""
    if isinstance(models, (str, os.PathLike)):
        models = [models]
    cfg, tables = _split(config)
    return json.loads(_kincal.score(cfg, [os.fspath(m) for m in models], tables, _base(base_dir),
                                    None if out is None else os.fspath(out)))


def cross_validate(config: Config, by: str = "measurement", sweep: Optional[str] = None,
                   out: Optional[PathLike] = None, *,
                   base_dir: Optional[PathLike] = None) -> Dict[str, Any]:
    """``kincal cross-validate CONFIG --by BY [--sweep KEY=a,b]``: crossval.json's content;
    with ``out`` its files (crossval.json, .svg, .html)."""
    cfg, tables = _split(config)
    return json.loads(_kincal.cross_validate(cfg, by, sweep, tables, _base(base_dir),
                                             None if out is None else os.fspath(out)))
