"""The trajectory data format: per-run metadata plus depth samples, as CSV or netCDF.

A dataset holds any number of runs. Per run (SI units): `run_id`, `A` (m), `f` (Hz), `h0` (m),
`R` (m), `rho_m` (kg/m^3), `mu` (bed friction, 1; empty/NaN when unknown), `H` (bed depth, m;
empty/NaN means the model's default), `source` (`dem`, `synthetic`, `digitised`, `experiment`, ...)
and `provenance` (free text, e.g. JSON). Samples: `run_id`, `t` (s, strictly increasing within a
run), `h` (m, depth of the AO centre below the free surface) and optionally `sigma` (m, per-point
standard deviation).

- **CSV**: a directory with `runs.csv` and `samples.csv`. A header may state units in brackets,
  `A [m]`; stated units must be the SI unit listed above.
- **netCDF**: one file with dimensions `run` and `obs`; run variables on `run`, samples on `obs`
  with `run` (index of the run) — see `to_netcdf`. Variables carry `units` attributes, which are
  checked on load.

Dataset attributes (e.g. `truth` for synthetic data, as JSON) survive both formats: in CSV they go
to `attrs.json` beside the two tables.

Every loader validates and raises `DataError` naming the file, the row (1-based, header = row 1)
and the field. A run's `h0` is its depth at t = 0: where a run has a sample at t = 0, the two may
differ by at most `H0_TOLERANCE` (or 3 sigma of that sample, where larger), a digitising error, not
a different start.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np

from ._atomic import atomic_path as atomic_path
from ._atomic import write_text as write_text

__all__ = ["DataError", "Run", "TrajectorySet", "load", "save", "load_webplotdigitizer", "atomic_path", "write_text"]

RUN_FIELDS = {  # name: (unit, required, kind)
    "run_id": ("", True, str),
    "A": ("m", True, float),
    "f": ("Hz", True, float),
    "h0": ("m", True, float),
    "R": ("m", True, float),
    "rho_m": ("kg/m^3", True, float),
    "mu": ("1", False, float),
    "H": ("m", False, float),
    "source": ("", False, str),
    "provenance": ("", False, str),
}
SAMPLE_FIELDS = {
    "run_id": ("", True, str),
    "t": ("s", True, float),
    "h": ("m", True, float),
    "sigma": ("m", False, float),
}
FORMAT_VERSION = "sinkrise-trajectories-1"


class DataError(ValueError):
    """A data file is missing, malformed or holds unphysical values; the message names the file,
    row and field."""


@dataclasses.dataclass
class Run:
    """One run: metadata and its samples (`t`, `h`, optional `sigma`)."""

    run_id: str
    A: float
    f: float
    h0: float
    R: float
    rho_m: float
    t: np.ndarray
    h: np.ndarray
    sigma: np.ndarray | None = None
    mu: float = math.nan
    H: float = math.nan
    source: str = ""
    provenance: str = ""

    @property
    def design_point(self) -> tuple[float, float]:
        """(A in m, f in Hz) rounded to 0.1 mm and 0.1 mHz: the key that matches runs of the same
        point across data sets (a replicate and its training run, a paper-box run and its lab run)."""
        return round(float(self.A), 4), round(float(self.f), 4)


@dataclasses.dataclass
class TrajectorySet:
    """A list of `Run`s plus dataset attributes (`attrs`, JSON-serialisable)."""

    runs: list[Run]
    attrs: dict = dataclasses.field(default_factory=dict)

    def __len__(self):
        return len(self.runs)

    def __getitem__(self, key):
        if isinstance(key, str):
            for r in self.runs:
                if r.run_id == key:
                    return r
            raise KeyError(key)
        return self.runs[key]

    def subset(self, run_ids) -> TrajectorySet:
        keep = set(run_ids)
        return TrajectorySet([r for r in self.runs if r.run_id in keep], dict(self.attrs))

    def validate(self, where: str = "<memory>") -> TrajectorySet:
        ids = [r.run_id for r in self.runs]
        if not self.runs:
            raise DataError(f"{where}: no runs")
        if len(set(ids)) != len(ids):
            dup = next(i for i in ids if ids.count(i) > 1)
            raise DataError(f"{where}: run_id {dup!r} appears more than once")
        for r in self.runs:
            _check_run(r, where)
        return self


def _check_value(where, row, field, value, low=0.0, high=math.inf, allow_nan=False, closed_low=False):
    if allow_nan and (value is None or (isinstance(value, float) and math.isnan(value))):
        return
    ok = isinstance(value, (int, float)) and math.isfinite(value)
    ok = ok and (value >= low if closed_low else value > low) and value < high
    if not ok:
        lo = "[" if closed_low else "("
        raise DataError(
            f"{where}: row {row}: field `{field}` must be a finite number in {lo}{low:g}, {high:g}), got {value!r}"
        )


H0_TOLERANCE = 0.005  # m: the largest |h(t = 0) - h0| a run may have (module docstring)


def _check_run(r: Run, where: str, row="-"):
    _check_value(where, row, "A", r.A)
    _check_value(where, row, "f", r.f)
    _check_value(where, row, "R", r.R)
    _check_value(where, row, "rho_m", r.rho_m)
    _check_value(where, row, "mu", r.mu, allow_nan=True, closed_low=True)
    _check_value(where, row, "H", r.H, low=2 * r.R, allow_nan=True)
    high = r.H - r.R if math.isfinite(r.H) else math.inf
    _check_value(where, row, "h0", r.h0, low=r.R, high=high)
    t, h = np.asarray(r.t, float), np.asarray(r.h, float)
    if t.size == 0:
        raise DataError(f"{where}: run {r.run_id!r} has no samples")
    if t.shape != h.shape:
        raise DataError(f"{where}: run {r.run_id!r}: `t` and `h` differ in length")
    if not np.all(np.isfinite(t)) or np.any(t < 0):
        raise DataError(f"{where}: run {r.run_id!r}: field `t` must be finite and >= 0 s")
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0)) + 1
        raise DataError(f"{where}: run {r.run_id!r}: field `t` must increase strictly (sample {k + 1}: {t[k]:g} s)")
    if not np.all(np.isfinite(h)) or np.any(h <= 0):
        k = int(np.argmax(~np.isfinite(h) | (h <= 0)))
        raise DataError(f"{where}: run {r.run_id!r}: field `h` must be a finite depth > 0 m (sample {k + 1}: {h[k]!r})")
    if math.isfinite(r.H) and np.any(h >= r.H):
        k = int(np.argmax(h >= r.H))
        raise DataError(f"{where}: run {r.run_id!r}: field `h` must be a depth in (0, H = {r.H:g}) m "
                        f"(sample {k + 1}: {h[k]:g} m)")  # fmt: skip
    if r.sigma is not None:
        s = np.asarray(r.sigma, float)
        if s.shape != t.shape or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise DataError(f"{where}: run {r.run_id!r}: field `sigma` must be finite and > 0 m for every sample")
    if t[0] == 0.0:
        tol = H0_TOLERANCE if r.sigma is None else max(H0_TOLERANCE, 3.0 * float(np.asarray(r.sigma, float)[0]))
        if abs(h[0] - r.h0) > tol:
            raise DataError(f"{where}: run {r.run_id!r}: `h0` = {r.h0:g} m but its depth at t = 0 is {h[0]:g} m; "
                            f"h0 is the depth at t = 0 (they may differ by at most {tol:g} m)")  # fmt: skip


# ---------------------------------------------------------------- CSV


def _parse_header(path, header, fields):
    names = []
    for col in header:
        col = col.strip()
        unit = None
        if "[" in col and col.endswith("]"):
            col, unit = col[:-1].split("[", 1)
            col, unit = col.strip(), unit.strip()
        if col not in fields:
            raise DataError(f"{path}: row 1: unknown column `{col}` (expected {', '.join(fields)})")
        expected = fields[col][0]
        if unit is not None and unit != expected:
            raise DataError(f"{path}: row 1: field `{col}` is in {unit!r}; sinkrise expects SI: {expected!r}")
        names.append(col)
    for name, (_, required, _) in fields.items():
        if required and name not in names:
            raise DataError(f"{path}: row 1: required column `{name}` is missing")
    return names


def _read_table(path: Path, fields):
    if not path.exists():
        raise DataError(f"{path}: file not found")
    with open(path, newline="") as fh:
        rows = [row for row in csv.reader(fh) if row and not row[0].lstrip().startswith("#")]
    if not rows:
        raise DataError(f"{path}: empty file")
    names = _parse_header(path, rows[0], fields)
    out = []
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(names):
            raise DataError(f"{path}: row {i}: expected {len(names)} fields, got {len(row)}")
        rec = {}
        for name, text in zip(names, row):
            kind = fields[name][2]
            text = text.strip()
            if kind is float:
                if text == "" and not fields[name][1]:
                    rec[name] = math.nan
                    continue
                try:
                    rec[name] = float(text)
                except ValueError:
                    raise DataError(f"{path}: row {i}: field `{name}` is not a number: {text!r}") from None
                if not math.isfinite(rec[name]) and fields[name][1]:
                    raise DataError(f"{path}: row {i}: field `{name}` must be finite, got {text!r}")
            else:
                rec[name] = text
        out.append((i, rec))
    return out


def _load_csv(directory: Path) -> TrajectorySet:
    runs_path, samples_path = directory / "runs.csv", directory / "samples.csv"
    meta = _read_table(runs_path, RUN_FIELDS)
    samples = _read_table(samples_path, SAMPLE_FIELDS)
    by_run: dict[str, list] = {}
    for i, rec in samples:
        by_run.setdefault(rec["run_id"], []).append((i, rec))
    known = {rec["run_id"] for _, rec in meta}
    for rid, recs in by_run.items():
        if rid not in known:
            raise DataError(f"{samples_path}: row {recs[0][0]}: field `run_id` {rid!r} is not in {runs_path.name}")
    runs = []
    for i, rec in meta:
        recs = by_run.get(rec["run_id"], [])
        if not recs:
            raise DataError(f"{runs_path}: row {i}: run {rec['run_id']!r} has no samples in {samples_path.name}")
        H = rec.get("H", math.nan)
        for j, s in recs:
            _check_value(samples_path, j, "h", s["h"], high=H if math.isfinite(H) else math.inf)
            _check_value(samples_path, j, "t", s["t"], closed_low=True)
            if "sigma" in s:
                _check_value(samples_path, j, "sigma", s["sigma"], allow_nan=False)
        sig = np.array([s["sigma"] for _, s in recs]) if "sigma" in recs[0][1] else None
        run = Run(
            run_id=rec["run_id"], A=rec["A"], f=rec["f"], h0=rec["h0"], R=rec["R"], rho_m=rec["rho_m"],
            mu=rec.get("mu", math.nan), H=rec.get("H", math.nan), source=rec.get("source", ""),
            provenance=rec.get("provenance", ""), t=np.array([s["t"] for _, s in recs]),
            h=np.array([s["h"] for _, s in recs]), sigma=sig,
        )  # fmt: skip
        _check_run(run, runs_path, row=i)
        runs.append(run)
    attrs_path = directory / "attrs.json"
    attrs = json.loads(attrs_path.read_text()) if attrs_path.exists() else {}
    return TrajectorySet(runs, attrs).validate(str(directory))


def _write_csv(ts: TrajectorySet, directory: Path) -> None:
    """The three files are written to temporaries and moved into place together at the end, so
    a failure half way (a run without `sigma`) leaves the old dataset whole."""
    with contextlib.ExitStack() as stack:
        runs_tmp, samples_tmp, attrs_tmp = (stack.enter_context(atomic_path(directory / name))
                                            for name in ("runs.csv", "samples.csv", "attrs.json"))  # fmt: skip
        with open(runs_tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow([f"{k} [{u}]" if u else k for k, (u, _, _) in RUN_FIELDS.items()])
            for r in ts.runs:
                w.writerow([r.run_id, repr(r.A), repr(r.f), repr(r.h0), repr(r.R), repr(r.rho_m),
                            "" if math.isnan(r.mu) else repr(r.mu), "" if math.isnan(r.H) else repr(r.H),
                            r.source, r.provenance])  # fmt: skip
        has_sigma = any(r.sigma is not None for r in ts.runs)
        with open(samples_tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["run_id", "t [s]", "h [m]"] + (["sigma [m]"] if has_sigma else []))
            for r in ts.runs:
                for k in range(len(r.t)):
                    row = [r.run_id, repr(float(r.t[k])), repr(float(r.h[k]))]
                    if has_sigma:
                        if r.sigma is None:
                            raise DataError(f"run {r.run_id!r}: `sigma` must be given for every run or none")
                        row.append(repr(float(r.sigma[k])))
                    w.writerow(row)
        attrs_tmp.write_text(json.dumps(ts.attrs, indent=1))


# ---------------------------------------------------------------- netCDF


def _to_xarray(ts: TrajectorySet):
    import xarray as xr

    n_obs = [len(r.t) for r in ts.runs]
    run_index = np.repeat(np.arange(len(ts.runs)), n_obs)
    cat = {k: np.concatenate([np.asarray(getattr(r, k), float) for r in ts.runs]) for k in ("t", "h")}
    data = {
        name: ("run", np.array([getattr(r, name) for r in ts.runs], dtype=float), {"units": RUN_FIELDS[name][0]})
        for name in ("A", "f", "h0", "R", "rho_m", "mu", "H")
    }
    data["source"] = ("run", np.array([r.source for r in ts.runs], dtype=str))
    data["provenance"] = ("run", np.array([r.provenance for r in ts.runs], dtype=str))
    data["run"] = ("obs", run_index)
    data["t"] = ("obs", cat["t"], {"units": "s"})
    data["h"] = ("obs", cat["h"], {"units": "m"})
    if any(r.sigma is not None for r in ts.runs):
        if any(r.sigma is None for r in ts.runs):
            raise DataError("`sigma` must be given for every run or none")
        data["sigma"] = ("obs", np.concatenate([r.sigma for r in ts.runs]), {"units": "m"})
    attrs = {"format": FORMAT_VERSION, "attrs_json": json.dumps(ts.attrs)}
    return xr.Dataset(data, coords={"run_id": ("run", np.array([r.run_id for r in ts.runs], dtype=str))}, attrs=attrs)


def _load_netcdf(path: Path) -> TrajectorySet:
    import xarray as xr

    try:
        ds = xr.open_dataset(path, engine="h5netcdf")
    except Exception as e:  # noqa: BLE001 -- any reader failure is a malformed file to the user
        raise DataError(f"{path}: not a readable netCDF file ({type(e).__name__}: {e})") from None
    with ds:
        for name in ("run_id", "A", "f", "h0", "R", "rho_m", "run", "t", "h"):
            if name not in ds.variables:
                raise DataError(f"{path}: variable `{name}` is missing")
        for name, (unit, _, kind) in {**RUN_FIELDS, **SAMPLE_FIELDS}.items():
            if kind is float and name in ds.variables and ds[name].attrs.get("units", unit) != unit:
                raise DataError(f"{path}: field `{name}` is in {ds[name].attrs['units']!r}; expected {unit!r}")
        run_idx = ds["run"].values.astype(int)
        ids = [str(x) for x in ds["run_id"].values]
        if run_idx.size and (run_idx.min() < 0 or run_idx.max() >= len(ids)):
            bad = int(np.argmax((run_idx < 0) | (run_idx >= len(ids))))
            raise DataError(f"{path}: row {bad + 1} of `obs`: field `run` refers to no run")
        sigma = ds["sigma"].values if "sigma" in ds else None

        def get(name, i, default):
            return ds[name].values[i].item() if name in ds else default

        runs = []
        for i, rid in enumerate(ids):
            sel = run_idx == i
            runs.append(
                Run(
                    run_id=rid,
                    A=float(ds["A"].values[i]),
                    f=float(ds["f"].values[i]),
                    h0=float(ds["h0"].values[i]),
                    R=float(ds["R"].values[i]),
                    rho_m=float(ds["rho_m"].values[i]),
                    mu=float(get("mu", i, math.nan)),
                    H=float(get("H", i, math.nan)),
                    source=str(get("source", i, "")),
                    provenance=str(get("provenance", i, "")),
                    t=ds["t"].values[sel],
                    h=ds["h"].values[sel],
                    sigma=None if sigma is None else sigma[sel],
                )  # fmt: skip
            )
        attrs = json.loads(ds.attrs.get("attrs_json", "{}"))
    return TrajectorySet(runs, attrs).validate(str(path))


# ---------------------------------------------------------------- public


def load(path: str | os.PathLike) -> TrajectorySet:
    """Load a dataset: a `.nc` file, or a directory (or its `runs.csv`) in the CSV layout."""
    path = Path(path)
    if path.suffix == ".nc":
        if not path.exists():
            raise DataError(f"{path}: file not found")
        return _load_netcdf(path)
    if path.name == "runs.csv":
        path = path.parent
    if path.is_dir():
        return _load_csv(path)
    raise DataError(f"{path}: not a dataset (a .nc file or a directory with runs.csv and samples.csv)")


def save(ts: TrajectorySet, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write `ts` to `path` (`.nc` file, else a CSV directory), atomically; refuses to overwrite
    an existing dataset unless `overwrite`."""
    ts.validate()
    path = Path(path)
    exists = path.exists() and (path.suffix == ".nc" or (path / "runs.csv").exists())
    if exists and not overwrite:
        raise FileExistsError(f"refusing to overwrite existing {path} (use --force / overwrite=True)")
    if path.suffix == ".nc":
        with atomic_path(path) as tmp:
            _to_xarray(ts).to_netcdf(tmp, engine="h5netcdf")
    else:
        _write_csv(ts, path)
    return path


