"""Seeded random rooms: a box shell, furniture against the walls, posters, shelves and doors.

World frame: metres, z up; the shell spans [0, W]×[0, D]×[0, H] with the floor at z = 0 (W, D in
3–7 m, H in 2.5–3 m). Every other object is a box with a yaw about z. Wall-mounted and
wall-standing pieces have their local +y axis pointing into the room, so their face 3 (+y) is the
front: the book spines of a shelf, the print of a poster, the panels of a door.

Furniture is placed *after* the camera path is known (`trajectory.py`): every piece keeps
`FURNITURE_CLEARANCE_M` from the whole closed camera loop, so no view starts inside a box and the
nearest surface stays beyond the Kinect's minimum range.
"""

from __future__ import annotations

import colorsys
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

ROOM_SIDE_RANGE_M = (3.0, 7.0)  # width and depth of the floor
ROOM_HEIGHT_RANGE_M = (2.5, 3.0)
# Distance from every point of the camera loop to every furniture box. At 0.7 m the z-depth of
# the nearest point is ≥ 0.7·cos(39°) ≈ 0.54 m even at the image corners (half-diagonal field of
# view ≈ 39°), above the Kinect's 0.5 m minimum.
FURNITURE_CLEARANCE_M = 0.7
_GAP_M = 0.03  # minimum space between two pieces
_PLACEMENT_TRIES = 40

# Faces: 2·axis + side; the shell's faces (−x, +x, −y, +y, −z, +z) = 4 walls, floor, ceiling.
FRONT_FACE = 3


@dataclass(frozen=True)
class Material:
    """A procedural surface texture; `kind` names a function in `textures.TEXTURES`.

    colour: base linear albedo (r, g, b) in [0, 1]; scale: the pattern's length scale in metres
    (noise lattice, plank width, tile size, poster cell, shelf level height); palette: colours of
    posters and book spines; extent: (width, height) of the textured face in metres, for textures
    with margins (poster, door); pattern: the poster layout (0 checkers, 1 stripes, 2 blocks).
    """

    kind: str
    colour: tuple[float, float, float]
    scale: float
    seed: int
    palette: tuple[tuple[float, float, float], ...] = ()
    extent: tuple[float, float] = (0.0, 0.0)
    pattern: int = 0


@dataclass(frozen=True, eq=False)
class Box:
    """A box of half-size `half_size` (along its local x, y, z) centred at `centre`, turned by `yaw`.

    yaw: radians about world z (box frame → world frame); face_materials: indices into
    `Room.materials` of the faces (−x, +x, −y, +y, −z, +z) of the box frame.
    """

    kind: str
    centre: np.ndarray  # (3,) metres, world
    half_size: np.ndarray  # (3,) metres
    yaw: float
    face_materials: tuple[int, int, int, int, int, int]


@dataclass(frozen=True)
class Light:
    """A directional light: `direction` is the unit vector from a surface towards the light."""

    direction: tuple[float, float, float]
    intensity: float


