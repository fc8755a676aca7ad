"""Triangle meshes of the synthetic town, built from batches of simple primitives.

Every primitive is added in batches (n objects sharing one topology) with vectorised numpy. All closed solids
are wound counter-clockwise seen from outside, so face normals point out: the LiDAR model relies on that to
tell a beam entering a solid (a crown of leaves, a car's glass cabin) from one leaving it.

Each triangle carries a material id and an albedo: the mean calibrated reflectivity of the object it belongs to
(the material's mean times a per-object factor, so that no two facades or cars are alike).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lprbench.sim.materials import MATERIAL_ID, MATERIALS


@dataclass(frozen=True)
class Mesh:
    vertices: np.ndarray  # (V, 3) float32, metres, world frame (z up)
    triangles: np.ndarray  # (T, 3) int32
    material: np.ndarray  # (T,) uint8, index into MATERIALS
    albedo: np.ndarray  # (T,) float32, mean reflectivity of the triangle's object

    def __len__(self) -> int:
        return len(self.triangles)

    @staticmethod
    def concat(meshes: list["Mesh"]) -> "Mesh":
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return Mesh(
            np.concatenate([m.vertices for m in meshes]).astype(np.float32),
            np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)]).astype(np.int32),
            np.concatenate([m.material for m in meshes]).astype(np.uint8),
            np.concatenate([m.albedo for m in meshes]).astype(np.float32),
        )

    def face_normals(self) -> np.ndarray:
        v = self.vertices[self.triangles].astype(np.float64)
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


class MeshBuilder:
    """Collects batches of primitives; `build()` returns one Mesh."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng  # draws the per-object albedo factors
        self._parts: list[Mesh] = []

    def build(self) -> Mesh:
        if not self._parts:
            return Mesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8),
                        np.zeros(0, np.float32))
        return Mesh.concat(self._parts)

    def albedo(self, material: str, n: int) -> np.ndarray:
        """Per-object mean reflectivity: the material's mean times a log-normal factor."""
        m = MATERIALS[MATERIAL_ID[material]]
        return (m.reflectivity * np.exp(self.rng.normal(0.0, m.spread, n))).astype(np.float32)

    def add(self, vertices: np.ndarray, template: np.ndarray, material: str,
            albedo: np.ndarray | None = None) -> None:
        """n objects of one topology: vertices (n, v, 3), template (t, 3) indices into each object's v."""
        vertices = np.asarray(vertices, np.float64)
        n, v = vertices.shape[:2]
        if n == 0:
            return
        if albedo is None:
            albedo = self.albedo(material, n)
        tris = (template[None, :, :] + (np.arange(n) * v)[:, None, None]).reshape(-1, 3)
        t = len(template)
        self._parts.append(Mesh(
            vertices.reshape(-1, 3).astype(np.float32),
            tris.astype(np.int32),
            np.full(n * t, MATERIAL_ID[material], np.uint8),
            np.repeat(np.broadcast_to(np.asarray(albedo, np.float32), (n,)), t),
        ))

    # ------------------------------------------------------------ primitives

    def prisms(self, polygons: np.ndarray, z0, z1, material: str, albedo=None, *, caps: bool = True) -> None:
        """Vertical prisms over convex polygons (n, k, 2) given counter-clockwise, from z0 to z1 (n,)."""
        polygons = np.asarray(polygons, np.float64)
        n, k = polygons.shape[:2]
        z0 = np.broadcast_to(np.asarray(z0, np.float64), (n,))
        z1 = np.broadcast_to(np.asarray(z1, np.float64), (n,))
        bottom = np.concatenate([polygons, np.broadcast_to(z0[:, None, None], (n, k, 1))], axis=2)
        top = np.concatenate([polygons, np.broadcast_to(z1[:, None, None], (n, k, 1))], axis=2)
        self.add(np.concatenate([bottom, top], axis=1), _prism_template(k, caps), material, albedo)

    def boxes(self, centers, sizes, yaws, material: str, albedo=None) -> None:
        """Boxes: centres (n, 3) of their bottom faces, sizes (n, 3) length/width/height, yaw (n,) radians."""
        centers = np.asarray(centers, np.float64).reshape(-1, 3)
        sizes = np.asarray(sizes, np.float64).reshape(-1, 3)
        self.prisms(rectangles(centers[:, :2], sizes[:, 0], sizes[:, 1], yaws), centers[:, 2],
                    centers[:, 2] + sizes[:, 2], material, albedo)

    def cylinders(self, centers, radius, z0, z1, material: str, albedo=None, *, sides: int = 8) -> None:
        """Vertical cylinders (as prisms of regular polygons): centres (n, 2), radius (n,)."""
        centers = np.asarray(centers, np.float64).reshape(-1, 2)
        a = np.arange(sides) * (2 * np.pi / sides)
        ring = np.stack([np.cos(a), np.sin(a)], axis=1)
        r = np.broadcast_to(np.asarray(radius, np.float64), (len(centers),))
        self.prisms(centers[:, None, :] + r[:, None, None] * ring[None], z0, z1, material, albedo)

    def quads(self, corners, material: str, albedo=None) -> None:
        """Planar quads (n, 4, 3); the face is seen from the side where the corners run counter-clockwise."""
        self.add(np.asarray(corners, np.float64).reshape(-1, 4, 3), _QUAD, material, albedo)

    def ground_rects(self, centers, length, width, yaws, z: float | np.ndarray, material: str, albedo=None) -> None:
        """Horizontal rectangles facing up (markings, lawns): centres (n, 2), extents along / across yaw."""
        rect = rectangles(np.asarray(centers, np.float64).reshape(-1, 2), length, width, yaws)
        zz = np.broadcast_to(np.asarray(z, np.float64), (len(rect),))
        self.quads(np.concatenate([rect, np.broadcast_to(zz[:, None, None], rect.shape[:2] + (1,))], axis=2),
                   material, albedo)

    def blobs(self, centers, radii, material: str, albedo=None, *, roughness: float = 0.12) -> None:
        """Irregular closed blobs (tree crowns, bushes): jittered icospheres, centres (n, 3), radii (n, 3)."""
        centers = np.asarray(centers, np.float64).reshape(-1, 3)
        radii = np.asarray(radii, np.float64).reshape(-1, 3)
        n = len(centers)
        unit, template = _ICOSPHERE
        jitter = np.exp(self.rng.normal(0.0, roughness, (n, len(unit), 1)))
        self.add(centers[:, None, :] + unit[None] * radii[:, None, :] * jitter, template, material, albedo)


