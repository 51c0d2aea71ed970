"""Open a vehicle log by its form: a PX4 ULog, an ArduPilot DataFlash log or a rosbag2 bag.

Apart from :mod:`.vehicle_log` so that the readers, which build on that module, are not
imported by it (no import cycle); each reader's library (pyulog, pymavlink, rosbags) loads
only when a log of its kind is opened.
"""

from __future__ import annotations

import os
import pathlib

from .vehicle_log import VehicleLog


def open_vehicle_log(path: str | os.PathLike) -> VehicleLog:
    """Open a ULog (``.ulg``), a DataFlash log (``.bin``) or a rosbag2 bag by its form."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if suffix == '.ulg':
        from .ulog import ULogLog
        return ULogLog(path)
    if suffix == '.bin':
        from .dataflash import DataFlashLog
        return DataFlashLog(path)
    from .bag_series import BagLog
    return BagLog(path)


def is_vehicle_log(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a ULog or a DataFlash log by its suffix."""
    return pathlib.Path(path).suffix.lower() in ('.ulg', '.bin')