@dataclass(frozen=True, eq=False)
class Room:
    """The whole static scene. Box index 0 is the shell (seen from inside), 1 + i is furniture[i]."""

    size: tuple[float, float, float]  # (W, D, H) metres
    shell: Box
    furniture: tuple[Box, ...]
    materials: tuple[Material, ...]
    lights: tuple[Light, ...]
    ambient: float

    @cached_property
    def _tables(self) -> tuple[np.ndarray, np.ndarray]:
        boxes = (self.shell, *self.furniture)
        materials = np.array([b.face_materials for b in boxes], dtype=np.int64)
        normals = np.zeros((len(boxes), 6, 3), dtype=np.float32)
        for index, box in enumerate(boxes):
            c, s = np.cos(box.yaw), np.sin(box.yaw)
            rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            for face in range(6):
                local = np.zeros(3)
                # Furniture faces point outwards; the shell's faces point into the room.
                local[face // 2] = (1.0 if face % 2 else -1.0) * (-1.0 if index == 0 else 1.0)
                normals[index, face] = rotation @ local
        return materials, normals

    def face_material_table(self) -> np.ndarray:
        """(1 + len(furniture), 6) int64 material index of every face of every box."""
        return self._tables[0]

    def face_normal_table(self) -> np.ndarray:
        """(1 + len(furniture), 6, 3) float32 unit world normals, pointing into free space."""
        return self._tables[1]


def _floats3(values: Iterable[float]) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return x, y, z


def _faces(body: int, front: int | None = None) -> tuple[int, int, int, int, int, int]:
    """Face materials of a box: `body` on every face, `front` (if given) on FRONT_FACE."""
    faces = [body] * 6
    faces[FRONT_FACE] = body if front is None else front
    a, b, c, d, e, f = faces
    return a, b, c, d, e, f


def random_room_size(rng: np.random.Generator) -> np.ndarray:
    """(3,) float64 (W, D, H) metres: floor sides in ROOM_SIDE_RANGE_M, height in ROOM_HEIGHT_RANGE_M."""
    return np.array(
        [rng.uniform(*ROOM_SIDE_RANGE_M), rng.uniform(*ROOM_SIDE_RANGE_M), rng.uniform(*ROOM_HEIGHT_RANGE_M)]
    )


def _colour(
    rng: np.random.Generator,
    saturation: tuple[float, float],
    value: tuple[float, float],
    hue: tuple[float, float] = (0.0, 1.0),
) -> tuple[float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(rng.uniform(*hue) % 1.0, rng.uniform(*saturation), rng.uniform(*value))
    return (float(r), float(g), float(b))


def _palette(rng: np.random.Generator, count: int) -> tuple[tuple[float, float, float], ...]:
    """`count` saturated colours of distinct hues and varied brightness (prints, book spines)."""
    hues = rng.permutation(count) / count + rng.uniform(0, 1)
    return tuple(_colour(rng, (0.55, 0.95), (0.25, 0.9), (h, h)) for h in hues)


def _wood_colour(rng: np.random.Generator) -> tuple[float, float, float]:
    return _colour(rng, (0.35, 0.65), (0.3, 0.7), (0.05, 0.11))


def _distance_to_box(points: np.ndarray, box: Box) -> np.ndarray:
    """(P,) Euclidean distance (metres) from world points (P, 3) to the solid box (0 inside)."""
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    rel = points - box.centre
    local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1)
    return np.linalg.norm(np.maximum(np.abs(local) - box.half_size, 0.0), axis=1)


def _world_aabb(box: Box) -> tuple[np.ndarray, np.ndarray]:
    c, s = abs(np.cos(box.yaw)), abs(np.sin(box.yaw))
    h = box.half_size
    extent = np.array([c * h[0] + s * h[1], s * h[0] + c * h[1], h[2]])
    return box.centre - extent, box.centre + extent


def _overlaps(box: Box, others: list[Box]) -> bool:
    lo, hi = _world_aabb(box)
    for other in others:
        olo, ohi = _world_aabb(other)
        if np.all(lo < ohi + _GAP_M) and np.all(olo < hi + _GAP_M):
            return True
    return False


# Wall k: (inward normal in the floor plane, yaw that turns local +y onto it).
_WALL_NORMALS = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))


def _against_wall(
    size: np.ndarray, wall: int, along: float, offset: float, bottom: float, half: np.ndarray
) -> tuple[np.ndarray, float]:
    """(centre, yaw) of a box with half-size `half` whose back is `offset` m in front of `wall`.

    along: position of the box centre along the wall (metres from the wall's start); bottom: z of
    the box's underside.
    """
    nx, ny = _WALL_NORMALS[wall]
    yaw = float(np.arctan2(-nx, ny))
    distance = offset + half[1]
    z = bottom + half[2]
    if wall == 0:
        centre = (distance, along, z)
    elif wall == 1:
        centre = (size[0] - distance, along, z)
    elif wall == 2:
        centre = (along, distance, z)
    else:
        centre = (along, size[1] - distance, z)
    return np.array(centre, dtype=np.float64), yaw


# Floor-standing pieces: (width, depth, height) ranges in metres, texture of the body.
_FLOOR_PIECES = {
    "cabinet": (((0.5, 1.2), (0.35, 0.6), (0.6, 1.2)), "wood"),
    "bookshelf": (((0.6, 1.2), (0.25, 0.4), (1.2, 2.0)), "wood"),
    "sofa": (((1.2, 2.0), (0.6, 0.9), (0.4, 0.8)), "fabric"),
    "desk": (((0.8, 1.4), (0.5, 0.8), (0.7, 0.8)), "wood"),
}


