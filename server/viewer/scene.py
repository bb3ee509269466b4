"""One rig's 3D scene in viser: path, region tubes, workspace, table, desired point with its
region discs, the hand coloured by region with a fading trail, the arm (a two-link rig) or
the rails and carriages (an xy gantry), force arrows and a small panel. Drawn on a viser
scene/GUI pair (the server's, shared by every live viewer, or one client's, for a replay).
Updates are cheap: moving nodes and replacing small arrays; the tubes are rebuilt only when
the path or a radius changes."""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.law import REGION_NAMES
from controller.protocol.messages import Exercise
from server.viewer import geometry as g

TABLE_Z = -0.12  # m, the table plane below the motion plane
TABLE_COLOUR = (222, 216, 204)
ARM_COLOUR = (90, 96, 110)
LINK_RADIUS = 0.011  # m
WORKSPACE_COLOUR = (120, 120, 130)  # the reach's outline: the annulus's rings or a rectangle
# An xy gantry: two fixed rails along x beside its rectangle, the beam (the x carriage)
# across them at the hand's x, the y carriage under the hand (m; below the motion plane, so
# the tubes and the hand stay in sight from above).
RAIL_GAP = 0.04  # m from the rectangle's edge to a rail's axis
RAIL_OVERHANG = 0.04  # m of rail past each end of the rectangle
RAIL_SECTION = 0.02  # m, a rail's width and height
RAIL_Z = -0.03
BEAM_WIDTH = 0.03
BEAM_Z = -0.015
CARRIAGE = (0.06, 0.05, 0.012)  # m
BEAM_COLOUR = (120, 128, 145)
CARRIAGE_COLOUR = (40, 44, 52)
FORCE_SCALE = 0.01  # m of arrow per N (1 cm = 1 N)
HUMAN_ARROW = (40, 110, 220)
ALLOWED_ARROW = (110, 60, 160)
FADE_TO = (235, 235, 235)
TUBES = (  # name, colour, opacity
    ("H-DR", g.H_DR, 0.8),
    ("R-DR", g.R_DR, 0.65),
    ("S-SR", g.S_SR, 0.7),
)
SIDES = g.TUBE_SIDES
#: Positions sent rounded to 0.1 mm (and angles to 0.1 mrad): far below a pixel, and a hand
#: at rest then sends nothing (viser skips a value equal to the one the client has).
QUANTUM_M = 1e-4
QUANTUM_RAD = 1e-4
TRAIL_STEP = 0.003  # m, least distance between the trail's points
TRAIL_PX = 3.0  # px, the trail's thickness on screen


@dataclass(frozen=True)
class ViewSample:
    """What the scene draws of one instant (m, rad, N; ``wall`` Unix s, ``t`` rig s)."""

    wall: float
    t: float
    seq: int
    q: tuple[float, float]
    x: tuple[float, float]
    x_des: tuple[float, float]
    f_h: tuple[float, float]
    f_allowed: tuple[float, float]
    region: int
    state: str = ""
    session_id: str = ""


def sample_of(record: Any, wall: float, state: str = "", session_id: str = "") -> ViewSample:
    """A :class:`ViewSample` from one telemetry record (``SAMPLE_DTYPE``)."""

    def pair(name: str) -> tuple[float, float]:
        a, b = (float(v) for v in np.nan_to_num(np.asarray(record[name], dtype=np.float64)))
        return (a, b)

    return ViewSample(
        wall=wall,
        t=float(record["t"]),
        seq=int(record["seq"]),
        q=pair("q"),
        x=pair("x"),
        x_des=pair("x_des"),
        f_h=pair("f_h"),
        f_allowed=pair("f_allowed"),
        region=min(3, int(record["region"])),
        state=state,
        session_id=session_id,
    )


def _point(handle: Any, start: np.ndarray, end: np.ndarray) -> None:
    """Aim an arrow from ``start`` to ``end``; hidden when shorter than 2 mm, its head never
    longer than half of it (a head longer than the arrow draws garbage)."""
    length = float(np.linalg.norm(end - start))
    if length < 0.002:
        if handle.visible:
            handle.visible = False
        return
    head = round(min(0.014, 0.5 * length), 3)
    if handle.head_length != head:
        handle.head_length = head
    handle.points = np.array([[start, end]], np.float32)
    if not handle.visible:
        handle.visible = True


