"""nuScenes-16 class ids used by the simulator, looked up by name in the label set file."""

from __future__ import annotations

from harpnext.data.labelsets import get_labelset

LABELSET = "nuscenes16"
CLASS_NAMES: tuple[str, ...] = get_labelset(LABELSET).class_names


def _id(name: str) -> int:
    return CLASS_NAMES.index(name)


BARRIER = _id("barrier")
BICYCLE = _id("bicycle")
BUS = _id("bus")
CAR = _id("car")
CONSTRUCTION = _id("construction_vehicle")
MOTORCYCLE = _id("motorcycle")
PEDESTRIAN = _id("pedestrian")
CONE = _id("traffic_cone")
TRAILER = _id("trailer")
TRUCK = _id("truck")
DRIVEABLE = _id("driveable_surface")
OTHER_FLAT = _id("other_flat")
SIDEWALK = _id("sidewalk")
TERRAIN = _id("terrain")
MANMADE = _id("manmade")
VEGETATION = _id("vegetation")
