"""A fleet of procedural spacecraft: what a generic encoder trains on.

``fleet_spacecraft(seed, index)`` builds member ``index`` of the fleet from primitives, a pure
function of ``(seed, index)`` (``spacepose generate --fleet N`` shows member i % N in sequence i):
a box or cylindrical bus, zero to two solar wings of one to three panels (tilted about their axis
or not), a dish on a mast, whip antennas, instruments, star trackers, a boom, a launch ring and a
nozzle, each present or not and placed by the draw, then scaled to a bounding radius in
``RADIUS_RANGE_M`` (the built-in model's is 1.14 m, so the scene's distances suit every member).
Parts reuse the built-in model's part ids and names (bus MLI, radiator, cells, panel back,
instrument, antenna, star tracker, structure) with materials drawn per member from real finishes,
so ``--appearance randomized`` varies them further as it does the built-in model's.

Keypoints (``extreme_keypoints``): the mesh vertex farthest along each of a fixed list of body
directions (the eight octant diagonals, then the six axes), each at least ``MIN_SEPARATION`` of the
bounding diameter from those already chosen. The same index means the same kind of place on every
member ("the +x+y+z-most corner"); which physical part it lands on, and which way a member's +x
faces, only its own shape tells, so a network has to learn them member by member, from the several
sequences that show each. At the cpu preset's scale it does not (zoo:cpu-generic, 20 members:
held-out PCK@10 29 %, benchmarks/results/zoo.md).

Body frame: metres, origin at the bus centre, the bus axes along the body axes.
"""

from __future__ import annotations

import numpy as np

from spacepose.synthetic.spacecraft import (
    ANTENNA,
    BUS,
    CELLS,
    INSTRUMENT,
    PANEL,
    PATTERN_CELLS,
    PATTERN_MLI,
    RADIATOR,
    STAR_TRACKER,
    STRUCTURE,
    Material,
    Mesh,
    Part,
    SpacecraftModel,
    box,
    concatenate,
    cylinder,
    proba2_parts,
)

FLEET_SALT = 0xF1EE  # the fleet's own random stream, apart from trajectories and looks
RADIUS_RANGE_M = (0.75, 1.6)
MIN_SEPARATION = 0.12  # share of the bounding diameter between two keypoints
FLEET_KEYPOINTS = 8

_OCTANTS = [(sx, sy, sz) for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)]
_AXES = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
KEYPOINT_DIRECTIONS = np.array(_OCTANTS + _AXES, dtype=np.float64)
MAX_FLEET_KEYPOINTS = len(KEYPOINT_DIRECTIONS)

# Bus finishes (linear RGB albedo, specular, exponent, pattern): gold and silver MLI, white paint,
# black paint, bare grey aluminium.
_BUS_FINISHES = (
    Material((0.62, 0.42, 0.12), (0.55, 0.42, 0.2), 45.0, PATTERN_MLI),
    Material((0.62, 0.62, 0.64), (0.6, 0.6, 0.62), 50.0, PATTERN_MLI),
    Material((0.78, 0.78, 0.75), (0.08, 0.08, 0.08), 15.0),
    Material((0.05, 0.05, 0.055), (0.3, 0.3, 0.3), 40.0),
    Material((0.42, 0.42, 0.44), (0.5, 0.5, 0.5), 60.0),
)
_CELL_COLOURS = ((0.025, 0.04, 0.13), (0.01, 0.02, 0.08), (0.012, 0.012, 0.016), (0.05, 0.025, 0.1))


def keypoint_name(direction: np.ndarray) -> str:
    """``extreme_pxpymz`` for (1, 1, -1); an axis: ``extreme_px``."""
    labels = []
    for axis, value in zip("xyz", direction):
        if value:
            labels.append(("p" if value > 0 else "m") + axis)
    return "extreme_" + "".join(labels)


def extreme_keypoints(vertices: np.ndarray, count: int = FLEET_KEYPOINTS) -> np.ndarray:
    """(count, 3) points of ``vertices`` (V, 3): for each of the first ``count`` entries of
    ``KEYPOINT_DIRECTIONS``, the vertex farthest along it that lies at least ``MIN_SEPARATION`` of
    the bounding diameter from the points already chosen (the farthest from them if none does)."""
    if not 4 <= count <= MAX_FLEET_KEYPOINTS:
        raise ValueError(f"count = {count}; expected 4..{MAX_FLEET_KEYPOINTS}")
    points = np.unique(np.asarray(vertices, dtype=np.float64), axis=0)
    min_gap = MIN_SEPARATION * float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    chosen: list[np.ndarray] = []
    for direction in KEYPOINT_DIRECTIONS[:count]:
        order = np.argsort(-(points @ direction), kind="stable")
        if chosen:
            gaps = np.linalg.norm(points[order, None, :] - np.asarray(chosen)[None], axis=2).min(axis=1)
            far = np.flatnonzero(gaps >= min_gap)
            pick = order[far[0]] if len(far) else order[int(np.argmax(gaps))]
        else:
            pick = order[0]
        chosen.append(points[pick])
    return np.asarray(chosen)


