"""Mesh buffers merged per material: the world is a few large vertex arrays, so a frame is a
handful of draw calls. Shapes come from trimesh (or are quads built here), in the world frame:
local north-east-down metres, so "up" is -z.
"""

import numpy as np
import trimesh

UP = np.array([0.0, 0.0, -1.0])


class Buffers:
    """Vertex arrays of one material: positions, normals, uv, RGBA colours and triangles."""

    def __init__(self):
        self.chunks = []  # (pos, nrm, uv, col, tri)

    def add(self, pos, nrm, uv, col, tri):
        self.chunks.append(
            (
                np.asarray(pos, np.float32),
                np.asarray(nrm, np.float32),
                np.asarray(uv, np.float32),
                np.asarray(col, np.float32),
                np.asarray(tri, np.uint32),
            )
        )

    def extend(self, other):
        self.chunks.extend(other.chunks)

    def __bool__(self):
        return bool(self.chunks)

    def merged(self):
        """(positions, normals, uv, colours, triangles) with triangle indices offset per chunk."""
        offs = np.cumsum([0] + [len(c[0]) for c in self.chunks[:-1]])
        return (
            np.concatenate([c[0] for c in self.chunks]),
            np.concatenate([c[1] for c in self.chunks]),
            np.concatenate([c[2] for c in self.chunks]),
            np.concatenate([c[3] for c in self.chunks]),
            np.concatenate([c[4] + o for c, o in zip(self.chunks, offs)]),
        )


class MeshSet(dict):
    """material name -> Buffers."""

    def __missing__(self, key):
        self[key] = Buffers()
        return self[key]

    def extend(self, other):
        for k, v in other.items():
            self[k].extend(v)


def _rgba(colour):
    c = np.asarray(colour, np.float32).reshape(-1)
    if c.max() > 1.0:
        c = c / 255.0
    return np.append(c, 1.0) if len(c) == 3 else c


def quad(ms, material, p0, p1, p2, p3, colour=(1, 1, 1), uv=None, outward=None):
    """A planar quad p0-p1-p2-p3 (in order round its edge). `uv` gives the four corners' uv
    (default: edge lengths in metres). `outward` fixes which side faces out (the winding follows
    it)."""
    P = np.array([p0, p1, p2, p3], np.float64)
    n = np.cross(P[1] - P[0], P[2] - P[0])
    n /= np.linalg.norm(n) + 1e-12
    if outward is not None and np.dot(n, outward) < 0:
        P, n = P[[0, 3, 2, 1]], -n
        if uv is not None:
            uv = np.asarray(uv)[[0, 3, 2, 1]]
    if uv is None:
        a, b = np.linalg.norm(P[1] - P[0]), np.linalg.norm(P[3] - P[0])
        uv = [(0, 0), (a, 0), (a, b), (0, b)]
    ms[material].add(
        P, np.tile(n, (4, 1)), uv, np.tile(_rgba(colour), (4, 1)), [[0, 1, 2], [0, 2, 3]]
    )


def box(ms, material, centre, size, yaw=0.0, colour=(1, 1, 1), tile=1.0, top=True, bottom=False):
    """An oriented box: `centre` of its base (on z), `size` = (length along yaw, width, height up).
    Each face gets uv in metres / `tile`, so world-scaled textures keep their scale."""
    c, s = np.cos(yaw), np.sin(yaw)
    fx, fy = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    L, W, H = size
    o = np.asarray(centre, np.float64)
    corner = lambda a, b, h: o + a * L / 2 * fx + b * W / 2 * fy + h * H * UP
    faces = [
        ((1, -1), (1, 1), fx),
        ((1, 1), (-1, 1), fy),
        ((-1, 1), (-1, -1), -fx),
        ((-1, -1), (1, -1), -fy),
    ]
    for (a0, b0), (a1, b1), n in faces:
        w = np.linalg.norm(corner(a1, b1, 0) - corner(a0, b0, 0)) / tile
        h = H / tile
        quad(
            ms,
            material,
            corner(a0, b0, 0),
            corner(a1, b1, 0),
            corner(a1, b1, 1),
            corner(a0, b0, 1),
            colour,
            uv=[(0, h), (w, h), (w, 0), (0, 0)],
            outward=n,
        )
    if top:
        quad(
            ms,
            material,
            corner(-1, -1, 1),
            corner(1, -1, 1),
            corner(1, 1, 1),
            corner(-1, 1, 1),
            colour,
            uv=[(0, 0), (L / tile, 0), (L / tile, W / tile), (0, W / tile)],
            outward=UP,
        )
    if bottom:
        quad(
            ms,
            material,
            corner(-1, -1, 0),
            corner(1, -1, 0),
            corner(1, 1, 0),
            corner(-1, 1, 0),
            colour,
            outward=-UP,
        )


def trimesh_part(ms, material, mesh, transform, colour=(1, 1, 1), uv_scale=1.0):
    """Adds a trimesh shape built z-up (as trimesh.creation makes them), placed by `transform`
    (4x4, in a z-up frame whose origin is the world point it maps to). Spherical-ish uv."""
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # z-up -> z-down by a proper rotation (180 deg about x)
    m = mesh.copy()
    m.apply_transform(flip @ transform)
    v = m.vertices
    d = v - v.mean(0)
    uv = np.stack([np.arctan2(d[:, 1], d[:, 0]) / np.pi * uv_scale, -d[:, 2] * uv_scale], 1)
    ms[material].add(v, m.vertex_normals, uv, np.tile(_rgba(colour), (len(v), 1)), m.faces)


def translate(x, y, h=0.0, yaw=0.0, scale=(1.0, 1.0, 1.0)):
    """4x4 transform of the z-up frame used by `trimesh_part`: at world (x, y), h metres up."""
    T = trimesh.transformations.rotation_matrix(
        -yaw, [0, 0, 1]
    )  # world yaw is clockwise seen from above
    T[:3, :3] = T[:3, :3] @ np.diag(scale)
    T[:3, 3] = [x, -y, h]
    return T


_CACHE = {}


def shape(kind, **kw):
    """trimesh primitives, built once per process (the same shape is placed many times)."""
    key = (kind, tuple(sorted(kw.items())))
    if key not in _CACHE:
        _CACHE[key] = getattr(trimesh.creation, kind)(**kw)
    return _CACHE[key]
