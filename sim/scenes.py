"""Scenes: radar scatterers with ground-truth landmarks, wall segments and occluders.

A scene holds point scatterers (position, mean RCS in m^2, kind, optional surface normal) and the
objects that block the beam: discs (trunks, poles, rocks) and wall segments (buildings, cars,
fences).
Generators are deterministic for a given numpy Generator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from scipy.spatial import cKDTree


class Kind(IntEnum):
    TRUNK = 0
    CANOPY = 1
    WALL = 2
    POLE = 3
    CAR = 4
    ROCK = 5
    BUSH = 6
    GROUND = 7


# Speckle looks (gamma shape) per kind: stable structures fluctuate less than vegetation.
SPECKLE_LOOKS = {
    Kind.TRUNK: 4.0,
    Kind.CANOPY: 1.0,
    Kind.WALL: 2.0,
    Kind.POLE: 8.0,
    Kind.CAR: 2.0,
    Kind.ROCK: 4.0,
    Kind.BUSH: 1.0,
    Kind.GROUND: 1.0,
}


@dataclass
class SceneBuilder:
    """Accumulates scatterers, landmarks and walls; `build` freezes them into a Scene."""

    xy: list[np.ndarray] = field(default_factory=list)
    rcs: list[np.ndarray] = field(default_factory=list)
    kind: list[np.ndarray] = field(default_factory=list)
    normal: list[np.ndarray] = field(default_factory=list)
    landmark_xy: list[tuple[float, float]] = field(default_factory=list)
    landmark_radius: list[float] = field(default_factory=list)
    landmark_kind: list[Kind] = field(default_factory=list)
    walls: list[tuple[float, float, float, float]] = field(default_factory=list)
    wall_spacing: float = 0.25  # m between wall scatterers; about one per range bin is enough

    def points(self, xy, rcs: np.ndarray | float, kind: Kind, normal: np.ndarray | None = None):
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        self.xy.append(xy)
        self.rcs.append(np.broadcast_to(np.asarray(rcs, dtype=float), len(xy)).copy())
        self.kind.append(np.full(len(xy), int(kind), dtype=np.uint8))
        self.normal.append(np.zeros((len(xy), 2)) if normal is None else normal.reshape(-1, 2))

    def landmark(self, x: float, y: float, radius: float, rcs: float, kind: Kind) -> None:
        self.landmark_xy.append((x, y))
        self.landmark_radius.append(radius)
        self.landmark_kind.append(kind)
        self.points(np.array([[x, y]]), np.array([rcs]), kind)

    def wall(self, p0, p1, rcs_per_m2: float, kind: Kind = Kind.WALL, rng=None) -> None:
        """A wall segment sampled as dense scatterers with the wall's normal (specular returns)."""
        p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
        length = float(np.hypot(*(p1 - p0)))
        if length < 1e-6:
            return
        n = max(2, int(length / self.wall_spacing))
        s = (np.arange(n) + 0.5) / n
        if rng is not None:
            s = s + rng.uniform(-0.3, 0.3, n) / n
        pts = p0 + s[:, None] * (p1 - p0)
        tangent = (p1 - p0) / length
        normal = np.tile([-tangent[1], tangent[0]], (n, 1))
        self.points(pts, rcs_per_m2 * length / n, kind, normal)
        self.walls.append((*p0, *p1))

    def box(self, center, size, angle: float, rcs: float, kind: Kind, rng=None) -> None:
        """A rectangle (building, car) as four walls."""
        c, s = np.cos(angle), np.sin(angle)
        hx, hy = size[0] / 2.0, size[1] / 2.0
        corners = [
            (center[0] + c * ex - s * ey, center[1] + s * ex + c * ey)
            for ex, ey in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
        ]
        for i in range(4):
            self.wall(corners[i], corners[(i + 1) % 4], rcs, kind, rng)

    def build(self, name: str) -> Scene:
        empty2 = np.zeros((0, 2))
        return Scene(
            name=name,
            xy=np.concatenate(self.xy) if self.xy else empty2,
            rcs=np.concatenate(self.rcs) if self.rcs else np.zeros(0),
            kind=np.concatenate(self.kind) if self.kind else np.zeros(0, np.uint8),
            normal=np.concatenate(self.normal) if self.normal else empty2,
            landmark_xy=np.array(self.landmark_xy, dtype=float).reshape(-1, 2),
            landmark_radius=np.array(self.landmark_radius, dtype=float),
            landmark_kind=np.array([int(k) for k in self.landmark_kind], dtype=np.uint8),
            walls=np.array(self.walls, dtype=float).reshape(-1, 4),
        )


