"""A Proba-2-like spacecraft built in code: triangle meshes, materials per part, named keypoints.

Body frame (metres): origin at the centre of the bus; the bus spans 0.6 x 0.7 x 0.8 m along x, y, z.
The two solar wings extend along +y and -y with their cells facing +x; the Sun-watching instruments
(a SWAP-like telescope, a LYRA-like box, two star trackers) sit on the +z face and the antennas and
launch ring on the -z face. The layout is asymmetric on purpose so that no rotation maps the body
onto itself (a symmetric model would make the pose ambiguous).

Meshes are triangle soups (three vertices per triangle, no index buffer) so that boxes keep flat
normals. Every triangle is counter-clockwise seen from outside (right-handed body frame), and every
part is a closed surface, so a renderer may cull back faces. Part ids start at 1 (0 is background).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Procedural surface patterns the renderer knows (an int uniform per part).
PATTERN_PLAIN = 0
PATTERN_MLI = 1  # crinkled multi-layer insulation: perturbed normals, patchy brightness
PATTERN_CELLS = 2  # solar cells: a grid of cells with bright gaps, in the body y-z plane


@dataclass(frozen=True)
class Material:
    """Shading parameters of one part (linear RGB in [0, 1]; Blinn-Phong exponent ``shininess``)."""

    albedo: tuple[float, float, float]
    specular: tuple[float, float, float]
    shininess: float
    pattern: int = PATTERN_PLAIN


@dataclass(frozen=True)
class Part:
    """A named part with its id (1..255, written to masks) and material."""

    part_id: int
    name: str
    material: Material


@dataclass
class Mesh:
    """A triangle soup: positions (V, 3) float32 metres, normals (V, 3) float32 unit, part_ids (V,)
    uint8; V = 3 x number of triangles, each consecutive vertex triple is one triangle."""

    positions: np.ndarray
    normals: np.ndarray
    part_ids: np.ndarray

    @property
    def num_triangles(self) -> int:
        return self.positions.shape[0] // 3

    def triangles(self) -> np.ndarray:
        """(T, 3, 3) float64 vertex positions per triangle."""
        return self.positions.reshape(-1, 3, 3).astype(np.float64)


@dataclass
class SpacecraftModel:
    """A renderable model with its keypoints.

    keypoints: (N, 3) float64 body-frame points on corners or tips of the mesh; keypoint_names: N
    names; parts: part id -> Part.
    """

    name: str
    mesh: Mesh
    parts: dict[int, Part]
    keypoints: np.ndarray
    keypoint_names: list[str]

    @property
    def bounding_radius(self) -> float:
        """Radius (m) of the smallest origin-centred sphere holding every vertex."""
        return float(np.linalg.norm(self.mesh.positions, axis=1).max())


def concatenate(meshes: list[Mesh]) -> Mesh:
    """One mesh made of all the triangles of ``meshes``, in order."""
    return Mesh(
        positions=np.concatenate([m.positions for m in meshes]).astype(np.float32),
        normals=np.concatenate([m.normals for m in meshes]).astype(np.float32),
        part_ids=np.concatenate([m.part_ids for m in meshes]).astype(np.uint8),
    )


def _mesh(positions: list[np.ndarray], normals: list[np.ndarray], part_id: int) -> Mesh:
    pos = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=np.float32).reshape(-1, 3)
    return Mesh(pos, nrm, np.full(pos.shape[0], part_id, dtype=np.uint8))


def _quad(centre: np.ndarray, a: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """Two triangles of the parallelogram centre +- a +- b, counter-clockwise around a x b."""
    p00, p10, p11, p01 = centre - a - b, centre + a - b, centre + a + b, centre - a + b
    return [p00, p10, p11, p00, p11, p01]


def box(centre: tuple[float, float, float], size: tuple[float, float, float], part_id: int) -> Mesh:
    """An axis-aligned box (12 triangles, flat outward normals) of the given full size (m)."""
    c = np.asarray(centre, dtype=np.float64)
    half = 0.5 * np.asarray(size, dtype=np.float64)
    axes = np.eye(3)
    positions, normals = [], []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3  # e_i x e_j = e_k: counter-clockwise seen from +e_k
        for sign in (1.0, -1.0):
            n = sign * axes[k]
            a, b = half[i] * axes[i], half[j] * axes[j]
            if sign < 0:
                a, b = b, a  # keep a x b along the outward normal
            positions += _quad(c + n * half[k], a, b)
            normals += [n] * 6
    return _mesh(positions, normals, part_id)


def _basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors e1, e2 with (e1, e2, axis) right-handed and orthonormal."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, axis)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def cylinder(
    base: tuple[float, float, float],
    axis: tuple[float, float, float],
    radius: float,
    length: float,
    part_id: int,
    segments: int = 24,
) -> Mesh:
    """A closed cylinder from ``base`` along ``axis`` (normalised here): smooth side, flat caps.

    The centre of the far cap, base + length * axis, is an exact point of the surface (a tip).
    """
    u = np.asarray(axis, dtype=np.float64)
    u = u / np.linalg.norm(u)
    e1, e2 = _basis(u)
    b0 = np.asarray(base, dtype=np.float64)
    b1 = b0 + length * u
    angles = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    rim = [np.cos(a) * e1 + np.sin(a) * e2 for a in angles]
    positions, normals = [], []
    for k in range(segments):
        r0, r1 = rim[k], rim[k + 1]
        p00, p01 = b0 + radius * r0, b0 + radius * r1
        p10, p11 = b1 + radius * r0, b1 + radius * r1
        positions += [p00, p01, p11, p00, p11, p10]
        normals += [r0, r1, r1, r0, r1, r0]
        positions += [b1, p10, p11]  # far cap, facing +u
        normals += [u] * 3
        positions += [b0, p01, p00]  # near cap, facing -u
        normals += [-u] * 3
    return _mesh(positions, normals, part_id)


# Part ids of the Proba-2-like model.
BUS, RADIATOR, CELLS, PANEL, INSTRUMENT, ANTENNA, STAR_TRACKER, STRUCTURE = range(1, 9)

_GOLD = (0.62, 0.42, 0.12)


def proba2_parts() -> dict[int, Part]:
    """Materials: gold MLI bus, white radiator, blue cells, grey panel backs, black instruments."""
    parts = [
        Part(BUS, "bus_mli", Material(_GOLD, (0.55, 0.42, 0.2), 45.0, PATTERN_MLI)),
        Part(RADIATOR, "radiator", Material((0.8, 0.8, 0.78), (0.06, 0.06, 0.06), 12.0)),
        Part(CELLS, "solar_cells", Material((0.025, 0.04, 0.13), (0.35, 0.38, 0.45), 150.0, PATTERN_CELLS)),
        Part(PANEL, "panel_back", Material((0.45, 0.45, 0.46), (0.08, 0.08, 0.08), 20.0)),
        Part(INSTRUMENT, "instrument", Material((0.06, 0.06, 0.07), (0.25, 0.25, 0.25), 30.0)),
        Part(ANTENNA, "antenna", Material((0.75, 0.75, 0.72), (0.15, 0.15, 0.15), 25.0)),
        Part(STAR_TRACKER, "star_tracker", Material((0.03, 0.03, 0.03), (0.4, 0.4, 0.4), 60.0)),
        Part(STRUCTURE, "structure", Material((0.45, 0.45, 0.47), (0.6, 0.6, 0.6), 70.0)),
    ]
    return {p.part_id: p for p in parts}


def proba2_model() -> SpacecraftModel:
    """The Proba-2-like satellite (about 2.2 m across the wings) with 8 keypoints.

    Keypoints: the four outer corners of the two wings (cell side), two opposite bottom corners of
    the bus, the centre of the telescope aperture and the tip of the patch antenna.
    """
    bus = (0.6, 0.7, 0.8)
    hx, hy, hz = (0.5 * s for s in bus)
    panel_thick, panel_width, panel_height = 0.03, 0.65, 0.75
    gap = 0.08  # yoke length between the bus side and a wing's inner edge
    wing_centre_y = hy + gap + 0.5 * panel_width
    meshes = [
        box((0.0, 0.0, 0.0), bus, BUS),
        box((hx + 0.005, 0.0, -0.05), (0.01, 0.55, 0.6), RADIATOR),
        box((-hx - 0.005, 0.0, 0.0), (0.01, 0.6, 0.7), CELLS),
        box((0.0, 0.0, -hz - 0.02), (0.3, 0.3, 0.04), STRUCTURE),  # launch adapter
        cylinder((0.12, -0.15, hz), (0.0, 0.0, 1.0), 0.07, 0.28, INSTRUMENT),  # SWAP-like telescope
        box((-0.15, 0.15, hz + 0.06), (0.18, 0.16, 0.12), INSTRUMENT),  # LYRA-like radiometer
        cylinder((0.22, 0.26, hz), (1.0, 0.0, 1.0), 0.035, 0.1, STAR_TRACKER),
        cylinder((-0.22, -0.26, hz), (-1.0, 0.0, 1.0), 0.035, 0.1, STAR_TRACKER),
        cylinder((0.15, 0.2, -hz), (0.0, 0.0, -1.0), 0.04, 0.15, ANTENNA),  # patch antenna mast
        cylinder((-0.2, -0.25, -hz), (0.0, 0.0, -1.0), 0.012, 0.3, ANTENNA),  # whip antenna
    ]
    for side in (1.0, -1.0):
        y = side * wing_centre_y
        meshes.append(box((0.0, y, 0.0), (panel_thick, panel_width, panel_height), PANEL))
        meshes.append(box((0.5 * panel_thick + 0.002, y, 0.0), (0.004, panel_width - 0.04, panel_height - 0.04), CELLS))
        for z in (-0.2, 0.2):
            meshes.append(cylinder((0.0, side * hy, z), (0.0, side, 0.0), 0.015, gap, STRUCTURE, segments=12))
    outer_y = wing_centre_y + 0.5 * panel_width
    cell_side_x = 0.5 * panel_thick
    keypoints = np.array(
        [
            [cell_side_x, outer_y, 0.5 * panel_height],
            [cell_side_x, outer_y, -0.5 * panel_height],
            [cell_side_x, -outer_y, 0.5 * panel_height],
            [cell_side_x, -outer_y, -0.5 * panel_height],
            [hx, hy, -hz],
            [-hx, -hy, -hz],
            [0.12, -0.15, hz + 0.28],
            [0.15, 0.2, -hz - 0.15],
        ]
    )
    names = [
        "wing_pos_y_top",
        "wing_pos_y_bottom",
        "wing_neg_y_top",
        "wing_neg_y_bottom",
        "bus_corner_px_py_mz",
        "bus_corner_mx_my_mz",
        "telescope_aperture",
        "antenna_tip",
    ]
    return SpacecraftModel("proba2-like", concatenate(meshes), proba2_parts(), keypoints, names)
