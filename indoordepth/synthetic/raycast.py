"""Exact ray casting of a box room (numpy, CPU); its hits are coloured by `textures`.

Conventions. World frame: metres, z up; the room shell spans [0, W]×[0, D]×[0, H] (floor at
z = 0). Camera frame: x right, y down, z forward; poses are 4×4 camera-to-world. A ray is given by
its normalised image coordinates (x/z, y/z) in the camera, i.e. the camera-frame direction
(x_n, y_n, 1); with that direction the ray parameter t of a hit *is* the z-depth in that camera.

Boxes are oriented by a yaw about the world z axis. Their six faces are numbered
2·axis + side (side 0 = the −axis face, 1 = the +axis face) in the box's own frame, so face 3 is
the +y face (the front of a wall-mounted piece, see `room.py`). Each face has surface
coordinates (u, v) in metres from the box's min corner: x-faces (u, v) = (y, z), y-faces (x, z),
z-faces (x, y) — on vertical faces v is the height.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass

import numpy as np

from indoordepth.synthetic.room import Box, Room

NUM_FACES = 6
# Furniture nearer than this along the camera z axis is not rendered (culling needs a near plane).
# Nothing is ever that near: the camera keeps room.FURNITURE_CLEARANCE_M (z ≥ 0.54 m) from boxes.
NEAR_PLANE_M = 0.25


@dataclass
class Hits:
    """The nearest surface along each of N rays."""

    depth: np.ndarray  # (N,) float32 ray parameter = z-depth in the casting camera, metres
    box: np.ndarray  # (N,) int16 box index: 0 = room shell, 1 + i = room.furniture[i]
    face: np.ndarray  # (N,) int8 face 0..5 of that box (2·axis + side)
    u: np.ndarray  # (N,) float32 surface coordinates on the face, metres from the box's min corner
    v: np.ndarray  # (N,) float32


def _rotation_z(yaw: float) -> np.ndarray:
    """3×3 rotation about z by `yaw` radians (box frame → world frame)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box_corners(box: Box) -> np.ndarray:
    """(8, 3) world coordinates of the box's corners, metres."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    return box.centre + (signs * box.half_size) @ _rotation_z(box.yaw).T


class RayGrid:
    """The rays of a camera's pixel grid, with per-tile bounds for culling.

    normalised: (H·W, 2) float32 (x_n, y_n) per pixel, row-major. Pixels are grouped in
    `tile`×`tile` tiles; for each tile the bounding rectangle of its rays' (x_n, y_n) is kept, so
    a box is tested only against the rays of the tiles its image can touch.
    """

    def __init__(self, normalised: np.ndarray, width: int, height: int, tile: int = 16) -> None:
        normalised = np.asarray(normalised, dtype=np.float32)
        if normalised.shape != (width * height, 2):
            raise ValueError(f"expected ({width * height}, 2) normalised coordinates, got {normalised.shape}")
        if width % tile or height % tile:
            raise ValueError(f"image {width}×{height} is not a whole number of {tile}-px tiles")
        self.x = np.ascontiguousarray(normalised[:, 0])
        self.y = np.ascontiguousarray(normalised[:, 1])
        index = np.arange(width * height, dtype=np.int64).reshape(height // tile, tile, width // tile, tile)
        self.tile_rays = np.ascontiguousarray(index.transpose(0, 2, 1, 3).reshape(-1, tile * tile))  # (T, tile²)
        tile_x, tile_y = self.x[self.tile_rays], self.y[self.tile_rays]
        self.tile_lo = np.stack([tile_x.min(axis=1), tile_y.min(axis=1)], axis=1)  # (T, 2)
        self.tile_hi = np.stack([tile_x.max(axis=1), tile_y.max(axis=1)], axis=1)


def ray_directions(camera_to_world: np.ndarray, rays: RayGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World directions of rays with camera-frame direction (x_n, y_n, 1): three (N,) float32 arrays.

    The directions are not unit length: their camera z is 1, so the ray parameter of a point is its
    z-depth. Kept as separate x, y, z arrays (contiguous gathers are several times faster than row
    gathers of an (N, 3) array).
    """
    rotation = np.asarray(camera_to_world, dtype=np.float32)[:3, :3]
    return tuple(rotation[a, 0] * rays.x + rotation[a, 1] * rays.y + rotation[a, 2] for a in range(3))


