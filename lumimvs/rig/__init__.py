"""The lightstage: LED arrays, camera, turntable, and the ``Rig`` that combines them."""

from lumimvs.rig.camera import Camera
from lumimvs.rig.layout import FACES, BoxLayout
from lumimvs.rig.leds import AngularProfile, LedArray
from lumimvs.rig.rig import PRESETS, Rig, get_preset, load_rig
from lumimvs.rig.turntable import Turntable, rotation_z

__all__ = ["AngularProfile", "BoxLayout", "Camera", "FACES", "LedArray", "PRESETS", "Rig", "Turntable",
           "get_preset", "load_rig", "rotation_z"]
