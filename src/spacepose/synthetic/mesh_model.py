"""A user's spacecraft mesh as a renderable ``SpacecraftModel``: ``load_spacecraft(path, ...)``.

Contract
--------
Files: OBJ (with its MTL), STL, PLY, glTF and GLB, all read by trimesh (``trimesh.load(...,
force="scene", process=False)``: every geometry of the file's scene graph, placed by its node
transforms, nothing merged or reordered by the loader).

Body frame (metres), the frame of the poses and of points.json::

    p_body = s * R_up * p_file          (+ c, only with recentre=True)

``s`` the metres of one file unit (``units``: m 1, cm 0.01, mm 0.001); ``R_up`` the identity for
``up="z"`` and a +90 deg turn about x for ``up="y"`` (the file's +Y becomes the body's +Z and its
+Z the body's -Y, as Blender imports glTF). ``up`` defaults to "y" for .gltf/.glb, whose format
fixes +Y up, and to "z" for every other format, which fixes nothing: their body frame is the file's
frame scaled to metres. Nothing is recentred or turned otherwise: the body origin is the file's
origin unless ``recentre`` (then ``c`` moves the centre of the bounding box to it). The 4 x 4 matrix
is recorded in ``MeshSpacecraft.record["mesh_to_body"]`` (and so in dataset.json).

Parts: one per trimesh geometry (an OBJ's geometries are its materials; a glTF's its primitives;
an STL or PLY holds one), a geometry with a few face or vertex colours split by colour. At most
``MAX_MESH_PARTS`` (15: the renderer's 16 part ids less the background's 0); beyond that parts with
the same material are merged, then the smallest (by area) merged into one, with a note.

Materials (linear RGB, the renderer's Blinn-Phong): glTF metallic-roughness as ``pbr_material``
says; an OBJ's MTL Kd -> albedo, Ks -> specular, Ns -> exponent (a map_Kd texture's mean colour
multiplies Kd); face or vertex colours (sRGB) -> albedo with a neutral specular; otherwise
``NEUTRAL_MATERIAL``. ``spacepose generate --appearance randomized`` varies them per sequence as it
does the built-in model's.

Surfaces: a triangle soup with flat normals, like the built-in model. A watertight geometry is
wound outward and counter-clockwise by trimesh (``repair.fix_normals``, every closed body of it),
the faces it turned counted in the record. A geometry that is not watertight has no outside, and
the renderer culls back faces: each of its triangles is drawn twice, once reversed with the
opposite normal, so whichever side faces the camera is drawn and lit (shadows see both anyway).

Keypoints: ``"auto:N"`` (``auto_keypoints``: vertices where the surface turns in all three
directions, seen from outside, thinned by farthest-point sampling at least ``KEYPOINT_SEPARATION``
of the diagonal apart) or the path of a points.json in the body frame
and metres (the file ``spacepose generate`` writes, so it round-trips), checked: finite, at least
4 distinct, inside the mesh's bounds within ``BOUNDS_TOLERANCE`` of their diagonal.

Errors (one line, naming the file and what was expected): ``DataError`` for a file that cannot be
read, holds no triangles, has non-finite vertices, spans less than 1 cm or more than 100 m in
metres, or keypoints that do not fit the mesh; ``ConfigError`` for option values.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from spacepose.atomic import file_sha256
from spacepose.config import ConfigError
from spacepose.data.records import DataError
from spacepose.synthetic.renderer import MAX_PARTS
from spacepose.synthetic.spacecraft import (
    Material,
    Mesh,
    Part,
    SpacecraftModel,
    proba2_model,
)

Units = Literal["m", "cm", "mm"]
UpAxis = Literal["y", "z"]
UNIT_METRES: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".gltf", ".glb")
Y_UP_SUFFIXES = (".gltf", ".glb")
MAX_MESH_PARTS = MAX_PARTS - 1  # part ids 1..15; 0 is the background
SIZE_LIMITS_M = (0.01, 100.0)  # the body's largest extent
MIN_KEYPOINTS = 4
MAX_AUTO_KEYPOINTS = 32  # the look-alike search (tracking.find_lookalikes) grows steeply: ~3 s at 32, ~20 s at 64
DEFAULT_KEYPOINTS = "auto:11"
# auto:N keypoints lie at least this share of the object's diagonal apart (~6 px of a 64 px crop,
# more than the heatmap's 4 px cell); an object with fewer such corners gets fewer keypoints.
KEYPOINT_SEPARATION = 0.1
MAX_NEIGHBOUR_PAIRS = 2_000_000  # corner_strength's pairs per slice: ~150 MB of 9 floats each
# corner_strength sums every vertex's neighbourhood up to this many distinct vertices; on a denser
# mesh (a CAD export) a pass on cells of a quarter of the radius first keeps the vertices whose cell
# reaches SCREEN_SHARE of the strongest (candidates need 10 %), then sums theirs exactly.
MAX_EXACT_POINTS = 20_000
SCREEN_SHARE = 0.05
MAX_CANDIDATES = 256  # auto keypoint candidates ray-cast for exposure (cost ~ candidates x triangles)
BOUNDS_TOLERANCE = 0.02  # user keypoints may lie this share of the bounding-box diagonal outside it
NEUTRAL_MATERIAL = Material((0.5, 0.5, 0.5), (0.12, 0.12, 0.12), 30.0)
COLOUR_SPECULAR = (0.12, 0.12, 0.12)  # face / vertex colours carry no specular: a neutral one
MAX_COLOURS_PER_GEOMETRY = 8  # more distinct face colours than this: one part with their mean
# +90 deg about x: (x, y, z) -> (x, -z, y), a Y-up file's +Y onto the body's +Z.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass
class MeshSpacecraft(SpacecraftModel):
    """A ``SpacecraftModel`` loaded from a file; ``record``: how (JSON-ready: file, checksum, units,
    up, mesh_to_body, parts and their materials, winding, notes), written to dataset.json."""

    record: dict = field(default_factory=dict)


def reference_radius() -> float:
    """Bounding radius (m) of the built-in Proba-2-like model (about 1.1 m): the size the generator's
    default ranges are set for."""
    return proba2_model().bounding_radius


@dataclass
class _Piece:
    """Triangles of one part-to-be: (T, 3, 3) body metres, outward CCW (or two-sided)."""

    name: str
    triangles: np.ndarray
    material: Material
    material_source: str  # "gltf-pbr", "mtl", "face-colours", "vertex-colours" or "default"
    material_name: str
    two_sided: bool
    flipped: int = 0

    @property
    def area(self) -> float:
        t = self.triangles
        return float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())


# ------------------------------------------------------------------------------------------ options


def check_units(units: str) -> float:
    """Metres of one file unit; ConfigError for anything but m, cm, mm."""
    if units not in UNIT_METRES:
        raise ConfigError(f"--units {units!r}; expected one of {', '.join(UNIT_METRES)}")
    return UNIT_METRES[units]


def default_up(path: Path) -> UpAxis:
    """"y" for glTF/GLB (the format's +Y up), "z" for the formats that fix no axis."""
    return "y" if Path(path).suffix.lower() in Y_UP_SUFFIXES else "z"


def mesh_to_body(units: str, up: str, offset: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) homogeneous p_body = M p_file: scale to metres, turn Y-up to Z-up for up "y", then
    add ``offset`` (3,) metres (the recentring, if any)."""
    if up not in ("y", "z"):
        raise ConfigError(f"--up {up!r}; expected y or z")
    matrix = np.eye(4)
    matrix[:3, :3] = check_units(units) * (Y_UP_TO_Z_UP if up == "y" else np.eye(3))
    if offset is not None:
        matrix[:3, 3] = offset
    return matrix


def parse_keypoints(spec: str) -> int | Path:
    """"auto:N" -> N (4..MAX_AUTO_KEYPOINTS); anything else is the path of a points.json."""
    if not spec.startswith("auto"):
        return Path(spec)
    count = spec[5:] if spec.startswith("auto:") else ""
    if not count.isdigit() or not MIN_KEYPOINTS <= int(count) <= MAX_AUTO_KEYPOINTS:
        raise ConfigError(f"--keypoints {spec!r}; expected auto:N with {MIN_KEYPOINTS} <= N <= {MAX_AUTO_KEYPOINTS}, "
                          "or the path of a points.json")
    return int(count)


# ------------------------------------------------------------------------------------------ reading


def read_scene(path: Path):
    """The file as a trimesh Scene; DataError naming the file when it cannot be read."""
    import trimesh

    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise DataError(f"{path}: unsupported mesh format {path.suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}")
    if not path.is_file():
        raise DataError(f"{path}: mesh file not found")
    try:
        return trimesh.load(str(path), force="scene", process=False)
    except Exception as exc:  # trimesh raises many kinds (ValueError, KeyError, struct.error, ...)
        raise DataError(f"{path}: cannot read the mesh ({type(exc).__name__}: {exc}); expected a valid "
                        f"{path.suffix.lstrip('.').upper()} file with triangles") from None


def _srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb, dtype=np.float64)
    return np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)


def _texture_mean(image) -> np.ndarray | None:
    """Mean linear RGB (3,) of a PIL image (sRGB), or None."""
    if image is None:
        return None
    pixels = np.asarray(image.convert("RGB"), dtype=np.float64) / 255.0
    return _srgb_to_linear(pixels).reshape(-1, 3).mean(axis=0)


def pbr_material(base: np.ndarray, metallic: float, roughness: float) -> Material:
    """glTF metallic-roughness -> the renderer's Blinn-Phong.

    base: (3,) linear base colour; metallic, roughness in [0, 1]. Specular colour: the Fresnel
    reflectance at normal incidence, 0.04 for dielectrics, the base colour for metals, mixed by
    ``metallic``; exponent 2 / a^2 - 2 with a = roughness^2 (the usual Beckmann-Blinn match, what
    trimesh writes as an MTL's Ns), within [2, 2000]. Albedo: base x (1 - metallic / 2): a metal
    keeps half its diffuse share, as the renderer has no environment for a metal to mirror.
    """
    base = np.clip(np.asarray(base, dtype=np.float64)[:3], 0.0, 1.0)
    metallic, roughness = float(np.clip(metallic, 0.0, 1.0)), float(np.clip(roughness, 0.0, 1.0))
    specular = 0.04 * (1.0 - metallic) + base * metallic
    alpha = max(roughness, 0.03) ** 2
    shininess = float(np.clip(2.0 / alpha**2 - 2.0, 2.0, 2000.0))
    albedo = base * (1.0 - 0.5 * metallic)
    return Material(tuple(float(x) for x in albedo), tuple(float(x) for x in specular), shininess)


def file_material(visual) -> tuple[Material, str, str] | None:
    """(material, source, name) of a trimesh TextureVisuals' material, or None when it has none."""
    material = getattr(visual, "material", None)
    if material is None:
        return None
    name = str(getattr(material, "name", None) or "material")
    if hasattr(material, "baseColorFactor"):  # glTF PBR (spec defaults: white, metallic 1, roughness 1)
        factor = material.baseColorFactor
        base = np.ones(3) if factor is None else np.asarray(factor, dtype=np.float64)[:3] / 255.0
        texture = _texture_mean(getattr(material, "baseColorTexture", None))
        base = base if texture is None else base * texture
        metallic = 1.0 if material.metallicFactor is None else float(material.metallicFactor)
        roughness = 1.0 if material.roughnessFactor is None else float(material.roughnessFactor)
        return pbr_material(base, metallic, roughness), "gltf-pbr", name
    diffuse = np.asarray(material.diffuse, dtype=np.float64)[:3] / 255.0  # OBJ MTL Kd
    texture = _texture_mean(getattr(material, "image", None))
    diffuse = diffuse if texture is None else diffuse * texture
    specular = np.asarray(material.specular, dtype=np.float64)[:3] / 255.0
    shininess = float(np.clip(material.glossiness if material.glossiness is not None else 30.0, 2.0, 2000.0))
    return Material(tuple(float(x) for x in diffuse), tuple(float(x) for x in specular), shininess), "mtl", name


def face_colours(mesh) -> tuple[np.ndarray, str] | None:
    """(F, 3) linear colours per face and their source, for a mesh with face or vertex colours."""
    visual = mesh.visual
    kind = getattr(visual, "kind", None)
    if kind == "face":
        return _srgb_to_linear(np.asarray(visual.face_colors, dtype=np.float64)[:, :3] / 255.0), "face-colours"
    if kind == "vertex":
        colours = np.asarray(visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        return _srgb_to_linear(colours)[mesh.faces].mean(axis=1), "vertex-colours"
    return None


# ------------------------------------------------------------------------------------------ geometry


def _clean_name(text: str) -> str:
    name = re.sub(r"[^0-9a-zA-Z]+", "_", str(text)).strip("_").lower()
    return name[:40] or "part"


def orient(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, bool, int]:
    """Triangles (F, 3, 3) of one geometry in face order, outward CCW when it is closed.

    Returns (triangles, two_sided, flipped). Vertices are merged by position first (an STL shares
    none), so ``is_watertight`` sees the surface; a watertight geometry is fixed by trimesh (winding
    made consistent, then every closed body turned to a positive volume) and ``flipped`` counts the
    faces turned; an open one keeps its winding and comes back two_sided.
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    before = mesh.triangles.copy()
    mesh.merge_vertices()
    if not mesh.is_watertight:
        return before, True, 0
    trimesh.repair.fix_normals(mesh, multibody=True)
    after = mesh.triangles
    turned = np.einsum("ij,ij->i", _normals(before), _normals(after)) < 0
    return after, False, int(turned.sum())


def _normals(triangles: np.ndarray) -> np.ndarray:
    """(T, 3) unit normals of (T, 3, 3) triangles (counter-clockwise)."""
    n = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _colour_pieces(name: str, triangles: np.ndarray, colours: np.ndarray, source: str, two_sided: bool,
                   flipped: int, notes: list[str]) -> list[_Piece]:
    """One piece per distinct face colour (a few), or one piece of their area-weighted mean."""
    unique, inverse = np.unique(np.round(colours, 4), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    if len(unique) > MAX_COLOURS_PER_GEOMETRY:
        notes.append(f"geometry {name!r}: {len(unique)} distinct {source}, more than {MAX_COLOURS_PER_GEOMETRY}: "
                     "one part with their area-weighted mean colour")
        area = 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1)
        mean = (colours * area[:, None]).sum(axis=0) / max(area.sum(), 1e-300)
        unique, inverse = mean[None], np.zeros(len(triangles), dtype=int)
    pieces = []
    for k, colour in enumerate(unique):
        material = Material(tuple(float(c) for c in colour), COLOUR_SPECULAR, 30.0)
        label = name if len(unique) == 1 else f"{name}_c{k}"
        pieces.append(_Piece(label, triangles[inverse == k], material, source, label, two_sided, flipped))
    return pieces


def geometry_pieces(scene, path: Path, matrix: np.ndarray, notes: list[str]) -> list[_Piece]:
    """The file's geometries, each instance placed by its node transform and ``matrix`` (4, 4)
    file -> body, as pieces in file order; DataError for non-finite vertices or no triangles."""
    pieces: list[_Piece] = []
    for geometry_name, mesh in scene.geometry.items():
        faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
        if faces.size == 0:
            notes.append(f"geometry {geometry_name!r} has no faces (points or lines): left out")
            continue
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        if bad:
            raise DataError(f"{path}: geometry {geometry_name!r} has {bad} vertices with non-finite coordinates; "
                            "expected finite numbers")
        nodes = sorted(scene.graph.geometry_nodes.get(geometry_name, []))
        if not nodes:
            notes.append(f"geometry {geometry_name!r} is placed by no node of the scene: left out")
        for node in nodes:
            placed = matrix @ np.asarray(scene.graph[node][0], dtype=np.float64)
            body = vertices @ placed[:3, :3].T + placed[:3, 3]
            pieces += _pieces_of(_clean_name(geometry_name), mesh, body, faces, notes)
    if not pieces:
        raise DataError(f"{path}: the mesh has no faces; expected a surface of triangles")
    return pieces


def body_triangles(path: Path, matrix: np.ndarray) -> np.ndarray:
    """(T, 3, 3) metres: every triangle of the mesh file placed in the body frame by ``matrix``
    (4, 4), as ``load_spacecraft`` recorded it (``mesh_to_body``); geometry only, no keypoints or
    materials. DataError as ``read_scene`` and ``geometry_pieces``."""
    notes: list[str] = []
    pieces = geometry_pieces(read_scene(Path(path)), Path(path), np.asarray(matrix, dtype=np.float64), notes)
    return np.concatenate([piece.triangles for piece in pieces])


def _pieces_of(name: str, mesh, body: np.ndarray, faces: np.ndarray, notes: list[str]) -> list[_Piece]:
    """One placed geometry instance as pieces (split by colour where it has a few). A two-sided
    geometry's triangles come twice, the second copy reversed (v0, v2, v1)."""
    triangles, two_sided, flipped = orient(body, faces)
    keep = np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1) > 0
    if not keep.all():
        notes.append(f"geometry {name!r}: {int((~keep).sum())} degenerate (zero-area) faces left out")
    if not keep.any():
        return []
    colours = face_colours(mesh)
    triangles = triangles[keep]
    if two_sided:
        triangles = np.concatenate([triangles, triangles[:, [0, 2, 1]]])
    if colours is not None:
        per_face = colours[0][keep]
        per_face = np.concatenate([per_face, per_face]) if two_sided else per_face
        return _colour_pieces(name, triangles, per_face, colours[1], two_sided, flipped, notes)
    found = file_material(mesh.visual)
    material, source, material_name = found if found is not None else (NEUTRAL_MATERIAL, "default", "default")
    return [_Piece(name, triangles, material, source, material_name, two_sided, flipped)]


# ------------------------------------------------------------------------------------------ parts


def _merged(name: str, pieces: list[_Piece]) -> _Piece:
    """One piece of several: their triangles, the area-weighted mean of their colours and the
    geometric mean of their exponents."""
    weights = np.array([max(p.area, 1e-300) for p in pieces])
    weights = weights / weights.sum()
    albedo = sum(w * np.asarray(p.material.albedo) for w, p in zip(weights, pieces))
    specular = sum(w * np.asarray(p.material.specular) for w, p in zip(weights, pieces))
    shininess = float(np.exp(sum(w * np.log(p.material.shininess) for w, p in zip(weights, pieces))))
    material = Material(tuple(float(x) for x in albedo), tuple(float(x) for x in specular), shininess)
    sources = sorted({p.material_source for p in pieces})
    return _Piece(name, np.concatenate([p.triangles for p in pieces]), material, "+".join(sources),
                  name, any(p.two_sided for p in pieces), sum(p.flipped for p in pieces))


def merge_pieces(pieces: list[_Piece], notes: list[str]) -> list[_Piece]:
    """At most MAX_MESH_PARTS pieces, in file order: beyond that pieces of one material are merged
    (named by the material), then the smallest by area merged into one named "merged"."""
    if len(pieces) <= MAX_MESH_PARTS:
        return pieces
    groups: dict[Material, list[_Piece]] = {}
    for piece in pieces:
        groups.setdefault(piece.material, []).append(piece)
    merged = [g[0] if len(g) == 1 else _merged(_clean_name(g[0].material_name), g) for g in groups.values()]
    notes.append(f"{len(pieces)} geometries, more than {MAX_MESH_PARTS} parts: merged by material into {len(merged)}")
    if len(merged) <= MAX_MESH_PARTS:
        return merged
    order = sorted(range(len(merged)), key=lambda k: -merged[k].area)
    kept, rest = sorted(order[: MAX_MESH_PARTS - 1]), order[MAX_MESH_PARTS - 1:]
    notes.append(f"{len(merged)} materials: the {len(rest)} smallest parts by area merged into one part 'merged'")
    return [merged[k] for k in kept] + [_merged("merged", [merged[k] for k in rest])]


def unique_names(names: list[str]) -> list[str]:
    """``names`` with repeats suffixed _2, _3, ... in order."""
    seen: dict[str, int] = {}
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 else f"{name}_{seen[name]}")
    return out


def build_mesh(pieces: list[_Piece]) -> tuple[Mesh, dict[int, Part]]:
    """The triangle soup (flat normals) and parts, ids 1.. in piece order."""
    names = unique_names([p.name for p in pieces])
    positions, normals, ids, parts = [], [], [], {}
    for part_id, (piece, name) in enumerate(zip(pieces, names), start=1):
        positions.append(piece.triangles.reshape(-1, 3))
        normals.append(np.repeat(_normals(piece.triangles), 3, axis=0))
        ids.append(np.full(3 * len(piece.triangles), part_id, dtype=np.uint8))
        parts[part_id] = Part(part_id, name, piece.material)
    mesh = Mesh(np.concatenate(positions).astype(np.float32), np.concatenate(normals).astype(np.float32),
                np.concatenate(ids))
    return mesh, parts


# ------------------------------------------------------------------------------------------ keypoints


def corner_strength(triangles: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) distinct vertex positions of ``triangles`` (T, 3, 3) and their strength (P,) in
    [0, 1/3]: the smallest eigenvalue over the trace of the scatter (n n^T, so a face's side does not
    matter) of the normals of every triangle corner within ``radius`` of the point, each weighted
    by its corner angle. A point is identifiable where the surface turns in all three directions:
    1/3 at a box corner, sin^2 of the half-angle at a cone's apex (0.08 at 17 deg), high at a thin
    capped rod's tip (cap and sides within the radius); about 0 along an edge or a cylinder's
    rim (normals in one plane: which rim vertex is which depends on the faceting) and on flat or
    smooth stretches. Above ``MAX_EXACT_POINTS`` distinct vertices only those near a coarse pass's
    corners (``SCREEN_SHARE``) get their exact strength, the others 0: the same candidates at a
    fraction of the pairs."""
    corners = triangles.reshape(-1, 3)
    edges_a = np.roll(triangles, -1, axis=1) - triangles
    edges_b = np.roll(triangles, 1, axis=1) - triangles
    cos = np.einsum("tkj,tkj->tk", edges_a, edges_b) / np.maximum(
        np.linalg.norm(edges_a, axis=2) * np.linalg.norm(edges_b, axis=2), 1e-300)
    angle = np.arccos(np.clip(cos, -1.0, 1.0)).reshape(-1)
    normal = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    normal = np.repeat(normal, 3, axis=0)
    scatter = (angle[:, None, None] * normal[:, :, None] * normal[:, None, :]).reshape(-1, 9)
    points, inverse = np.unique(corners, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)

    own = _summed(inverse, scatter, len(points))  # each distinct point's own corners
    strength = np.zeros(len(points))
    screened = np.arange(len(points))
    if len(points) > MAX_EXACT_POINTS:  # a dense mesh (a CAD export): only near the corners of a coarse pass
        cell = np.unique(np.floor(points / (radius / 4.0)).astype(np.int64), axis=0, return_inverse=True)[1].reshape(-1)
        count = np.bincount(cell).astype(np.float64)
        centre = _summed(cell, points, len(count)) / count[:, None]
        coarse = _eigen_ratio(_neighbourhood_sums(centre, _summed(cell, own, len(count)), centre, radius))[cell]
        screened = np.flatnonzero(coarse >= SCREEN_SHARE * coarse.max())
    strength[screened] = _eigen_ratio(_neighbourhood_sums(points, own, points[screened], radius))
    return points, strength


def _eigen_ratio(scatter: np.ndarray) -> np.ndarray:
    """(P,) the smallest eigenvalue over the trace of each flattened 3 x 3 scatter (P, 9), >= 0."""
    matrices = scatter.reshape(-1, 3, 3)
    trace = np.trace(matrices, axis1=1, axis2=2)
    ratio = np.where(trace > 0, np.linalg.eigvalsh(matrices)[:, 0] / np.maximum(trace, 1e-300), 0.0)
    return np.maximum(ratio, 0.0)


def _summed(owner: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """(size, C): the rows of ``values`` (R, C) summed by ``owner`` (R,) in 0..size-1."""
    return np.stack([np.bincount(owner, weights=values[:, c], minlength=size) for c in range(values.shape[1])], axis=1)


def _neighbourhood_sums(points: np.ndarray, values: np.ndarray, queries: np.ndarray, radius: float) -> np.ndarray:
    """(Q, C): for each of ``queries`` (Q, 3), the sum of ``values`` (P, C) over the ``points``
    (P, 3) within ``radius`` of it. Taken a slice of queries at a time, at most
    ``MAX_NEIGHBOUR_PAIRS`` pairs each, so that a dense mesh (a thousand vertices in each ball)
    needs memory for one slice, not for every pair at once."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    counts = tree.query_ball_point(queries, radius, return_length=True)
    pairs_before = np.concatenate([[0], np.cumsum(counts)])  # pairs of the queries before each
    sums = np.empty((len(queries), values.shape[1]))
    start = 0
    while start < len(queries):
        limit = pairs_before[start] + MAX_NEIGHBOUR_PAIRS
        stop = max(start + 1, int(np.searchsorted(pairs_before, limit, side="right")) - 1)
        neighbours = tree.query_ball_point(queries[start:stop], radius)
        owner = np.repeat(np.arange(stop - start), counts[start:stop])
        sums[start:stop] = _summed(owner, values[np.concatenate(neighbours).astype(np.int64)], stop - start)
        start = stop
    return sums


def fibonacci_directions(count: int) -> np.ndarray:
    """(count, 3) unit vectors spread evenly over the sphere (the golden-angle spiral)."""
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    azimuth = np.pi * (3.0 - np.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(azimuth), r * np.sin(azimuth), z], axis=1)


