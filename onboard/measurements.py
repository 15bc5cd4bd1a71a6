"""The measurement set: one in-memory type for what the cluster measured, and its JSON form.

Scenarios, tlog extraction and imports produce it; the estimators consume it.
Reading validates everything and names the first bad field in a
:class:`MeasurementSetError`, so a bad file never reaches the numerics.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .estimation.geometry import Geometry, PathLossModel
from .estimation.methods import Mission
from .estimation.samples import UavSamples


class MeasurementSetError(ValueError):
    """A measurement set that cannot be used; ``field`` names where, as in ``uavs[2].samples[0].rss_dbm``."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass(frozen=True)
class Origin:
    """Where ENU (0, 0, 0) is."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, eq=False)
class FlightPlan:
    """The waypoints a UAV flies through, at a constant ground speed."""

    waypoints_enu_m: np.ndarray
    speed_m_s: float


@dataclass(eq=False)
class MeasurementSet:
    geometry: Geometry
    model: PathLossModel
    uavs: list[UavSamples]
    origin: Origin | None = None
    truth_enu_m: np.ndarray | None = None
    plans: dict[int, FlightPlan] = field(default_factory=dict)

    @property
    def mission(self) -> Mission:
        return Mission.of(self.geometry, self.model, self.uavs)

    @property
    def truth_estimated_m(self) -> np.ndarray | None:
        """The truth in the estimated coordinates (``tau`` of them)."""
        return None if self.truth_enu_m is None else self.truth_enu_m[: self.geometry.tau]

    def to_json(self) -> dict[str, Any]:
        g = self.geometry
        out: dict[str, Any] = {"frame": "enu"}
        if self.origin is not None:
            out["origin"] = {"lat_deg": self.origin.lat_deg, "lon_deg": self.origin.lon_deg, "alt_m": self.origin.alt_m}
        out["model"] = {"p0_dbm": self.model.p0_dbm, "d0_m": self.model.d0_m}
        if g.target_alt_m is not None:
            out["target_alt_m"] = g.target_alt_m
        out["aoi"] = {"min_enu_m": list(map(float, g.aoi_min_enu_m)), "max_enu_m": list(map(float, g.aoi_max_enu_m))}
        uavs = []
        for u in self.uavs:
            entry: dict[str, Any] = {"id": u.uav_id, "gamma": float(u.gamma), "rss_var_db2": float(u.rss_var_db2)}
            plan = self.plans.get(u.uav_id)
            if plan is not None:
                entry["waypoints_enu_m"] = plan.waypoints_enu_m.tolist()
                entry["speed_m_s"] = plan.speed_m_s
            entry["samples"] = [
                {"t_s": float(t), "enu_m": p.tolist(), "rss_dbm": float(r)}
                for t, p, r in zip(u.t_s, u.enu_m, u.rss_dbm)
            ]
            uavs.append(entry)
        out["uavs"] = uavs
        if self.truth_enu_m is not None:
            out["truth"] = {"target_enu_m": self.truth_enu_m.tolist()}
        return out

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=1, allow_nan=False)


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MeasurementSetError(where, f"expected a number, got {type(value).__name__}")
    try:
        x = float(value)
    except OverflowError:
        # json reads a long integer literal as an int that no float can hold.
        raise MeasurementSetError(where, "must be finite, got an integer too large for a float") from None
    if not math.isfinite(x):
        raise MeasurementSetError(where, f"must be finite, got {value}")
    return x


def _positive(value: Any, where: str) -> float:
    x = _number(value, where)
    if x <= 0.0:
        raise MeasurementSetError(where, f"must be positive, got {x:g}")
    return x


def _vector(value: Any, where: str, length: int | tuple[int, ...]) -> np.ndarray:
    lengths = (length,) if isinstance(length, int) else length
    if not isinstance(value, list):
        raise MeasurementSetError(where, f"expected a list of numbers, got {type(value).__name__}")
    if len(value) not in lengths:
        raise MeasurementSetError(where, f"expected {' or '.join(map(str, lengths))} elements, got {len(value)}")
    return np.array([_number(v, f"{where}[{k}]") for k, v in enumerate(value)])


def _object(doc: Any, where: str) -> dict:
    if not isinstance(doc, dict):
        raise MeasurementSetError(where, f"expected an object, got {type(doc).__name__}")
    return doc


def _get(doc: dict, key: str, where: str) -> Any:
    if key not in doc:
        raise MeasurementSetError(f"{where}.{key}" if where else key, "missing")
    return doc[key]


def from_json(doc: Any) -> MeasurementSet:
    """Validate a parsed JSON document and build the measurement set."""
    doc = _object(doc, "(top level)")
    frame = _get(doc, "frame", "")
    if frame != "enu":
        raise MeasurementSetError("frame", f"only 'enu' is supported, got {frame!r}")

    origin = None
    if "origin" in doc:
        o = _object(doc["origin"], "origin")
        lat = _number(_get(o, "lat_deg", "origin"), "origin.lat_deg")
        lon = _number(_get(o, "lon_deg", "origin"), "origin.lon_deg")
        if not -90.0 <= lat <= 90.0:
            raise MeasurementSetError("origin.lat_deg", f"must be within [-90, 90], got {lat:g}")
        if not -180.0 <= lon <= 180.0:
            raise MeasurementSetError("origin.lon_deg", f"must be within [-180, 180], got {lon:g}")
        origin = Origin(lat, lon, _number(o.get("alt_m", 0.0), "origin.alt_m"))

    m = _object(_get(doc, "model", ""), "model")
    model = PathLossModel(
        p0_dbm=_number(_get(m, "p0_dbm", "model"), "model.p0_dbm"),
        d0_m=_positive(m.get("d0_m", 1.0), "model.d0_m"),
    )

    target_alt_m = _number(doc["target_alt_m"], "target_alt_m") if "target_alt_m" in doc else None
    tau = 2 if target_alt_m is not None else 3
    a = _object(_get(doc, "aoi", ""), "aoi")
    lo = _vector(_get(a, "min_enu_m", "aoi"), "aoi.min_enu_m", tau)
    hi = _vector(_get(a, "max_enu_m", "aoi"), "aoi.max_enu_m", tau)
    for k in range(tau):
        if not hi[k] > lo[k]:
            raise MeasurementSetError(
                f"aoi.max_enu_m[{k}]", f"the AOI is empty: max {hi[k]:g} does not exceed min {lo[k]:g}"
            )
    geometry = Geometry(tuple(lo), tuple(hi), target_alt_m)

    raw_uavs = _get(doc, "uavs", "")
    if not isinstance(raw_uavs, list) or not raw_uavs:
        raise MeasurementSetError("uavs", "expected a non-empty list of UAVs")
    uavs, plans, seen = [], {}, set()
    for i, raw in enumerate(raw_uavs):
        where = f"uavs[{i}]"
        u = _object(raw, where)
        uid = _get(u, "id", where)
        if isinstance(uid, bool) or not isinstance(uid, int) or not 1 <= uid <= 255:
            raise MeasurementSetError(f"{where}.id", f"expected an integer from 1 to 255, got {uid!r}")
        if uid in seen:
            raise MeasurementSetError(f"{where}.id", f"duplicate UAV id {uid}")
        seen.add(uid)
        gamma = _positive(_get(u, "gamma", where), f"{where}.gamma")
        var = _positive(_get(u, "rss_var_db2", where), f"{where}.rss_var_db2")
        samples = _get(u, "samples", where)
        if not isinstance(samples, list):
            raise MeasurementSetError(f"{where}.samples", f"expected a list, got {type(samples).__name__}")
        if len(samples) < tau + 1:
            raise MeasurementSetError(
                f"{where}.samples", f"need at least {tau + 1} samples to estimate {tau} coordinates, got {len(samples)}"
            )
        t, pos, rss = [], [], []
        for j, raw_s in enumerate(samples):
            sw = f"{where}.samples[{j}]"
            s = _object(raw_s, sw)
            t.append(_number(_get(s, "t_s", sw), f"{sw}.t_s"))
            pos.append(_vector(_get(s, "enu_m", sw), f"{sw}.enu_m", 3))
            rss.append(_number(_get(s, "rss_dbm", sw), f"{sw}.rss_dbm"))
        uavs.append(UavSamples(uid, np.array(t), np.array(pos), np.array(rss), gamma, var))
        if "waypoints_enu_m" in u:
            wps = u["waypoints_enu_m"]
            if not isinstance(wps, list) or len(wps) < 2:
                raise MeasurementSetError(f"{where}.waypoints_enu_m", "expected a list of at least 2 positions")
            points = np.array([_vector(w, f"{where}.waypoints_enu_m[{k}]", 3) for k, w in enumerate(wps)])
            speed = _positive(_get(u, "speed_m_s", where), f"{where}.speed_m_s")
            plans[uid] = FlightPlan(points, speed)

    truth = None
    if "truth" in doc:
        tr = _object(doc["truth"], "truth")
        truth = _vector(_get(tr, "target_enu_m", "truth"), "truth.target_enu_m", 3)
    return MeasurementSet(geometry, model, uavs, origin, truth, plans)


def loads(text: str) -> MeasurementSet:
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError) as exc:
        # JSONDecodeError, but also the int digit limit and too-deep nesting, which json raises as such.
        raise MeasurementSetError("(file)", f"not valid JSON: {exc}") from None
    return from_json(doc)


def load(path: str | Path) -> MeasurementSet:
    """Read a measurement set from ``path``; ``-`` reads standard input."""
    try:
        text = sys.stdin.read() if str(path) == "-" else Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise MeasurementSetError("(file)", f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise MeasurementSetError("(file)", f"cannot read {path}: not UTF-8 text (byte {exc.start})") from None
    return loads(text)


def dump(mset: MeasurementSet, path: str | Path) -> None:
    """Write ``mset`` to ``path``; ``-`` writes standard output."""
    text = mset.dumps() + "\n"
    if str(path) == "-":
        sys.stdout.write(text)
    else:
        Path(path).write_text(text)
