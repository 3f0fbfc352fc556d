"""A hand-held Kinect's motion: smooth walking translation and frequent, larger rotations.

The camera centre follows a closed smooth loop in the middle of the room (an ellipse with two
small harmonics, a few centimetres of height wobble) at a speed that varies smoothly within
TRANSLATION_SPEED_RANGE_M_S. Orientation is a level camera turned by yaw, tilted down by pitch
and rolled a little. The yaw starts along a long sightline across the room (the best of a few
random headings) and pans slowly back and forth around it, with a faster sweep and a small
jitter on top, so the camera scans the room rather than staring at a near wall. Every angle is
a smooth function of time with seeded random amplitudes, frequencies and phases: indoor
ego-motion is rotation-heavy (tens of degrees per second) while translation stays below 1 m/s.

Conventions: world z up, metres, seconds from the start of the sequence; camera frame x right,
y down, z forward; poses are 4×4 camera-to-world.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike

TRANSLATION_SPEED_RANGE_M_S = (0.3, 1.0)
WALL_CLEARANCE_M = 1.0  # camera loop to walls; the room must be wider than 2 × this
CAMERA_HEIGHT_RANGE_M = (1.1, 1.6)
# Bound on the angular speed by construction (the sampling ranges below): yaw ≤ 45·2π·0.08 +
# 20·2π·0.3 + 5·2π·0.8 ≈ 86 °/s, pitch ≤ 8·2π·0.4 ≈ 20 °/s, roll ≤ 4·2π·0.6 ≈ 15 °/s.
MAX_ANGULAR_SPEED_DEG_S = 120.0
_ARC_SAMPLES = 4096  # samples of the loop for the arc-length table
_HEADING_CANDIDATES = 6  # random initial headings; the one with the longest sightline is used


def _sweep(t: np.ndarray, amplitude: np.ndarray, frequency: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Σ_k amplitude_k·sin(2π·frequency_k·t + phase_k) for times t (T,) → (T,)."""
    return np.sum(amplitude * np.sin(2 * np.pi * frequency * t[:, None] + phase), axis=1)