def _about_z(angle: float) -> tuple[float, float, float, float]:
    """The quaternion (w, x, y, z) of a rotation by ``angle`` (rad) about z."""
    return (math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle))


def _lift(p: tuple[float, float], z: float = 0.0, scale: float = 1.0) -> tuple[float, float, float]:
    """``scale · p`` (m) in the motion plane at height ``z``, rounded to ``QUANTUM_M``."""
    return (_q(scale * p[0]), _q(scale * p[1]), z)


def _q(v: float, quantum: float = QUANTUM_M) -> float:
    return round(v / quantum) * quantum


class RigScene:
    """The scene of one rig on ``scene`` (a viser ``SceneApi``) and ``gui`` (a ``GuiApi``)."""

    def __init__(
        self, scene: Any, gui: Any, *, title: str, trail_s: float = 3.0, flush: Any = None
    ) -> None:
        self.scene, self.gui, self.title = scene, gui, title
        self.trail_s = trail_s
        self._flush = flush
        self._lock = threading.Lock()
        self.path: np.ndarray | None = None
        self.closed = True
        self.exercise: Exercise | None = None
        self.radii: tuple[float, float, float] | None = None
        self.arm: tuple[float, float] | None = None
        #: An xy gantry's rectangle (x_lo, x_hi, y_lo, y_hi, m) as drawn; ``kinematics`` says
        #: which of the arm and the gantry is drawn (``None`` before either).
        self.gantry: tuple[float, float, float, float] | None = None
        self.kinematics: str | None = None
        self._reach_nodes: list[Any] = []  # the outline, base, rails, beam, carriage
        self._beam: Any = None
        self._carriage: Any = None
        self.tube_builds = 0
        self.samples_shown = 0
        self._trail: deque[tuple[float, float, float, int]] = deque()
        self._region = -1
        self._tubes: dict[str, Any] = {}
        self._build_static()

    # ------------------------------------------------------------------ static parts

    def _build_static(self) -> None:
        s = self.scene
        s.set_up_direction("+z")
        # One directional light and a hemisphere light; no environment map and not viser's
        # default rig (cascaded directional lights). Image-based lighting sampled per pixel
        # made a frame ~2.7× as slow in software WebGL (SwiftShader, 800×560: 3.7 → 10
        # frames/s), a cost a weak tablet's GPU pays too; every light adds per-pixel work
        # on each lit surface. The hemisphere light stands in for the map's ambient part.
        s.configure_environment_map(hdri=None)
        s.configure_default_lights(False, cast_shadow=False)
        s.add_light_directional(
            "/light/sun", intensity=2.2, position=(0.3, -0.5, 1.0), cast_shadow=False
        )
        s.add_light_hemisphere(
            "/light/sky", sky_color=(255, 255, 255), ground_color=(120, 115, 110), intensity=1.3
        )
        # The table is the grid's own opaque plane (one pass over its pixels; a box under a
        # transparent grid took two), without a shadow pass.
        s.add_grid(
            "/table",
            width=1.6,
            height=1.6,
            plane="xy",
            position=(0.0, 0.3, TABLE_Z),
            cell_size=0.05,
            section_size=0.25,
            cell_color=(200, 200, 200),
            section_color=(150, 150, 150),
            plane_color=TABLE_COLOUR,
            plane_opacity=1.0,
            shadow_opacity=0.0,
        )
        self._desired = s.add_frame("/desired", show_axes=False)
        verts, faces = g.disc()
        self._discs = {}
        for k, (name, colour, _) in enumerate(TUBES):
            self._discs[name] = s.add_mesh_simple(
                f"/desired/{name}",
                verts,
                faces,
                color=colour,
                opacity=0.35,
                side="front",  # seen from above only (the table hides the underside)
                position=(0.0, 0.0, 0.0015 * (3 - k)),
                cast_shadow=False,
                receive_shadow=False,
                visible=False,
            )
        s.add_icosphere(
            "/desired/point",
            radius=0.007,
            color=(30, 30, 30),
            position=(0.0, 0.0, 0.006),
            cast_shadow=False,
        )
        self._hand = s.add_icosphere("/hand", radius=0.013, color=g.H_DR, cast_shadow=False)
        self._trail_h: Any = None  # made when the trail has two points (see _add_trail)
        # The arm as a kinematic tree: each link turns in its parent's frame, so the whole
        # arm (and its joints) moves with two orientation updates per sample.
        self._upper = s.add_frame("/arm/upper", show_axes=False)
        self._fore = s.add_frame("/arm/upper/fore", show_axes=False)
        s.add_icosphere(
            "/arm/upper/fore/elbow", radius=0.016, color=(40, 44, 52), cast_shadow=False
        )
        self._arrows = [
            s.add_arrows(
                f"/forces/{name}",
                np.array([[[0, 0, 0], [0, 0, 0.01]]], np.float32),
                colour,
                shaft_radius=0.003,
                head_radius=0.008,
                head_length=0.004,
                visible=False,
            )
            for name, colour in (("human", HUMAN_ARROW), ("allowed", ALLOWED_ARROW))
        ]
        self._panel = self.gui.add_markdown(f"**{self.title}** — waiting for the rig…")
        self._legend = self.gui.add_markdown(
            f"Arrows: 1 cm = {0.01 / FORCE_SCALE:g} N · blue human force · purple allowed "
            "force · tubes: green H-DR, amber R-DR, red S-SR boundary"
        )

    def _clear_reach(self) -> None:
        """Remove the drawn reach (annulus and base, or rectangle, rails and carriages)."""
        for handle in self._reach_nodes:
            handle.remove()
        self._reach_nodes = []
        self._beam = self._carriage = None
        self.arm = self.gantry = None

    def set_arm(self, l1: float, l2: float) -> None:
        """A two-link arm's link lengths (m): the arm and the workspace boundary rings."""
        arm = (round(l1, 4), round(l2, 4))
        if (arm == self.arm and self.kinematics == "two-link") or not (l1 > 0 and l2 > 0):
            return
        self._clear_reach()
        self.arm, self.kinematics = arm, "two-link"
        outer = g.circle_segments(l1 + l2, z=0.0)
        inner = g.circle_segments(abs(l1 - l2), z=0.0) if abs(l1 - l2) > 1e-3 else None
        rings = outer if inner is None else np.concatenate([outer, inner])
        self._reach_nodes = [
            self.scene.add_line_segments(
                "/workspace", rings, WORKSPACE_COLOUR, thickness=1.5, thickness_units="screen"
            ),
            self.scene.add_icosphere(
                "/arm/base", radius=0.02, color=(40, 44, 52), cast_shadow=False
            ),
        ]
        # Links as opaque cylinders along each link frame's x (12 sides): world-unit fat
        # lines take a second, blended pass in viser's client.
        along_x = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)  # z → x
        for name, length in (("/arm/upper/link", l1), ("/arm/upper/fore/link", l2)):
            self.scene.add_cylinder(
                name,
                radius=LINK_RADIUS,
                height=length,
                color=ARM_COLOUR,
                radial_segments=12,
                position=(0.5 * length, 0.0, 0.0),
                wxyz=along_x,
                cast_shadow=False,
                receive_shadow=False,
            )
        self._fore.position = (l1, 0.0, 0.0)
        self._upper.visible = True

    def set_gantry(self, workspace: tuple[float, float, float, float] | None) -> None:
        """An xy gantry: no arm; its reach of the hand ``(x_lo, x_hi, y_lo, y_hi)`` (m) as a
        rectangle, two rails along x beside it, the beam across them and the y carriage,
        which follow the hand (``None``: a gantry that does not say its reach, none drawn)."""
        box = None if workspace is None else tuple(round(float(v), 4) for v in workspace)
        if box is not None and not (box[0] < box[1] and box[2] < box[3]):
            box = None
        if self.kinematics == "xy" and box == self.gantry:
            return
        self._clear_reach()
        self.kinematics = "xy"
        self._upper.visible = False  # the arm's links and elbow
        if box is None:
            return
        x_lo, x_hi, y_lo, y_hi = box
        self.gantry = (x_lo, x_hi, y_lo, y_hi)
        s, cx, cy = self.scene, 0.5 * (x_lo + x_hi), 0.5 * (y_lo + y_hi)
        plain = {"cast_shadow": False, "receive_shadow": False}
        rail = (x_hi - x_lo + 2 * RAIL_OVERHANG, RAIL_SECTION, RAIL_SECTION)
        self._reach_nodes = [
            s.add_line_segments(
                "/workspace",
                g.rectangle_segments(self.gantry),
                WORKSPACE_COLOUR,
                thickness=1.5,
                thickness_units="screen",
            ),
            *(
                s.add_box(
                    f"/gantry/rail-{name}", ARM_COLOUR, rail, position=(cx, y, RAIL_Z), **plain
                )
                for name, y in (("near", y_lo - RAIL_GAP), ("far", y_hi + RAIL_GAP))
            ),
        ]
        beam = (BEAM_WIDTH, y_hi - y_lo + 2 * RAIL_GAP, RAIL_SECTION)
        self._beam = s.add_box(
            "/gantry/beam", BEAM_COLOUR, beam, position=(cx, cy, BEAM_Z), **plain
        )
        self._carriage = s.add_box(
            "/gantry/carriage", CARRIAGE_COLOUR, CARRIAGE, position=(cx, cy, BEAM_Z), **plain
        )
        self._reach_nodes += [self._beam, self._carriage]

    # ------------------------------------------------------------------ tubes

    def set_geometry(self, exercise: Exercise | None, radii: tuple[float, float, float]) -> bool:
        """Path of ``exercise`` and radii ``(a_h, a_r, a_t)`` (m); rebuilds what changed (a
        tube per radius, the path line), True if anything was rebuilt."""
        radii = tuple(round(float(r), 6) for r in radii)  # type: ignore[assignment]
        with self._lock:
            changed_path = exercise is not None and exercise != self.exercise
            if changed_path:
                assert exercise is not None
                try:
                    self.path, self.closed = g.path_points(exercise)
                except ValueError:
                    return False
                self.exercise = exercise
                self.scene.add_line_segments(
                    "/path",
                    g.polyline_segments(self.path, self.closed, 0.0),
                    (30, 30, 30),
                    thickness=1.5,  # px: one pass (world-unit lines take two)
                    thickness_units="screen",
                )
            if self.path is None:
                self.radii = radii
                self._set_discs(radii)
                return False
            old = self.radii if not changed_path else None
            rebuilt = False
            for k, (name, colour, opacity) in enumerate(TUBES):
                r = radii[k]
                if old is not None and old[k] == r:
                    continue
                rebuilt = True
                handle = self._tubes.pop(name, None)
                if handle is not None:
                    handle.remove()
                if r <= 0.0:  # a_h = 0: no H-DR tube
                    continue
                verts, faces = g.tube(self.path, r, self.closed, SIDES)
                self._tubes[name] = self.scene.add_mesh_simple(
                    f"/tubes/{name}",
                    verts,
                    faces,
                    color=colour,
                    opacity=opacity,
                    side="front",  # the inner face (see geometry.tube): one pass
                    cast_shadow=False,
                    receive_shadow=False,
                )
                self.tube_builds += 1
            self.radii = radii
            self._set_discs(radii)
            return rebuilt or changed_path

    def _set_discs(self, radii: tuple[float, float, float]) -> None:
        for (name, _, _), r in zip(TUBES, radii, strict=True):
            handle = self._discs[name]
            if r > 0.0:
                handle.scale = (r, r, 1.0)
            if handle.visible != (r > 0.0):
                handle.visible = r > 0.0

    def tube_radii(self) -> dict[str, float | None]:
        """The radius of each tube as drawn (read back from its mesh vertices), ``None``
        where there is no tube."""
        with self._lock:
            out: dict[str, float | None] = {}
            for name, _, _ in TUBES:
                handle = self._tubes.get(name)
                out[name] = (
                    None
                    if handle is None or self.path is None
                    else g.tube_radius(handle.vertices, self.path, SIDES)
                )
            return out

    # ------------------------------------------------------------------ moving parts

    def show(self, sample: ViewSample) -> None:
        """Draw one instant: hand, desired point and discs, trail, arm or carriages, arrows."""
        with self._lock:
            self._desired.position = _lift(sample.x_des)
            self._hand.position = _lift(sample.x, 0.0)
            if sample.region != self._region:
                self._region = sample.region
                self._hand.color = g.REGION_COLOURS[sample.region]
            self._add_trail(sample)
            if self.arm is not None:
                self._upper.wxyz = _about_z(_q(sample.q[0], QUANTUM_RAD))
                self._fore.wxyz = _about_z(_q(sample.q[1], QUANTUM_RAD))
            elif self._beam is not None and self.gantry is not None:
                hx, hy = _lift(sample.x)[:2]
                self._beam.position = (hx, 0.5 * (self.gantry[2] + self.gantry[3]), BEAM_Z)
                self._carriage.position = (hx, hy, BEAM_Z)
            x = np.array(_lift(sample.x, 0.02))
            fh = np.array(_lift(sample.f_h, 0.0, FORCE_SCALE))
            fa = np.array(_lift(sample.f_allowed, 0.0, FORCE_SCALE))
            for handle, f in zip(self._arrows, (fh, fa), strict=True):
                _point(handle, x, x + f)
            self.samples_shown += 1
        if self._flush is not None:
            self._flush()

    def _add_trail(self, sample: ViewSample) -> None:
        trail = self._trail
        if trail and sample.wall < trail[-1][0]:
            trail.clear()  # replay jumped back
        while trail and sample.wall - trail[0][0] > self.trail_s:
            trail.popleft()
        # Points at least the trail's thickness apart (no degenerate segments).
        step = math.hypot(sample.x[0] - trail[-1][1], sample.x[1] - trail[-1][2]) if trail else 1.0
        if step < TRAIL_STEP:
            if len(trail) >= 2:
                return
            trail.clear()
        trail.append((sample.wall, sample.x[0], sample.x[1], sample.region))
        if len(trail) < 2:
            if self._trail_h is not None:
                self._trail_h.remove()
                self._trail_h = None
            return
        arr = np.array(trail)
        pts = np.concatenate([arr[:, 1:3], np.full((len(arr), 1), 0.001)], axis=1)
        seg = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
        colours = np.array([g.REGION_COLOURS[int(r)] for r in arr[1:, 3]], np.uint8)
        age = sample.wall - arr[:, 0]
        c0 = g.faded(colours, age[:-1], self.trail_s, FADE_TO)
        c1 = g.faded(colours, age[1:], self.trail_s, FADE_TO)
        colors = np.stack([c0, c1], axis=1)
        if self._trail_h is None:
            # Made only with real points: a line-segments node left with placeholder points
            # veiled the whole canvas in viser 1.1 (seen in headless Chromium).
            self._trail_h = self.scene.add_line_segments(
                "/trail", seg, colors, thickness=TRAIL_PX, thickness_units="screen"
            )
        else:
            self._trail_h.points = seg
            self._trail_h.colors = colors

    def clear_trail(self) -> None:
        self._trail.clear()

    def set_panel(self, text: str) -> None:
        if self._panel.content != text:
            self._panel.content = text


def panel_text(
    *,
    rig: str,
    session: str,
    sample: ViewSample | None,
    loop: str,
    extra: str = "",
) -> str:
    """The panel's markdown: rig, session, region, distance (cm), forces (N), loop health.
    It never names the patient."""
    lines = [f"**Rig** {rig} · **session** {session or 'none'}"]
    if sample is not None:
        d = math.dist(sample.x, sample.x_des) * 100.0
        lines.append(
            f"**Region** {REGION_NAMES[sample.region]} · **distance** {d:.1f} cm"
            + (f" · {sample.state}" if sample.state else "")
        )
        lines.append(
            f"**Forces** human {math.hypot(*sample.f_h):.1f} N · "
            f"allowed {math.hypot(*sample.f_allowed):.1f} N"
        )
    lines.append(f"**Loop** {loop}")
    if extra:
        lines.append(extra)
    return "  \n".join(lines)
