"""Composite street objects built from primitives: vehicles, people, street furniture, vegetation, buildings.

Vehicles and people are built in a :class:`Frame` (``builder.at(x, y, yaw, z, velocity)``): the footprint
centred at the frame's origin, the object's x axis = forward, every part moving with the frame. Street
furniture and vegetation stand at (x, y) on ground height ``z``. Sizes and materials are drawn from
``rng``. Dimensions follow typical real objects (a car about 4.5 x 1.8 x 1.5 m, a bus 12 x 2.55 x 3.2 m, a
traffic cone 0.7 m).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline.synth.classes import (
    BARRIER,
    BICYCLE,
    BUS,
    CAR,
    CONE,
    CONSTRUCTION,
    MANMADE,
    MOTORCYCLE,
    PEDESTRIAN,
    TRAILER,
    TRUCK,
    VEGETATION,
)
from pipeline.synth.scene import Frame, SceneBuilder

TIRE, GLASS, RETRO = 0.03, 0.025, 0.95  # dark rubber, windows, retro-reflective sheeting
Rng = np.random.Generator


def _paint(rng: Rng) -> float:
    """Vehicle paint reflectivity: mostly dark-to-mid, sometimes white."""
    return float(
        rng.choice(
            [rng.uniform(0.04, 0.12), rng.uniform(0.12, 0.3), rng.uniform(0.3, 0.45)],
            p=[0.45, 0.4, 0.15],
        )
    )


def _wheels(
    f: Frame, xs: tuple[float, ...], half_track: float, radius: float, width: float, label: int
) -> None:
    """A pair of wheels (boxes, seen from the side as squares) at each x of ``xs``."""
    for wx in xs:
        for side in (-1, 1):
            f.box(wx, side * half_track, 0.0, 2 * radius, 2 * radius, width, label, TIRE)


def _lights(f: Frame, length: float, width: float, z: float, label: int) -> None:
    """Retro-reflective tail-light / plate strip at the back and a headlight strip at the front."""
    f.box(-length / 2 - 0.01, 0.0, z, z + 0.12, 0.04, width * 0.8, label, RETRO * 0.8)
    f.box(length / 2 + 0.01, 0.0, z, z + 0.1, 0.04, width * 0.7, label, 0.5)


# --- vehicles -------------------------------------------------------------------------------------


def car(f: Frame, rng: Rng) -> float:
    """A sedan, hatchback, SUV or van; returns its length."""
    style = str(rng.choice(["sedan", "hatch", "suv", "van"], p=[0.4, 0.25, 0.25, 0.1]))
    length = {
        "sedan": rng.uniform(4.4, 4.95),
        "hatch": rng.uniform(3.8, 4.3),
        "suv": rng.uniform(4.4, 4.9),
        "van": rng.uniform(4.9, 5.4),
    }[style]
    width = rng.uniform(1.72, 1.95)
    height = {
        "sedan": rng.uniform(1.4, 1.5),
        "hatch": rng.uniform(1.45, 1.55),
        "suv": rng.uniform(1.65, 1.8),
        "van": rng.uniform(1.9, 2.1),
    }[style]
    paint = _paint(rng)
    belt = 0.95 if style != "van" else 1.05
    f.box(0.0, 0.0, 0.3, belt, length, width, CAR, paint)
    cab_len = {"sedan": 0.5, "hatch": 0.6, "suv": 0.62, "van": 0.8}[style] * length
    cab_x = {"sedan": -0.05, "hatch": -0.12, "suv": -0.1, "van": -0.08}[style] * length
    f.box(cab_x, 0.0, belt, height - 0.06, cab_len, width * 0.9, CAR, GLASS, porosity=0.45)
    f.box(cab_x, 0.0, height - 0.06, height, cab_len * 0.95, width * 0.85, CAR, paint)
    f.box(0.0, 0.0, 0.3, 0.5, length + 0.06, width * 0.98, CAR, 0.06)  # bumpers
    _wheels(f, (0.33 * length, -0.32 * length), width / 2 - 0.14, 0.33, 0.24, CAR)
    _lights(f, length, width, 0.6, CAR)
    mirror_x = cab_x + cab_len / 2 - 0.1
    for side in (-1, 1):  # side mirrors
        f.box(mirror_x, side * (width / 2 + 0.08), belt, belt + 0.12, 0.1, 0.16, CAR, paint)
    return length


def truck(f: Frame, rng: Rng) -> float:
    """A box truck or a pickup/flatbed; returns its length."""
    return _box_truck(f, rng) if rng.random() < 0.7 else _pickup(f, rng)


def _box_truck(f: Frame, rng: Rng) -> float:
    """A cab ahead of a tall cargo box, three axles."""
    box_len = rng.uniform(4.5, 7.0)
    width = rng.uniform(2.3, 2.5)
    cab_len = 2.0
    length = box_len + cab_len + 0.2
    cab_h = rng.uniform(2.6, 3.0)
    box_h = rng.uniform(3.2, 3.8)
    cx = length / 2 - cab_len / 2
    f.box(cx, 0.0, 0.5, cab_h * 0.6, cab_len, width, TRUCK, _paint(rng))
    f.box(cx - 0.15, 0.0, cab_h * 0.6, cab_h, cab_len - 0.3, width * 0.95, TRUCK, GLASS)
    cargo = rng.uniform(0.2, 0.45)
    f.box(-length / 2 + box_len / 2, 0.0, 1.0, box_h, box_len, width + 0.05, TRUCK, cargo)
    f.box(0.0, 0.0, 0.45, 1.0, length * 0.9, width * 0.6, TRUCK, 0.05)
    _wheels(f, (cx - 0.2, -length / 2 + 1.2, -length / 2 + 2.3), width / 2 - 0.2, 0.5, 0.35, TRUCK)
    _lights(f, length, width, 0.9, TRUCK)
    return length


def _pickup(f: Frame, rng: Rng) -> float:
    """A pickup: a low cab and an open bed."""
    length = rng.uniform(5.2, 6.2)
    width = rng.uniform(1.9, 2.1)
    paint = _paint(rng)
    f.box(0.0, 0.0, 0.45, 1.15, length, width, TRUCK, paint)
    f.box(length * 0.08, 0.0, 1.15, 1.9, length * 0.35, width * 0.92, TRUCK, GLASS)
    for side in (-1, 1):  # bed walls
        f.box(-length * 0.27, side * (width / 2 - 0.04), 1.15, 1.5, length * 0.42, 0.08, TRUCK, paint)
    f.box(-length / 2 + 0.04, 0.0, 1.15, 1.5, 0.08, width, TRUCK, paint)
    _wheels(f, (0.32 * length, -0.3 * length), width / 2 - 0.15, 0.4, 0.3, TRUCK)
    _lights(f, length, width, 0.8, TRUCK)
    return length


def bus(f: Frame, rng: Rng) -> float:
    """A city bus (sometimes articulated); returns its length."""
    length = rng.uniform(10.5, 12.5) if rng.random() < 0.85 else rng.uniform(17.0, 18.5)
    width = 2.55
    height = rng.uniform(3.0, 3.3)
    paint = rng.uniform(0.2, 0.45)
    f.box(0.0, 0.0, 0.35, 1.1, length, width, BUS, paint)
    f.box(0.0, 0.0, 1.1, 2.5, length - 0.1, width - 0.04, BUS, GLASS * 2, porosity=0.3)
    f.box(0.0, 0.0, 2.5, height, length, width, BUS, paint)
    f.box(-length * 0.1, 0.0, height, height + 0.3, length * 0.3, width * 0.7, BUS, paint)  # roof unit
    _wheels(f, (length / 2 - 2.6, -length / 2 + 3.0), width / 2 - 0.25, 0.5, 0.3, BUS)
    _lights(f, length, width, 0.8, BUS)
    return length


def semi_trailer(f: Frame, rng: Rng, with_tractor: bool = True) -> float:
    """A semi-trailer (trailer), usually hauled by a tractor unit (truck); the frame is the rig's centre.
    Returns the rig's length."""
    t_len = rng.uniform(10.0, 13.6)
    tr_len = 6.0 if with_tractor else 0.0
    length = t_len + tr_len - 1.2 if with_tractor else t_len
    width = 2.5
    height = rng.uniform(3.6, 4.0)
    tx = -length / 2 + t_len / 2
    f.box(tx, 0.0, 1.15, height, t_len, width, TRAILER, rng.uniform(0.15, 0.5))
    f.box(tx - t_len / 2 + 1.8, 0.0, 0.55, 1.15, 3.2, width * 0.8, TRAILER, 0.05)  # bogie frame
    _wheels(f, (tx - t_len / 2 + 1.2, tx - t_len / 2 + 2.5), width / 2 - 0.3, 0.5, 0.45, TRAILER)
    f.box(tx + t_len / 2 - 2.5, 0.0, 0.0, 1.15, 0.2, width * 0.8, TRAILER, 0.1)  # landing legs
    f.box(-length / 2 - 0.01, 0.0, 1.0, 1.15, 0.04, width, TRAILER, RETRO)
    if with_tractor:
        _tractor(f, rng, length, width)
    return length