@dataclass
class Scene:
    name: str
    xy: np.ndarray  # (n, 2) scatterer positions
    rcs: np.ndarray  # (n,) mean RCS, m^2
    kind: np.ndarray  # (n,) Kind
    normal: np.ndarray  # (n, 2) unit normal for specular surfaces, zeros for isotropic
    landmark_xy: np.ndarray  # (m, 2) ground-truth point landmarks (trees, poles, rocks)
    landmark_radius: np.ndarray  # (m,) disc radius, also used as occluder
    landmark_kind: np.ndarray  # (m,)
    walls: np.ndarray  # (w, 4) segments x0, y0, x1, y1 (occluders)

    def __post_init__(self) -> None:
        self.tree = cKDTree(self.xy) if len(self.xy) else None
        self.landmark_tree = cKDTree(self.landmark_xy) if len(self.landmark_xy) else None
        mids = (self.walls[:, :2] + self.walls[:, 2:]) / 2.0
        self.wall_tree = cKDTree(mids) if len(mids) else None
        lengths = np.hypot(*(self.walls[:, 2:] - self.walls[:, :2]).T) if len(mids) else [0.0]
        self.max_wall_half_length = float(np.max(lengths)) / 2.0

    def scatterers_near(self, center, radius: float) -> np.ndarray:
        return _query(self.tree, center, radius)

    def landmarks_near(self, center, radius: float) -> np.ndarray:
        return _query(self.landmark_tree, center, radius)

    def walls_near(self, center, radius: float) -> np.ndarray:
        return _query(self.wall_tree, center, radius + self.max_wall_half_length)

    def without_points_near(self, path_xy: np.ndarray, clearance: float) -> Scene:
        """Drop scatterers and landmarks the vehicle would drive through."""
        if not len(self.xy):
            return self
        path = cKDTree(path_xy)
        keep = path.query(self.xy, distance_upper_bound=clearance)[0] > clearance
        keep_lm = path.query(self.landmark_xy)[0] > clearance if len(self.landmark_xy) else []
        return Scene(
            self.name,
            self.xy[keep],
            self.rcs[keep],
            self.kind[keep],
            self.normal[keep],
            self.landmark_xy[keep_lm],
            self.landmark_radius[keep_lm],
            self.landmark_kind[keep_lm],
            self.walls,
        )


def _query(tree: cKDTree | None, center, radius: float) -> np.ndarray:
    if tree is None:
        return np.zeros(0, dtype=int)
    return np.asarray(tree.query_ball_point(center, radius), dtype=int)


# --- generators ------------------------------------------------------------------------------


def add_tree(b: SceneBuilder, rng: np.random.Generator, x: float, y: float, canopy: int) -> None:
    """A trunk (point scatterer, random RCS) with weak canopy clutter around it."""
    radius = rng.uniform(0.08, 0.2)
    b.landmark(x, y, radius, rng.lognormal(np.log(1.0), 0.5), Kind.TRUNK)
    if canopy:
        r = 1.2 * np.sqrt(rng.uniform(0.0, 1.0, canopy))
        a = rng.uniform(0.0, 2.0 * np.pi, canopy)
        pts = np.column_stack([x + r * np.cos(a), y + r * np.sin(a)])
        b.points(pts, rng.uniform(0.005, 0.03, canopy), Kind.CANOPY)


