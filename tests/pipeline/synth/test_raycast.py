"""Ray casting: analytic primitive hits, and the culled caster against a brute-force all-pairs reference."""

from __future__ import annotations

import numpy as np

from pipeline.synth.drive import rotation
from pipeline.synth.primitives import hit_boxes, hit_ellipsoids, hit_frustums
from pipeline.synth.raycast import cast, passes_through
from pipeline.synth.scene import BOX, ELLIPSOID
from pipeline.synth.sensor import SensorModel
from pipeline.synth.world import generate_street


def _rays(*dirs):
    d = np.array(dirs, dtype=np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.zeros_like(d), d


def test_box_hits_faces_and_respects_yaw():
    o, d = _rays((1, 0, 0), (0, 1, 0), (-1, 0, 0), (1, 0, 0))
    center = np.array([[5.0, 0, 0], [0, 3.0, 0], [5.0, 0, 0], [5.0, 0, 0]])
    half = np.array([[1.0, 1, 1], [0.5, 0.5, 0.5], [1, 1, 1], [1.0, 0.5, 1]])
    yaw = np.array([0.0, 0.0, 0.0, np.pi / 2])  # last: rotated 90 deg, x extent becomes 0.5
    t, n = hit_boxes(o, d, center, half, yaw)
    assert np.allclose(t[[0, 1, 3]], [4.0, 2.5, 4.5])
    assert np.isinf(t[2])  # box behind the ray
    assert np.allclose(n[0], [-1, 0, 0]) and np.allclose(n[1], [0, -1, 0]) and np.allclose(n[3], [-1, 0, 0])


def test_ellipsoid_and_frustum_hits():
    o, d = _rays((1, 0, 0), (1, 0, 0), (1, 0, 0.0))
    t, n = hit_ellipsoids(
        o,
        d,
        np.array([[10.0, 0, 0], [10.0, 3, 0], [4, 0, 0]]),
        np.array([[2.0, 1, 1], [2.0, 1, 1], [1, 1, 3]]),
        np.zeros(3),
    )
    assert np.allclose(t[[0, 2]], [8.0, 3.0]) and np.isinf(t[1]) and np.allclose(n[0], [-1, 0, 0])
    # a cylinder (r0 == r1) and a cone narrowing to 0 at the top, both standing on z = -1
    o, d = _rays((1, 0, 0), (1, 0, 0), (1, 0, 0))
    base = np.array([[6.0, 0, -1], [6.0, 0, -1], [6.0, 0, -1]])
    t, n = hit_frustums(
        o, d, base, np.array([2.0, 2.0, 0.5]), np.array([0.5, 1.0, 0.5]), np.array([0.5, 0.0, 0.5])
    )
    assert np.isclose(t[0], 5.5)  # cylinder radius 0.5
    assert np.isclose(t[1], 5.5)  # cone: radius 0.5 at mid height z = 0
    assert n[1, 2] > 0  # a cone's side faces up
    assert np.isinf(t[2])  # too short to reach z = 0


def _brute_force(street, sensor, origins, rot, t_world, salt):
    """Nearest object hit per ray testing every ray against every primitive (no culling)."""
    dirs = sensor.directions @ rot.T
    best = street.ground.intersect(origins, dirs)
    label = np.full(len(dirs), 255, np.int64)
    mid = origins.mean(0)
    for p in street.primitives:
        centers = p.centers_at(t_world)
        near = np.flatnonzero(np.linalg.norm(centers - mid, axis=1) < 40.0)
        for k in near:

            def rep(a: np.ndarray, k: int = k) -> np.ndarray:
                return np.repeat(a[k][None], len(dirs), 0)

            if p.kind == BOX:
                t, _ = hit_boxes(origins, dirs, rep(centers), rep(p.size), rep(p.yaw))
            elif p.kind == ELLIPSOID:
                t, _ = hit_ellipsoids(origins, dirs, rep(centers), rep(p.size), rep(p.yaw))
            else:
                t, _ = hit_frustums(
                    origins,
                    dirs,
                    rep(centers),
                    rep(p.size[:, 2]),
                    rep(p.size[:, 0]),
                    rep(p.size[:, 1]),
                )
            if p.porosity[k] > 0:
                through = passes_through(
                    np.arange(len(dirs)),
                    np.full(len(dirs), p.uid[k]),
                    p.kind,
                    np.full(len(dirs), p.porosity[k]),
                    salt,
                )
                t = np.where(through, np.inf, t)
            closer = t < best
            best = np.where(closer, t, best)
            label = np.where(closer, p.label[k], label)
    return best, label


def test_culled_cast_matches_brute_force():
    street = generate_street(seed=4, length=20.0, ego_speed=8.0)
    sensor = SensorModel("test", tuple(np.linspace(-25.0, 12.0, 12)), columns=180, max_range=35.0)
    n = sensor.beams * sensor.columns
    # a moving sensor: every column fires from its own position, as in a drive
    col_x = 2.0 + np.linspace(0.0, 0.8, sensor.columns)
    origins = np.stack([np.tile(col_x, sensor.beams), np.full(n, street.ego_y), np.full(n, 1.8)], 1)
    rot = rotation(0.05, np.radians(0.8), np.radians(-0.6))  # heading plus a rocking body
    hits = cast(street, sensor, origins, yaw=0.05, t_world=0.3, salt=17, rotation=rot)
    ref_t, ref_label = _brute_force(street, sensor, origins, rot, 0.3, salt=17)
    near = ref_t < 30.0  # the brute force only looked at primitives within 40 m
    assert near.sum() > 0.5 * n
    assert np.allclose(hits.t[near], ref_t[near])
    objects = near & (ref_label != 255)
    assert objects.sum() > 100
    assert np.array_equal(hits.label[objects], ref_label[objects])


def test_ground_road_terrain_side_streets_and_car_parks():
    from pipeline.synth.classes import DRIVEABLE, SIDEWALK, TERRAIN
    from pipeline.synth.ground import Ground

    g = Ground(
        road_half=5.0,
        line_y=np.array([0.0]),
        line_half=np.array([0.1]),
        line_dash=np.array([3.0]),
        line_period=np.array([9.0]),
        line_refl=np.array([0.6]),
        patches=np.zeros((0, 5)),
        terrain_y=(8.0, 8.0),
        terrain_z=(0.1, 0.1),
        terrain_slope=(0.05, 0.05),
        terrain_refl=(0.2, 0.2),
        asphalt_refl=0.05,
        cross_x=np.array([50.0]),
        cross_half=np.array([3.0]),
        cross_walk=np.array([2.0]),
        cross_side=np.array([1]),
        lots=np.array([[100.0, 120.0, -30.0, -8.0]]),
    )
    xy = np.array(
        [
            [1.0, 0.0],
            [4.0, 0.0],
            [0.0, 3.0],
            [0.0, 6.0],
            [0.0, 18.0],
            [50.0, 18.0],
            [50.0, -18.0],
            [54.0, 18.0],
            [110.0, -18.0],
        ]
    )
    o = np.concatenate([xy, np.full((len(xy), 1), 1.8)], 1)
    d = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    t = g.intersect(o, d)
    terrain_z = 0.1 + 0.05 * (18.0 - 8.0)
    assert np.allclose(t, [1.8, 1.8, 1.8, 1.8, 1.8 - terrain_z, 1.8, 1.8 - terrain_z, 1.8, 1.8 - terrain_z])
    label, refl = g.shade(xy[:, 0], xy[:, 1])
    assert label.tolist() == [
        DRIVEABLE,
        DRIVEABLE,
        DRIVEABLE,
        SIDEWALK,
        TERRAIN,
        DRIVEABLE,
        TERRAIN,
        SIDEWALK,
        DRIVEABLE,
    ]
    assert refl[0] == np.float32(0.6) and refl[1] < 0.1  # a dash of the centre line, then bare asphalt
