"""Procedural textures and Lambertian shading of the ray-cast hits (`raycast`), numpy, CPU.

Colour is a function of the surface point only (box, face, u, v) and the shading of the face
normal only (fixed directional lights, no specular term, no shadows), so a 3-D point has the
same colour in every view: brightness constancy holds exactly.
"""

from __future__ import annotations

import numpy as np

from indoordepth.synthetic.raycast import NUM_FACES, Hits
from indoordepth.synthetic.room import Material, Room

# Albedo and shading are combined in linear light and encoded with this display gamma.
DISPLAY_GAMMA = 2.2

_UINT32 = 0xFFFFFFFF


def _lattice(x: np.ndarray) -> np.ndarray:
    """Integer lattice coordinate floor(x) of float32 `x` as wrapping uint32 (for hashing)."""
    return np.floor(x).astype(np.int32).view(np.uint32)


def _mix(i: np.ndarray, j: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic pseudo-random float32 in [0, 1) per uint32 lattice point (i, j) of stream `seed`.

    lowbias32 integer mixing (C. Wellons) of i·c1 ⊕ j·c2 ⊕ seed·c3, in wrapping uint32 arithmetic.
    """
    x = i * np.uint32(0x8DA6B343) ^ j * np.uint32(0xD8163841) ^ np.uint32((seed * 0xCB1AB31F) & _UINT32)
    x ^= x >> np.uint32(16)
    x *= np.uint32(0x7FEB352D)
    x ^= x >> np.uint32(15)
    x *= np.uint32(0x846CA68B)
    x ^= x >> np.uint32(16)
    return (x >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def _hash(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """`_mix` of the lattice cells floor(x), floor(y) (float32 arrays, e.g. cell coordinates)."""
    return _mix(_lattice(x), _lattice(y), seed)


# Lattice values of the smooth noise: one fixed random 256×256 table (wrapping), each stream seed
# reading it at its own offset. Table look-ups are ~3× faster than hashing the four corners.
_NOISE_SIDE = 256
_NOISE_TABLE = np.random.default_rng(0x1D0D).random(_NOISE_SIDE * _NOISE_SIDE, dtype=np.float32)


def value_noise(u: np.ndarray, v: np.ndarray, scale: float, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1] of surface coordinates (metres), lattice spacing `scale` metres.

    Bilinear interpolation (smoothstep weights, C¹ across cells) of lattice values; the lattice
    repeats every 256 cells, at an offset that depends on `seed`.
    """
    x, y = u * np.float32(1.0 / scale), v * np.float32(1.0 / scale)
    i, j = np.floor(x), np.floor(y)
    fx, fy = x - i, y - j
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    mask = _NOISE_SIDE - 1
    i = (i.astype(np.int32) + (((seed * 0x9E3779B1) & _UINT32) >> 24)) & mask
    j = (j.astype(np.int32) + (((seed * 0x85EBCA77) & _UINT32) >> 24)) & mask
    row, next_row = i * _NOISE_SIDE, ((i + 1) & mask) * _NOISE_SIDE
    next_j = (j + 1) & mask
    n00, n10 = _NOISE_TABLE[row + j], _NOISE_TABLE[next_row + j]
    n01, n11 = _NOISE_TABLE[row + next_j], _NOISE_TABLE[next_row + next_j]
    return (n00 + (n10 - n00) * fx) * (1 - fy) + (n01 + (n11 - n01) * fx) * fy


def _palette_pick(material: Material, value: np.ndarray) -> np.ndarray:
    """(M, 3) colours of `material.palette` chosen by `value` in [0, 1)."""
    palette = np.asarray(material.palette, dtype=np.float32)
    return palette[np.minimum((value * len(palette)).astype(np.int64), len(palette) - 1)]


def _plain(m: Material, u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Large low-texture surface: the base colour with faint (±4 %) low-frequency noise."""
    shade = (
        1 + 0.06 * (value_noise(u, v, m.scale, seed) - 0.5) + 0.02 * (value_noise(u, v, m.scale / 6, seed + 1) - 0.5)
    )
    return np.asarray(m.colour, dtype=np.float32) * shade[:, None]


def _planks(m: Material, u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Wooden floor: planks `scale` wide along u, 1.2 m long with staggered ends, dark 6 mm seams.

    Grain: noise streaks ~0.3 m long along the plank and ~1.5 cm across.
    """
    width, length, seam = m.scale, np.float32(1.2), np.float32(0.006)
    row = np.floor(v / width)
    along = u + _hash(row, row, seed) * length  # stagger the plank ends per row
    column = np.floor(along / length)
    tone = 0.7 + 0.45 * _hash(row, column, seed + 1)
    grain = 0.92 + 0.16 * value_noise(along * np.float32(0.0667), v * np.float32(1.333), 0.02, seed + 2)
    at_seam = ((v - row * width) < seam) | ((along - column * length) < seam)
    shade = np.where(at_seam, np.float32(0.35), tone * grain)
    return np.asarray(m.colour, dtype=np.float32) * shade[:, None]


def _tiles(m: Material, u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Tiled floor: square tiles `scale` wide in two alternating tones, light 8 mm grout."""
    size, grout = m.scale, np.float32(0.008)
    i, j = np.floor(u / size), np.floor(v / size)
    tone = np.where((i + j) % 2 == 0, np.float32(1.0), np.float32(0.62)) * (0.9 + 0.2 * _hash(i, j, seed))
    at_grout = ((u - i * size) < grout) | ((v - j * size) < grout)
    albedo = np.asarray(m.colour, dtype=np.float32) * tone[:, None]
    return np.where(at_grout[:, None], np.float32(0.85), albedo)


def _wood(m: Material, u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Furniture wood: colour, medium-scale blotches and a soft grain along u (4 cm period)."""
    grain = 0.5 + 0.5 * np.sin(np.float32(2 * np.pi / 0.04) * (u + 0.05 * value_noise(u, v, 0.1, seed)))
    shade = 0.82 + 0.22 * value_noise(u, v, m.scale, seed + 1) + 0.08 * grain
    return np.asarray(m.colour, dtype=np.float32) * shade[:, None]


def _fabric(m: Material, u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Upholstery: colour with fine mottling (lattice `scale`)."""
    shade = 0.85 + 0.25 * value_noise(u, v, m.scale, seed)
    return np.asarray(m.colour, dtype=np.float32) * shade[:, None]


def _poster(m: Material, u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """High-contrast print inside a 3 cm white margin: checkers, stripes or coloured blocks.

    The pattern (`m.pattern` 0, 1, 2) and the cell size `scale` are per poster; colours from its palette.
    """
    cell, margin = m.scale, np.float32(0.03)
    width, height = np.float32(m.extent[0]), np.float32(m.extent[1])
    i, j = np.floor(u / cell), np.floor(v / cell)
    pattern = m.pattern
    if pattern == 0:
        pick = np.where((i + j) % 2 == 0, np.float32(0.1), np.float32(0.9))
    elif pattern == 1:
        pick = np.where(np.floor((u + v) / cell) % 2 == 0, np.float32(0.3), np.float32(0.8))
    else:
        pick = _hash(i, v / (1.6 * cell), seed)
    albedo = _palette_pick(m, pick)
    inside = (u > margin) & (u < width - margin) & (v > margin) & (v < height - margin)
    return np.where(inside[:, None], albedo, np.float32(0.88))


def _books(m: Material, u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Bookshelf front: levels `scale` high, 2.5 cm boards, book spines of random colour and height.

    Spine width (2.5–5 cm) is per level; above a book the dark back of the shelf shows.
    """
    level_height, board = m.scale, np.float32(0.025)
    level = np.floor(v / level_height)
    height_in_level = v - level * level_height
    spine_width = np.float32(0.025) + np.float32(0.025) * _hash(level, level, seed)
    spine = np.floor(u / spine_width)
    book_top = board + (level_height - board) * (0.6 + 0.35 * _hash(level, spine, seed + 1))
    colour = _palette_pick(m, _hash(level, spine, seed + 2)) * (0.75 + 0.3 * _hash(spine, level, seed + 3))[:, None]
    label = np.abs(height_in_level - 0.55 * book_top) < 0.015
    colour = np.where((label & (_hash(spine, spine, seed + 4) > 0.5))[:, None], np.float32(0.85), colour)
    wood = np.asarray(m.colour, dtype=np.float32)
    out = np.where((height_in_level > book_top)[:, None], wood * np.float32(0.25), colour)
    return np.where((height_in_level < board)[:, None], wood, out)


def _door(m: Material, u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Door leaf: painted or wooden colour, two recessed panels outlined by 1.5 cm dark grooves."""
    width, height = np.float32(m.extent[0]), np.float32(m.extent[1])
    inset, groove = np.float32(0.12), np.float32(0.015)
    split = np.float32(0.55) * height
    albedo = _wood(m, u, v, seed)
    # Panels: [inset, width-inset] × [inset, split-inset/2] and [split+inset/2, height-inset].
    panels = ((inset, split - inset / 2), (split + inset / 2, height - inset))
    dark = np.zeros(u.shape, dtype=bool)
    for bottom, top in panels:
        in_outer = (u > inset) & (u < width - inset) & (v > bottom) & (v < top)
        in_inner = (u > inset + groove) & (u < width - inset - groove) & (v > bottom + groove) & (v < top - groove)
        dark |= in_outer & ~in_inner
    return np.where(dark[:, None], albedo * np.float32(0.45), albedo)


def _wallpaper(m: Material, u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Patterned wall of the learnable world: strong, coarse mottling (±25 %) over one of three patterns.

    `m.pattern` 0: plaster (noise at 1.5·`scale` and `scale`/2 only), 1: vertical stripes `scale`
    wide in two tones, 2: a staggered brick bond `scale` high with dark 1 cm joints.
    """
    shade = (
        0.75 + 0.35 * value_noise(u, v, 1.5 * m.scale, seed) + 0.15 * (value_noise(u, v, m.scale / 2, seed + 1) - 0.5)
    )
    if m.pattern == 1:
        shade = shade * np.where(np.floor(u / m.scale) % 2 == 0, np.float32(1.0), np.float32(0.72))
    elif m.pattern == 2:
        height, joint = np.float32(m.scale), np.float32(0.01)
        row = np.floor(v / height)
        along = u + (row % 2) * np.float32(1.0) * height
        column = np.floor(along / (2 * height))
        tone = 0.8 + 0.35 * _hash(row, column, seed + 2)
        at_joint = ((v - row * height) < joint) | ((along - column * 2 * height) < joint)
        shade = np.where(at_joint, np.float32(0.45), shade * tone)
    return np.asarray(m.colour, dtype=np.float32) * shade[:, None]


TEXTURES = {
    "plain": _plain,
    "wallpaper": _wallpaper,
    "planks": _planks,
    "tiles": _tiles,
    "wood": _wood,
    "fabric": _fabric,
    "poster": _poster,
    "books": _books,
    "door": _door,
}


_FACE_SEED_STRIDES = (7919, 104729)  # per box, per face: each face of each box has its own stream
_GAMMA_LEVELS = 4096
_GAMMA_TABLE = np.rint(255.0 * np.linspace(0.0, 1.0, _GAMMA_LEVELS) ** (1.0 / DISPLAY_GAMMA)).astype(np.uint8)


def _face_keys(hits: Hits) -> np.ndarray:
    """(N,) int32 index box·6 + face into the flattened per-face tables."""
    return hits.box.astype(np.int32) * NUM_FACES + hits.face


def albedo(room: Room, hits: Hits) -> np.ndarray:
    """(3, N) float32 linear albedo in [0, 1] of each hit (channel-major), from its material and surface point.

    The hits are sorted by face (one radix sort), each face textured over a contiguous slice with
    its own hash stream (seed of its material + box and face: the four walls differ), and the
    colours put back in ray order.
    """
    keys = _face_keys(hits).astype(np.int16)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(sorted_keys)) + 1, [keys.shape[0]]])
    u, v = hits.u[order], hits.v[order]
    materials = room.face_material_table().ravel()
    colours = np.empty((keys.shape[0], 3), dtype=np.float32)
    for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
        key = int(sorted_keys[start])
        m = room.materials[materials[key]]
        box, face = divmod(key, NUM_FACES)
        seed = (m.seed + _FACE_SEED_STRIDES[0] * box + _FACE_SEED_STRIDES[1] * face) & _UINT32
        colours[start:stop] = TEXTURES[m.kind](m, u[start:stop], v[start:stop], seed)
    out = np.empty((3, keys.shape[0]), dtype=np.float32)
    for channel in range(3):
        out[channel, order] = colours[:, channel]
    return np.clip(out, 0.0, 1.0, out=out)


def irradiance_table(room: Room) -> np.ndarray:
    """(boxes, 6) float32 Lambertian irradiance of every face: ambient + Σ intensity·max(0, n·l).

    A face is flat and the lights directional, so this depends on the face only (view independent).
    """
    normals = room.face_normal_table()  # (boxes, 6, 3) world normals facing the room's free space
    total = np.full(normals.shape[:2], room.ambient, dtype=np.float32)
    for light in room.lights:
        total += np.float32(light.intensity) * np.maximum(normals @ np.asarray(light.direction, dtype=np.float32), 0)
    return total


def shade(room: Room, hits: Hits) -> np.ndarray:
    """(N, 3) uint8 display RGB: albedo × irradiance in linear light, clipped, gamma-encoded."""
    irradiance = irradiance_table(room).ravel()[_face_keys(hits)]
    linear = np.clip(albedo(room, hits) * irradiance, 0.0, 1.0)
    levels = (linear * np.float32(_GAMMA_LEVELS - 1) + np.float32(0.5)).astype(np.int32)
    return np.ascontiguousarray(_GAMMA_TABLE[levels].T)
