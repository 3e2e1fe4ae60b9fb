"""Studies: a base scenario, axes over any scenario key path, a design, a sample count.

A study file (YAML) names a base scenario (a built-in name or a file, relative to the study
file) and the axes to vary::

    name: a465-robustness
    base: a465-paper
    set: [timing.t_end=25.0]            # overrides applied to the base first (optional)
    design: random                      # product (grids) x samples of the draws: random | lhs
    samples: 100                        # draws per grid point
    seed: 1                             # seed of every draw (same seed, same study)
    timeseries: false                   # also keep each run's time series (columnar)
    axes:
      controller.k_d: {values: [30, 60, 120]}                  # a grid
      controller.K_R: {linspace: [10, 40, 4]}                  # a grid: 4 values from 10 to 40
      model_error.plant.mass: {uniform: [0.8, 1.2], size: 3}   # per-link scale factors
      sensors.seed: {integers: [0, 1000000]}                   # a noise seed per run
      plant.stiffness: {log_uniform: [1.0e6, 1.0e8]}
      sensors.force.noise: {normal: [0.2, 0.02]}

Grid axes (``values``, ``linspace``, ``logspace``, ``range``) form their Cartesian product; at every
grid point the random axes (``uniform``, ``normal``, ``log_uniform``, ``integers``) are drawn
``samples`` times, independently (``design: random``) or as a Latin hypercube over all the random
dimensions (``design: lhs``: each dimension's range cut into ``samples`` equiprobable strata, one
draw in each). Without random axes ``samples`` repeats each grid point (useful only with noise
seeds varied elsewhere; normally leave it 1). All draws are made here, in a fixed order, from
``numpy.random.default_rng(seed)``, before anything runs: the design does not depend on how the
runs are executed.

Every run is a fully resolved :class:`~forcectl.scenario.Scenario`; its identity is the SHA-256 of
its content (name and description excluded), which is what a resumed study skips on. Validation is
as strict as for scenarios: an axis naming an unknown key path, a malformed distribution or a drawn
value the scenario rejects is a :class:`~forcectl.errors.ScenarioError` naming the key.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from forcectl.errors import ScenarioError, StudyError
from forcectl.util.human import duration_text
from forcectl.scenario import Scenario, _problems, folder_name, apply_overrides, builtin_scenarios, load_scenario, set_key

__all__ = ["AxisSpec", "StudySpec", "Study", "RunSpec", "StudySize", "load_study", "builtin_studies", "scenario_key",
           "read_table", "study_size", "MAX_RUNS", "LARGE_RUNS"]

GRID_KINDS = ("values", "linspace", "logspace", "range")
#: the most runs a study may have (its runs are all generated and held before the first one is submitted:
#: about 11 kB and 3.5 ms each on the reference machine, so 1.1 GB and 6 min at the cap)
MAX_RUNS = 100_000
#: studies with more runs than this print their estimate first (``forcectl sweep``)
LARGE_RUNS = 1_000
#: measured (2000 runs of a465-paper): memory per generated run in the process that runs the study
_BYTES_PER_RUN = 11e3
#: generating (drawing and validating) one run
_SECONDS_PER_RUN_BUILD = 3.5e-3
#: disk per run: scenarios/<key>.yaml, its row of runs.parquet (the scenario text too), parts/<key>.parquet
_DISK_PER_RUN = 12e3
#: CPU per sample of a run (loop + reference), as forcectl.sim.preflight's estimate of one run
_SECONDS_PER_SAMPLE = 1.2e-4


RANDOM_KINDS = ("uniform", "normal", "log_uniform", "integers")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class AxisSpec(_Strict):
    """One axis: exactly one of the grid or distribution keys, and an optional vector ``size``."""

    values: list[Any] | None = Field(None, min_length=1, description="grid: these values")
    linspace: list[float] | None = Field(None, description="grid: [start, stop, num] evenly spaced")
    logspace: list[float] | None = Field(None, description="grid: [start, stop, num] geometrically spaced")
    range: list[float] | None = Field(None, description="grid: [start, stop, step], stop excluded")
    uniform: list[float] | None = Field(None, description="draw: U(lo, hi)")
    normal: list[float] | None = Field(None, description="draw: N(mean, std)")
    log_uniform: list[float] | None = Field(None, description="draw: exp(U(ln lo, ln hi))")
    integers: list[int] | None = Field(None, description="draw: an integer in [lo, hi)")
    size: int | None = Field(None, ge=1, description="draw a vector of this many independent values")

    @model_validator(mode="after")
    def _one_kind(self) -> "AxisSpec":
        kinds = [k for k in GRID_KINDS + RANDOM_KINDS if getattr(self, k) is not None]
        if len(kinds) != 1:
            raise ValueError(f"give exactly one of {', '.join(GRID_KINDS + RANDOM_KINDS)} (got {kinds or 'none'})")
        kind = kinds[0]
        v = getattr(self, kind)
        if kind in GRID_KINDS[1:] and (len(v) != 3 or not all(math.isfinite(x) for x in v)):
            raise ValueError(f"{kind} is [start, stop, {'step' if kind == 'range' else 'num'}], three finite "
                             f"numbers (got {v})")
        if kind in ("linspace", "logspace"):
            if v[2] < 1 or v[2] != int(v[2]):
                raise ValueError(f"{kind} is [start, stop, num] with a whole num >= 1 (got {v})")
            if v[2] > MAX_RUNS:
                raise ValueError(f"{kind}: num = {v[2]:.6g} values; a study has at most {MAX_RUNS:,} runs")
            if kind == "logspace" and (v[0] <= 0 or v[1] <= 0):
                raise ValueError(f"logspace needs positive start and stop (got {v})")
        elif kind == "range":
            if v[2] == 0 or not (v[1] - v[0]) / v[2] > 0:
                raise ValueError(f"range is [start, stop, step] with a step toward stop (got {v})")
            if self.grid_count() > MAX_RUNS:
                raise ValueError(f"range: {self.grid_count():.6g} values; a study has at most {MAX_RUNS:,} runs")
        elif kind in RANDOM_KINDS:
            if len(v) != 2 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"{kind} takes two finite numbers (got {v})")
            lo, hi = v
            if kind == "normal" and hi < 0:
                raise ValueError(f"normal is [mean, std] with std >= 0 (got {v})")
            if kind in ("uniform", "integers") and not hi > lo:
                raise ValueError(f"{kind} is [lo, hi] with hi > lo (got {v})")
            if kind == "log_uniform" and not (0 < lo < hi):
                raise ValueError(f"log_uniform is [lo, hi] with 0 < lo < hi (got {v})")
        if self.size is not None and kind not in RANDOM_KINDS:
            raise ValueError("size applies to drawn axes only (a grid axis lists its values)")
        return self

    def grid_count(self) -> float:
        """How many values this grid axis has (1 for a drawn axis), computed without making them."""
        k, v = self.kind, getattr(self, self.kind)
        if k == "values":
            return float(len(v))
        if k in ("linspace", "logspace"):
            return float(v[2])
        if k == "range":
            n = (v[1] - v[0]) / v[2]
            return float(math.ceil(n - 1e-12)) if math.isfinite(n) else math.inf
        return 1.0

    @property
    def kind(self) -> str:
        return next(k for k in GRID_KINDS + RANDOM_KINDS if getattr(self, k) is not None)

    @property
    def is_grid(self) -> bool:
        return self.kind in GRID_KINDS

    def grid_values(self) -> list[Any]:
        k, v = self.kind, getattr(self, self.kind)
        if k == "values":
            return list(v)
        if k == "linspace":
            return [float(x) for x in np.linspace(v[0], v[1], int(v[2]))]
        if k == "logspace":
            return [float(x) for x in np.geomspace(v[0], v[1], int(v[2]))]
        n = int(math.ceil((v[1] - v[0]) / v[2] - 1e-12))
        return [float(v[0] + i * v[2]) for i in range(n)]

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Map uniform draws u ∈ [0, 1) to this distribution by its inverse CDF."""
        from scipy.special import ndtri

        k, (a, b) = self.kind, getattr(self, self.kind)
        if k == "uniform":
            return a + (b - a) * u
        if k == "normal":
            return a + b * ndtri(np.clip(u, 1e-16, 1.0 - 1e-16))
        if k == "log_uniform":
            return np.exp(math.log(a) + (math.log(b) - math.log(a)) * u)
        return np.minimum(np.floor(a + (b - a) * u), b - 1).astype(np.int64)  # integers in [a, b)

    @property
    def dims(self) -> int:
        return 0 if self.is_grid else (self.size or 1)