@dataclass(frozen=True, eq=False)
class HandheldTrajectory:
    """A camera path; see the module docstring. Angles in radians, frequencies in Hz.

    Loop: x(λ) = cx + a_x·cos λ + b_x·cos(2λ + φ_x), y(λ) = cy + a_y·sin λ + b_y·sin(3λ + φ_y),
    z(λ) = height + wobble·sin(2λ + φ_z), travelled in the direction `direction` (±1) at the
    speed `speed_mean + speed_amplitude·sin(2π·speed_frequency·t + speed_phase)` m/s.
    """

    centre: tuple[float, float]
    radii: tuple[float, float]  # (a_x, a_y)
    harmonics: tuple[float, float]  # (b_x, b_y)
    loop_phases: tuple[float, float, float]  # (φ_x, φ_y, φ_z)
    height: float
    height_wobble: float
    direction: int
    start: float  # loop parameter λ at t = 0
    speed_mean: float
    speed_amplitude: float
    speed_frequency: float
    speed_phase: float
    yaw_start: float  # heading at t = 0 minus the sweeps' value there
    yaw_sweeps: tuple[tuple[float, float, float], ...]  # (amplitude, frequency, phase): pan, sweep, jitter
    pitch_down: tuple[float, float, float, float]  # (mean, amplitude, frequency, phase); > 0 looks down
    roll: tuple[float, float, float, float]  # (mean, amplitude, frequency, phase)

    def loop(self, lam: np.ndarray) -> np.ndarray:
        """(T, 3) world points of the loop at parameters λ (T,) (2π-periodic)."""
        lam = np.asarray(lam, dtype=np.float64)
        (cx, cy), (ax, ay), (bx, by) = self.centre, self.radii, self.harmonics
        px, py, pz = self.loop_phases
        return np.stack(
            [
                cx + ax * np.cos(lam) + bx * np.cos(2 * lam + px),
                cy + ay * np.sin(lam) + by * np.sin(3 * lam + py),
                self.height + self.height_wobble * np.sin(2 * lam + pz),
            ],
            axis=1,
        )

    @cached_property
    def _arc_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(λ offsets (S+1,), cumulative arc length (S+1,)) from `start` along `direction`."""
        offsets = np.linspace(0.0, 2 * np.pi, _ARC_SAMPLES + 1)
        points = self.loop(self.start + self.direction * offsets)
        lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        return offsets, lengths

    @property
    def perimeter(self) -> float:
        """Length of the closed loop, metres."""
        return float(self._arc_table[1][-1])

    def distance(self, t: np.ndarray) -> np.ndarray:
        """(T,) metres travelled along the loop at times t (T,) seconds: ∫ speed dt."""
        t = np.asarray(t, dtype=np.float64)
        w = 2 * np.pi * self.speed_frequency
        return self.speed_mean * t + self.speed_amplitude / w * (
            np.cos(self.speed_phase) - np.cos(w * t + self.speed_phase)
        )

    def position(self, t: np.ndarray) -> np.ndarray:
        """(T, 3) camera centres, world metres, at times t (T,) seconds."""
        offsets, lengths = self._arc_table
        s = np.mod(self.distance(t), lengths[-1])
        return self.loop(self.start + self.direction * np.interp(s, lengths, offsets))

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """(T, 3, 3) camera-to-world rotations at times t (T,): columns are the camera x, y, z axes."""
        t = np.asarray(t, dtype=np.float64)
        sweeps = np.array(self.yaw_sweeps, dtype=np.float64).reshape(-1, 3)
        yaw = self.yaw_start + _sweep(t, *sweeps.T)
        pm, pa, pf, pp = self.pitch_down
        rm, ra, rf, rp = self.roll
        pitch = pm + pa * np.sin(2 * np.pi * pf * t + pp)
        roll = rm + ra * np.sin(2 * np.pi * rf * t + rp)
        return _level_camera(yaw, pitch, roll)

    def pose(self, t: ArrayLike) -> np.ndarray:
        """(T, 4, 4) float64 camera-to-world poses at times t (T,) seconds."""
        return _poses(self, t)

    def loop_points(self, count: int = 512) -> np.ndarray:
        """(count, 3) points spread over the whole closed loop: every place the camera ever is."""
        return self.loop(np.linspace(0.0, 2 * np.pi, count, endpoint=False))

    def path_points(self) -> np.ndarray:
        """Every place the camera ever is (the furniture keeps its clearance from these)."""
        return self.loop_points()

    @property
    def path_length(self) -> float:
        return self.perimeter


def make_handheld_trajectory(room_size: np.ndarray, rng: np.random.Generator) -> HandheldTrajectory:
    """A random hand-held path in a room of `room_size` (W, D, H) metres (shell at [0, W]×[0, D]×[0, H]).

    The loop keeps WALL_CLEARANCE_M from every wall and its height is in CAMERA_HEIGHT_RANGE_M
    (≥ 0.9 m below a ceiling of ≥ 2.5 m).
    """
    size = np.asarray(room_size, dtype=np.float64)
    free = size[:2] / 2 - WALL_CLEARANCE_M
    if np.any(free <= 0.2):
        raise ValueError(
            f"room {size[:2].round(2).tolist()} m is too small for a camera loop {WALL_CLEARANCE_M} m from the walls"
        )
    offset = rng.uniform(-0.25, 0.25, 2) * free
    budget = free - np.abs(offset)  # a + b ≤ budget keeps the loop inside
    radii = budget * rng.uniform(0.55, 0.85, 2)
    harmonics = budget * rng.uniform(0.0, 0.15, 2)
    speed_mean = rng.uniform(0.45, 0.75)
    low, high = TRANSLATION_SPEED_RANGE_M_S
    speed_amplitude = rng.uniform(0.0, 1.0) * min(0.25, speed_mean - low, high - speed_mean)
    deg = np.pi / 180
    yaw_sweeps = (
        (rng.uniform(25, 45) * deg, rng.uniform(0.03, 0.08), rng.uniform(0, 2 * np.pi)),
        (rng.uniform(8, 20) * deg, rng.uniform(0.1, 0.3), rng.uniform(0, 2 * np.pi)),
        (rng.uniform(2, 5) * deg, rng.uniform(0.4, 0.8), rng.uniform(0, 2 * np.pi)),
    )
    headings = rng.uniform(-np.pi, np.pi, _HEADING_CANDIDATES)
    trajectory = HandheldTrajectory(
        centre=_floats2(size[:2] / 2 + offset),
        radii=_floats2(radii),
        harmonics=_floats2(harmonics),
        loop_phases=_floats3(rng.uniform(0, 2 * np.pi, 3)),
        height=float(rng.uniform(CAMERA_HEIGHT_RANGE_M[0] + 0.05, CAMERA_HEIGHT_RANGE_M[1] - 0.05)),
        height_wobble=float(rng.uniform(0.0, 0.05)),
        direction=int(rng.choice([-1, 1])),
        start=float(rng.uniform(0, 2 * np.pi)),
        speed_mean=float(speed_mean),
        speed_amplitude=float(speed_amplitude),
        speed_frequency=float(rng.uniform(0.1, 0.4)),
        speed_phase=float(rng.uniform(0, 2 * np.pi)),
        yaw_start=0.0,
        yaw_sweeps=tuple(_floats3(s) for s in yaw_sweeps),
        pitch_down=_random_sinusoid(rng, (5, 20), (3, 8), (0.1, 0.4)),
        roll=_random_sinusoid(rng, (-3, 3), (1, 4), (0.2, 0.6)),
    )
    start = trajectory.position(np.zeros(1))[0]
    heading = max(headings, key=lambda h: _sightline(start[:2], h, size[:2]))
    sweeps_at_start = _sweep(np.zeros(1), *np.array(yaw_sweeps).T)[0]
    return replace(trajectory, yaw_start=float(heading - sweeps_at_start))


def _random_sinusoid(
    rng: np.random.Generator,
    mean_deg: tuple[float, float],
    amplitude_deg: tuple[float, float],
    frequency: tuple[float, float],
) -> tuple[float, float, float, float]:
    """(mean, amplitude, frequency, phase) of an angle's sinusoid (`_sinusoid`), drawn in that order: the
    mean and amplitude uniform in degrees (returned in radians), the frequency in Hz, the phase in [0, 2π)."""
    deg = np.pi / 180
    return (
        float(rng.uniform(*mean_deg) * deg),
        float(rng.uniform(*amplitude_deg) * deg),
        float(rng.uniform(*frequency)),
        float(rng.uniform(0, 2 * np.pi)),
    )


def _sightline(point: np.ndarray, heading: float, floor_size: np.ndarray) -> float:
    """Horizontal distance (metres) from `point` (x, y) inside [0, W]×[0, D] to the walls along `heading`."""
    direction = np.array([np.cos(heading), np.sin(heading)])
    with np.errstate(divide="ignore"):
        exits = np.maximum(-point / direction, (floor_size - point) / direction)
    return float(exits.min())


def motion_speeds(poses: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Speeds between consecutive poses: (translation m/s (T−1,), rotation °/s (T−1,)).

    poses: (T, 4, 4) camera-to-world; times: (T,) seconds, increasing. The rotation speed is the
    angle of R_iᵀ·R_{i+1} over the time step.
    """
    poses, times = np.asarray(poses, dtype=np.float64), np.asarray(times, dtype=np.float64)
    dt = np.diff(times)
    if np.any(dt <= 0):
        raise ValueError("motion_speeds needs strictly increasing times")
    translation = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / dt
    relative = np.einsum("tji,tjk->tik", poses[:-1, :3, :3], poses[1:, :3, :3])
    cos_angle = np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return translation, np.degrees(np.arccos(cos_angle)) / dt