def _tractor(f: Frame, rng: Rng, length: float, width: float) -> None:
    """The tractor unit at the front of a rig of ``length``."""
    cx = length / 2 - 1.4
    paint = _paint(rng)
    f.box(cx, 0.0, 0.6, 2.0, 2.6, width, TRUCK, paint)
    f.box(cx - 0.1, 0.0, 2.0, 3.0, 2.3, width * 0.96, TRUCK, GLASS)
    f.box(cx - 0.3, 0.0, 3.0, 3.7, 2.0, width * 0.9, TRUCK, paint)  # sleeper roof
    f.box(length / 2 - 4.0, 0.0, 0.5, 1.2, 3.0, 1.2, TRUCK, 0.05)  # chassis / fifth wheel
    _wheels(f, (cx, length / 2 - 4.2, length / 2 - 5.4), width / 2 - 0.3, 0.52, 0.4, TRUCK)
    f.box(length / 2 + 0.01, 0.0, 0.7, 0.9, 0.04, width * 0.8, TRUCK, 0.5)


def construction_vehicle(f: Frame, rng: Rng) -> float:
    """An excavator, a wheel loader or a road roller; returns its length."""
    kind = str(rng.choice(["excavator", "loader", "roller"], p=[0.5, 0.3, 0.2]))
    yellow = rng.uniform(0.3, 0.5)
    return _MACHINES[kind](f, yellow)


