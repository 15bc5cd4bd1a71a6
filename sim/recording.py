"""Record a scenario's vehicles into tlogs, and find the tlogs of a recording again.

A recording is a folder with ``uav<ID>.tlog`` per UAV and ``mission.json``, the
scenario the vehicles flew: what every node knows before take-off (AOI, model,
each UAV's plan and radio), and the truth when there is one.
"""

from __future__ import annotations

import re
from pathlib import Path

from onboard.measurements import MeasurementSet, dump

from .frames import write_tlog
from .vehicle import SimulatedVehicle, VehicleTiming

MISSION_FILE = "mission.json"
_TLOG = re.compile(r"uav(\d+)\.tlog$")


def tlog_path(folder: str | Path, uav_id: int) -> Path:
    return Path(folder) / f"uav{uav_id}.tlog"


def record(mset: MeasurementSet, folder: str | Path, timing: VehicleTiming = VehicleTiming()) -> dict[int, int]:
    """Write every UAV's tlog and the mission; returns frames written per UAV."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    counts = {u.uav_id: write_tlog(tlog_path(folder, u.uav_id), SimulatedVehicle(mset, u.uav_id, timing).frames())
              for u in mset.uavs}
    dump(mset, folder / MISSION_FILE)
    return counts


def tlogs_in(folder: str | Path) -> dict[int, Path]:
    """``uav<ID>.tlog`` files of a folder by UAV id."""
    found = {}
    for p in sorted(Path(folder).iterdir()):
        m = _TLOG.match(p.name)
        if m:
            found[int(m.group(1))] = p
    return found
