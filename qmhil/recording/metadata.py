"""MCAP metadata records every recording carries besides the scenario: autopilot parameters, clocks, frames."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

__all__ = ["recording_metadata"]


def recording_metadata(sc: Any, *, autopilot_source: str = "scenario.autopilot (in-process mocks: not read back "
                                                            "from a vehicle)") -> dict[str, dict[str, str]]:
    """``autopilot`` (PX4 names where they exist), ``clock`` and ``recording`` metadata for scenario ``sc``.

    A SITL recorder passes the values it read back from each vehicle instead of the scenario's.
    """
    ap = sc.autopilot
    autopilot = {"COM_OF_LOSS_T": repr(float(ap.com_of_loss_t_s)), "COM_OBL_RC_ACT": str(int(ap.com_obl_rc_act)),
                 "source": autopilot_source}
    for f in dataclasses.fields(ap):
        autopilot[f"scenario.{f.name}"] = str(getattr(ap, f.name))
    return {
        "autopilot": autopilot,
        "clock": {
            "log_time": "receive time; in-process: simulated ns since the start of the run",
            "publish_time": "the message's own t_ns (same epoch)",
            "wall_start_unix_ns": str(time.time_ns()),
            "monotonic_resolution_s": repr(time.get_clock_info("perf_counter").resolution),
        },
        "recording": {
            "world_frame": "world = NED (x north, y east, z down), m; quaternions (w, x, y, z) except foxglove.*",
            "foxglove": "/tf foxglove.FrameTransform (object, <vehicle>/base, <vehicle>/ee), /scene "
                        "foxglove.SceneUpdate, both JSON, ~20 Hz",
            "null": "a non-finite float (diverged state) is recorded as null",
            "topics": "qmhil.recording.topics",
        },
    }
