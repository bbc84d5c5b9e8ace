"""The clusters of rare classes: just ahead of the start and every 140 m after, a construction zone with
cones, barriers and a machine, a bus, a semi-trailer rig and a truck, two-wheelers, pedestrians and a
piece of other_flat, so that even a drive of a few scans sees all 16 nuScenes classes."""

from __future__ import annotations

import numpy as np

from pipeline.synth import objects as obj
from pipeline.synth.classes import OTHER_FLAT
from pipeline.synth.layout import Layout, Occupancy, Rng
from pipeline.synth.roadside import island
from pipeline.synth.scene import SceneBuilder
from pipeline.synth.traffic import in_lane


def guaranteed_clusters(b: SceneBuilder, rng: Rng, occ: Occupancy, lay: Layout) -> None:
    """The cluster of rare classes just ahead of the start (and, on long drives, again further on).

    Along x from the cluster start x0, right (ego) side: parked two-wheelers, a construction zone, a bus
    stop, with the parking lane kept clear so that parked cars do not hide them; left side: a parked
    semi-trailer rig and a truck (or, without parking lanes, the same moving in the far lanes).
    """
    for x0 in lay.clusters:
        occ.take("park0", x0 - 8, x0 + 45)
        occ.take("side0", x0 - 1, x0 + 25)
        occ.take("verge0", x0 + 4, x0 + 25)
        _parked_two_wheelers(b, rng, lay, x0)
        _construction_zone(b, rng, lay, x0)
        _bus_stop(b, rng, occ, lay, x0)
        _rig_and_truck(b, rng, occ, lay, x0)
        # other_flat: a low lane delimiter beside the parking lane, or a traffic island on the centre line
        if lay.parking:
            dl = float(rng.uniform(6.0, 12.0))
            center = (x0 - 6.0 + dl / 2, -(lay.drive_half + 0.05), 0.05)
            b.box(center, (dl / 2, 0.12, 0.05), 0.0, OTHER_FLAT, 0.3)
        if lay.m2 == 0.0:
            island(b, rng, x0 + 8.0, lay.sw_h)
        # two-wheelers riding: a cyclist at the right road edge, a motorcycle and a car coming the other way
        cyclist = b.at(x0 + 14.0, -(lay.drive_half - 0.5), 0.0, velocity=(lay.ego_speed * 0.5, 0.0, 0.0))
        obj.bicycle(cyclist, rng)
        in_lane(b, rng, occ, lay, obj.motorcycle, x0 + 13.0, 1, 0, 2.5)
        in_lane(b, rng, occ, lay, obj.car, x0 + 2.0, 1, 0, 5.0)
        _cluster_pedestrians(b, rng, lay, x0)


def _parked_two_wheelers(b: SceneBuilder, rng: Rng, lay: Layout, x0: float) -> None:
    """Parked bicycles and a motorcycle on the right sidewalk (the motorcycle in the parking lane)."""
    road_half, sw_h = lay.road_half, lay.sw_h
    ys = -(road_half + min(lay.sw_w[0] * 0.6, 1.4))
    for k in range(int(rng.integers(2, 5))):
        obj.bicycle(b.at(x0 + 0.8 * k, ys, np.pi / 2 + rng.normal(0, 0.05), z=sw_h), rng, rider=False)
    y_moto = -(road_half - 0.9) if lay.parking else ys
    obj.motorcycle(b.at(x0 + 4.0, y_moto, 0.3, z=0.0 if lay.parking else sw_h), rng, rider=False)


