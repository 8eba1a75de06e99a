"""What any node process needs to reach a real bus, shared by the ECU, the plant and the harness.

``firmware_sim`` and ``plant_sim`` may not import each other or ``hilbench``, yet as
processes on vcan (or any python-can interface) both need the same bus-spec grammar, the
same real-time loop and the same command line, so these live here, beside them, on
python-can and the frames' contract (``pump_dbc``) alone.
"""

from typing import TYPE_CHECKING

from .lazy import lazy_getattr

if TYPE_CHECKING:
    from .blas import single_threaded_blas
    from .busspec import BusSpec, listener_note, open_bus, parse_bus_spec
    from .histogram import Histogram
    from .kerneldrops import kernel_drops
    from .realtime import RealTimeRunner, RuntimeConfig, TimingStats, filter_to_rx_ids

#: The public names, imported when first used (as ``hilbench``'s): importing a light
#: submodule (``nodekit.settings``, ``nodekit.oneline``) then brings no python-can.
_LAZY = {
    "single_threaded_blas": "blas",
    "BusSpec": "busspec",
    "listener_note": "busspec",
    "open_bus": "busspec",
    "parse_bus_spec": "busspec",
    "Histogram": "histogram",
    "kernel_drops": "kerneldrops",
    "RealTimeRunner": "realtime",
    "RuntimeConfig": "realtime",
    "TimingStats": "realtime",
    "filter_to_rx_ids": "realtime",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = [
    "BusSpec",
    "Histogram",
    "RealTimeRunner",
    "RuntimeConfig",
    "TimingStats",
    "filter_to_rx_ids",
    "kernel_drops",
    "listener_note",
    "open_bus",
    "parse_bus_spec",
    "single_threaded_blas",
]
