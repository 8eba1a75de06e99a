"""The physical world of the bench: the paper's DC-motor pump and tank, and their CAN node.

``plant_sim`` never imports ``firmware_sim`` or ``hilbench``: it meets the ECU on the bus.
"""

from typing import TYPE_CHECKING

from nodekit.lazy import lazy_getattr

if TYPE_CHECKING:
    from .config import (
        ActuatorConfig,
        SensorConfig,
        TankConfig,
        plant_kwargs,
        sensor_periods,
        supply_range,
        tank_height,
        voltage_timeout,
    )
    from .counters import PlantCounters
    from .model import PumpTankModel, PumpTankParams
    from .node import PlantNode, Probe
    from .power import PowerStage
    from .sensors import LevelSensor, LevelSensorConfig

#: The public names, imported when first used (as ``hilbench``'s): the settings sections
#: (``plant_sim.config``, ``PumpTankParams``) then come without numpy, scipy or python-can,
#: which only the model's and the node's work needs.
_LAZY = {
    "ActuatorConfig": "config",
    "SensorConfig": "config",
    "TankConfig": "config",
    "plant_kwargs": "config",
    "sensor_periods": "config",
    "supply_range": "config",
    "tank_height": "config",
    "voltage_timeout": "config",
    "PlantCounters": "counters",
    "PumpTankModel": "model",
    "PumpTankParams": "model",
    "PlantNode": "node",
    "Probe": "node",
    "PowerStage": "power",
    "LevelSensor": "sensors",
    "LevelSensorConfig": "sensors",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = [
    "ActuatorConfig",
    "LevelSensor",
    "LevelSensorConfig",
    "PlantCounters",
    "PlantNode",
    "PowerStage",
    "Probe",
    "SensorConfig",
    "TankConfig",
    "PumpTankModel",
    "PumpTankParams",
    "plant_kwargs",
    "sensor_periods",
    "supply_range",
    "tank_height",
    "voltage_timeout",
]
