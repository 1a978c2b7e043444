"""Floors the car drives on: a plain floor, and a dark tape line laid out from straights and arcs."""

from __future__ import annotations

import dataclasses

import numpy as np

TAPE_WIDTH = 0.019
"""Electrical tape, 3/4 in: about two sensors of the 9.5 mm-pitch bar see it at once ("00011000")."""


class PlainFloor:
    """A uniform light floor: every sensor reads 0."""

    def is_dark(self, points: np.ndarray) -> np.ndarray:
        return np.zeros(len(points), dtype=bool)


@dataclasses.dataclass(frozen=True)
class Arc:
    """A course piece: `length` metres along a circle of signed `radius` (> 0 turns left); inf = straight."""

    length: float
    radius: float = np.inf

    def __post_init__(self) -> None:
        if not self.length > 0:
            raise ValueError(f"Arc.length must be > 0 m, got {self.length}")
        if self.radius == 0:
            raise ValueError("Arc.radius must be non-zero (use inf for a straight)")


class Line:
    """A dark tape line along a polyline, sampled every `spacing` metres from the start pose (0, 0, 0).

    The course must keep its stretches over 0.8 m apart (measured along the floor) so that a sensor
    never sees two stretches and the nearest point (hence progress) is unambiguous.
    """

    _COARSE = 5  # vertices per coarse-pass sample
    _WINDOW = 20  # segments searched either side of the coarse nearest vertex

    def __init__(self, pieces: list[Arc], width: float = TAPE_WIDTH, spacing: float = 0.02):
        if not pieces:
            raise ValueError("a Line needs at least one piece")
        if not width > 0:
            raise ValueError(f"width must be > 0 m, got {width}")
        self.width = width
        points = [np.zeros(2)]
        heading = 0.0
        for piece in pieces:
            n = max(1, int(np.ceil(piece.length / spacing)))
            ds = piece.length / n
            for _ in range(n):
                turn = 0.0 if np.isinf(piece.radius) else ds / piece.radius
                mid = heading + 0.5 * turn
                points.append(points[-1] + ds * np.array([np.cos(mid), np.sin(mid)]))
                heading += turn
        self.points = np.array(points)  # (M, 2)
        seg = np.diff(self.points, axis=0)  # (M-1, 2)
        self._seg_len = np.linalg.norm(seg, axis=1)
        self._seg_dir = seg / self._seg_len[:, None]
        self.arclength = np.concatenate([[0.0], np.cumsum(self._seg_len)])  # (M,)
        self.length = float(self.arclength[-1])

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed lateral offset (> 0 left of the line's direction) and arclength of the nearest point.

        Points (N, 2). A coarse pass over every `_COARSE`-th vertex picks a window of segments per
        point, then the exact foot is found in that window: O(N * (M / 5 + 40)) rather than O(N * M).
        Exact for points within 0.4 m of the tape, which is all the sensors and the progress need.
        """
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        coarse = self.points[:: self._COARSE]  # (C, 2)
        nearest = np.argmin(np.sum((points[:, None] - coarse[None]) ** 2, axis=-1), axis=1) * self._COARSE
        n_seg = len(self._seg_len)
        first = np.clip(nearest - self._WINDOW, 0, max(0, n_seg - 2 * self._WINDOW))  # (N,)
        seg = np.minimum(first[:, None] + np.arange(2 * self._WINDOW), n_seg - 1)  # (N, K)
        start, direction, seg_len = self.points[seg], self._seg_dir[seg], self._seg_len[seg]  # (N, K, ...)
        rel = points[:, None, :] - start  # (N, K, 2)
        along = np.clip(np.sum(rel * direction, axis=-1), 0.0, seg_len)  # (N, K)
        dist2 = np.sum((rel - along[..., None] * direction) ** 2, axis=-1)  # (N, K)
        best = np.argmin(dist2, axis=1)  # (N,)
        idx = np.arange(len(points))
        d, r = direction[idx, best], rel[idx, best]
        cross = d[:, 0] * r[:, 1] - d[:, 1] * r[:, 0]
        lateral = np.where(cross >= 0, 1.0, -1.0) * np.sqrt(dist2[idx, best])
        return lateral, self.arclength[seg[idx, best]] + along[idx, best]

    def point_at(self, arclength: float) -> np.ndarray:
        """World point (2,) on the line at `arclength` metres from its start (clamped to the ends)."""
        s = float(np.clip(arclength, 0.0, self.length))
        return np.array([np.interp(s, self.arclength, self.points[:, k]) for k in range(2)])

    def is_dark(self, points: np.ndarray) -> np.ndarray:
        lateral, _ = self.project(points)
        return np.abs(lateral) < 0.5 * self.width


def default_course() -> list[Arc]:
    """A 13.6 m course with turns both ways: a left, a hairpin right, a wide left, a left, an S-bend.

    Radii of 0.7-0.9 m are within reach of the slow and the fast turners at 5 Hz, and no two stretches
    come within 0.8 m of each other, so the sensors never see another stretch of tape.
    """
    quarter = np.pi / 2
    return [
        Arc(1.2),
        Arc(0.7 * quarter, 0.7),  # left
        Arc(0.8),
        Arc(0.7 * quarter * 2, -0.7),  # right, 180 deg
        Arc(0.6),
        Arc(0.9 * quarter, 0.9),  # wide left
        Arc(1.0),
        Arc(0.75 * quarter, 0.75),  # left
        Arc(0.7),
        Arc(0.7 * quarter, -0.7),  # S-bend: right...
        Arc(0.7 * quarter, 0.7),  # ...then left
        Arc(1.2),
    ]