# ------------------------------------------------------------------- the learnable world's walk

WALK_SPEED_RANGE_M_S = (0.5, 1.0)
# Bound by construction: yaw ≤ 10·2π·0.12 + 1.5·2π·0.5 ≈ 12 °/s, pitch ≤ 1.5·2π·0.2 ≈ 2 °/s,
# roll ≤ 1.5·2π·0.3 ≈ 3 °/s: an order of magnitude below the hand-held sweep.
WALK_MAX_ANGULAR_SPEED_DEG_S = 15.0
# How far the camera looks off the walking direction, in degrees, per walk style:
# "forward" (the learnable preset): uniform in ±15°, the motion in the camera frame is forward with
#   a sideways part (up to sin 15° ≈ 26 %). A spread of ±50° was measured too (docs/learning.md):
#   a pose network from random weights then learns only the mean direction.
# "oblique" (the demo's preset): 35–55° to a random side. The focus of expansion is then outside
#   the image (NYU's half field of view is 32°), so every pixel has parallax, and the view sweeps
#   along a side wall rather than looking down the room at its far wall (a constant depth fits
#   that poorly: median-scaled constant AbsRel 0.12 forward against 0.2 oblique).
# "steady" (the demo's): 35–55° always to the same side, with a quarter of the other walks' sway
#   in yaw, pitch and roll (`WALK_STEADY_SWAY`): the motion between frames is nearly the same in
#   every walk, which a pose network from random weights finds within the demo's first hundred
#   steps; two-sided "oblique" leaves it a sign to guess (docs/learning.md).
WALK_HEADING_OFFSETS_DEG: dict[str, tuple[float, float]] = {
    "forward": (-15.0, 15.0),
    "oblique": (35.0, 55.0),
    "steady": (35.0, 55.0),
}
WALK_STEADY_SWAY = 0.25

WALK_STYLES: tuple[str, ...] = tuple(WALK_HEADING_OFFSETS_DEG)


