"""Real-time control: the controller at a fixed rate against a rig.

``umodel.realtime.hardware``  the interface a rig implements (:class:`HardwareInterface`),
                              its declared sizes/limits/units, readings, clocks
``umodel.realtime.adapters``  rigs that ship: an in-process simulated plant (virtual or
                              real time), the UDP client of the plant server, a serial line
``umodel.realtime.loop``      the fixed-rate loop (absolute deadlines, skip on overrun,
                              stale/lost/non-finite readings, watchdogs)
``umodel.realtime.log``       the crash-safe CSV log writer
``umodel.realtime.packet``    the UDP packet format (versioned, fixed binary layout,
                              sessions, optional HMAC)
``umodel.realtime.server``    the plant server with fault modes and sessions
``umodel.realtime.security``  the shared key of a link, and which addresses need one

The loop drives the very controller objects the simulator drives
(``step(y, r_next) -> (u, info)``); see ``docs/realtime.md``.
"""

from .adapters import SerialHardware, SimulatedHardware, UDPHardware, parse_udp_address
from .hardware import (Clock, HardwareError, HardwareInterface, HardwareSpec, Reading,
                       RealClock, VirtualClock, request_realtime_priority, spec_of_plant,
                       tighten_timer_slack)
from .log import CsvLogWriter
from .loop import LoopOptions, RateError, RealtimeResult, log_columns, run_loop
from .packet import PacketError
from .server import Faults, PlantServer

__all__ = ["HardwareInterface", "HardwareSpec", "HardwareError", "Reading", "Clock",
           "RealClock", "VirtualClock", "spec_of_plant", "tighten_timer_slack",
           "request_realtime_priority",
           "SimulatedHardware", "UDPHardware", "SerialHardware", "parse_udp_address",
           "CsvLogWriter", "LoopOptions", "RealtimeResult", "RateError", "run_loop",
           "log_columns", "PacketError", "Faults", "PlantServer"]