def _turned(mesh: Mesh, rotation: np.ndarray, offset: np.ndarray) -> Mesh:
    """``mesh`` turned by ``rotation`` (3, 3) about the origin, then moved by ``offset`` (3,)."""
    return Mesh((mesh.positions @ rotation.T + offset).astype(np.float32),
                (mesh.normals @ rotation.T).astype(np.float32), mesh.part_ids)


def _axis_turn(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _bus(rng: np.random.Generator) -> tuple[list[Mesh], np.ndarray]:
    """The bus and its face plates; returns the meshes and the bus's half extents (3,)."""
    if rng.uniform() < 0.3:  # a cylindrical bus along z
        radius, length = rng.uniform(0.3, 0.55), rng.uniform(0.5, 1.3)
        half = np.array([radius, radius, 0.5 * length])
        return [cylinder((0.0, 0.0, -half[2]), (0.0, 0.0, 1.0), radius, length, BUS, segments=20)], half
    half = 0.5 * rng.uniform(0.4, 1.1, size=3)
    meshes = [box((0.0, 0.0, 0.0), tuple(2 * half), BUS)]
    for _ in range(int(rng.integers(0, 3))):  # radiators or body-mounted cells on some faces
        axis, sign = int(rng.integers(3)), float(rng.choice([-1.0, 1.0]))
        size = 2 * half * rng.uniform(0.6, 0.9, size=3)
        size[axis] = 0.01
        centre = np.zeros(3)
        centre[axis] = sign * (half[axis] + 0.005)
        meshes.append(box(tuple(centre), tuple(size), RADIATOR if rng.uniform() < 0.6 else CELLS))
    return meshes, half


def _wing(rng: np.random.Generator, half: np.ndarray, side: float, panels: int, shape: tuple[float, float],
          tilt: float) -> list[Mesh]:
    """One wing along ``side`` * y: ``panels`` panels of (width, height) ``shape`` after a yoke."""
    width, height = shape
    gap = rng.uniform(0.05, 0.35)
    z0 = rng.uniform(-0.4, 0.4) * half[2]
    local = [cylinder((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 0.015, gap, STRUCTURE, segments=10)]
    for k in range(panels):
        y = gap + (k + 0.5) * width + k * 0.02
        local.append(box((0.0, y, 0.0), (0.03, width, height), PANEL))
        local.append(box((0.017, y, 0.0), (0.004, width - 0.04, height - 0.04), CELLS))
    turn = _axis_turn(1, tilt)
    if side < 0:
        turn = _axis_turn(2, np.pi) @ turn
    return [_turned(m, turn, np.array([0.0, side * half[1], z0])) for m in local]


def _wings(rng: np.random.Generator, half: np.ndarray) -> list[Mesh]:
    if rng.uniform() < 0.2:
        return []
    sides = (1.0, -1.0) if rng.uniform() < 0.7 else (float(rng.choice([-1.0, 1.0])),)
    panels = int(rng.integers(1, 4))
    shape = (rng.uniform(0.3, 0.7), rng.uniform(0.4, 1.0))
    tilt = rng.uniform(-1.0, 1.0) if rng.uniform() < 0.5 else 0.0
    return [m for side in sides for m in _wing(rng, half, side, panels, shape, tilt)]


def _face_point(rng: np.random.Generator, half: np.ndarray, faces: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """A point on one of the bus's faces (indices 0..5: +x, -x, +y, -y, +z, -z) and its normal."""
    face = int(rng.choice(faces))
    axis, sign = face // 2, 1.0 if face % 2 == 0 else -1.0
    point = rng.uniform(-0.7, 0.7, size=3) * half
    point[axis] = sign * half[axis]
    normal = np.zeros(3)
    normal[axis] = sign
    return point, normal


def _dish(rng: np.random.Generator, half: np.ndarray) -> list[Mesh]:
    """A parabolic dish on a mast, both sides drawn (an open surface)."""
    if rng.uniform() < 0.55:
        return []
    base, normal = _face_point(rng, half, (0, 1, 4, 5))
    mast = rng.uniform(0.05, 0.3)
    radius = rng.uniform(0.2, 0.5)
    depth = 0.3 * radius
    e1 = np.cross(normal, [0.0, 1.0, 0.0] if abs(normal[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    vertex = base + mast * normal
    rings, segments = 4, 16
    def at(r: float, a: float) -> np.ndarray:
        return vertex + r * radius * (np.cos(a) * e1 + np.sin(a) * e2) + depth * r * r * normal
    positions = []
    for i in range(rings):
        for k in range(segments):
            a0, a1 = 2 * np.pi * k / segments, 2 * np.pi * (k + 1) / segments
            r0, r1 = i / rings, (i + 1) / rings
            quad = [at(r0, a0), at(r1, a0), at(r1, a1), at(r0, a0), at(r1, a1), at(r0, a1)]
            positions += quad
    front = np.asarray(positions)
    tri = front.reshape(-1, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    both = np.concatenate([front, tri[:, ::-1].reshape(-1, 3)])
    both_normals = np.concatenate([np.repeat(normals, 3, axis=0), -np.repeat(normals, 3, axis=0)])
    part = ANTENNA if rng.uniform() < 0.7 else RADIATOR
    dish = Mesh(both.astype(np.float32), both_normals.astype(np.float32), np.full(len(both), part, dtype=np.uint8))
    return [cylinder(tuple(base), tuple(normal), 0.03, mast + 0.02, STRUCTURE, segments=10), dish]


def _appendages(rng: np.random.Generator, half: np.ndarray) -> list[Mesh]:
    """Whips, instruments, star trackers, a boom, a launch ring and a nozzle, each by the draw."""
    meshes = []
    for _ in range(int(rng.integers(0, 4))):  # whip antennas, leaning off the face normal
        base, normal = _face_point(rng, half, (0, 1, 2, 3, 4, 5))
        lean = normal + 0.5 * rng.normal(size=3)
        meshes.append(cylinder(tuple(base), tuple(lean), 0.012, rng.uniform(0.2, 0.9), ANTENNA, segments=8))
    for _ in range(int(rng.integers(0, 3))):  # instruments on the top or bottom faces
        base, normal = _face_point(rng, half, (4, 5))
        if rng.uniform() < 0.5:
            size = rng.uniform(0.1, 0.3, size=3)
            meshes.append(box(tuple(base + 0.5 * size[2] * normal), tuple(size), INSTRUMENT))
        else:
            meshes.append(cylinder(tuple(base), tuple(normal), rng.uniform(0.04, 0.1), rng.uniform(0.1, 0.35),
                                   INSTRUMENT, segments=14))
    for _ in range(int(rng.integers(0, 3))):  # star trackers, tilted baffles
        base, normal = _face_point(rng, half, (0, 1, 2, 3, 4, 5))
        meshes.append(cylinder(tuple(base), tuple(normal + 0.6 * rng.normal(size=3)), 0.035, 0.1, STAR_TRACKER,
                               segments=10))
    if rng.uniform() < 0.3:  # a boom with a sensor box at its tip
        base, normal = _face_point(rng, half, (0, 1, 4, 5))
        length = rng.uniform(0.5, 1.3)
        meshes.append(cylinder(tuple(base), tuple(normal), 0.02, length, STRUCTURE, segments=8))
        meshes.append(box(tuple(base + (length + 0.05) * normal), (0.1, 0.1, 0.1), INSTRUMENT))
    bottom = np.array([0.0, 0.0, -half[2]])
    if rng.uniform() < 0.5:  # launch adapter ring
        meshes.append(cylinder(tuple(bottom), (0.0, 0.0, -1.0), rng.uniform(0.1, 0.9) * min(half[:2]), 0.05,
                               STRUCTURE, segments=20))
    if rng.uniform() < 0.3:  # apogee engine nozzle
        meshes.append(cylinder(tuple(bottom), (0.0, 0.0, -1.0), rng.uniform(0.05, 0.15), rng.uniform(0.1, 0.3),
                               STRUCTURE, segments=14))
    return meshes


def _fleet_parts(rng: np.random.Generator) -> dict[int, Part]:
    """The built-in parts with the bus finish and cell colour drawn."""
    parts = proba2_parts()
    bus = _BUS_FINISHES[int(rng.integers(len(_BUS_FINISHES)))]
    cells = parts[CELLS].material
    cell_colour = _CELL_COLOURS[int(rng.integers(len(_CELL_COLOURS)))]
    parts[BUS] = Part(BUS, parts[BUS].name, bus)
    parts[CELLS] = Part(CELLS, parts[CELLS].name, Material(cell_colour, cells.specular, cells.shininess, PATTERN_CELLS))
    return parts


def fleet_spacecraft(seed: int, index: int, num_keypoints: int = FLEET_KEYPOINTS) -> SpacecraftModel:
    """Member ``index`` of the fleet drawn with ``seed`` (see the module docstring), with
    ``num_keypoints`` extreme keypoints named by their direction."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, FLEET_SALT]))
    meshes, half = _bus(rng)
    meshes += _wings(rng, half) + _dish(rng, half) + _appendages(rng, half)
    mesh = concatenate(meshes)
    radius = float(np.linalg.norm(mesh.positions, axis=1).max())
    scale = rng.uniform(*RADIUS_RANGE_M) / radius
    mesh = Mesh((mesh.positions * scale).astype(np.float32), mesh.normals, mesh.part_ids)
    keypoints = extreme_keypoints(mesh.positions, num_keypoints)
    names = [keypoint_name(d) for d in KEYPOINT_DIRECTIONS[:num_keypoints]]
    return SpacecraftModel(f"fleet-{seed}-{index}", mesh, _fleet_parts(rng), keypoints, names)
