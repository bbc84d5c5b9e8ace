"""A small TF buffer: the transforms of ``/tf`` and ``/tf_static``, looked up between two frames at a
time, interpolated (translation linearly, rotation by quaternion slerp, vectorised over stamps).

Edges are stored as parent -> child (``header.frame_id`` -> ``child_frame_id``): the pose of the
child in the parent frame. A lookup walks the tree from the source frame up to the target frame
(or to their common ancestor and down again) and composes the edges at the requested stamps.
A dynamic edge is interpolated between its two nearest samples and held at its first / last
sample for stamps up to ``max_extrapolation_ns`` outside them; further out the lookup fails.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (x, y, z, w) -> (..., 3, 3) rotation matrices."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation of (..., 4) quaternions at fractions ``t`` (...,), shortest arc."""
    q0 = q0 / np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where((dot < 0)[..., None], -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    near = sin < 1e-6
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    out = w0[..., None] * q0 + w1[..., None] * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


@dataclass
class _Edge:
    static: bool
    stamps: list[int] = field(default_factory=list)
    translations: list[tuple[float, ...]] = field(default_factory=list)  # (x, y, z) per stamp
    rotations: list[tuple[float, ...]] = field(default_factory=list)  # (x, y, z, w) per stamp
    _arrays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def add(self, stamp: int, t: Sequence[float], q: Sequence[float]) -> None:
        self.stamps.append(int(stamp))
        self.translations.append(tuple(t))
        self.rotations.append(tuple(q))
        self._arrays = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._arrays is None:
            s = np.asarray(self.stamps, dtype=np.int64)
            order = np.argsort(s, kind="stable")
            self._arrays = (
                s[order],
                np.asarray(self.translations, dtype=np.float64)[order],
                np.asarray(self.rotations, dtype=np.float64)[order],
            )
        return self._arrays

    def at(self, stamps: np.ndarray, max_extrapolation_ns: int) -> np.ndarray | None:
        """(K, 4, 4) parent-from-child at ``stamps``, or None if any stamp is too far outside."""
        s, t, q = self.arrays()
        if self.static or len(s) == 1:
            if not self.static and np.any(np.abs(stamps - s[0]) > max_extrapolation_ns):
                return None
            trans = np.broadcast_to(t[-1], (len(stamps), 3))
            rot = np.broadcast_to(q[-1], (len(stamps), 4))
        else:
            if np.any(stamps < s[0] - max_extrapolation_ns) or np.any(stamps > s[-1] + max_extrapolation_ns):
                return None
            clamped = np.clip(stamps, s[0], s[-1])
            hi = np.clip(np.searchsorted(s, clamped, side="left"), 1, len(s) - 1)
            lo = hi - 1
            span = (s[hi] - s[lo]).astype(np.float64)
            frac = np.where(span > 0, (clamped - s[lo]) / np.where(span > 0, span, 1.0), 0.0)
            trans = t[lo] + frac[:, None] * (t[hi] - t[lo])
            rot = slerp(q[lo], q[hi], frac)
        out = np.tile(np.eye(4), (len(stamps), 1, 1))
        out[:, :3, :3] = quat_to_matrix(np.asarray(rot))
        out[:, :3, 3] = trans
        return out


class TfBuffer:
    """Transforms of a whole log; ``lookup(target, source, stamps)`` -> target-from-source 4x4s."""

    def __init__(self, max_extrapolation_ns: int = 500_000_000):
        self.max_extrapolation_ns = max_extrapolation_ns
        self._edges: dict[tuple[str, str], _Edge] = {}
        self._parent: dict[str, str] = {}

    def add(
        self,
        parent: str,
        child: str,
        stamp_ns: int,
        translation: Sequence[float],
        rotation_xyzw: Sequence[float],
        static: bool,
    ) -> None:
        """Record ``child``'s pose in ``parent`` at ``stamp_ns``; a static edge keeps its latest sample."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if not parent or not child or parent == child:
            return
        if self._parent.get(child, parent) != parent:  # a child has one parent; keep the first
            return
        self._parent[child] = parent
        edge = self._edges.setdefault((parent, child), _Edge(static))
        if static:
            edge.stamps, edge.translations, edge.rotations = [], [], []
        edge.add(stamp_ns, translation, rotation_xyzw)

    @property
    def frames(self) -> list[str]:
        return sorted(set(self._parent) | set(self._parent.values()))

    def edges(self) -> list[tuple[str, str, bool]]:
        """(parent, child, static) for every edge."""
        return sorted((p, c, e.static) for (p, c), e in self._edges.items())

    def root(self, frame: str) -> str:
        """The top of ``frame``'s tree (the log's fixed frame, e.g. ``map`` or ``odom``)."""
        frame, seen = frame.lstrip("/"), set()
        while frame in self._parent and frame not in seen:
            seen.add(frame)
            frame = self._parent[frame]
        return frame

    def _chain(self, frame: str) -> list[str]:
        chain, seen = [frame], {frame}
        while chain[-1] in self._parent and self._parent[chain[-1]] not in seen:
            chain.append(self._parent[chain[-1]])
            seen.add(chain[-1])
        return chain

    def _up(self, chain: list[str], stamps: np.ndarray) -> np.ndarray | None:
        """top-of-chain-from-chain[0] at ``stamps`` (composing parent-from-child edges upwards)."""
        out = np.tile(np.eye(4), (len(stamps), 1, 1))
        for child, parent in itertools.pairwise(chain):
            m = self._edges[(parent, child)].at(stamps, self.max_extrapolation_ns)
            if m is None:
                return None
            out = m @ out
        return out

    def lookup(self, target: str, source: str, stamps_ns: ArrayLike) -> np.ndarray | None:
        """(K, 4, 4) target-from-source at each stamp, or None if the frames do not connect there."""
        stamps = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
        target, source = target.lstrip("/"), source.lstrip("/")
        up_s, up_t = self._chain(source), self._chain(target)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            return None
        a = self._up(up_s[: up_s.index(common) + 1], stamps)
        b = self._up(up_t[: up_t.index(common) + 1], stamps)
        if a is None or b is None:
            return None
        return np.linalg.inv(b) @ a
