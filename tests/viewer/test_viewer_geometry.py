"""The 3D view's geometry and wire (no browser): the tubes are drawn single-sided, so their
front faces must be their inner faces, the ones a view from above the plane sees; their
radius reads back; a still hand sends no update; viser's frames carry one timestamp."""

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


def test_viser_frames_carry_one_timestamp_so_the_client_does_not_pace_them() -> None:
    """viser's client delays a frame that comes early after a late one to the spacing of
    the frames' timestamps; the live view's servers stamp every frame alike."""
    import asyncio

    import msgspec
    import viser
    import websockets
    import zstandard

    from server.viewer.hub import _viser_server

    server = _viser_server("pacing test")
    try:

        async def frames(n: int) -> list[float]:
            stamps: list[float] = []
            async with websockets.connect(
                f"ws://127.0.0.1:{server.get_port()}/",
                subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
                max_size=None,
            ) as ws:
                for k in range(n):
                    server.scene.add_icosphere(f"/probe{k}", radius=0.01)
                    server.flush()
                    raw = await asyncio.wait_for(ws.recv(), 30)
                    assert isinstance(raw, bytes)
                    size = int.from_bytes(raw[:8], "little")
                    packed = int.from_bytes(raw[8:16], "little")
                    inner = zstandard.ZstdDecompressor().decompress(
                        raw[16 : 16 + packed], max_output_size=size
                    )
                    stamps.append(msgspec.msgpack.decode(inner)["timestampSec"])
                    await asyncio.sleep(0.05)
            return stamps

        stamps = asyncio.run(frames(3))
    finally:
        server.stop()
    assert len(stamps) == 3 and len(set(stamps)) == 1, stamps


def test_the_3d_view_paints_each_region_in_the_dashboards_colour() -> None:
    """One palette (controller.law.REGION_COLOURS, generated into the dashboard): the hand
    held in SS-SR is dark red, not TS-SR's red as the 3D view once painted it."""
    assert g.rgb("#2e9d5b") == (46, 157, 91)
    assert g.REGION_COLOURS == ((46, 157, 91), (224, 161, 0), (209, 52, 59), (143, 29, 34))
    assert g.REGION_COLOURS[:3] == (g.H_DR, g.R_DR, g.S_SR)
