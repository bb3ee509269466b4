"""Pure geometry for the 3D view (numpy only, no I/O): the exercise's path, tubes around it,
discs and circles, the arm's links, an xy gantry's rectangle. Lengths in metres; the motion
plane is ``z = 0``."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from controller.law import REGION_COLOURS as LAW_REGION_COLOURS
from controller.paths.trajectories import build_trajectory
from controller.protocol.messages import Exercise

F64 = NDArray[np.float64]


def rgb(hex_colour: str) -> tuple[int, int, int]:
    """``"#2e9d5b"`` → ``(46, 157, 91)``."""
    value = int(hex_colour.lstrip("#"), 16)
    return (value >> 16) & 0xFF, (value >> 8) & 0xFF, value & 0xFF


#: Region colours (RGB) by telemetry region code 0…3, the dashboard's
#: (``controller.law.REGION_COLOURS``); the S-SR tube is TS-SR's red, the hand held in SS-SR
#: its dark red.
REGION_COLOURS = tuple(rgb(c) for c in LAW_REGION_COLOURS)
H_DR, R_DR, S_SR = REGION_COLOURS[:3]


#: Points along the path (and rings of each tube): 96 keep a 15 cm circle within 0.1 mm
#: of its chords (``r·(1 - cos(π/96))``) at 40 % of the triangles of the former 160.
PATH_POINTS = 96
#: Segments of a tube's half ring: 8 of 22.5° each; the tubes are translucent, so facets
#: barely show, and every segment costs two triangles per ring in every frame.
TUBE_SIDES = 8


def path_points(exercise: Exercise, n: int = PATH_POINTS) -> tuple[F64, bool]:
    """``(points (n, 2), closed)``: the exercise's path, once around (a line: end to end)."""

    trajectory = build_trajectory(exercise)
    closed = exercise.kind != "line"
    phi = np.linspace(0.0, 2.0 * math.pi if closed else math.pi, n, endpoint=not closed)
    points, _, _ = trajectory.path(phi)
    return np.asarray(points, dtype=np.float64), closed


def tube(
    points: F64, radius: float, closed: bool, sides: int = TUBE_SIDES
) -> tuple[F64, NDArray[np.uint32]]:
    """The lower half of a tube of ``radius`` around a planar polyline ``points`` (n, 2) in
    ``z = 0`` — a trough cut open at the plane of motion, so that nested tubes show through
    one another from above: ``(vertices (n·(sides+1), 3), faces (m, 3))``; each ring is a
    half circle centred on its path point. Faces wind counter-clockwise seen from the axis:
    their front is the inner face, the only one a view from above the plane sees, so the
    mesh is drawn single-sided (one pass; a double-sided translucent mesh takes two)."""
    p = np.asarray(points, dtype=np.float64)
    n = p.shape[0]
    tangent = np.roll(p, -1, axis=0) - np.roll(p, 1, axis=0) if closed else np.gradient(p, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)  # in the plane
    theta = np.linspace(math.pi, 2.0 * math.pi, sides + 1)
    c, s = np.cos(theta), np.sin(theta)
    k = sides + 1
    verts = np.empty((n, k, 3))
    verts[:, :, 0] = p[:, None, 0] + radius * c[None, :] * normal[:, None, 0]
    verts[:, :, 1] = p[:, None, 1] + radius * c[None, :] * normal[:, None, 1]
    verts[:, :, 2] = radius * s[None, :]
    rings = n if closed else n - 1
    i = np.arange(rings)[:, None]
    j = np.arange(sides)[None, :]
    a = i * k + j
    b = i * k + j + 1
    c2 = ((i + 1) % n) * k + j
    d = ((i + 1) % n) * k + j + 1
    faces = np.concatenate(
        [np.stack([a, c2, b], -1).reshape(-1, 3), np.stack([b, c2, d], -1).reshape(-1, 3)]
    )
    return verts.reshape(-1, 3), faces.astype(np.uint32)