class _RoomBuilder:
    """Accumulates materials and boxes, refusing boxes that overlap or come near the camera path."""

    def __init__(self, size: np.ndarray, rng: np.random.Generator, keep_out: np.ndarray, clearance: float) -> None:
        self.size, self.rng, self.keep_out, self.clearance = size, rng, keep_out, clearance
        self.materials: list[Material] = []
        self.boxes: list[Box] = []

    def material(self, kind: str, colour: tuple[float, float, float], scale: float, **extra) -> int:
        self.materials.append(Material(kind, colour, float(scale), int(self.rng.integers(1, 2**31)), **extra))
        return len(self.materials) - 1

    def fits(self, box: Box) -> bool:
        inside = np.all(_world_aabb(box)[1][2] <= self.size[2])
        clear = self.keep_out.size == 0 or _distance_to_box(self.keep_out, box).min() >= self.clearance
        return bool(inside and clear and not _overlaps(box, self.boxes))

    def place_on_wall(
        self,
        kind: str,
        width: float,
        depth: float,
        height: float,
        offset: float,
        bottom: float,
        faces: tuple[int, int, int, int, int, int],
    ) -> bool:
        """Try random walls and positions for one box; add it and return True if one fits."""
        half = np.array([width, depth, height]) / 2
        for _ in range(_PLACEMENT_TRIES):
            wall = int(self.rng.integers(4))
            length = self.size[1] if wall < 2 else self.size[0]
            if width + 0.1 > length:
                continue
            along = self.rng.uniform(half[0] + 0.05, length - half[0] - 0.05)
            centre, yaw = _against_wall(self.size, wall, along, offset, bottom, half)
            box = Box(kind, centre, half, yaw, faces)
            if self.fits(box):
                self.boxes.append(box)
                return True
        return False


ROOM_STYLES: tuple[str, ...] = ("nyu-like", "learnable")


def _add_posters(
    b: _RoomBuilder,
    count: tuple[int, int],
    width: tuple[float, float],
    lowest: float,
    cell: tuple[float, float],
    colours: tuple[int, int],
) -> None:
    """A random number in [count) of posters on the walls: a print of `colours` hues on a white board."""
    rng = b.rng
    white = b.material("plain", (0.88, 0.88, 0.86), 0.5)
    for _ in range(int(rng.integers(*count))):
        w, height = rng.uniform(*width), rng.uniform(0.5, 1.0)
        bottom = rng.uniform(lowest, 1.9 - height / 2)
        print_ = b.material(
            "poster",
            (1.0, 1.0, 1.0),
            rng.uniform(*cell),
            palette=_palette(rng, int(rng.integers(*colours))),
            extent=(float(w), float(height)),
            pattern=int(rng.integers(3)),
        )
        b.place_on_wall("poster", w, 0.01, height, 0.0, bottom, _faces(white, print_))


def _add_wall_shelves(b: _RoomBuilder, count: tuple[int, int], bottom: tuple[float, float]) -> None:
    """A random number in [count) of wall shelves with books, their underside at a height in `bottom`."""
    rng = b.rng
    for _ in range(int(rng.integers(*count))):
        width, depth, height = rng.uniform(0.6, 1.2), rng.uniform(0.2, 0.3), rng.uniform(0.3, 0.45)
        board = b.material("wood", _wood_colour(rng), 0.15)
        books = b.material("books", b.materials[board].colour, height, palette=_palette(rng, int(rng.integers(5, 9))))
        b.place_on_wall("wall_shelf", width, depth, height, 0.0, rng.uniform(*bottom), _faces(board, books))