def _excavator(f: Frame, yellow: float) -> float:
    """Tracks, the upper body with cab and counterweight, the boom and the bucket."""
    L = CONSTRUCTION
    for side in (-1, 1):
        f.box(0.0, side * 1.15, 0.0, 0.9, 4.2, 0.65, L, 0.05)
    f.box(-0.3, 0.0, 0.9, 2.1, 3.2, 2.6, L, yellow)
    f.box(0.6, 0.75, 2.1, 3.1, 1.0, 0.95, L, GLASS * 2)
    f.box(0.6, 0.75, 3.1, 3.2, 1.0, 0.95, L, yellow)
    f.box(-1.7, 0.0, 0.9, 2.4, 0.5, 2.6, L, 0.1)  # counterweight
    # boom stepping up and out, then the stick down to the bucket
    for dx, z0, z1 in [(1.6, 1.8, 2.6), (2.4, 2.5, 3.4), (3.2, 3.1, 3.9), (4.0, 2.2, 3.9), (4.4, 0.9, 2.4)]:
        f.box(dx, -0.2, z0, z1, 0.9, 0.45, L, yellow)
    f.box(4.6, -0.2, 0.0, 0.9, 1.0, 1.1, L, 0.12)  # bucket
    return 6.0


def _loader(f: Frame, yellow: float) -> float:
    """A wheel loader: body, cab, lift arms and the bucket in front."""
    L = CONSTRUCTION
    f.box(-0.8, 0.0, 0.7, 2.0, 3.2, 2.3, L, yellow)
    f.box(-0.2, 0.0, 2.0, 3.3, 1.5, 1.5, L, GLASS * 2)
    f.box(-0.2, 0.0, 3.3, 3.4, 1.6, 1.6, L, yellow)
    _wheels(f, (1.0, -1.8), 1.0, 0.75, 0.6, L)
    for side in (-1, 1):
        f.box(1.9, side * 0.6, 0.6, 1.6, 1.6, 0.25, L, yellow)  # lift arms
    f.box(3.0, 0.0, 0.05, 1.1, 0.9, 2.6, L, 0.12)  # bucket
    return 6.5


def _roller(f: Frame, yellow: float) -> float:
    """A road roller: body and cab behind the drum."""
    L = CONSTRUCTION
    f.box(-1.0, 0.0, 0.9, 2.0, 2.5, 1.6, L, yellow)
    f.box(-1.2, 0.0, 2.0, 3.0, 1.2, 1.3, L, GLASS * 2)
    f.box(-1.2, 0.0, 3.0, 3.1, 1.4, 1.4, L, yellow)
    f.ellipsoid((1.3, 0.0, 0.75), (0.75, 1.05, 0.75), L, 0.2)  # drum
    f.box(1.3, 0.0, 1.5, 1.7, 1.7, 2.2, L, yellow)
    _wheels(f, (-1.5,), 0.8, 0.7, 0.5, L)
    return 4.5