def ground_clutter(b: SceneBuilder, rng, bbox, density: float, rcs: float) -> None:
    """Weak diffuse returns from the ground (grass, gravel), `density` per m^2."""
    (x0, y0), (x1, y1) = bbox
    n = rng.poisson(density * (x1 - x0) * (y1 - y0))
    pts = np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)])
    b.points(pts, rng.exponential(rcs, n), Kind.GROUND)


def orchard(
    rng: np.random.Generator,
    rows: range,
    row_length: float,
    row_spacing: float = 4.5,
    tree_spacing: tuple[float, float] = (1.5, 2.5),
    missing_fraction: float = 0.05,
    headland: float = 12.0,
) -> SceneBuilder:
    """Tree rows along +x at y = j * row_spacing, with missing trees and fenced headlands."""
    b = SceneBuilder()
    for j in rows:
        x = rng.uniform(0.0, tree_spacing[1])
        while x < row_length:
            if rng.uniform() >= missing_fraction:
                add_tree(b, rng, x + rng.normal(0, 0.05), j * row_spacing + rng.normal(0, 0.08), 3)
            x += rng.uniform(*tree_spacing)
    y0, y1 = rows.start * row_spacing, (rows.stop - 1) * row_spacing
    for fence_x in (-headland, row_length + headland):
        for y in np.arange(y0 - headland, y1 + headland, 3.0):
            b.landmark(fence_x, y + rng.normal(0, 0.1), 0.05, 0.3, Kind.POLE)
    bbox = ((-headland - 20, y0 - headland - 20), (row_length + headland + 20, y1 + headland + 20))
    ground_clutter(b, rng, bbox, 0.05, 0.01)
    return b


def natural(rng: np.random.Generator, bbox) -> SceneBuilder:
    """Irregular clusters of trees, rocks and bushes on open ground."""
    b = SceneBuilder()
    (x0, y0), (x1, y1) = bbox
    area = (x1 - x0) * (y1 - y0)
    centers = rng.uniform((x0, y0), (x1, y1), (rng.poisson(area / 2500.0) + 1, 2))
    for cx, cy in centers:
        for _ in range(rng.integers(2, 12)):
            add_tree(b, rng, cx + rng.normal(0, 8), cy + rng.normal(0, 8), 4)
    for x, y in rng.uniform((x0, y0), (x1, y1), (rng.poisson(area / 1500.0), 2)):
        b.landmark(x, y, rng.uniform(0.2, 0.6), rng.lognormal(np.log(2.0), 0.7), Kind.ROCK)
    bushes = rng.uniform((x0, y0), (x1, y1), (rng.poisson(area / 150.0), 2))
    b.points(bushes, rng.uniform(0.02, 0.1, len(bushes)), Kind.BUSH)
    ground_clutter(b, rng, bbox, 0.05, 0.01)
    return b


def parking(
    rng: np.random.Generator, bbox, lane_y: np.ndarray, wall_spacing: float = 0.25
) -> SceneBuilder:
    """An open lot: light poles on a grid, a few parked cars, a kerb line. Few features."""
    b = SceneBuilder(wall_spacing=wall_spacing)
    (x0, y0), (x1, y1) = bbox
    for x in np.arange(x0, x1, 30.0):
        for y in np.arange(y0, y1, 30.0):
            b.landmark(x + rng.normal(0, 0.5), y + rng.normal(0, 0.5), 0.1, 3.0, Kind.POLE)
    n_cars = rng.poisson((x1 - x0) / 40.0)
    for _ in range(n_cars):
        y = rng.choice(lane_y) + rng.choice([-6.0, 6.0])
        b.box(
            (rng.uniform(x0, x1), y),
            (4.5, 1.8),
            np.pi / 2 + rng.normal(0, 0.05),
            2.0,
            Kind.CAR,
            rng,
        )
    for y in (y0, y1):
        b.points(
            np.column_stack([np.arange(x0, x1, 1.0), np.full(int(np.ceil(x1 - x0)), y)]),
            0.05,
            Kind.WALL,
        )
    ground_clutter(b, rng, bbox, 0.02, 0.005)
    return b