def make_room(
    size: np.ndarray,
    rng: np.random.Generator,
    keep_out: np.ndarray,
    clearance: float = FURNITURE_CLEARANCE_M,
    style: str = "nyu-like",
) -> Room:
    """A furnished room of `size` (W, D, H) metres, every piece ≥ `clearance` m from `keep_out`.

    keep_out: (P, 3) world points the camera passes through (the whole closed camera loop).
    Contents: 4–7 floor-standing pieces (cabinets, bookshelves with book-spine fronts, sofas,
    desks), 2–5 posters, 1–3 wall shelves with books, 0–2 doors and, in a room with space, one
    free-standing table at a random yaw; pieces that do not fit after a few tries are left out.
    Materials: pastel walls and a near-white ceiling with faint noise (low texture), a plank or
    tile floor (strong edges), high-contrast posters and book spines. Lighting: ambient 0.35,
    a key light from above, a fill from the side and a weak bounce from below (for the ceiling).

    style "learnable" (the demo's world): the same furniture, plus patterned wallpaper and a
    mottled ceiling (texture everywhere, for the photometric loss), twice the posters and shelves,
    and free-standing pieces in the open floor (depth at several distances); see `_learnable_extras`.
    """
    if style not in ROOM_STYLES:
        raise ValueError(f"room style must be one of {ROOM_STYLES}, got {style!r}")
    size = np.asarray(size, dtype=np.float64)
    keep_out = np.asarray(keep_out, dtype=np.float64).reshape(-1, 3)
    b = _RoomBuilder(size, rng, keep_out, clearance)
    shell = _shell(b, style)
    _add_floor_pieces(b)
    _add_posters(b, count=(2, 6), width=(0.4, 1.0), lowest=1.0, cell=(0.04, 0.1), colours=(2, 6))
    _add_wall_shelves(b, count=(1, 4), bottom=(0.9, 1.6))
    _add_doors(b)
    _add_table(b)
    if style == "learnable":
        _learnable_extras(b)
    return Room(
        size=_floats3(size),
        shell=shell,
        furniture=tuple(b.boxes),
        materials=tuple(b.materials),
        lights=_lights(rng),
        ambient=0.35,
    )


def _shell(b: _RoomBuilder, style: str) -> Box:
    """The room's walls, floor and ceiling: pastel or (learnable) wallpapered walls, planks or tiles."""
    rng, size = b.rng, b.size
    if style == "learnable":
        wall = b.material(
            "wallpaper", _colour(rng, (0.1, 0.45), (0.45, 0.8)), rng.uniform(0.15, 0.3), pattern=int(rng.integers(3))
        )
        ceiling = b.material("wallpaper", _colour(rng, (0.0, 0.1), (0.7, 0.85)), rng.uniform(0.3, 0.5), pattern=0)
    else:
        wall = b.material("plain", _colour(rng, (0.05, 0.3), (0.6, 0.85)), 0.8)
        ceiling = b.material("plain", _colour(rng, (0.0, 0.06), (0.8, 0.9)), 1.0)
    if rng.uniform() < 0.6:
        floor = b.material("planks", _wood_colour(rng), rng.uniform(0.12, 0.2))
    else:
        floor = b.material("tiles", _colour(rng, (0.05, 0.4), (0.45, 0.8)), rng.uniform(0.3, 0.6))
    return Box("shell", size / 2, size / 2, 0.0, (wall, wall, wall, wall, floor, ceiling))


def _add_floor_pieces(b: _RoomBuilder) -> None:
    """4–7 floor-standing pieces against the walls: cabinets, bookshelves with book-spine fronts, sofas, desks."""
    rng = b.rng
    for _ in range(int(rng.integers(4, 8))):
        kind = str(rng.choice(sorted(_FLOOR_PIECES)))
        ranges, texture = _FLOOR_PIECES[kind]
        width, depth, height = (rng.uniform(*r) for r in ranges)
        if texture == "wood":
            colour = _wood_colour(rng) if rng.uniform() < 0.6 else _colour(rng, (0.0, 0.5), (0.3, 0.9))
            body = b.material("wood", colour, rng.uniform(0.1, 0.3))
        else:
            body = b.material("fabric", _colour(rng, (0.2, 0.7), (0.2, 0.7)), rng.uniform(0.03, 0.08))
        front = body
        if kind == "bookshelf":
            front = b.material(
                "books", b.materials[body].colour, rng.uniform(0.3, 0.4), palette=_palette(rng, int(rng.integers(5, 9)))
            )
        b.place_on_wall(kind, width, depth, height, rng.uniform(0.0, 0.05), 0.0, _faces(body, front))


def _add_doors(b: _RoomBuilder) -> None:
    """0–2 doors set into the walls."""
    rng = b.rng
    for _ in range(int(rng.integers(0, 3))):
        width, height = rng.uniform(0.8, 0.95), rng.uniform(2.0, 2.1)
        leaf = b.material(
            "door",
            _wood_colour(rng) if rng.uniform() < 0.5 else _colour(rng, (0.0, 0.15), (0.7, 0.9)),
            0.2,
            extent=(float(width), float(height)),
        )
        # 4 cm leaf set into the wall: its centre is on the wall plane, 2 cm protrude.
        b.place_on_wall("door", width, 0.04, height, -0.02, 0.0, _faces(leaf))