_MACHINES: dict[str, Callable[[Frame, float], float]] = {
    "excavator": _excavator,
    "loader": _loader,
    "roller": _roller,
}


# --- people and two-wheelers ----------------------------------------------------------------------


def person(
    f: Frame, dx: float, dy: float, height: float, label: int, refl: float, seated: float = 0.0
) -> None:
    """A standing (or, with ``seated`` = seat height, riding) human body made of boxes and ellipsoids."""
    s = height / 1.75
    if seated <= 0.0:
        for side in (-1, 1):
            f.box(dx, dy + side * 0.1 * s, 0.0, 0.85 * s, 0.16 * s, 0.14 * s, label, refl * 0.8)
        hip = 0.85 * s
    else:
        hip = seated
        for side in (-1, 1):
            f.box(dx + 0.25, dy + side * 0.15, hip - 0.45, hip, 0.14, 0.13, label, refl * 0.8)
    f.box(dx, dy, hip, hip + 0.6 * s, 0.24 * s, 0.42 * s, label, refl)
    arm_x = dx + (0.2 if seated else 0.0)
    for side in (-1, 1):
        f.box(arm_x, dy + side * 0.26 * s, hip + 0.05 * s, hip + 0.58 * s, 0.1 * s, 0.09 * s, label, refl)
    f.ellipsoid((dx, dy, hip + 0.6 * s + 0.14 * s), (0.1 * s, 0.09 * s, 0.12 * s), label, 0.12)


def pedestrian(f: Frame, rng: Rng) -> None:
    """An adult or child, standing or walking."""
    height = rng.uniform(1.55, 1.95) if rng.random() < 0.9 else rng.uniform(1.1, 1.4)
    refl = float(rng.choice([rng.uniform(0.04, 0.12), rng.uniform(0.12, 0.3)], p=[0.6, 0.4]))
    person(f, 0.0, 0.0, height, PEDESTRIAN, refl)
    if rng.random() < 0.15:  # a pushed stroller or a suitcase
        f.box(0.55, 0.0, 0.2, 0.95, 0.7, 0.5, PEDESTRIAN, 0.08)


def _two_wheeler(f: Frame, rng: Rng, label: int, motor: bool, rider: bool) -> None:
    """A bicycle or motorcycle (``motor``), with its rider (labelled as the vehicle) where ``rider``."""
    r = rng.uniform(0.3, 0.36)
    wb = rng.uniform(1.35, 1.5)
    tire = 0.09 if motor else 0.03
    for wx in (wb / 2, -wb / 2):
        f.ellipsoid((wx, 0.0, r), (r, tire, r), label, TIRE * 2)
    paint = _paint(rng)
    if motor:
        f.box(0.0, 0.0, 0.35, 0.85, wb * 0.8, 0.42, label, paint)  # engine and tank
        f.box(-0.35, 0.0, 0.85, 0.95, 0.7, 0.3, label, 0.05)  # seat
        f.box(wb / 2 - 0.1, 0.0, 0.8, 1.15, 0.12, 0.75, label, 0.1)  # handlebar
        f.box(-wb / 2 - 0.05, 0.0, 0.7, 0.8, 0.05, 0.15, label, RETRO)
        seat = 0.9
    else:
        f.box(0.0, 0.0, 0.55, 0.62, wb * 0.6, 0.05, label, paint)  # top tube
        f.box(0.05, 0.0, 0.3, 0.6, 0.5, 0.04, label, paint)  # down tube
        f.box(-0.2, 0.0, 0.6, 0.95, 0.05, 0.05, label, paint)  # seat post
        f.box(wb / 2 - 0.1, 0.0, 0.95, 1.0, 0.05, 0.55, label, 0.1)  # handlebar
        seat = 0.95
    if rider:
        person(f, -0.15, 0.0, rng.uniform(1.6, 1.9), label, float(rng.uniform(0.05, 0.25)), seated=seat)
        if motor:
            helmet = rng.uniform(0.1, 0.5)
            f.ellipsoid((-0.15, 0.0, seat + 0.82), (0.15, 0.14, 0.15), label, helmet)


