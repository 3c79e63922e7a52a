"""One thin LightningModule per benchmark flavour around the same UniTeD network."""

from united.systems.base import DrivingSystem
from united.systems.bench2drive import Bench2DriveSystem
from united.systems.navsim import NavsimSystem
from united.systems.nuscenes import NuScenesSystem

__all__ = ["DrivingSystem", "NavsimSystem", "Bench2DriveSystem", "NuScenesSystem"]