def exposure(points: np.ndarray, triangles: np.ndarray, directions: np.ndarray, offset: float) -> np.ndarray:
    """(P,) share of ``directions`` (D, 3) in which a ray from each of ``points`` (P, 3), started
    ``offset`` metres along it, leaves ``triangles`` (T, 3, 3) without hitting one (Moller-Trumbore):
    7/8 at a box's corner, 1/2 in the middle of a face, 0 for a point buried inside another part."""
    origins = (points[:, None, :] + offset * directions[None]).reshape(-1, 3)
    rays = np.broadcast_to(directions[None], (len(points), len(directions), 3)).reshape(-1, 3)
    blocked = np.zeros(len(origins), dtype=bool)
    v0, e1, e2 = triangles[:, 0], triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    chunk = max(1, 2_000_000 // max(len(origins), 1))  # triangles per pass: ~2 M ray-triangle pairs
    for start in range(0, len(triangles), chunk):
        a, b, c = v0[start:start + chunk], e1[start:start + chunk], e2[start:start + chunk]
        p = np.cross(rays[:, None, :], c[None])
        det = np.einsum("rtj,tj->rt", p, b)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = origins[:, None, :] - a[None]
        u = np.einsum("rtj,rtj->rt", s, p) * inv
        q = np.cross(s, b[None])
        v = np.einsum("rj,rtj->rt", rays, q) * inv
        t = np.einsum("rtj,tj->rt", q, c) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        blocked |= hit.any(axis=1)
    return 1.0 - blocked.reshape(len(points), len(directions)).mean(axis=1)


def salience(triangles: np.ndarray, diagonal: float, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Candidate keypoints (H, 3) of a mesh's ``triangles`` (T, 3, 3), ``diagonal`` metres across
    its bounding box, and their scores (H,):
    ``corner_strength`` within 3 % of the object's diagonal (a thin tip's many rim vertices count as
    one tip) times ``exposure`` over 48 directions times 0.5 + 0.5 x the distance from the centroid
    over the largest (outlying tips first). Candidates are the vertices at least 10 % as strong as
    the strongest, one per 3 % of the diagonal (the strongest), at most ``MAX_CANDIDATES``; those
    seen from under a quarter of the sphere are dropped while enough remain."""
    from scipy.spatial import cKDTree

    every = triangles.reshape(-1, 3)
    points, strength = corner_strength(triangles, 0.03 * diagonal)
    if strength.max() <= 0:
        raise DataError(f"{path}: the mesh is flat or degenerate, so auto keypoints (corners) do not exist; "
                        "expected a solid object, or give --keypoints points.json")
    order = [i for i in np.argsort(-strength, kind="stable") if strength[i] >= 0.1 * strength.max()]
    kept: list[int] = []
    taken = np.zeros(len(points), dtype=bool)
    tree = cKDTree(points)
    for i in order:  # one candidate per neighbourhood: the strongest
        if not taken[i]:
            kept.append(i)
            taken[tree.query_ball_point(points[i], 0.03 * diagonal)] = True
        if len(kept) == MAX_CANDIDATES:
            break
    points, strength = points[kept], strength[kept]
    seen = exposure(points, triangles, fibonacci_directions(48), 1e-4 * diagonal)
    distance = np.linalg.norm(points - every.mean(axis=0), axis=1)
    score = strength * seen * (0.5 + 0.5 * distance / max(distance.max(), 1e-300))
    visible = seen >= 0.25
    if visible.sum() >= MIN_KEYPOINTS:
        points, score = points[visible], score[visible]
    return points, score


def farthest_points(points: np.ndarray, score: np.ndarray, count: int, separation: float) -> list[int]:
    """Indices of up to ``count`` of ``points`` (H, 3): the best-scored first, then each time the
    point farthest from those chosen, its distance weighted by 0.25 + its score over the best,
    among the points at least ``separation`` (metres) from every chosen one. When none is left that
    far, the choice ends, unless fewer than ``MIN_KEYPOINTS`` are chosen (then the separation
    halves): a cluster of sharp vertices (a lens rim, a small box) gives one keypoint, not many,
    since keypoints a few pixels apart cannot be told apart in a crop and add little to PnP."""
    weight = 0.25 + score / max(score.max(), 1e-300)
    chosen = [int(np.argmax(score))]
    nearest = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < count and nearest.max() > 0:
        eligible = nearest >= separation
        if not eligible.any():
            if len(chosen) >= MIN_KEYPOINTS:
                break
            separation /= 2.0
            continue
        k = int(np.argmax(np.where(eligible, nearest * weight, -1.0)))
        chosen.append(k)
        nearest = np.minimum(nearest, np.linalg.norm(points - points[k], axis=1))
    return chosen


def auto_keypoints(triangles: np.ndarray, count: int, path: Path) -> np.ndarray:
    """``count`` salient surface points (K, 3), body metres, of a mesh's ``triangles`` (T, 3, 3):
    vertices scored by ``salience`` (corners and tips seen from outside), thinned by
    ``farthest_points`` at least ``KEYPOINT_SEPARATION`` of the object's diagonal apart (fewer than
    ``count`` where the object has fewer such corners, closer ones only to reach 4). Fewer than 4
    is a DataError."""
    every = triangles.reshape(-1, 3)
    diagonal = float(np.linalg.norm(every.max(axis=0) - every.min(axis=0)))
    corners, score = salience(triangles, diagonal, path)
    chosen = farthest_points(corners, score, count, KEYPOINT_SEPARATION * diagonal)
    if len(chosen) < MIN_KEYPOINTS:
        raise DataError(f"{path}: only {len(chosen)} usable keypoints (corners seen from outside) found; expected at "
                        f"least {MIN_KEYPOINTS}: give --keypoints points.json")
    return corners[chosen]


def check_keypoint_set(points: np.ndarray, source: str) -> None:
    """DataError unless ``points`` (K, 3) hold at least 4 distinct, not all collinear, points."""
    distinct = np.unique(points, axis=0)
    if len(distinct) < MIN_KEYPOINTS:
        raise DataError(f"{source}: {len(distinct)} distinct keypoints; expected at least {MIN_KEYPOINTS} (PnP needs them)")
    if np.linalg.matrix_rank(distinct - distinct.mean(axis=0), tol=1e-9 * np.abs(distinct).max()) < 2:
        raise DataError(f"{source}: the keypoints are collinear; expected points spread over the object")


def read_user_keypoints(points_path: Path, lo: np.ndarray, hi: np.ndarray, file_to_body: np.ndarray,
                        mesh_path: Path) -> tuple[np.ndarray, list[str]]:
    """Keypoints (K, 3) body metres and names from a points.json, checked against the mesh's body
    bounds ``lo``, ``hi`` (3,) metres, within ``BOUNDS_TOLERANCE`` of their diagonal."""
    from spacepose.data.table import read_points_json

    points, names = read_points_json(Path(points_path))
    tolerance = BOUNDS_TOLERANCE * float(np.linalg.norm(hi - lo))

    def outside(p: np.ndarray) -> np.ndarray:
        return np.flatnonzero(((p < lo - tolerance) | (p > hi + tolerance)).any(axis=1))

    bad = outside(points)
    if bad.size:
        k = int(bad[0])
        # The usual mistake is points in the file's own frame and units: say so when that fits.
        as_file = points @ file_to_body[:3, :3].T + file_to_body[:3, 3]
        hint = "; they would fit read in the file's own frame and units: convert them" if not outside(as_file).size else ""
        raise DataError(
            f"{points_path}: {bad.size} keypoint(s) outside the bounds of {mesh_path.name} (body frame, metres: "
            f"{np.round(lo, 4).tolist()} to {np.round(hi, 4).tolist()}, {BOUNDS_TOLERANCE:.0%} tolerance), e.g. "
            f"{names[k]!r} at {np.round(points[k], 4).tolist()}; expected points on the mesh, in the body frame and "
            f"metres (the frame of the dataset's points.json: the file's frame scaled by --units, turned Z-up for "
            f"--up y){hint}")
    check_keypoint_set(points, str(points_path))
    return points, names


def nearest_parts(points: np.ndarray, mesh: Mesh, parts: dict[int, Part]) -> list[str]:
    """The name of the part whose vertex is nearest each point (K, 3) body metres."""
    from scipy.spatial import cKDTree

    _, index = cKDTree(mesh.positions.astype(np.float64)).query(points)
    return [parts[int(mesh.part_ids[i])].name for i in np.atleast_1d(index)]


def symmetry_check(points: np.ndarray) -> tuple[list[dict], list[str]]:
    """(look-alike records, warnings): the non-identity rotations that map the keypoint set (K, 3)
    onto itself up to a relabelling (``tracking.find_lookalikes``, RMS residual under 5 % of the
    set's radius), and one warning when there is any."""
    from spacepose.tracking.lookalikes import find_lookalikes

    found = find_lookalikes(points)
    records = [{"angle_deg": round(f.angle_deg, 3), "residual_m": round(f.residual_m, 6),
                "relabelling": f.permutation.tolist()} for f in found]
    if not found:
        return records, []
    best = found[0]
    return records, [
        f"the keypoint set is nearly symmetric: a {best.angle_deg:.0f} deg body rotation maps it onto itself up to a "
        f"relabelling (RMS residual {best.residual_m:.3g} m; {len(found)} such rotation(s)), so the poses it relates "
        "look alike to the network; pick keypoints that break the symmetry (--keypoints points.json or another auto:N)"]


def check_size(path: Path, units: str, lo: np.ndarray, hi: np.ndarray) -> None:
    """DataError unless the largest extent (m) is within SIZE_LIMITS_M; suggests the units that fit."""
    extent = float((hi - lo).max())
    low, high = SIZE_LIMITS_M
    if low <= extent <= high:
        return
    in_file_units = extent / UNIT_METRES[units]
    fitting = [u for u, metres in UNIT_METRES.items() if u != units and 0.1 <= in_file_units * metres <= 50.0]
    hint = "".join(f"; with --units {u} it would span {in_file_units * UNIT_METRES[u]:.3g} m" for u in fitting)
    raise DataError(f"{path}: with --units {units} the mesh's largest extent is {extent:.4g} m; expected "
                    f"{low:g} m to {high:g} m{hint}")


def origin_warnings(lo: np.ndarray, hi: np.ndarray) -> list[str]:
    """A warning when the body origin lies far from the mesh: trajectories keep the origin in view
    and scale the scene by the radius about it, so the object would sit off-centre and small."""
    centre, half_diagonal = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    offset = float(np.linalg.norm(centre))
    if offset <= 0.5 * half_diagonal:
        return []
    return [f"the body origin is {offset:.3g} m from the mesh's bounding-box centre (its half diagonal is "
            f"{half_diagonal:.3g} m): the views keep the origin in the image and scale the scene by the radius "
            "about it, so the object sits off-centre and small; move the origin in the file or pass --recentre"]


def _rounded(values) -> list:
    return (np.round(np.asarray(values, dtype=np.float64), 6) + 0.0).tolist()  # + 0.0: no -0.0 in the record


def part_records(pieces: list[_Piece], parts: dict[int, Part]) -> dict[str, dict]:
    """dataset.json's parts of a mesh: name, material and where it came from, triangles drawn,
    two-sided, faces turned outward."""
    return {str(pid): {"name": part.name, "albedo": _rounded(part.material.albedo),
                       "specular": _rounded(part.material.specular), "shininess": round(part.material.shininess, 4),
                       "material_source": piece.material_source, "triangles": int(len(piece.triangles)),
                       "two_sided": piece.two_sided, "faces_flipped": piece.flipped}
            for (pid, part), piece in zip(sorted(parts.items()), pieces)}


def load_spacecraft(path: str | Path, units: Units = "m", up: UpAxis | None = None,
                    keypoints: str = DEFAULT_KEYPOINTS, recentre: bool = False) -> MeshSpacecraft:
    """The spacecraft of a mesh file (module docstring): body frame p_body = s R_up p_file (+ the
    bounding-box centre's offset with ``recentre``), metres; parts and materials from the file;
    keypoints "auto:N" or a points.json path (body frame, metres). ``up`` None: the format's default
    (``default_up``). Raises DataError / ConfigError as the module docstring says."""
    path = Path(path)
    spec = parse_keypoints(keypoints)
    up_used = up or default_up(path)
    matrix = mesh_to_body(units, up_used)
    notes: list[str] = []
    pieces = geometry_pieces(read_scene(path), path, matrix, notes)
    lo, hi = _bounds(pieces)
    if recentre:
        offset = -0.5 * (lo + hi)
        pieces = [dataclasses.replace(p, triangles=p.triangles + offset) for p in pieces]
        matrix, lo, hi = mesh_to_body(units, up_used, offset), lo + offset, hi + offset
    check_size(path, units, lo, hi)
    pieces = merge_pieces(pieces, notes)
    mesh, parts = build_mesh(pieces)
    if isinstance(spec, int):
        points = auto_keypoints(mesh.triangles(), spec, path)
        names = [f"kp{i:02d}_{part}" for i, part in enumerate(nearest_parts(points, mesh, parts))]
        if len(points) < spec:
            notes.append(f"{keypoints}: the mesh has only {len(points)} corners seen from outside at least "
                         f"{KEYPOINT_SEPARATION:.0%} of its diagonal apart; {len(points)} keypoints")
    else:
        points, names = read_user_keypoints(spec, lo, hi, matrix, path)
    lookalikes, warnings = symmetry_check(points)
    warnings += origin_warnings(lo, hi)
    model = MeshSpacecraft(f"mesh:{path.name}", mesh, parts, points, names)
    model.record = {
        "file": str(path.resolve()), "sha256": file_sha256(path), "units": units, "up": up_used,
        "up_from": "--up" if up else f"the default for {path.suffix.lower() or 'no suffix'}",
        "mesh_to_body": _rounded(matrix), "recentred": bool(recentre),
        "transform": "p_body = mesh_to_body @ (p_file, 1): scaled to metres"
                     + (", +Y up turned to +Z up (+90 deg about x)" if up_used == "y" else ", axes as in the file")
                     + (", bounding-box centre moved to the origin" if recentre else ", origin as in the file"),
        "bounds_m": [_rounded(lo), _rounded(hi)], "bounding_radius_m": round(model.bounding_radius, 6),
        "triangles": int(mesh.num_triangles), "parts": part_records(pieces, parts),
        "keypoints": {"source": keypoints, "names": list(names), "points_m": _rounded(points)},
        "lookalikes": lookalikes, "notes": notes, "warnings": warnings,
    }
    return model


def _bounds(pieces: list[_Piece]) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,) metres over every piece's triangles."""
    every = np.concatenate([p.triangles.reshape(-1, 3) for p in pieces])
    return every.min(axis=0), every.max(axis=0)