def bicycle(f: Frame, rng: Rng, rider: bool = True) -> None:
    """A bicycle, ridden (the rider is labelled bicycle, as nuScenes boxes include riders) or parked."""
    _two_wheeler(f, rng, BICYCLE, motor=False, rider=rider)


def motorcycle(f: Frame, rng: Rng, rider: bool = True) -> float:
    """A motorcycle or scooter with or without its rider; returns the length it takes in a lane."""
    _two_wheeler(f, rng, MOTORCYCLE, motor=True, rider=rider)
    return MOTORCYCLE_LENGTH


MOTORCYCLE_LENGTH = 2.2


# --- street furniture -----------------------------------------------------------------------------


def traffic_cone(b: SceneBuilder, rng: Rng, x: float, y: float, z: float = 0.0) -> None:
    """A 0.7 m cone with a retro-reflective collar on a square base."""
    f = b.at(x, y, float(rng.uniform(0, np.pi)), z)
    h = rng.uniform(0.5, 0.75)
    orange = rng.uniform(0.25, 0.4)
    f.box(0.0, 0.0, 0.0, 0.04, 0.38, 0.38, CONE, 0.1)

    def r(zz: float) -> float:  # radius at height zz
        return 0.17 - (0.17 - 0.03) * zz / h

    f.frustum((0.0, 0.0, 0.04), r(0.04), r(0.4 * h), 0.4 * h - 0.04, CONE, orange)
    f.frustum((0.0, 0.0, 0.4 * h), r(0.4 * h), r(0.65 * h), 0.25 * h, CONE, RETRO * 0.9)
    f.frustum((0.0, 0.0, 0.65 * h), r(0.65 * h), 0.03, 0.35 * h, CONE, orange)


def barrier(
    b: SceneBuilder, rng: Rng, x: float, y: float, yaw: float, z: float = 0.0, kind: str | None = None
) -> float:
    """A temporary road barrier: concrete jersey barrier, water-filled plastic or a metal barricade;
    returns its length."""
    kind = kind or str(rng.choice(["jersey", "plastic", "metal"], p=[0.45, 0.35, 0.2]))
    f = b.at(x, y, yaw, z)
    if kind == "jersey":
        length = rng.uniform(2.0, 4.0)
        f.box(0.0, 0.0, 0.0, 0.3, length, 0.6, BARRIER, 0.22)
        f.box(0.0, 0.0, 0.3, 0.55, length, 0.38, BARRIER, 0.22)
        f.box(0.0, 0.0, 0.55, 0.81, length, 0.22, BARRIER, 0.22)
    elif kind == "plastic":
        length = 1.9
        f.box(0.0, 0.0, 0.0, 0.85, length, 0.45, BARRIER, rng.uniform(0.3, 0.45))
        f.box(0.0, 0.0, 0.85, 1.0, length, 0.3, BARRIER, 0.6)
    else:
        length = 2.2
        for dx in (-1.0, 1.0):
            f.box(dx, 0.0, 0.0, 1.0, 0.05, 0.5, BARRIER, 0.3)
        f.box(0.0, 0.0, 0.75, 1.0, length, 0.04, BARRIER, RETRO * 0.8)
        f.box(0.0, 0.0, 0.3, 0.4, length, 0.04, BARRIER, 0.3)
    return length


def street_light(b: SceneBuilder, rng: Rng, x: float, y: float, toward_road: float) -> None:
    """A lamp post with an arm reaching over the road (``toward_road`` = +1 or -1 in y)."""
    h = rng.uniform(6.0, 9.0)
    b.frustum((x, y, 0.0), 0.13, 0.07, h, MANMADE, 0.25)
    arm = rng.uniform(1.2, 2.5)
    b.box((x, y + toward_road * arm / 2, h - 0.05), (0.05, arm / 2, 0.05), 0.0, MANMADE, 0.25)
    b.box((x, y + toward_road * arm, h - 0.15), (0.3, 0.15, 0.1), 0.0, MANMADE, 0.4)


def sign_post(b: SceneBuilder, rng: Rng, x: float, y: float, face_yaw: float) -> None:
    """A thin post carrying one or two retro-reflective road signs."""
    h = rng.uniform(2.3, 3.2)
    b.frustum((x, y, 0.0), 0.035, 0.035, h, MANMADE, 0.3)
    for i in range(int(rng.integers(1, 3))):
        w = rng.uniform(0.5, 0.8)
        b.box((x, y, h - 0.35 - i * 0.75), (0.015, w / 2, w / 2), face_yaw, MANMADE, RETRO)


