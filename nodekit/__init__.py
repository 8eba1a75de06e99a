"""What any node process needs to reach a real bus, shared by the ECU, the plant and the harness.

``firmware_sim`` and ``plant_sim`` may not import each other or ``hilbench``, yet as
processes on vcan (or any python-can interface) both need the same bus-spec grammar, so
it lives here, beside them, depending on python-can alone.
"""

from .busspec import BusSpec, open_bus, parse_bus_spec
from .realtime import RealTimeRunner, TimingStats

__all__ = ["BusSpec", "RealTimeRunner", "TimingStats", "open_bus", "parse_bus_spec"]
