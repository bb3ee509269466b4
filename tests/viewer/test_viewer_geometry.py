"""The 3D view's geometry (numpy only): the tubes are drawn single-sided, so their front
faces must be their inner faces, the ones a view from above the plane sees; their radius
reads back; a still hand sends no update."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.protocol.messages import Exercise
from server.viewer import geometry as g
from server.viewer import scene


def _normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Each face's normal by its winding (counter-clockwise front, as three.js has it)."""
    a, b, c = (verts[faces[:, k]] for k in range(3))
    return np.cross(b - a, c - a)


@settings(max_examples=40, deadline=None)
@given(
    radius=st.floats(0.002, 0.2),
    n=st.integers(8, 200),
    closed=st.booleans(),
    sides=st.integers(2, 16),
    wobble=st.floats(0.0, 0.3),
)
def test_tube_front_faces_look_at_the_axis(
    radius: float, n: int, closed: bool, sides: int, wobble: float
) -> None:
    phi = np.linspace(0.0, 2.0 * math.pi, n, endpoint=not closed)
    ring = 0.1 + wobble * 0.1 * np.cos(3 * phi)
    points = np.stack([ring * np.cos(phi), 0.45 + ring * np.sin(phi)], axis=1)
    # A tube wider than the path's tightest bend folds over itself there: not drawn.
    d1 = np.gradient(points, axis=0)
    d2 = np.gradient(d1, axis=0)
    bend = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3
    assume(radius < 0.5 / bend.max())
    verts, faces = g.tube(points, radius, closed, sides)
    k = sides + 1
    assert verts.shape == (n * k, 3)
    assert faces.shape == ((n if closed else n - 1) * sides * 2, 3)
    # Each face's centroid → the path point of its ring: the normal points that way.
    ring_of = faces[:, 0] // k
    centre = np.concatenate([points, np.zeros((n, 1))], axis=1)[ring_of]
    inward = centre - verts[faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", _normals(verts, faces), inward) > 0.0)
    assert np.all(verts[:, 2] <= 1e-12)  # the lower half only: open above the plane
    assert math.isclose(g.tube_radius(verts, points, sides), radius, rel_tol=1e-9)


def test_disc_faces_up_and_the_path_is_fine_enough() -> None:
    verts, faces = g.disc()
    assert np.all(_normals(verts, faces)[:, 2] > 0.0)  # front seen from +z
    points, closed = g.path_points(Exercise())
    assert closed and points.shape == (g.PATH_POINTS, 2)
    # The chords stay within 0.1 mm of a circle of the exercise's radius.
    r = np.linalg.norm(points - points.mean(axis=0), axis=1).mean()
    assert r * (1.0 - math.cos(math.pi / g.PATH_POINTS)) < 1e-4


@given(x=st.floats(-1.0, 1.0), dx=st.floats(-4e-5, 4e-5))
def test_positions_are_rounded_below_a_tenth_of_a_millimetre(x: float, dx: float) -> None:
    a = scene._lift((x, -x))
    assert abs(a[0] - x) <= scene.QUANTUM_M / 2 + 1e-12
    # A change far below the quantum mostly rounds to the same value (nothing to send).
    b = scene._lift((x + dx, -x))
    assert abs(b[0] - a[0]) in (0.0, scene.QUANTUM_M) or math.isclose(
        abs(b[0] - a[0]), scene.QUANTUM_M
    )