def traffic_light(b: SceneBuilder, rng: Rng, x: float, y: float, toward_road: float) -> None:
    """A signal post; half of them carry a second head on an arm over the road (``toward_road`` in y)."""
    b.frustum((x, y, 0.0), 0.1, 0.1, rng.uniform(3.2, 4.0), MANMADE, 0.2)
    b.box((x, y, 3.0), (0.15, 0.15, 0.5), 0.0, MANMADE, 0.08)
    if rng.random() < 0.5:
        arm = rng.uniform(3.0, 5.0)
        b.box((x, y + toward_road * arm / 2, 5.4), (0.08, arm / 2, 0.08), 0.0, MANMADE, 0.2)
        b.box((x, y + toward_road * arm, 5.0), (0.15, 0.15, 0.45), 0.0, MANMADE, 0.08)
        b.frustum((x, y, 3.6), 0.1, 0.1, 1.9, MANMADE, 0.2)


def bollard(b: SceneBuilder, x: float, y: float) -> None:
    """A 0.9 m post (manmade)."""
    b.frustum((x, y, 0.0), 0.1, 0.1, 0.9, MANMADE, 0.3)


def bin_or_box(b: SceneBuilder, rng: Rng, x: float, y: float, z: float = 0.0) -> None:
    """A trash bin, electrical cabinet or bench (manmade street furniture)."""
    kind = rng.integers(3)
    if kind == 0:
        b.frustum((x, y, z), 0.3, 0.33, 1.0, MANMADE, rng.uniform(0.05, 0.3))
    elif kind == 1:
        b.box((x, y, z + 0.65), (0.4, 0.25, 0.65), 0.0, MANMADE, rng.uniform(0.1, 0.35))
    else:
        b.box((x, y, z + 0.42), (0.9, 0.25, 0.04), 0.0, MANMADE, 0.2)
        b.box((x, y, z + 0.2), (0.8, 0.05, 0.2), 0.0, MANMADE, 0.2)


def hydrant(b: SceneBuilder, rng: Rng, x: float, y: float, z: float = 0.0) -> None:
    """A fire hydrant (manmade): a short post with a cap."""
    b.frustum((x, y, z), 0.13, 0.12, 0.6, MANMADE, rng.uniform(0.3, 0.5))
    b.ellipsoid((x, y, z + 0.62), (0.13, 0.13, 0.1), 0.0, MANMADE, rng.uniform(0.3, 0.5))


def planter(b: SceneBuilder, rng: Rng, x: float, y: float, z: float = 0.0) -> None:
    """A large pot (manmade) holding a shrub (vegetation, as nuScenes labels potted plants)."""
    b.frustum((x, y, z), 0.35, 0.45, 0.6, MANMADE, rng.uniform(0.1, 0.3))
    r = rng.uniform(0.4, 0.7)
    leaf = rng.uniform(0.2, 0.35)
    b.ellipsoid((x, y, z + 0.6 + r * 0.7), (r, r, r * 0.9), 0.0, VEGETATION, leaf, jitter=0.1, porosity=0.15)


def bus_shelter(b: SceneBuilder, rng: Rng, x: float, y: float, side: float, z: float = 0.0) -> None:
    """A bus shelter (manmade): glass back and side walls, a roof, a bench; open toward the road (-side)."""
    length, depth, h = rng.uniform(3.0, 5.0), 1.5, 2.5
    back = y + side * depth / 2
    b.box((x, back, z + h / 2), (length / 2, 0.02, h / 2), 0.0, MANMADE, GLASS * 2, porosity=0.5)
    for sx in (-1.0, 1.0):
        end = x + sx * length / 2
        b.box((end, y, z + h / 2), (0.02, depth / 2, h / 2), 0.0, MANMADE, GLASS * 2, porosity=0.5)
        b.box((end, back, z + h / 2), (0.05, 0.05, h / 2), 0.0, MANMADE, 0.3)
    b.box((x, y, z + h + 0.05), (length / 2 + 0.1, depth / 2 + 0.2, 0.05), 0.0, MANMADE, 0.25)
    b.box((x, back - side * 0.3, z + 0.45), (length / 2 - 0.3, 0.2, 0.03), 0.0, MANMADE, 0.2)
    # the timetable sign
    b.box((x - length / 2 - 0.3, back, z + 1.2), (0.02, 0.6, 0.9), 0.0, MANMADE, RETRO * 0.6)