@dataclass(frozen=True)
class CityStyle:
    block: float = 70.0  # street spacing, m
    street_half_width: float = 7.0
    splits: tuple[int, int] = (2, 4)  # buildings per block side (min, max)
    wall_rcs: float = 1.0  # per m^2 of wall at normal incidence
    pole_spacing: float = 30.0
    street_tree_spacing: float = 12.0
    car_density: float = 0.03  # parked cars per m of kerb
    fence: bool = False


RESIDENTIAL = CityStyle()
INDUSTRIAL = CityStyle(
    block=110.0,
    street_half_width=9.0,
    splits=(1, 2),
    wall_rcs=2.0,
    street_tree_spacing=0.0,
    car_density=0.01,
    fence=True,
)


def city(
    rng: np.random.Generator, bbox, style: CityStyle, wall_spacing: float = 0.25
) -> SceneBuilder:
    """Street grid (streets on multiples of `block`), buildings set back inside each block."""
    b = SceneBuilder(wall_spacing=wall_spacing)
    (x0, y0), (x1, y1) = bbox
    B, w = style.block, style.street_half_width
    for i in range(int(np.floor(x0 / B)), int(np.ceil(x1 / B))):
        for j in range(int(np.floor(y0 / B)), int(np.ceil(y1 / B))):
            _city_block(b, rng, (i * B + w, j * B + w), (B - 2 * w, B - 2 * w), style)
    return b


def _city_block(b: SceneBuilder, rng, corner, size, style: CityStyle) -> None:
    setback = rng.uniform(1.0, 4.0)
    nx, ny = (int(rng.integers(style.splits[0], style.splits[1] + 1)) for _ in range(2))
    inner = (size[0] - 2 * setback, size[1] - 2 * setback)
    cell = (inner[0] / nx, inner[1] / ny)
    for ix in range(nx):
        for iy in range(ny):
            if rng.uniform() < 0.15:
                continue
            gap = rng.uniform(2.0, 6.0)
            dims = (cell[0] - gap, cell[1] - gap)
            center = (
                corner[0] + setback + (ix + 0.5) * cell[0],
                corner[1] + setback + (iy + 0.5) * cell[1],
            )
            b.box(center, dims, rng.normal(0, 0.02), style.wall_rcs, Kind.WALL, rng)
    _kerbside(b, rng, corner, size, style)


def _kerbside(b: SceneBuilder, rng, corner, size, style: CityStyle) -> None:
    """Poles, street trees, parked cars and fences along the four sides of a block."""
    x0, y0 = corner
    x1, y1 = x0 + size[0], y0 + size[1]
    corners = np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], dtype=float)
    for i in range(4):
        p0, p1 = corners[i], corners[(i + 1) % 4]
        length = float(np.hypot(*(p1 - p0)))
        tangent = (p1 - p0) / length
        outward = np.array([tangent[1], -tangent[0]])
        for s in np.arange(rng.uniform(0, style.pole_spacing), length, style.pole_spacing):
            px, py = p0 + s * tangent + 0.5 * outward
            b.landmark(float(px), float(py), 0.12, 5.0, Kind.POLE)
        if style.street_tree_spacing > 0:
            for s in np.arange(rng.uniform(0, 5), length, style.street_tree_spacing):
                tx, ty = p0 + s * tangent - 0.8 * outward
                add_tree(b, rng, float(tx), float(ty), 3)
        for s in rng.uniform(3, length - 3, rng.poisson(style.car_density * length)):
            c = p0 + s * tangent + 1.6 * outward
            b.box(
                c,
                (4.5, 1.8),
                np.arctan2(tangent[1], tangent[0]) + rng.normal(0, 0.03),
                2.0,
                Kind.CAR,
                rng,
            )
        if style.fence:
            b.wall(p0 - 0.3 * outward, p1 - 0.3 * outward, 0.3, Kind.WALL, rng)