class FiguresSpec(_Strict):
    """What ``forcectl sweep`` draws (study_figures.py)."""

    axes: list[str] | None = Field(None, min_length=2, max_length=2,
                                   description="the two axes of the success/divergence map (default: the first two)")
    worst: int = Field(3, ge=0, description="time series of this many worst runs (by RMS force error)")


class StudySpec(_Strict):
    """The study file (see the module docstring)."""

    name: str = "study"
    description: str = ""

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        return folder_name(v, "must not be empty (it names the study folder runs/<name>)")
    base: str = Field(description="built-in scenario name or scenario file (relative to the study file)")
    set: list[str] = Field(default_factory=list, description="key.path=value overrides of the base")
    axes: dict[str, AxisSpec] = Field(min_length=1)
    design: Literal["random", "lhs"] = "random"
    samples: int = Field(1, ge=1)
    seed: int = Field(0, ge=0)
    timeseries: bool = Field(False, description="keep every run's time series (timeseries/<key>.parquet)")
    figures: FiguresSpec = FiguresSpec()

    def axis_columns(self) -> list[str]:
        """Table column names of the axes (a vector axis gives ``path[i]`` columns)."""
        cols: list[str] = []
        for path, ax in self.axes.items():
            cols += [f"{path}[{i}]" for i in range(ax.size)] if ax.size else [path]
        return cols

    @model_validator(mode="after")
    def _fig_axes(self) -> "StudySpec":
        for a in self.figures.axes or []:
            if a.split("[")[0] not in self.axes:
                raise ValueError(f"figures.axes: {a!r} is not an axis of this study ({', '.join(self.axes)})")
        return self