def fence(b: SceneBuilder, rng: Rng, x0: float, x1: float, y: float, z: float = 0.0) -> None:
    """A fence along x: a solid wall/panel fence, or posts with rails (manmade)."""
    h = rng.uniform(1.0, 2.2)
    refl = rng.uniform(0.1, 0.35)
    style = rng.random()
    if style < 0.5:  # a solid wall or panel fence
        b.span_x(x0, x1, y, z + h / 2, 0.05 if rng.random() < 0.6 else 0.15, h / 2, MANMADE, refl)
        return
    if style < 0.7:  # chain-link mesh between posts: most rays pass
        mesh = float(rng.uniform(0.5, 0.8))
        b.span_x(x0, x1, y, z + h / 2, 0.01, h / 2, MANMADE, refl * 0.7, porosity=mesh)
    posts = np.arange(x0, x1 + 1e-6, rng.uniform(2.0, 3.0))
    for px in posts:
        b.box((px, y, z + h / 2), (0.05, 0.05, h / 2), 0.0, MANMADE, refl)
    for zz in (0.3 * h, 0.9 * h):
        b.span_x(x0, x1, y, z + zz, 0.03, 0.05, MANMADE, refl)


# --- vegetation -----------------------------------------------------------------------------------


def tree(b: SceneBuilder, rng: Rng, x: float, y: float, z: float = 0.0, scale: float = 1.0) -> None:
    """A trunk (frustum) with a canopy of 1-3 overlapping ellipsoids, or a conifer's cone of foliage; all
    vegetation, as nuScenes labels it."""
    s = scale * rng.uniform(0.7, 1.3)
    trunk_h = rng.uniform(1.8, 3.5) * s
    r = rng.uniform(0.1, 0.28) * s
    bark = rng.uniform(0.1, 0.2)
    b.frustum((x, y, z), r, r * 0.7, trunk_h + 0.8 * s, VEGETATION, bark)
    leaf = rng.uniform(0.18, 0.35)
    if rng.random() < 0.25:  # a conifer: one cone of foliage down to the lower branches
        h = rng.uniform(4.0, 9.0) * s
        radius = rng.uniform(1.2, 2.4) * s
        porosity = float(rng.uniform(0.1, 0.35))
        base = (x, y, z + 0.35 * trunk_h)
        b.frustum(base, radius, 0.05, h, VEGETATION, leaf * 0.8, jitter=0.25, porosity=porosity)
        return
    for _ in range(int(rng.integers(1, 4))):
        rr = rng.uniform(1.4, 3.0) * s
        rz = rr * rng.uniform(0.7, 1.2)
        center = (x + rng.normal(0, 0.4 * s), y + rng.normal(0, 0.4 * s), z + trunk_h + rz * 0.85)
        radii = (rr, rr * rng.uniform(0.8, 1.0), rz)
        yaw = float(rng.uniform(0, np.pi))
        porosity = float(rng.uniform(0.15, 0.45))
        b.ellipsoid(center, radii, yaw, VEGETATION, leaf, jitter=0.3, porosity=porosity)


def bush(b: SceneBuilder, rng: Rng, x: float, y: float, z: float = 0.0) -> None:
    """A shrub: one flattened ellipsoid of foliage."""
    r = rng.uniform(0.4, 1.2)
    radii = (r * rng.uniform(1.0, 1.8), r, r * 0.8)
    yaw = float(rng.uniform(0, np.pi))
    leaf = rng.uniform(0.2, 0.35)
    b.ellipsoid((x, y, z + r * 0.6), radii, yaw, VEGETATION, leaf, jitter=0.12, porosity=0.15)


def hedge(b: SceneBuilder, rng: Rng, x0: float, x1: float, y: float, z: float = 0.0) -> None:
    """A hedge along x from ``x0`` to ``x1``."""
    h = rng.uniform(0.8, 2.0)
    w = rng.uniform(0.6, 1.2)
    b.span_x(x0, x1, y, z + h / 2, w / 2, h / 2, VEGETATION, rng.uniform(0.2, 0.35), jitter=0.12)