@dataclass(frozen=True, eq=False)
class WalkTrajectory:
    """A person walking across the room with a steady camera: translation-dominated motion.

    The camera centre moves along the straight segment from `a` to `b` (world metres, at camera
    height): p(t) = a + (b − a)·(1 − cos(π·s(t)/L))/2 with L = |b − a| and s(t) = s0 + (2/π)·∫speed,
    so in the middle of the segment the speed is `speed` m/s (± `speed_wobble`) and the walk turns
    back smoothly at the ends. The camera looks along the walking direction turned by
    `heading_offset` (so the motion in the camera frame is forward *and* sideways), with a slow
    yaw sway, a nearly level pitch and a little roll (`WALK_MAX_ANGULAR_SPEED_DEG_S`). Level, because
    a camera pitched down while walking horizontally moves along its own −y as well, and a pose
    network from random weights trades that component for a tilt of the depth map (measured:
    predicted t_y −0.07 of |t| for a true −0.25, and depth anti-correlated with the truth).
    Angles in radians, frequencies in Hz; same conventions as `HandheldTrajectory`.
    """

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    start: float  # s0, metres along the cosine walk at t = 0
    speed: float
    speed_wobble: tuple[float, float, float]  # (amplitude m/s, frequency, phase)
    heading_offset: float
    yaw_sweeps: tuple[tuple[float, float, float], ...]  # (amplitude, frequency, phase)
    pitch_down: tuple[float, float, float, float]  # (mean, amplitude, frequency, phase)
    roll: tuple[float, float, float, float]

    @property
    def path_length(self) -> float:
        """Length of the walked segment, metres."""
        return float(np.linalg.norm(np.subtract(self.b, self.a)))

    def distance(self, t: np.ndarray) -> np.ndarray:
        """(T,) s(t): metres along the cosine walk at times t (T,) seconds."""
        t = np.asarray(t, dtype=np.float64)
        amplitude, frequency, phase = self.speed_wobble
        w = 2 * np.pi * frequency
        travelled = self.speed * t + amplitude / w * (np.cos(phase) - np.cos(w * t + phase))
        return self.start + 2 / np.pi * travelled

    def position(self, t: np.ndarray) -> np.ndarray:
        """(T, 3) camera centres, world metres, at times t (T,) seconds."""
        fraction = (1 - np.cos(np.pi * self.distance(t) / self.path_length)) / 2
        return np.asarray(self.a) + fraction[:, None] * np.subtract(self.b, self.a)

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """(T, 3, 3) camera-to-world rotations at times t (T,)."""
        t = np.asarray(t, dtype=np.float64)
        walk = np.subtract(self.b, self.a)
        heading = np.arctan2(walk[1], walk[0]) + self.heading_offset
        sweeps = np.array(self.yaw_sweeps, dtype=np.float64).reshape(-1, 3)
        return _level_camera(heading + _sweep(t, *sweeps.T), _sinusoid(t, self.pitch_down), _sinusoid(t, self.roll))

    def pose(self, t: ArrayLike) -> np.ndarray:
        """(T, 4, 4) float64 camera-to-world poses at times t (T,) seconds."""
        return _poses(self, t)

    def path_points(self, count: int = 128) -> np.ndarray:
        """(count, 3) points along the whole segment: every place the camera ever is."""
        return np.asarray(self.a) + np.linspace(0.0, 1.0, count)[:, None] * np.subtract(self.b, self.a)


def _poses(trajectory: HandheldTrajectory | WalkTrajectory, t: ArrayLike) -> np.ndarray:
    """(T, 4, 4) float64 camera-to-world poses of `trajectory` at times t (T,) seconds."""
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    poses = np.tile(np.eye(4), (t.shape[0], 1, 1))
    poses[:, :3, :3] = trajectory.rotation(t)
    poses[:, :3, 3] = trajectory.position(t)
    return poses


def _floats2(values: Iterable[float]) -> tuple[float, float]:
    x, y = (float(v) for v in values)
    return x, y


def _floats3(values: Iterable[float]) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return x, y, z


def _sinusoid(t: np.ndarray, params: tuple[float, float, float, float]) -> np.ndarray:
    mean, amplitude, frequency, phase = params
    return mean + amplitude * np.sin(2 * np.pi * frequency * t + phase)