def scenario_key(data: dict[str, Any]) -> str:
    """The content hash of a resolved scenario mapping (name and description excluded), 16 hex digits."""
    body = {k: v for k, v in data.items() if k not in ("name", "description")}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class RunSpec:
    """One run of a study: its index, the axis values and the fully resolved scenario."""

    index: int
    values: dict[str, Any]
    scenario: dict[str, Any]
    key: str

    @property
    def yaml(self) -> str:
        from forcectl.scenario import scenario_to_yaml

        return scenario_to_yaml(self.scenario)


def _pyval(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [_pyval(x) for x in v.tolist()]
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    return v


@dataclass
class Study:
    """A validated study: the spec, the resolved base scenario and every run."""

    spec: StudySpec
    base: Scenario
    runs: list[RunSpec] = field(default_factory=list)
    source: str = ""

    @property
    def name(self) -> str:
        return self.spec.name

    def axis_columns(self) -> list[str]:
        """Table column names of the axes (a vector axis gives ``path[i]`` columns)."""
        return self.spec.axis_columns()

    def axis_row(self, run: RunSpec) -> dict[str, Any]:
        row: dict[str, Any] = {}
        for path, ax in self.spec.axes.items():
            v = run.values[path]
            if ax.size:
                for i, x in enumerate(v):
                    row[f"{path}[{i}]"] = x
            else:
                row[path] = v
        return row


def _check_path(base: dict[str, Any], path: str) -> None:
    """An axis path must name a key of the scenario schema (the value is checked per run later)."""
    parts = path.split(".")
    if not path or any(not p for p in parts):
        raise StudyError([(f"axes.{path}", "a key path looks like section.key (dots between names)")])
    from forcectl.scenario import Scenario as _S

    model: Any = _S
    node: Any = base
    for i, p in enumerate(parts):
        where = ".".join(parts[: i + 1])
        fields = getattr(model, "model_fields", None) if model is not None else None
        if fields is not None:
            if p not in fields:
                raise StudyError([(f"axes.{path}", f"unknown key path: {where!r} is not a scenario key "
                                                      f"(known here: {', '.join(fields)})")])
            nxt = node.get(p) if isinstance(node, dict) else None
            model = _submodel(fields[p].annotation, nxt)
            node = nxt
        else:  # free-form mappings (compare.overrides) and values: the scenario validator decides
            return


def _submodel(annotation: Any, value: Any) -> Any:
    """The pydantic model class of a field (the chosen member of a union), or None for a leaf."""
    import typing

    cands: list[Any] = []

    def collect(t: Any) -> None:
        if isinstance(t, type) and issubclass(t, BaseModel):
            cands.append(t)
            return
        for a in typing.get_args(t):
            collect(a)

    collect(annotation)
    if not cands:
        return None
    if len(cands) == 1:
        return cands[0]
    tag = value.get("type") if isinstance(value, dict) else None
    for c in cands:
        f = c.model_fields.get("type")
        if f is not None and tag is not None and f.default == tag:
            return c
        ann = getattr(f, "annotation", None)
        if tag is not None and tag in typing.get_args(ann):
            return c
    return cands[0]


def _resolve_base(spec: StudySpec, folder: Path | None) -> Scenario:
    b = spec.base
    if b not in builtin_scenarios() and folder is not None and not Path(b).is_absolute():
        cand = folder / b
        if cand.is_file():
            b = str(cand)
    try:
        return load_scenario(b, list(spec.set))
    except ScenarioError as exc:
        raise StudyError([(f"base {spec.base}" + (f".{k}" if k else ""), m) for k, m in exc.problems]) from None


@dataclass(frozen=True)
class StudySize:
    """What a study will cost, known before its runs are generated: :func:`study_size`."""

    runs: int
    samples_per_run: int
    cpu_seconds: float
    memory_bytes: float
    disk_bytes: float
    build_seconds: float

    def describe(self, workers: int | None = None) -> str:
        """One line: runs, samples, CPU time (and wall time on ``workers``), memory and disk."""
        wall = f" (about {duration_text(self.cpu_seconds / workers)} on {workers} workers)" if workers else ""
        return (f"{self.runs:,} runs of {self.samples_per_run:,} samples: about {duration_text(self.cpu_seconds)} of "
                f"CPU time{wall}; generating the runs takes about {duration_text(self.build_seconds)} and "
                f"{self.memory_bytes / 1e6:,.0f} MB of memory; about {self.disk_bytes / 1e6:,.0f} MB in the "
                f"study folder")


def study_size(spec: StudySpec, base: Scenario) -> StudySize:
    """The size of ``spec``'s study on ``base`` (the base's run length), computed without generating a run.

    Raises
    ------
    StudyError
        More than :data:`MAX_RUNS` runs (naming the grid sizes and ``samples``).
    """
    counts = {p: a.grid_count() for p, a in spec.axes.items() if a.is_grid}
    runs = float(spec.samples)
    for c in counts.values():
        runs *= c
    if not runs <= MAX_RUNS:
        parts = [f"{p}: {c:,.0f} values" for p, c in counts.items()] + [f"samples: {spec.samples:,}"]
        raise StudyError([("", f"the study would have {runs:.4g} runs ({' x '.join(parts)}); at most {MAX_RUNS:,} "
                               f"are allowed (split it into several studies)")])
    tm = base.timing
    samples = int((tm.t_end - tm.t_start) / tm.T + 1e-9) + 1
    n = int(runs)
    return StudySize(runs=n, samples_per_run=samples, cpu_seconds=n * samples * _SECONDS_PER_SAMPLE,
                     memory_bytes=n * _BYTES_PER_RUN, disk_bytes=n * _DISK_PER_RUN,
                     build_seconds=n * _SECONDS_PER_RUN_BUILD)


def build_study(spec: StudySpec, folder: Path | None = None, source: str = "study",
                announce: Callable[[StudySize], None] | None = None) -> Study:
    """Validate the axes against the base scenario and generate every run (all draws made here).

    ``announce(size)`` is called with the :func:`study_size` before any run is generated (the command
    line prints the estimate of a large study there). A study over :data:`MAX_RUNS` runs raises
    :class:`~forcectl.errors.StudyError` before anything is generated.
    """
    base = _resolve_base(spec, folder)
    base_dict = base.to_dict()
    for path in spec.axes:
        _check_path(base_dict, path)
    try:
        size = study_size(spec, base)
    except StudyError as exc:
        raise StudyError([(source, m) for _, m in exc.problems]) from None
    if announce is not None:
        announce(size)
    grid = [(p, a) for p, a in spec.axes.items() if a.is_grid]
    rand = [(p, a) for p, a in spec.axes.items() if not a.is_grid]
    dims = sum(a.dims for _, a in rand)
    rng = np.random.default_rng(spec.seed)
    combos = list(itertools.product(*[a.grid_values() for _, a in grid])) if grid else [()]
    runs: list[RunSpec] = []
    S = spec.samples
    for combo in combos:
        if dims:
            if spec.design == "lhs":  # one draw in each of S equiprobable strata, per dimension
                U = (np.argsort(rng.random((dims, S)), axis=1).T + rng.random((S, dims))) / S
            else:
                U = rng.random((S, dims))
        for s in range(S):
            values: dict[str, Any] = {p: _pyval(v) for (p, _), v in zip(grid, combo)}
            j = 0
            for p, a in rand:
                d = a.dims
                x = a.from_unit(U[s, j:j + d])
                j += d
                values[p] = _pyval(x) if a.size else _pyval(x[0])
            runs.append(_make_run(len(runs), values, base_dict, spec, source))
    return Study(spec=spec, base=base, runs=runs, source=source)


def _make_run(index: int, values: dict[str, Any], base: dict[str, Any], spec: StudySpec, source: str) -> RunSpec:
    data = json.loads(json.dumps(base))  # a deep copy of plain data
    for path, v in values.items():  # a section's type switched drops the old type's keys (scenario.set_key)
        try:
            set_key(data, path, v)
        except ScenarioError as exc:
            raise StudyError([(f"axes.{path}", m) for _, m in exc.problems]) from None
    data["name"] = f"{spec.name}-{index:05d}"
    data["description"] = (f"run {index} of study {spec.name}: "
                           + ", ".join(f"{k}={v}" for k, v in values.items()))
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        probs = _problems(exc)
        raise StudyError([(f"axes: run {index} ({', '.join(f'{k}={v}' for k, v in values.items())}): {k}", m)
                             for k, m in probs]) from None
    resolved = sc.to_dict()
    return RunSpec(index=index, values=values, scenario=resolved, key=scenario_key(resolved))


def builtin_studies() -> list[str]:
    root = resources.files("forcectl") / "studies"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def study_text(spec: str | Path) -> tuple[str, str, Path | None]:
    """(text, source, folder) of a built-in study name or a study file."""
    s = str(spec)
    if s in builtin_studies():
        return (resources.files("forcectl") / "studies" / f"{s}.yaml").read_text(), s, None
    p = Path(s)
    if not p.exists():
        raise StudyError([("", f"no study file {s!r} and no built-in study of that name "
                                  f"(built-ins: {', '.join(builtin_studies())})")])
    from forcectl.util.yamlio import read_text

    return read_text(p, "study", lambda m: StudyError([("", m)])), str(p), p.parent


def load_study(spec: str | Path, overrides: list[str] | None = None,
               announce: Callable[[StudySize], None] | None = None) -> Study:
    """Load and validate a built-in study by name or a study file; ``overrides`` (``key=value``)
    apply to the study mapping (e.g. ``samples=10``); ``announce``: see :func:`build_study`."""
    from forcectl.util.yamlio import load

    text, source, folder = study_text(spec)
    data = load(text, source, lambda m: StudyError([("", m)]))  # a key given twice is refused, naming both lines
    if not isinstance(data, dict):
        raise StudyError([("", f"{source}: a study must be a mapping (got {type(data).__name__})")])
    if overrides:
        data = apply_overrides(data, overrides)
    try:
        st = StudySpec.model_validate(data)
    except ValidationError as exc:
        raise StudyError([(f"{source}: {k}" if k else source, m) for k, m in _study_problems(exc)]) from None
    return build_study(st, folder, source, announce)


def _study_problems(exc: ValidationError) -> list[tuple[str, str]]:
    out = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-"))
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"].removeprefix("Value error, ")
        out.append((loc, msg))
    return out


def read_table(folder: str | Path):
    """The ``runs.parquet`` of a study folder as a pandas DataFrame."""
    import pandas as pd

    return pd.read_parquet(Path(folder) / "runs.parquet")