# --- buildings ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Facade:
    """A building's footprint along the road: x0..x1, the facade line ``y_front`` on ``side``, its depth
    back from the road, height ``h`` and wall reflectivity."""

    x0: float
    x1: float
    y_front: float
    side: float
    depth: float
    h: float
    refl: float

    @property
    def xc(self) -> float:
        return (self.x0 + self.x1) / 2

    @property
    def half_len(self) -> float:
        return (self.x1 - self.x0) / 2

    @property
    def yc(self) -> float:
        return self.y_front + self.side * self.depth / 2


def building(
    b: SceneBuilder, rng: Rng, x0: float, x1: float, y_front: float, side: float, depth: float
) -> None:
    """A building whose facade faces the road at ``y_front`` (``side`` = -1 right of the road, +1 left)."""
    h = float(
        rng.choice(
            [rng.uniform(3.5, 7.0), rng.uniform(7.0, 15.0), rng.uniform(15.0, 28.0)],
            p=[0.35, 0.45, 0.2],
        )
    )
    fa = _Facade(x0, x1, y_front, side, depth, h, rng.uniform(0.08, 0.35))
    if h > 6.0 and rng.random() < 0.6:
        _structured_facade(b, rng, fa)
    else:
        b.box((fa.xc, fa.yc, h / 2), (fa.half_len, depth / 2, h / 2), 0.0, MANMADE, fa.refl)
    _facade_details(b, rng, fa)
    if rng.random() < 0.3:  # a rooftop structure
        center = (fa.xc + rng.uniform(-2, 2), fa.yc, h + 1.0)
        b.box(center, (rng.uniform(1, 3), rng.uniform(1, 3), 1.0), 0.0, MANMADE, fa.refl)


def _structured_facade(b: SceneBuilder, rng: Rng, fa: _Facade) -> None:
    """The wall 0.25 m back, floor slabs and pilasters out to the facade line, and glazing in the recesses
    (dark, and most rays go through it)."""
    recess, side, h, refl = 0.25, fa.side, fa.h, fa.refl
    xc, half_len = fa.xc, fa.half_len
    b.box(
        (xc, fa.yc + side * recess / 2, h / 2),
        (half_len, fa.depth / 2 - recess / 2, h / 2),
        0.0,
        MANMADE,
        refl,
    )
    yf = fa.y_front + side * recess / 2
    floor = rng.uniform(3.0, 3.6)
    for zz in np.arange(0.0, h, floor):
        b.box((xc, yf, min(zz + 0.35, h - 0.35)), (half_len, recess / 2, 0.35), 0.0, MANMADE, refl)
    n_bays = max(round((fa.x1 - fa.x0) / rng.uniform(3.0, 6.0)), 1)
    for px in np.linspace(fa.x0 + 0.25, fa.x1 - 0.25, n_bays + 1):
        b.box((float(px), yf, h / 2), (0.25, recess / 2, h / 2), 0.0, MANMADE, refl)
    glazing = (xc, fa.y_front + side * 0.15, h / 2)
    b.box(glazing, (half_len, 0.02, h / 2), 0.0, MANMADE, GLASS, porosity=0.6)


def _facade_details(b: SceneBuilder, rng: Rng, fa: _Facade) -> None:
    """Shop windows / ground floor glazing and an awning or balconies, so facades are not flat slabs."""
    side, xc, half_len = fa.side, fa.xc, fa.half_len
    face = fa.y_front - side * 0.15
    if rng.random() < 0.6:
        window = (xc, fa.y_front - side * 0.02, 1.6)
        b.box(window, (half_len * 0.8, 0.03, 1.1), 0.0, MANMADE, GLASS * 2, porosity=0.5)
    if rng.random() < 0.4:
        b.box((xc, face - side * 0.5, 3.0), (half_len * 0.6, 0.7, 0.05), 0.0, MANMADE, rng.uniform(0.1, 0.4))
    if fa.h > 7 and rng.random() < 0.5:
        for zz in np.arange(4.0, fa.h - 1.0, 3.0):
            b.box((xc, face - side * 0.45, zz), (half_len * 0.7, 0.6, 0.08), 0.0, MANMADE, fa.refl * 1.2)


def block(b: SceneBuilder, rng: Rng, x: float, y: float, half_x: float, half_y: float) -> None:
    """A plain building block of random height (manmade), for streets without a facade direction."""
    h = float(rng.choice([rng.uniform(3.5, 7.0), rng.uniform(7.0, 16.0)], p=[0.4, 0.6]))
    b.box((x, y, h / 2), (half_x, half_y, h / 2), 0.0, MANMADE, rng.uniform(0.08, 0.35))