# Box corner pairs joined by an edge (corner index = 4·x + 2·y + z sign bits, see box_corners).
_BOX_EDGES = np.array([(i, i | bit) for bit in (1, 2, 4) for i in range(8) if not i & bit])


def _cull(box: Box, camera_to_world: np.ndarray, rays: RayGrid) -> np.ndarray:
    """Indices of the rays that can hit `box` in front of the near plane (tile by tile, unordered).

    The part of the box at camera z ≥ NEAR_PLANE_M is the convex hull of its corners there and of
    the points where its edges cross the plane, so its image lies inside the bounding rectangle of
    their projections (normalised coordinates): rays of tiles outside it cannot hit that part.
    """
    rotation, centre = camera_to_world[:3, :3], camera_to_world[:3, 3]
    corners = (box_corners(box) - centre) @ rotation  # (8, 3) in the camera frame
    front = corners[:, 2] >= NEAR_PLANE_M
    if not front.any():
        return np.empty(0, dtype=np.int64)
    points = [corners[front]]
    first, second = corners[_BOX_EDGES[:, 0]], corners[_BOX_EDGES[:, 1]]
    crossing = (first[:, 2] >= NEAR_PLANE_M) != (second[:, 2] >= NEAR_PLANE_M)
    if crossing.any():
        a, b = first[crossing], second[crossing]
        weight = (NEAR_PLANE_M - a[:, 2]) / (b[:, 2] - a[:, 2])
        points.append(a + weight[:, None] * (b - a))
    hull = np.concatenate(points)
    x = hull[:, 0] / hull[:, 2]
    y = hull[:, 1] / hull[:, 2]
    touching = (
        (rays.tile_hi[:, 0] >= x.min())
        & (rays.tile_lo[:, 0] <= x.max())
        & (rays.tile_hi[:, 1] >= y.min())
        & (rays.tile_lo[:, 1] <= y.max())
    )
    return rays.tile_rays[touching].ravel()