def _add_table(b: _RoomBuilder) -> None:
    """With probability 0.7, one free-standing table at a random yaw, where one fits inside the floor."""
    rng, size = b.rng, b.size
    if rng.uniform() < 0.7:
        top = b.material("wood", _wood_colour(rng), rng.uniform(0.1, 0.3))
        half = np.array([rng.uniform(0.35, 0.6), rng.uniform(0.3, 0.45), rng.uniform(0.36, 0.39)])
        for _ in range(_PLACEMENT_TRIES):
            centre = np.array([rng.uniform(0.5, size[0] - 0.5), rng.uniform(0.5, size[1] - 0.5), half[2]])
            table = Box("table", centre, half, float(rng.uniform(-np.pi, np.pi)), _faces(top))
            if b.fits(table) and np.all(_world_aabb(table)[0][:2] > 0) and np.all(_world_aabb(table)[1][:2] < size[:2]):
                b.boxes.append(table)
                break


def _lights(rng: np.random.Generator) -> tuple[Light, ...]:
    """A key light from above, a fill from a random side and a weak bounce from below (for the ceiling)."""
    key = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 1.0])
    side = rng.uniform(0, 2 * np.pi)
    fill = np.array([np.cos(side), np.sin(side), rng.uniform(-0.1, 0.4)])
    bounce = np.array([-np.cos(side + 1.0), -np.sin(side + 1.0), -0.8])
    return tuple(
        Light(_floats3(d / np.linalg.norm(d)), intensity)
        for d, intensity in ((key, 0.45), (fill, 0.25), (bounce, 0.15))
    )


# Free-standing pieces of the learnable world: (width, depth, height) ranges in metres.
_FREE_PIECES = {
    "crate": ((0.4, 0.8), (0.4, 0.8), (0.4, 0.9)),
    "column": ((0.3, 0.5), (0.3, 0.5), (1.6, 2.4)),
    "stand": ((0.6, 1.0), (0.3, 0.5), (1.0, 1.6)),
}


def _learnable_extras(b: _RoomBuilder) -> None:
    """More texture and depth variety: 3–6 extra posters, 2–3 extra shelves, 3–7 free-standing pieces.

    Their patterns are coarse (8–40 cm): at the demo's 96×64 a pixel spans ~3 cm at 2.5 m, and
    texture finer than a few pixels gives the photometric loss a basin narrower than the motion
    between two frames.

    Free-standing pieces stand anywhere on the open floor at a random yaw (≥ the clearance from
    the camera path, like all furniture), each face textured (wood, fabric, books or a print).
    """
    rng, size = b.rng, b.size
    _add_posters(b, count=(3, 7), width=(0.5, 1.2), lowest=0.8, cell=(0.08, 0.2), colours=(3, 6))
    _add_wall_shelves(b, count=(2, 4), bottom=(0.5, 1.8))
    for _ in range(int(rng.integers(3, 8))):
        kind = str(rng.choice(sorted(_FREE_PIECES)))
        half = np.array([rng.uniform(*r) for r in _FREE_PIECES[kind]]) / 2
        texture = str(rng.choice(["wood", "fabric", "books", "poster"]))
        if texture == "books":
            body = b.material("books", _wood_colour(rng), rng.uniform(0.25, 0.4), palette=_palette(rng, 6))
        elif texture == "poster":
            body = b.material(
                "poster",
                (1.0, 1.0, 1.0),
                rng.uniform(0.08, 0.2),
                palette=_palette(rng, 4),
                extent=(float(2 * half.max()), float(2 * half[2])),
                pattern=int(rng.integers(3)),
            )
        elif texture == "fabric":
            body = b.material("fabric", _colour(rng, (0.3, 0.8), (0.25, 0.75)), rng.uniform(0.1, 0.2))
        else:
            body = b.material("wood", _wood_colour(rng), rng.uniform(0.2, 0.4))
        for _ in range(_PLACEMENT_TRIES):
            centre = np.array([rng.uniform(0.3, size[0] - 0.3), rng.uniform(0.3, size[1] - 0.3), half[2]])
            piece = Box(kind, centre, half, float(rng.uniform(-np.pi, np.pi)), _faces(body))
            lo, hi = _world_aabb(piece)
            if b.fits(piece) and np.all(lo[:2] > 0) and np.all(hi[:2] < size[:2]):
                b.boxes.append(piece)
                break
