"""The station: one place that builds a harvesting robot's parts for the twin, the console and
the hardware alike."""

from locoharv.station.recorder import TrialRecorder, TrialRecording
from locoharv.station.station import (
    PERCEPTION_CHOICES,
    HardwareBackend,
    Station,
    StationConfig,
    TwinBackend,
    build_station,
)
from locoharv.station.twin import FruitAssociator, MocapLocator, TwinWorld

__all__ = [
    "PERCEPTION_CHOICES",
    "FruitAssociator",
    "HardwareBackend",
    "MocapLocator",
    "Station",
    "StationConfig",
    "TrialRecorder",
    "TrialRecording",
    "TwinBackend",
    "TwinWorld",
    "build_station",
]