def _construction_zone(b: SceneBuilder, rng: Rng, lay: Layout, x0: float) -> None:
    """Cones along the edge, barriers, a machine behind them: in the parking lane (closed, with the
    sidewalk behind it) or, without one, on the verge with the cones along the curb."""
    zx, zone_len, sw_h = x0 + 8.0, 15.0, lay.sw_h
    if lay.parking:
        y_cones, z_cones = lay.drive_half + 0.35, 0.0
        y_barrier, z_barrier = lay.drive_half + 1.1, 0.0
        y_machine = lay.road_half + 2.0
    else:
        y_cones, z_cones = lay.road_half + 0.3, sw_h
        y_barrier, z_barrier = lay.terrain_y(0) + 0.6, sw_h - 0.05
        y_machine = lay.terrain_y(0) + 3.2
    for cx in np.arange(zx, zx + zone_len, 2.5):
        cone_x = float(cx + rng.normal(0, 0.1))
        obj.traffic_cone(b, rng, cone_x, -float(y_cones + rng.normal(0, 0.05)), z_cones)
    bx = zx + 1.0
    while bx < zx + zone_len - 2:
        bx += obj.barrier(b, rng, bx + 1.0, -y_barrier, 0.0, z=z_barrier) + 0.15
    machine = b.at(zx + zone_len / 2, -y_machine, float(rng.choice([0.0, np.pi])), z=sw_h)
    obj.construction_vehicle(machine, rng)


def _bus_stop(b: SceneBuilder, rng: Rng, occ: Occupancy, lay: Layout, x0: float) -> None:
    """A bus at a stop on the right (with a shelter where the sidewalk is wide enough), or, without a
    parking lane, a bus passing the other way."""
    road_half, sw_w = lay.road_half, lay.sw_w
    if lay.parking:
        obj.bus(b.at(x0 + 36.5, -(road_half - 1.3), 0.0), rng)
        if sw_w[0] > 2.2:
            obj.bus_shelter(b, rng, x0 + 38.0, -(road_half + sw_w[0] - 0.9), -1.0, lay.sw_h)
    else:
        in_lane(b, rng, occ, lay, obj.bus, x0 + 28.0, 1, 0, 13.0)


def _rig_and_truck(b: SceneBuilder, rng: Rng, occ: Occupancy, lay: Layout, x0: float) -> None:
    """A semi-trailer rig and a truck on the left: parked, or moving in the far lanes, or (a single lane
    each way) the rig driving ahead of the ego at its speed and a truck following."""
    lanes = lay.lanes
    if lay.parking:
        occ.take("park1", x0 + 14, x0 + 58)
        obj.truck(b.at(x0 + 20.0, lay.road_half - 1.25, np.pi), rng)
        obj.semi_trailer(b.at(x0 + 40.0, lay.road_half - 1.3, np.pi), rng)
    elif lanes > 1:
        in_lane(b, rng, occ, lay, obj.semi_trailer, x0 + 24.0, 1, lanes - 1, 20.0)
        in_lane(b, rng, occ, lay, obj.truck, x0 + 52.0, 1, lanes - 1, 9.0)
    else:
        in_lane(b, rng, occ, lay, obj.semi_trailer, x0 + 22.0, 0, 0, 20.0)
        in_lane(b, rng, occ, lay, obj.truck, x0 - 20.0, 0, 0, 9.0)


def _cluster_pedestrians(b: SceneBuilder, rng: Rng, lay: Layout, x0: float) -> None:
    """Pedestrians waiting at the bus stop and walking on the left sidewalk."""
    road_half, sw_w, sw_h = lay.road_half, lay.sw_w, lay.sw_h
    for k in range(int(rng.integers(2, 4))):
        y = -(road_half + sw_w[0] * float(rng.uniform(0.3, 0.7)))
        obj.pedestrian(b.at(x0 + 33.0 + 1.5 * k, y, np.pi / 2, z=sw_h), rng)
    for _ in range(int(rng.integers(2, 5))):
        v = float(rng.choice([0.0, 1.3, -1.3])) * float(rng.uniform(0.7, 1.2))
        x = x0 + float(rng.uniform(5.0, 35.0))
        y = road_half + sw_w[1] * float(rng.uniform(0.3, 0.8))
        obj.pedestrian(b.at(x, y, 0.0 if v >= 0 else np.pi, sw_h, (v, 0.0, 0.0)), rng)