def rectangles(centers: np.ndarray, length, width, yaws) -> np.ndarray:
    """Counter-clockwise corners (n, 4, 2) of rectangles centred at (n, 2), `length` along the yaw direction."""
    centers = np.asarray(centers, np.float64).reshape(-1, 2)
    n = len(centers)
    half_l = np.broadcast_to(np.asarray(length, np.float64), (n,)) / 2
    half_w = np.broadcast_to(np.asarray(width, np.float64), (n,)) / 2
    yaws = np.broadcast_to(np.asarray(yaws, np.float64), (n,))
    sx = np.array([-1.0, 1.0, 1.0, -1.0])
    sy = np.array([-1.0, -1.0, 1.0, 1.0])
    local = np.stack([sx[None] * half_l[:, None], sy[None] * half_w[:, None]], axis=2)
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return centers[:, None, :] + np.stack([x, y], axis=2)


_QUAD = np.array([[0, 1, 2], [0, 2, 3]], np.int32)


def _prism_template(k: int, caps: bool) -> np.ndarray:
    """Triangles of a prism whose vertices are the k bottom then the k top polygon corners (CCW)."""
    tris = []
    if caps:
        tris += [(k, k + i, k + i + 1) for i in range(1, k - 1)]  # top, normal +z
        tris += [(0, i + 1, i) for i in range(1, k - 1)]  # bottom, normal -z
    for i in range(k):
        j = (i + 1) % k
        tris += [(i, j, k + j), (i, k + j, k + i)]  # side, normal outward for a CCW polygon
    return np.array(tris, np.int32)


def _icosphere() -> tuple[np.ndarray, np.ndarray]:
    """A once-subdivided icosahedron on the unit sphere (42 vertices, 80 faces), faces wound outward."""
    p = (1 + 5 ** 0.5) / 2
    v = [(-1, p, 0), (1, p, 0), (-1, -p, 0), (1, -p, 0), (0, -1, p), (0, 1, p), (0, -1, -p), (0, 1, -p),
         (p, 0, -1), (p, 0, 1), (-p, 0, -1), (-p, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
         (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
         (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(x, float) / np.linalg.norm(x) for x in v]
    midpoint: dict[tuple[int, int], int] = {}

    def mid(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in midpoint:
            m = verts[a] + verts[b]
            verts.append(m / np.linalg.norm(m))
            midpoint[key] = len(verts) - 1
        return midpoint[key]

    faces = []
    for a, b, c in f:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
    verts_a = np.array(verts)
    faces_a = np.array(faces, np.int32)
    tri = verts_a[faces_a]
    outward = np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), tri.mean(axis=1)) > 0
    faces_a[~outward] = faces_a[~outward][:, ::-1]
    return verts_a, faces_a


_ICOSPHERE = _icosphere()
