"""Closed loop with ArduCopter SITL: the simulator's world, the pipeline and the real gateway flying a real autopilot.

    from nsl_eval.sitl import FlightConfig, fly, fly_suite
    result = fly(FlightConfig(index=7, binary="/path/to/arducopter"))
    result["touchdown_world_m"], result["safe"], result["error_to_proposal_m"], result["time_to_land_s"]

Modules: `geometry` (world ENU <-> SITL local NED, camera pose from telemetry, the safe-zone check
of a ground point), `params` (the parameter file SITL boots with), `process` (finding the binary,
the private network namespace, starting and stopping SITL), `flight` (one closed-loop flight),
`report` (the suite's table, the track plot, the dataflash log check). ArduPilot's own code is
not part of the project: the binary's path is given (`--sitl-binary`, `NSL_SITL_BINARY`);
docs/AUTOPILOTS.md says where ArduPilot's build instructions are.
"""

from __future__ import annotations

from .flight import FlightConfig, fly, fly_suite
from .process import SitlError, find_binary

__all__ = ["FlightConfig", "fly", "fly_suite", "SitlError", "find_binary"]
