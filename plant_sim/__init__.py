"""The physical world of the bench: the paper's DC-motor pump and tank, and their CAN node.

``plant_sim`` never imports ``firmware_sim`` or ``hilbench``: it meets the ECU on the bus.
"""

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