def tube_radius(vertices: F64, points: F64, sides: int = TUBE_SIDES) -> float:
    """The radius of a tube built by :func:`tube` around ``points``, read back from its
    vertices (mean distance of every vertex to its ring's path point)."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, sides + 1, 3)
    p = np.asarray(points, dtype=np.float64)
    centre = np.concatenate([p, np.zeros((p.shape[0], 1))], axis=1)[:, None, :]
    return float(np.linalg.norm(v - centre, axis=2).mean())


def disc(sides: int = 32) -> tuple[F64, NDArray[np.uint32]]:
    """A unit disc in ``z = 0`` (triangle fan, counter-clockwise seen from ``+z``), to be
    scaled to a radius."""
    theta = np.linspace(0.0, 2.0 * math.pi, sides, endpoint=False)
    verts = np.concatenate(
        [[[0.0, 0.0, 0.0]], np.stack([np.cos(theta), np.sin(theta), 0 * theta], 1)]
    )
    k = np.arange(sides)
    faces = np.stack([np.zeros(sides, dtype=int), 1 + k, 1 + (k + 1) % sides], 1)
    return verts, faces.astype(np.uint32)


def circle_segments(
    radius: float, centre: tuple[float, float] = (0.0, 0.0), z: float = 0.0, n: int = 96
) -> F64:
    """A circle as ``n`` line segments (n, 2, 3)."""
    theta = np.linspace(0.0, 2.0 * math.pi, n + 1)
    ring = np.stack(
        [centre[0] + radius * np.cos(theta), centre[1] + radius * np.sin(theta), np.full(n + 1, z)],
        1,
    )
    return np.stack([ring[:-1], ring[1:]], axis=1)


def rectangle_segments(box: tuple[float, float, float, float], z: float = 0.0) -> F64:
    """The rectangle ``(x_lo, x_hi, y_lo, y_hi)`` (m) as its 4 sides (4, 2, 3) at height ``z``."""
    x_lo, x_hi, y_lo, y_hi = box
    corners = np.array([[x_lo, y_lo], [x_hi, y_lo], [x_hi, y_hi], [x_lo, y_hi]], np.float64)
    return polyline_segments(corners, closed=True, z=z)


def polyline_segments(points: F64, closed: bool, z: float = 0.0) -> F64:
    """A planar polyline (n, 2) as line segments (m, 2, 3) at height ``z``."""
    p = np.concatenate([np.asarray(points, dtype=np.float64), np.full((len(points), 1), z)], axis=1)
    if closed:
        p = np.concatenate([p, p[:1]])
    return np.stack([p[:-1], p[1:]], axis=1)


def arm_lengths(q: F64, x: F64) -> tuple[float, float] | None:
    """Link lengths ``(l1, l2)`` fitted to recorded joints ``q`` (n, 2) and hand ``x`` (n, 2)
    (``x = l1·u(q1) + l2·u(q1+q2)``, linear in the lengths); ``None`` if ill-conditioned."""
    q = np.asarray(q, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    ok = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(x), axis=1)
    q, x = q[ok], x[ok]
    if q.shape[0] == 0:
        return None
    a = np.zeros((2 * len(q), 2))
    a[0::2, 0], a[1::2, 0] = np.cos(q[:, 0]), np.sin(q[:, 0])
    a[0::2, 1], a[1::2, 1] = np.cos(q[:, 0] + q[:, 1]), np.sin(q[:, 0] + q[:, 1])
    b = x.reshape(-1)
    if np.linalg.cond(a) > 1e6:
        return None
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    l1, l2 = float(sol[0]), float(sol[1])
    return (l1, l2) if l1 > 0.0 and l2 > 0.0 else None


def faded(
    colours: NDArray[np.uint8], age: F64, horizon: float, towards: tuple[int, int, int]
) -> NDArray[np.uint8]:
    """Colours blended towards ``towards`` with their age (s): fully faded at ``horizon``."""
    u = np.clip(np.asarray(age, dtype=np.float64) / horizon, 0.0, 1.0)[:, None]
    out = (1.0 - u) * colours + u * np.asarray(towards, dtype=np.float64)[None, :]
    return out.astype(np.uint8)