def _level_camera(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(T, 3, 3) camera-to-world rotations: a level camera looking along yaw, tilted down by pitch, rolled."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    zeros, ones = np.zeros_like(yaw), np.ones_like(yaw)
    level = np.stack(
        [np.stack([sy, zeros, cy], -1), np.stack([-cy, zeros, sy], -1), np.stack([zeros, -ones, zeros], -1)], axis=1
    )
    cp, sp = np.cos(pitch), np.sin(pitch)
    tilt = np.stack(
        [np.stack([ones, zeros, zeros], -1), np.stack([zeros, cp, sp], -1), np.stack([zeros, -sp, cp], -1)], axis=1
    )
    cr, sr = np.cos(roll), np.sin(roll)
    spin = np.stack(
        [np.stack([cr, -sr, zeros], -1), np.stack([sr, cr, zeros], -1), np.stack([zeros, zeros, ones], -1)], axis=1
    )
    return level @ tilt @ spin


def make_walk_trajectory(room_size: np.ndarray, rng: np.random.Generator, style: str = "forward") -> WalkTrajectory:
    """A random walk across a room of `room_size` (W, D, H) metres, `WALL_CLEARANCE_M` from every wall.

    The segment runs through a random point of the free floor along a random direction, as far as
    the clearance allows on both sides; the walk starts at a random place in its middle half.
    style: how far the camera looks off the walk (`WALK_HEADING_OFFSETS_DEG`); "oblique" picks the
    side at random with one more draw, after all of "forward"'s (whose walks stay as they were).
    """
    if style not in WALK_STYLES:
        raise ValueError(f"walk style must be one of {WALK_STYLES}, got {style!r}")
    a, b = _walk_segment(np.asarray(room_size, dtype=np.float64), rng)
    length = float(np.linalg.norm(b - a))
    speed = rng.uniform(0.6, 0.9)
    deg = np.pi / 180
    walk = WalkTrajectory(
        a=_floats3(a),
        b=_floats3(b),
        start=float(rng.uniform(0.25, 0.5) * length),
        speed=float(speed),
        speed_wobble=(float(rng.uniform(0.0, 0.1)), float(rng.uniform(0.2, 0.5)), float(rng.uniform(0, 2 * np.pi))),
        heading_offset=float(rng.uniform(*WALK_HEADING_OFFSETS_DEG[style]) * deg),
        yaw_sweeps=(
            (float(rng.uniform(4, 10) * deg), float(rng.uniform(0.05, 0.12)), float(rng.uniform(0, 2 * np.pi))),
            (float(rng.uniform(0.5, 1.5) * deg), float(rng.uniform(0.3, 0.5)), float(rng.uniform(0, 2 * np.pi))),
        ),
        pitch_down=_random_sinusoid(rng, (-2, 4), (0.5, 1.5), (0.05, 0.2)),
        roll=_random_sinusoid(rng, (-2, 2), (0.5, 1.5), (0.1, 0.3)),
    )
    if style == "oblique" and rng.uniform() < 0.5:
        walk = replace(walk, heading_offset=-walk.heading_offset)
    return _steadied(walk) if style == "steady" else walk


def _walk_segment(size: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The ends (3,) of a walk through a random point of the free floor of a `size` room along a random
    direction, as far as `WALL_CLEARANCE_M` allows on both sides, at a random camera height."""
    lo, hi = np.full(2, WALL_CLEARANCE_M), size[:2] - WALL_CLEARANCE_M
    if np.any(hi - lo <= 0.4):
        raise ValueError(
            f"room {size[:2].round(2).tolist()} m is too small for a walk {WALL_CLEARANCE_M} m from the walls"
        )
    centre = lo + (hi - lo) * rng.uniform(0.3, 0.7, 2)
    angle = rng.uniform(-np.pi, np.pi)
    direction = np.array([np.cos(angle), np.sin(angle)])
    with np.errstate(divide="ignore"):
        forward = np.min(np.where(direction > 0, (hi - centre) / direction, (lo - centre) / direction))
        backward = np.min(np.where(direction < 0, (hi - centre) / -direction, (lo - centre) / -direction))
    height = rng.uniform(CAMERA_HEIGHT_RANGE_M[0] + 0.05, CAMERA_HEIGHT_RANGE_M[1] - 0.05)
    return np.append(centre - backward * direction, height), np.append(centre + forward * direction, height)


def _steadied(walk: WalkTrajectory) -> WalkTrajectory:
    """`walk` with its yaw, pitch and roll sways scaled by `WALK_STEADY_SWAY` (the steady preset)."""
    sway = tuple((WALK_STEADY_SWAY * amplitude, frequency, phase) for amplitude, frequency, phase in walk.yaw_sweeps)
    pitch, roll = (
        (mean, WALK_STEADY_SWAY * amplitude, frequency, phase)
        for mean, amplitude, frequency, phase in (walk.pitch_down, walk.roll)
    )
    return replace(walk, yaw_sweeps=sway, pitch_down=pitch, roll=roll)