def _slab(
    half_size: np.ndarray, origin: np.ndarray, direction: tuple[np.ndarray, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray–box intersection in the box frame (slab method) → (entry t, exit t, entry face) per ray.

    half_size: (3,) box half-size; origin: (3,) ray origin in the box frame; direction: x, y, z
    arrays (M,). A ray misses where entry > exit. The entry face is 2·axis + side of the last slab
    entered (side 1 = the +axis face, entered by rays moving along −axis).
    """
    m = direction[0].shape[0]
    near = np.full(m, -np.inf, dtype=np.float32)
    far = np.full(m, np.inf, dtype=np.float32)
    face = np.zeros(m, dtype=np.int8)
    with np.errstate(divide="ignore", invalid="ignore"):
        for a in range(3):
            inverse = np.float32(1.0) / direction[a]
            t1 = np.float32(-half_size[a] - origin[a]) * inverse
            t2 = np.float32(half_size[a] - origin[a]) * inverse
            entry = np.fmin(t1, t2)  # fmin/fmax skip the NaN of a ray parallel to and on a face plane
            later = entry > near
            np.copyto(face, (2 * a + (direction[a] < 0)).astype(np.int8), where=later)
            near = np.fmax(near, entry)
            far = np.fmin(far, np.fmax(t1, t2))
    return near, far, face


def cast(room: Room, camera_to_world: np.ndarray, rays: RayGrid) -> Hits:
    """Nearest hit of each ray from the camera centre, exactly (slab method, no tessellation).

    Exact for every surface beyond NEAR_PLANE_M along the camera axis (the only ones there are).

    camera_to_world: (4, 4) pose of the casting camera, which must lie inside the room and outside
    every furniture box. rays: the N rays of that camera.
    """
    camera_to_world = np.asarray(camera_to_world, dtype=np.float64)
    origin = camera_to_world[:3, 3]
    size = np.asarray(room.size, dtype=np.float64)
    if np.any(origin <= 0) or np.any(origin >= size):
        raise ValueError(f"camera centre {origin.round(3).tolist()} is outside the room {list(room.size)}")
    directions = ray_directions(camera_to_world, rays)
    depth, face = _shell_exits(origin, size, directions)
    box = np.zeros(directions[0].shape[0], dtype=np.int16)
    won = _cast_furniture(room, camera_to_world, rays, directions, depth, face, box)
    u, v = _surface_coordinates(room, origin, directions, won, depth, face, box)
    return Hits(depth=depth, box=box, face=face, u=u, v=v)


def _shell_exits(
    origin: np.ndarray, size: np.ndarray, directions: tuple[np.ndarray, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """(depth, face) per ray where it leaves the room shell from `origin` inside it."""
    # The ray starts inside, so per axis the exit is the positive one of the two plane distances
    # (+inf along an axis it does not move on), and it leaves at the nearest exit.
    n = directions[0].shape[0]
    depth = np.full(n, np.inf, dtype=np.float32)
    face = np.zeros(n, dtype=np.int8)
    with np.errstate(divide="ignore", invalid="ignore"):
        for a in range(3):
            inverse = np.float32(1.0) / directions[a]
            leave = np.fmax(np.float32(-origin[a]) * inverse, np.float32(size[a] - origin[a]) * inverse)
            nearer = leave < depth
            np.copyto(face, (2 * a + (directions[a] > 0)).astype(np.int8), where=nearer)
            depth = np.fmin(depth, leave)
    return depth, face


def _cast_furniture(
    room: Room,
    camera_to_world: np.ndarray,
    rays: RayGrid,
    directions: tuple[np.ndarray, ...],
    depth: np.ndarray,
    face: np.ndarray,
    box: np.ndarray,
) -> list[np.ndarray]:
    """Each furniture piece cast in turn, nearer hits written into depth, box (1-based) and face; per piece,
    the rays it was nearest for when cast."""
    origin = camera_to_world[:3, 3]
    won: list[np.ndarray] = []
    for index, piece in enumerate(room.furniture, start=1):
        candidates = _cull(piece, camera_to_world, rays)
        if candidates.size == 0:
            won.append(candidates)
            continue
        world_dir = tuple(d[candidates] for d in directions)
        c, s = np.float32(np.cos(piece.yaw)), np.float32(np.sin(piece.yaw))
        local_dir = (c * world_dir[0] + s * world_dir[1], c * world_dir[1] - s * world_dir[0], world_dir[2])
        local_origin = _rotation_z(piece.yaw).T @ (origin - piece.centre)
        near, far, entry_face = _slab(piece.half_size, local_origin, local_dir)
        hit = (near <= far) & (near >= NEAR_PLANE_M) & (near < depth[candidates])
        winners = candidates[hit]
        depth[winners] = near[hit]
        box[winners] = index
        face[winners] = entry_face[hit]
        won.append(winners)
    return won


def _surface_coordinates(
    room: Room,
    origin: np.ndarray,
    directions: tuple[np.ndarray, ...],
    won: list[np.ndarray],
    depth: np.ndarray,
    face: np.ndarray,
    box: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) of every hit: shell faces everywhere first (the shell frame is the world frame with its min
    corner at the origin), then each piece's own rays in its frame."""
    n = directions[0].shape[0]
    u = np.empty(n, dtype=np.float32)
    v = np.empty(n, dtype=np.float32)
    _set_uv(u, v, slice(None), face, origin, directions, depth)
    for index, (piece, winners) in enumerate(zip(room.furniture, won, strict=True), start=1):
        winners = winners[box[winners] == index]  # a later piece may have taken some
        if winners.size == 0:
            continue
        rotation = _rotation_z(piece.yaw)
        local_origin = rotation.T @ (origin - piece.centre) + piece.half_size
        world_dir = tuple(d[winners] for d in directions)
        box_dir = tuple(
            typing.cast(np.ndarray, sum(np.float32(rotation[r, a]) * world_dir[r] for r in range(3))) for a in range(3)
        )
        _set_uv(u, v, winners, face, local_origin, box_dir, depth)
    return u, v


def _set_uv(
    u: np.ndarray,
    v: np.ndarray,
    rays: np.ndarray | slice,
    face: np.ndarray,
    origin: np.ndarray,
    direction: tuple[np.ndarray, ...],
    depth: np.ndarray,
) -> None:
    """Write u[rays], v[rays] of the hits at `depth` on boxes whose frame (min corner at 0) has the
    ray origin `origin` (3,) and ray directions `direction` (x, y, z arrays for `rays`)."""
    t, axis = depth[rays], face[rays] // 2
    x, y, z = (np.float32(origin[a]) + t * direction[a] for a in range(3))
    u[rays] = np.where(axis == 0, y, x)
    v[rays] = np.where(axis == 2, y, z)