def load_webplotdigitizer(path: str | os.PathLike, runs: list[dict], source: str = "digitised") -> TrajectorySet:
    """Read a WebPlotDigitizer CSV export of one plot into the trajectory format.

    WebPlotDigitizer's "Export all data" CSV has one pair of columns per series: a first header row
    with the series names (each followed by an empty cell) and a second with `X,Y`; short series
    leave trailing cells empty. Give, for each series in order, a dict with `A`, `f`, `h0`, `R`,
    `rho_m` (and optionally `run_id`, `mu`, `H`, `provenance`, `t_scale`, `h_scale` to convert the
    axes to s and m). Points are sorted by t; exact duplicates in t are averaged.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: file not found")
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if len(rows) < 3:
        raise DataError(f"{path}: expected two header rows (series names, X/Y) and data")
    names = [c.strip() for c in rows[0][0::2]]
    n_series = len([c for c in names if c])
    if n_series != len(runs):
        raise DataError(f"{path}: row 1: {n_series} series in the file but {len(runs)} run descriptions given")
    out = []
    for k, spec in enumerate(runs):
        pts = []
        for i, row in enumerate(rows[2:], start=3):
            cells = row[2 * k : 2 * k + 2]
            if len(cells) < 2 or not cells[0].strip() and not cells[1].strip():
                continue
            try:
                x, y = float(cells[0]), float(cells[1])
            except ValueError:
                raise DataError(f"{path}: row {i}: series {names[k]!r}: non-numeric point {cells!r}") from None
            pts.append((x * spec.get("t_scale", 1.0), y * spec.get("h_scale", 1.0)))
        if not pts:
            raise DataError(f"{path}: series {names[k]!r} has no points")
        pts.sort()
        t = np.array([p[0] for p in pts])
        h = np.array([p[1] for p in pts])
        ut, inv = np.unique(t, return_inverse=True)
        hu = np.bincount(inv, weights=h) / np.bincount(inv)
        for key in ("A", "f", "h0", "R", "rho_m"):
            if key not in spec:
                raise DataError(f"{path}: series {names[k]!r}: run description lacks `{key}`")
        out.append(
            Run(
                run_id=spec.get("run_id", names[k]),
                A=float(spec["A"]),
                f=float(spec["f"]),
                h0=float(spec["h0"]),
                R=float(spec["R"]),
                rho_m=float(spec["rho_m"]),
                mu=float(spec.get("mu", math.nan)),
                H=float(spec.get("H", math.nan)),
                source=source,
                provenance=spec.get("provenance", str(path.name)),
                t=ut - min(0.0, ut[0]),
                h=hu,
            )  # fmt: skip
        )
    return TrajectorySet(out).validate(str(path))
