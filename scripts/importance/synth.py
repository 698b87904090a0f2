"""The synthetic world of scripts/synth.py: procedural forward-camera driving scenes (road layout,
camera, vehicles, pedestrians, traffic lights, scenery), their rendering with perspective and
occlusion, the labelling of the visible objects, the importance rules, and the clips written as
H.264 or PNG frames with labels.jsonl and gt.jsonl. The picture, the labelling thresholds, the
rules table and the scenario families are described in scripts/synth.py's help.
"""

from __future__ import annotations

import json
import math
import subprocess
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

# COCO category ids (torchvision numbering) of what the generator draws.
LABELS = {1: "person", 3: "car", 8: "truck", 10: "traffic light"}
HOOD_BOX = (0.07, 0.91, 0.97, 1.0)

# Rule thresholds (metres ahead of the ego camera).
CROSSING_RANGE_M = 30.0
LEAD_CLOSE_M = 20.0

# Labelling thresholds.
MIN_VISIBLE_FRACTION = 0.35
MIN_INSIDE_FRACTION = 0.4

FAMILIES = ("crossing", "lead_and_crossing", "parked", "lead", "light", "oncoming")
SCENARIOS = ("mixed", "random", *FAMILIES)

# Road layout, lateral metres (right positive); the ego camera is at X = ego_x near 0.
EGO_LANE = (-1.75, 1.75)
ONCOMING_LANE = (-5.25, -1.75)
PARKING = (1.75, 4.0)
PAVEMENT_RIGHT = (4.0, 7.5)
PAVEMENT_LEFT = (-8.5, -5.25)

CAR_COLOURS = [
    (235, 235, 232), (190, 192, 196), (40, 42, 48), (170, 30, 30), (30, 60, 150),
    (30, 90, 60), (210, 180, 40), (120, 80, 50), (90, 100, 110), (200, 90, 30),
]  # fmt: skip
SHIRT_COLOURS = [
    (200, 40, 40), (40, 90, 200), (240, 200, 40), (40, 160, 70), (230, 230, 230),
    (30, 30, 30), (150, 60, 170), (240, 120, 30), (90, 200, 210),
]  # fmt: skip
SKIN_COLOURS = [(235, 195, 160), (200, 150, 110), (150, 100, 70), (100, 65, 45)]
FACADE_COLOURS = [(170, 150, 130), (140, 140, 150), (190, 180, 160), (120, 90, 80), (200, 200, 205)]
TROUSER_COLOURS = [(40, 45, 70), (30, 30, 30), (90, 80, 70), (60, 70, 90), (130, 110, 80)]


Colour = tuple[float, float, float]


def _shade(colour: Colour, factor: float) -> Colour:
    return (min(255.0, colour[0] * factor), min(255.0, colour[1] * factor), min(255.0, colour[2] * factor))


@dataclass
class Camera:
    width: int
    height: int
    focal: float
    cx: float
    horizon: float
    cam_height: float
    ego_x: float

    def project(self, x: float, y: float, z: float) -> tuple[float, float]:
        """World (x lateral, y up from the ground, z ahead) to pixel coordinates."""
        return self.cx + self.focal * (x - self.ego_x) / z, self.horizon + self.focal * (self.cam_height - y) / z


class Painter:
    """Filled shapes on an RGB float canvas with an object-id map (0: background)."""

    NEAR = 1.0  # metres: nothing nearer is drawn

    def __init__(self, camera: Camera, canvas: np.ndarray, ids: np.ndarray) -> None:
        self.camera = camera
        self.canvas = canvas
        self.ids = ids
        self.height, self.width = ids.shape

    def polygon(self, points: list[tuple[float, float]], colour: Colour, oid: int) -> None:
        """A convex polygon (pixel coordinates); a pixel is inside when its centre is."""
        xs = [p[0] for p in points]
        ys = [p[1] for p in points]
        x0, x1 = max(0, math.floor(min(xs))), min(self.width, math.ceil(max(xs)) + 1)
        y0, y1 = max(0, math.floor(min(ys))), min(self.height, math.ceil(max(ys)) + 1)
        if x0 >= x1 or y0 >= y1:
            return
        px = np.arange(x0, x1, dtype=np.float64)[None, :] + 0.5
        py = np.arange(y0, y1, dtype=np.float64)[:, None] + 0.5
        area = 0.0
        for i in range(len(points)):
            (ax, ay), (bx, by) = points[i], points[(i + 1) % len(points)]
            area += ax * by - bx * ay
        if abs(area) < 1e-9:
            return
        sign = 1.0 if area > 0 else -1.0
        inside = np.ones((y1 - y0, x1 - x0), dtype=bool)
        for i in range(len(points)):
            (ax, ay), (bx, by) = points[i], points[(i + 1) % len(points)]
            inside &= sign * ((bx - ax) * (py - ay) - (by - ay) * (px - ax)) >= 0
        self._fill(y0, y1, x0, x1, inside, colour, oid)

    def ellipse(self, cx: float, cy: float, rx: float, ry: float, colour: Colour, oid: int) -> None:
        x0, x1 = max(0, math.floor(cx - rx)), min(self.width, math.ceil(cx + rx) + 1)
        y0, y1 = max(0, math.floor(cy - ry)), min(self.height, math.ceil(cy + ry) + 1)
        if x0 >= x1 or y0 >= y1 or rx <= 0 or ry <= 0:
            return
        px = np.arange(x0, x1, dtype=np.float64)[None, :] + 0.5
        py = np.arange(y0, y1, dtype=np.float64)[:, None] + 0.5
        inside = ((px - cx) / rx) ** 2 + ((py - cy) / ry) ** 2 <= 1.0
        if not inside.any():  # smaller than a pixel: still one pixel, where its centre falls
            ix, iy = int(cx), int(cy)
            if 0 <= ix < self.width and 0 <= iy < self.height:
                self._fill(iy, iy + 1, ix, ix + 1, np.ones((1, 1), bool), colour, oid)
            return
        self._fill(y0, y1, x0, x1, inside, colour, oid)

    def _fill(self, y0: int, y1: int, x0: int, x1: int, inside: np.ndarray, colour: Colour, oid: int) -> None:
        self.canvas[y0:y1, x0:x1][inside] = colour
        self.ids[y0:y1, x0:x1][inside] = oid

    # World-space shapes. All of them are vertical: y is height above the ground.
    def facing(self, xa: float, xb: float, ya: float, yb: float, z: float, colour: Colour, oid: int) -> None:
        """A rectangle facing the camera at depth z, x in [xa, xb], height in [ya, yb]."""
        if z < self.NEAR:
            return
        p = self.camera.project
        (u0, v0), (u1, v1) = p(xa, yb, z), p(xb, ya, z)
        self.polygon([(u0, v0), (u1, v0), (u1, v1), (u0, v1)], colour, oid)

    def side(self, x: float, za: float, zb: float, ya: float, yb: float, colour: Colour, oid: int) -> None:
        """A quad parallel to the road at lateral x, depth in [za, zb], height in [ya, yb]."""
        za = max(za, self.NEAR)
        if zb <= za:
            return
        p = self.camera.project
        self.polygon([p(x, ya, za), p(x, ya, zb), p(x, yb, zb), p(x, yb, za)], colour, oid)

    def disc(self, x: float, y: float, z: float, rx: float, ry: float, colour: Colour, oid: int) -> None:
        if z < self.NEAR:
            return
        u, v = self.camera.project(x, y, z)
        scale = self.camera.focal / z
        self.ellipse(u, v, rx * scale, ry * scale, colour, oid)


@dataclass
class Thing:
    """Something drawn in the scene, at lateral x and depth z (metres) at the LAST frame, moving
    with world velocity (vx, vz) in m/s. kind "" marks unlabelled scenery (poles, trees)."""

    kind: str
    x: float
    z: float
    vx: float = 0.0
    vz: float = 0.0
    label_id: int = 0

    def at(self, dt: float, ego_travel: float) -> tuple[float, float]:
        """Position dt seconds from the last frame (dt <= 0), relative to the ego camera then."""
        return self.x + self.vx * dt, self.z + self.vz * dt - ego_travel

    def draw(self, painter: Painter, dt: float, ego_travel: float, oid: int) -> None:
        raise NotImplementedError

    def extent(self, camera: Camera) -> tuple[float, float, float, float]:
        """The projected box (pixels) at the last frame, unclipped."""
        raise NotImplementedError


@dataclass
class Vehicle(Thing):
    width: float = 1.8
    height: float = 1.5
    length: float = 4.5
    colour: Colour = (200, 200, 200)
    facing_camera: bool = False  # oncoming: we see its front
    braking: bool = False
    truck: bool = False

    def draw(self, painter: Painter, dt: float, ego_travel: float, oid: int) -> None:
        x, z = self.at(dt, ego_travel)
        if z < painter.NEAR + 0.5:
            return
        w, h, length = self.width, self.height, self.length
        left, right = x - w / 2, x + w / 2
        body_top = h if self.truck else 0.62 * h
        body = self.colour
        dark = _shade(body, 0.7)
        glass = (40.0, 50.0, 62.0)
        tyre = (18.0, 18.0, 18.0)
        # The side facing the camera axis (if the vehicle is off-centre), drawn first: it is farther.
        cam = painter.camera.ego_x
        side_x = left if left > cam else right if right < cam else None
        if side_x is not None:
            painter.side(side_x, z, z + length, 0.18, body_top, dark, oid)
            if not self.truck:
                painter.side(side_x, z + 0.2 * length, z + 0.75 * length, body_top, h, _shade(body, 0.6), oid)
                painter.side(side_x, z + 0.28 * length, z + 0.7 * length, body_top + 0.05, h - 0.07, glass, oid)
            for wz in (z + 0.7, z + length - 0.8):
                painter.side(side_x, wz - 0.33, wz + 0.33, 0.0, 0.62, tyre, oid)
        # Wheels below the body, the body, the cabin.
        painter.facing(left + 0.08, left + 0.42, 0.0, 0.4, z, tyre, oid)
        painter.facing(right - 0.42, right - 0.08, 0.0, 0.4, z, tyre, oid)
        painter.facing(left, right, 0.18, body_top, z, body, oid)
        if self.truck:
            painter.facing(left + 0.1, right - 0.1, h - 0.12, h, z, _shade(body, 0.85), oid)
            painter.facing(left + 0.15, right - 0.15, 0.3, 0.45, z, (25.0, 25.0, 25.0), oid)
        else:
            inset = 0.14 * w
            painter.facing(left + inset, right - inset, body_top, h, z, _shade(body, 0.9), oid)
            window = 0.62 if self.facing_camera else 0.5
            painter.facing(left + inset + 0.08, right - inset - 0.08, body_top + 0.05,
                           body_top + 0.05 + window * (h - body_top - 0.1) / 0.62, z, glass, oid)  # fmt: skip
        # Lights: head lights in front, tail (brighter when braking) behind; a plate in between.
        lamp_y = (0.5 * body_top, 0.5 * body_top + 0.14) if not self.truck else (0.5, 0.68)
        if self.facing_camera:
            lamp: Colour = (250.0, 245.0, 210.0)
        else:
            lamp = (255.0, 40.0, 30.0) if self.braking else (150.0, 25.0, 25.0)
        painter.facing(left + 0.05, left + 0.32, *lamp_y, z, lamp, oid)
        painter.facing(right - 0.32, right - 0.05, *lamp_y, z, lamp, oid)
        painter.facing(x - 0.26, x + 0.26, 0.28, 0.4, z, (225.0, 225.0, 215.0), oid)
        if self.braking and not self.facing_camera and not self.truck:
            painter.facing(x - 0.25, x + 0.25, h - 0.09, h - 0.03, z, (255.0, 40.0, 30.0), oid)

    def extent(self, camera: Camera) -> tuple[float, float, float, float]:
        left, right = self.x - self.width / 2, self.x + self.width / 2
        near, far = max(self.z, Painter.NEAR), self.z + self.length
        us, vs = [], []
        for zz in (near, far) if (left > camera.ego_x or right < camera.ego_x) else (near,):
            for xx in (left, right):
                for yy in (0.0, self.height):
                    u, v = camera.project(xx, yy, zz)
                    us.append(u)
                    vs.append(v)
        return min(us), min(vs), max(us), max(vs)


@dataclass
class Pedestrian(Thing):
    height: float = 1.75
    shirt: Colour = (200, 40, 40)
    trousers: Colour = (40, 45, 70)
    skin: Colour = (235, 195, 160)
    phase: float = 0.0  # gait phase at the last frame (radians)
    cadence: float = 0.0  # gait frequency (radians/s); 0 when standing

    def draw(self, painter: Painter, dt: float, ego_travel: float, oid: int) -> None:
        x, z = self.at(dt, ego_travel)
        h = self.height
        swing = 0.16 * math.sin(self.phase + self.cadence * dt) if self.cadence else 0.0
        hip, shoulder = 0.5 * h, 0.81 * h
        painter.facing(x - 0.13 + swing, x - 0.01 + swing, 0.0, hip, z, self.trousers, oid)
        painter.facing(x + 0.01 - swing, x + 0.13 - swing, 0.0, hip, z, _shade(self.trousers, 0.85), oid)
        painter.facing(
            x - 0.2 - 0.5 * swing, x - 0.13 - 0.5 * swing, 0.55 * h, shoulder, z, _shade(self.shirt, 0.8), oid
        )
        painter.facing(
            x + 0.13 + 0.5 * swing, x + 0.2 + 0.5 * swing, 0.55 * h, shoulder, z, _shade(self.shirt, 0.8), oid
        )
        painter.facing(x - 0.17, x + 0.17, hip - 0.04, shoulder + 0.02, z, self.shirt, oid)
        painter.facing(x - 0.04, x + 0.04, shoulder, shoulder + 0.06, z, self.skin, oid)
        painter.disc(x, 0.91 * h, z, 0.105, 0.12, self.skin, oid)

    def extent(self, camera: Camera) -> tuple[float, float, float, float]:
        z = max(self.z, Painter.NEAR)
        u0, v0 = camera.project(self.x - 0.22, self.height * 0.91 + 0.12, z)
        u1, v1 = camera.project(self.x + 0.22, 0.0, z)
        return u0, v0, u1, v1


@dataclass
class TrafficLight(Thing):
    red: bool = True
    overhead: bool = False
    pole_x: float = 4.6
    mount_height: float = 2.6

    HOUSING = (0.36, 0.95)  # width, height (metres)

    def draw(self, painter: Painter, dt: float, ego_travel: float, oid: int) -> None:
        x, z = self.at(dt, ego_travel)
        pole = (70.0, 72.0, 75.0)
        width, height = self.HOUSING
        bottom = self.mount_height
        # The pole and arm are scenery (id 0): a detector's traffic-light box is the housing.
        painter.facing(self.pole_x - 0.07, self.pole_x + 0.07, 0.0, bottom + (0.5 * height if self.overhead else 0.1),
                       z + 0.05, pole, 0)  # fmt: skip
        if self.overhead:
            a, b = sorted((self.pole_x, x))
            painter.facing(a, b, bottom + 0.45 * height, bottom + 0.55 * height, z + 0.05, pole, 0)
        painter.facing(x - width / 2, x + width / 2, bottom, bottom + height, z, (22.0, 22.0, 24.0), oid)
        lamps = [(bottom + 0.78 * height, (255.0, 35.0, 25.0), self.red),
                 (bottom + 0.5 * height, (255.0, 170.0, 20.0), False),
                 (bottom + 0.22 * height, (40.0, 255.0, 110.0), not self.red)]  # fmt: skip
        for y, colour, lit in lamps:
            painter.disc(x, y, z, 0.12, 0.12, colour if lit else _shade(colour, 0.22), oid)

    def extent(self, camera: Camera) -> tuple[float, float, float, float]:
        width, height = self.HOUSING
        u0, v0 = camera.project(self.x - width / 2, self.mount_height + height, self.z)
        u1, v1 = camera.project(self.x + width / 2, self.mount_height, self.z)
        return u0, v0, u1, v1


@dataclass
class Pole(Thing):
    """Scenery: a street lamp post or a tree (trunk and crown)."""

    height: float = 5.0
    tree: bool = False
    colour: Colour = (80, 82, 86)

    def draw(self, painter: Painter, dt: float, ego_travel: float, oid: int) -> None:
        x, z = self.at(dt, ego_travel)
        if self.tree:
            painter.facing(x - 0.12, x + 0.12, 0.0, 0.6 * self.height, z, (90.0, 65.0, 40.0), 0)
            painter.disc(x, 0.7 * self.height, z, 1.2, 0.35 * self.height, self.colour, 0)
        else:
            painter.facing(x - 0.06, x + 0.06, 0.0, self.height, z, self.colour, 0)
            lamp_x = x - 0.7 if x > 0 else x + 0.7
            painter.facing(min(x, lamp_x), max(x, lamp_x), self.height - 0.08, self.height, z, self.colour, 0)


@dataclass
class Building:
    x: float  # lateral position of the facade
    z0: float  # world depth range (fixed in the world: it moves with the ego motion)
    z1: float
    height: float
    colour: Colour
    windows: bool


@dataclass
class Scene:
    camera: Camera
    frames: int
    fps: float
    ego_speed: float
    things: list[Thing]
    buildings: list[Building]
    crosswalk_z: float | None
    sky_top: Colour
    sky_bottom: Colour
    asphalt: float
    verge: Colour
    texture: np.ndarray  # [64, 64] asphalt texture, in grey levels around 0
    dash_phase: float
    gain: Colour
    scenario: str = ""
    meta: dict[str, object] = field(default_factory=dict)


def _pick(rng: np.random.Generator, options: list[Colour]) -> Colour:
    base = options[int(rng.integers(len(options)))]
    jitter = rng.uniform(0.88, 1.08)
    return _shade(base, jitter)


def _vehicle(rng: np.random.Generator, kind: str, x: float, z: float, vz: float, **style: object) -> Vehicle:
    truck = bool(rng.random() < 0.15)
    if truck:
        dims = {"width": rng.uniform(2.3, 2.5), "height": rng.uniform(2.8, 3.3), "length": rng.uniform(7.0, 9.0)}
    else:
        dims = {"width": rng.uniform(1.7, 1.9), "height": rng.uniform(1.4, 1.6), "length": rng.uniform(4.2, 4.8)}
    return Vehicle(kind=kind, x=x, z=z, vz=vz, label_id=8 if truck else 3, truck=truck,
                   colour=_pick(rng, CAR_COLOURS), **dims, **style)  # type: ignore[arg-type]  # fmt: skip


def _pedestrian(rng: np.random.Generator, kind: str, x: float, z: float, vx: float, vz: float) -> Pedestrian:
    walking = abs(vx) + abs(vz) > 0.1
    return Pedestrian(
        kind=kind, x=x, z=z, vx=vx, vz=vz, label_id=1, height=rng.uniform(1.55, 1.9),
        shirt=_pick(rng, SHIRT_COLOURS), trousers=_pick(rng, TROUSER_COLOURS), skin=_pick(rng, SKIN_COLOURS),
        phase=rng.uniform(0, 2 * math.pi), cadence=rng.uniform(9.0, 12.0) if walking else 0.0,
    )  # fmt: skip


def _crossing_pedestrians(rng: np.random.Generator, count: int, z_range: tuple[float, float]) -> list[Thing]:
    z = rng.uniform(*z_range)
    people: list[Thing] = []
    for _ in range(count):
        x = rng.uniform(ONCOMING_LANE[0] + 0.3, PARKING[0] + 1.2)
        speed = rng.uniform(1.0, 1.8) * (1 if rng.random() < 0.5 else -1)
        people.append(_pedestrian(rng, "crossing_pedestrian", x, z + rng.uniform(-0.8, 0.8), speed, 0.0))
    return people


def _parked(rng: np.random.Generator, count: int, z_min: float = 6.0) -> list[Thing]:
    cars: list[Thing] = []
    z = rng.uniform(z_min, z_min + 8)
    for _ in range(count):
        x = rng.uniform(2.6, 3.0)
        car = _vehicle(rng, "parked_car", x, z, 0.0)
        cars.append(car)
        z += car.length + rng.uniform(1.0, 9.0)  # type: ignore[attr-defined]
    return cars


def _oncoming(rng: np.random.Generator, count: int, z_min: float = 12.0) -> list[Thing]:
    cars: list[Thing] = []
    z = rng.uniform(z_min, z_min + 15)
    for _ in range(count):
        x = rng.uniform(-3.9, -3.1)
        car = _vehicle(rng, "oncoming_car", x, z, -rng.uniform(5.0, 13.0), facing_camera=True)
        cars.append(car)
        z += car.length + rng.uniform(8.0, 25.0)  # type: ignore[attr-defined]
    return cars


def _waiting(rng: np.random.Generator, count: int) -> list[Thing]:
    people: list[Thing] = []
    for _ in range(count):
        right = rng.random() < 0.6
        x = rng.uniform(4.3, 5.2) if right else rng.uniform(-6.3, -5.5)
        z = rng.uniform(7.0, 35.0)
        if rng.random() < 0.4:
            people.append(
                _pedestrian(rng, "walking_pedestrian", x, z, 0.0, rng.uniform(1.0, 1.6) * rng.choice([-1, 1]))
            )
        else:
            people.append(_pedestrian(rng, "waiting_pedestrian", x, z, 0.0, 0.0))
    return people


def _lights(rng: np.random.Generator, red: bool, z_range: tuple[float, float] = (12.0, 32.0)) -> list[Thing]:
    z = rng.uniform(*z_range)
    lights: list[Thing] = []
    if rng.random() < 0.4:
        lights.append(TrafficLight(kind="traffic_light", x=rng.uniform(-0.8, 0.8), z=z, label_id=10, red=red,
                                   overhead=True, pole_x=4.5, mount_height=rng.uniform(4.6, 5.2)))  # fmt: skip
    else:
        lights.append(TrafficLight(kind="traffic_light", x=4.55, z=z, label_id=10, red=red, pole_x=4.55,
                                   mount_height=rng.uniform(2.3, 2.8)))  # fmt: skip
    if rng.random() < 0.35:
        lights.append(TrafficLight(kind="traffic_light", x=-5.7, z=z + rng.uniform(-1, 1), label_id=10, red=red,
                                   pole_x=-5.7, mount_height=rng.uniform(2.3, 2.8)))  # fmt: skip
    return lights


def _scenery(rng: np.random.Generator, ego_speed: float, duration: float) -> tuple[list[Thing], list[Building]]:
    things: list[Thing] = []
    travel = ego_speed * duration
    for side in (1, -1):
        z = rng.uniform(3.0, 12.0)
        tree_side = rng.random() < 0.5
        colour = (60.0, 120.0, 50.0) if tree_side else (80.0, 82.0, 86.0)
        while z < 90 + travel:
            x = side * rng.uniform(6.5, 7.2) if side > 0 else -rng.uniform(7.6, 8.2)
            things.append(Pole(kind="", x=x, z=z, height=rng.uniform(4.5, 7.0), tree=tree_side,
                               colour=_shade(colour, rng.uniform(0.8, 1.2))))  # fmt: skip
            z += rng.uniform(12.0, 25.0)
    buildings: list[Building] = []
    for side in (1, -1):
        z = rng.uniform(-5.0, 5.0)
        while z < 140:
            length = rng.uniform(8.0, 30.0)
            x = side * rng.uniform(9.5, 13.0)
            colour = _shade(FACADE_COLOURS[int(rng.integers(len(FACADE_COLOURS)))], rng.uniform(0.75, 1.1))
            buildings.append(Building(x, z, z + length, rng.uniform(5.0, 18.0), colour, bool(rng.random() < 0.7)))
            z += length + rng.uniform(0.0, 6.0)
    return things, buildings


def _lead(rng: np.random.Generator, z: float, ego_speed: float, braking: bool, stopping: bool) -> Vehicle:
    vz = rng.uniform(0.0, 1.5) if stopping else max(0.0, ego_speed + rng.uniform(-3.0, 1.0))
    return _vehicle(rng, "lead_car", rng.uniform(-0.35, 0.35), z, vz, braking=braking)


def build_scene(rng: np.random.Generator, scenario: str, width: int, height: int, frames: int, fps: float) -> Scene:
    family = scenario
    if scenario == "mixed":
        family = (*FAMILIES, "random")[int(rng.integers(len(FAMILIES) + 1))]
    focal = width * rng.uniform(0.75, 0.85)
    camera = Camera(width, height, focal, cx=width / 2 + rng.uniform(-0.02, 0.02) * width,
                    horizon=height * rng.uniform(0.42, 0.47), cam_height=rng.uniform(1.25, 1.4),
                    ego_x=rng.uniform(-0.25, 0.25))  # fmt: skip
    duration = (frames - 1) / fps
    things: list[Thing] = []
    crosswalk: float | None = None
    red_light = rng.random() < 0.5
    slow = family in ("crossing", "lead_and_crossing") or (family == "light" and red_light)
    ego_speed = rng.uniform(2.0, 6.0) if slow else rng.uniform(4.0, 13.0)
    if family == "crossing":
        people = _crossing_pedestrians(rng, int(rng.integers(1, 4)), (8.0, 24.0))
        crosswalk = people[0].z if rng.random() < 0.6 else None
        things += people + _parked(rng, int(rng.integers(0, 3)), 4.0) + _waiting(rng, int(rng.integers(0, 3)))
        if rng.random() < 0.3:
            things += _lights(rng, red=bool(rng.random() < 0.5), z_range=(people[0].z + 2, people[0].z + 6))
        if rng.random() < 0.3:
            things += _oncoming(rng, 1, z_min=people[0].z + 8)
    elif family == "lead_and_crossing":
        lead_z = rng.uniform(7.0, 15.0)
        things.append(_lead(rng, lead_z, ego_speed, braking=True, stopping=True))
        people = _crossing_pedestrians(rng, int(rng.integers(1, 4)), (lead_z + 6.0, lead_z + 12.0))
        crosswalk = people[0].z if rng.random() < 0.6 else None
        things += people + _parked(rng, int(rng.integers(0, 3)), 4.0) + _waiting(rng, int(rng.integers(0, 2)))
        if rng.random() < 0.2:
            things += _lights(rng, red=bool(rng.random() < 0.5), z_range=(people[0].z + 2, people[0].z + 6))
    elif family == "parked":
        things += _parked(rng, int(rng.integers(2, 6)), 4.0)
    elif family == "lead":
        lead_z = rng.uniform(6.0, 45.0)
        things.append(_lead(rng, lead_z, ego_speed, braking=bool(rng.random() < 0.3), stopping=False))
        things += _parked(rng, int(rng.integers(0, 3))) + _oncoming(rng, int(rng.integers(0, 2)))
        things += _waiting(rng, int(rng.integers(0, 3)))
    elif family == "light":
        things += _lights(rng, red=red_light)
        if rng.random() < 0.4:
            things.append(_lead(rng, rng.uniform(8.0, 30.0), ego_speed, braking=red_light, stopping=red_light))
        things += _parked(rng, int(rng.integers(0, 3))) + _waiting(rng, int(rng.integers(0, 3)))
    elif family == "oncoming":
        things += _oncoming(rng, int(rng.integers(1, 4)), z_min=8.0)
        things += _parked(rng, int(rng.integers(0, 3))) + _waiting(rng, int(rng.integers(0, 3)))
    elif family == "random":
        lead_z = rng.uniform(6.0, 45.0) if rng.random() < 0.5 else None
        if rng.random() < 0.5:
            people = _crossing_pedestrians(rng, int(rng.integers(1, 4)), (8.0, 30.0))
            things += people
            crosswalk = people[0].z if rng.random() < 0.4 else None
            if lead_z is not None and lead_z > people[0].z - 3:
                lead_z = None  # no lead car driving through the crossing
        if lead_z is not None:
            things.append(_lead(rng, lead_z, ego_speed, braking=bool(rng.random() < 0.4), stopping=False))
        things += _parked(rng, int(rng.integers(0, 4)), 4.0) + _oncoming(rng, int(rng.integers(0, 3)))
        things += _waiting(rng, int(rng.integers(0, 4)))
        if rng.random() < 0.4:
            things += _lights(rng, red=bool(rng.random() < 0.5))
    else:
        raise ValueError(f"unknown scenario {scenario!r}; choose from {', '.join(SCENARIOS)}")
    scenery, buildings = _scenery(rng, ego_speed, duration)
    sky_top = (rng.uniform(60, 120), rng.uniform(110, 160), rng.uniform(190, 240))
    haze = rng.uniform(0.0, 1.0)
    sky_bottom = (200 + 30 * haze, 205 + 30 * haze, 215 + 25 * haze)
    verge = (rng.uniform(80, 110), rng.uniform(120, 150), rng.uniform(60, 80)) if rng.random() < 0.5 else (
        rng.uniform(120, 150),) * 3  # fmt: skip
    level = rng.uniform(0.85, 1.12)
    tint = rng.uniform(-0.04, 0.04, size=3)
    return Scene(
        camera=camera, frames=frames, fps=fps, ego_speed=ego_speed, things=things + scenery, buildings=buildings,
        crosswalk_z=crosswalk, sky_top=sky_top, sky_bottom=sky_bottom, asphalt=rng.uniform(70, 100),
        verge=verge, texture=rng.normal(0.0, 3.5, size=(64, 64)).astype(np.float32), dash_phase=rng.uniform(0, 9),
        gain=(level * (1 + tint[0]), level * (1 + tint[1]), level * (1 + tint[2])), scenario=family,
    )  # fmt: skip


def _draw_ground(scene: Scene, canvas: np.ndarray, travel: float) -> None:
    cam = scene.camera
    height, width = canvas.shape[:2]
    ys = np.arange(height, dtype=np.float64) + 0.5
    xs = np.arange(width, dtype=np.float64) + 0.5
    t = np.clip((ys - 0) / max(cam.horizon, 1.0), 0, 1)[:, None]
    sky = np.array(scene.sky_top)[None, :] * (1 - t) + np.array(scene.sky_bottom)[None, :] * t  # [H, 3]
    canvas[:] = sky[:, None, :]
    rows = ys > cam.horizon + 0.5
    if not rows.any():
        return
    z = cam.focal * cam.cam_height / (ys[rows] - cam.horizon)  # [R] depth of each ground row
    x = (xs[None, :] - cam.cx) * z[:, None] / cam.focal + cam.ego_x  # [R, W] lateral metres
    zw = z[:, None] + travel  # world depth, fixed on the road
    ground = np.empty((len(z), width, 3), dtype=np.float32)
    ground[:] = scene.verge
    pavement = ((x >= PAVEMENT_LEFT[0]) & (x < PAVEMENT_LEFT[1])) | ((x >= PAVEMENT_RIGHT[0]) & (x < PAVEMENT_RIGHT[1]))
    ground[pavement] = (165, 162, 155)
    slabs = pavement & ((zw % 2.0) < 0.08)
    ground[slabs] = (130, 128, 122)
    kerb = (np.abs(x - PAVEMENT_RIGHT[0]) < 0.15) | (np.abs(x - PAVEMENT_LEFT[1]) < 0.15)
    ground[kerb] = (195, 195, 190)
    road = (x >= ONCOMING_LANE[0]) & (x < PARKING[1])
    ti = (np.floor(x * 6).astype(np.int64) % 64, np.floor(zw * 6).astype(np.int64) % 64)
    asphalt = scene.asphalt + scene.texture[ti[1], ti[0]] * (z[:, None] < 25)
    ground[road] = np.repeat(asphalt[road][:, None], 3, axis=1)
    half = np.maximum(0.07, 0.6 * z / cam.focal)[:, None]  # at least ~0.6 px wide
    dashed = (np.abs(x - EGO_LANE[0]) < half) & (((zw + scene.dash_phase) % 9.0) < 3.0)
    solid = (np.abs(x - EGO_LANE[1]) < half) | (np.abs(x - ONCOMING_LANE[0] - 0.2) < half)
    ground[dashed | solid] = (235, 235, 225)
    if scene.crosswalk_z is not None:
        zc = scene.crosswalk_z - 1.5
        zebra = road & (zw >= zc) & (zw < zc + 3.0) & ((x % 1.2) < 0.6)
        ground[zebra] = (235, 235, 230)
        stop = (x >= EGO_LANE[0]) & (x < EGO_LANE[1]) & (zw >= zc - 2.0) & (zw < zc - 1.6)
        ground[stop] = (235, 235, 230)
    canvas[rows] = ground


def _draw_buildings(scene: Scene, painter: Painter, travel: float) -> None:
    for b in scene.buildings:
        z0, z1 = b.z0 - travel, b.z1 - travel
        if z1 <= Painter.NEAR:
            continue
        painter.side(b.x, z0, z1, 0.0, b.height, b.colour, 0)
        if b.windows:
            glass = _shade(b.colour, 0.45)
            floor = 3.0
            y = 1.2
            while y + 1.4 < b.height:
                zz = z0 + 1.0
                while zz + 1.2 < min(z1, 70.0):
                    if zz > 2.0:
                        painter.side(b.x, zz, zz + 1.2, y, y + 1.4, glass, 0)
                    zz += 3.0
                y += floor


def _draw_hood(painter: Painter) -> None:
    w, h = painter.width, painter.height
    x0, y0, x1 = HOOD_BOX[0] * w, HOOD_BOX[1] * h, HOOD_BOX[2] * w
    body = (38.0, 44.0, 58.0)
    painter.polygon([(x0 + 0.05 * w, y0 + 0.004 * h), (x1 - 0.05 * w, y0 + 0.004 * h), (x1, h + 1), (x0, h + 1)],
                    body, 0)  # fmt: skip
    painter.polygon([(x0 + 0.25 * w, y0 + 0.025 * h), (x1 - 0.25 * w, y0 + 0.025 * h), (x1 - 0.2 * w, h + 1),
                     (x0 + 0.2 * w, h + 1)], (58.0, 66.0, 84.0), 0)  # fmt: skip


def render_frame(scene: Scene, index: int, ids: np.ndarray | None = None) -> tuple[np.ndarray, dict[int, int]]:
    """Frame `index` as uint8 [H, W, 3], and pixels painted per object (before later occlusion).

    With `ids` given, it receives the object-id map (object i of scene.things has id i + 1).
    """
    cam = scene.camera
    dt = (index - (scene.frames - 1)) / scene.fps  # <= 0: seconds before the last frame
    travel = scene.ego_speed * dt
    canvas = np.empty((cam.height, cam.width, 3), dtype=np.float32)
    id_map = ids if ids is not None else np.zeros((cam.height, cam.width), dtype=np.int32)
    id_map[:] = 0
    _draw_ground(scene, canvas, travel)
    painter = Painter(cam, canvas, id_map)
    _draw_buildings(scene, painter, travel)
    order = sorted(range(len(scene.things)), key=lambda i: -scene.things[i].at(dt, travel)[1])
    painted: dict[int, int] = {}
    for i in order:
        thing = scene.things[i]
        oid = i + 1 if thing.kind else 0
        thing.draw(painter, dt, travel, oid)
        if oid:
            painted[oid] = int((id_map == oid).sum())
    _draw_hood(painter)
    out = canvas * np.asarray(scene.gain, dtype=np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8), painted


def _visible_objects(scene: Scene) -> list[tuple[int, list[float]]]:
    """(index into scene.things, visible pixel box) of the labelled objects of the last frame."""
    cam = scene.camera
    ids = np.zeros((cam.height, cam.width), dtype=np.int32)
    _, painted = render_frame(scene, scene.frames - 1, ids)
    min_side = max(2.0, 0.008 * cam.height)
    result = []
    for oid, before in painted.items():
        mask = ids == oid
        visible = int(mask.sum())
        if before == 0 or visible < MIN_VISIBLE_FRACTION * before:
            continue
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        box = [float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1)]
        if box[2] - box[0] < min_side or box[3] - box[1] < min_side:
            continue
        ex = scene.things[oid - 1].extent(cam)
        full = max(ex[2] - ex[0], 1e-6) * max(ex[3] - ex[1], 1e-6)
        inside = max(0.0, min(ex[2], cam.width) - max(ex[0], 0)) * max(0.0, min(ex[3], cam.height) - max(ex[1], 0))
        if inside < MIN_INSIDE_FRACTION * full:
            continue
        result.append((oid - 1, box))
    return result


def on_carriageway(x: float) -> bool:
    return ONCOMING_LANE[0] <= x < PARKING[1]


def apply_rules(things: list[Thing]) -> list[bool]:
    """The importance of each (labelled) object by the rules table of scripts/synth.py (its help)."""
    crossing = [t for t in things if t.kind == "crossing_pedestrian" and on_carriageway(t.x) and
                0 < t.z <= CROSSING_RANGE_M]  # fmt: skip
    leads = [t for t in things if t.kind == "lead_car"]
    nearest_lead = min((t.z for t in leads), default=math.inf)
    result = []
    for t in things:
        if t in crossing:
            result.append(not nearest_lead < t.z)
        elif t.kind == "lead_car":
            shields = any(t.z < p.z for p in crossing)
            result.append(t.z <= LEAD_CLOSE_M or shields)
        elif isinstance(t, TrafficLight):
            result.append(t.red)
        else:
            result.append(False)
    return result


def _required_visible(scene: Scene, labelled: list[int]) -> bool:
    """The scenario's defining objects must be labelled (visible), or the clip is redrawn."""
    kinds = [scene.things[i].kind for i in labelled]
    if scene.scenario == "crossing":
        return "crossing_pedestrian" in kinds
    if scene.scenario == "lead_and_crossing":
        return "lead_car" in kinds and "crossing_pedestrian" in kinds
    if scene.scenario == "parked":
        return "parked_car" in kinds
    if scene.scenario == "lead":
        return "lead_car" in kinds
    if scene.scenario == "light":
        return "traffic_light" in kinds
    if scene.scenario == "oncoming":
        return "oncoming_car" in kinds
    return True


@dataclass
class Clip:
    scene: Scene
    objects: list[dict[str, object]]


def make_clip(
    seed: int, index: int, scenario: str, width: int, height: int, frames: int, fps: float = 30.0,
    without_lead: bool = False,
) -> Clip:  # fmt: skip
    """Clip `index` of the data set of `seed`: its scene and the labels of its last frame.

    `without_lead`: the same scene (chosen exactly as without the switch) with its lead car taken
    away, the other half of a pair that differs only in whether a lead car is there.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    for _attempt in range(50):
        scene = build_scene(rng, scenario, width, height, frames, fps)
        visible = _visible_objects(scene)
        if _required_visible(scene, [i for i, _ in visible]):
            break
    if without_lead:
        scene = replace(scene, things=[t for t in scene.things if t.kind != "lead_car"], meta={"lead_removed": True})
        visible = _visible_objects(scene)
    things = [scene.things[i] for i, _ in visible]
    important = apply_rules(things)
    objects: list[dict[str, object]] = []
    for (_, box), thing, flag in zip(visible, things, important, strict=True):
        objects.append({"box": [round(v, 2) for v in box], "label_id": thing.label_id, "label": LABELS[thing.label_id],
                        "important": flag, "kind": thing.kind, "distance_m": round(thing.z, 2)})  # fmt: skip
    return Clip(scene, objects)


def render_clip(clip: Clip) -> list[np.ndarray]:
    return [render_frame(clip.scene, i)[0] for i in range(clip.scene.frames)]


def ffmpeg_encode_args(width: int, height: int, fps: float, out: Path) -> list[str]:
    """Pipe rgb24 frames in; H.264 yuv420p out, with settings that give the same bytes every run."""
    return [
        "ffmpeg", "-nostdin", "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}",
        "-r", f"{fps:g}", "-i", "-", "-c:v", "libx264", "-threads", "1", "-preset", "medium", "-crf", "20",
        "-pix_fmt", "yuv420p", "-bf", "2", "-g", "30", "-x264-params", "b-adapt=0:scenecut=0:open-gop=0",
        "-fflags", "+bitexact", "-flags:v", "+bitexact", "-map_metadata", "-1", "-movflags", "+faststart", str(out),
    ]  # fmt: skip


def write_mp4(frames: list[np.ndarray], fps: float, out: Path) -> None:
    height, width = frames[0].shape[:2]
    tmp = out.with_name(out.name + ".part.mp4")
    process = subprocess.Popen(ffmpeg_encode_args(width, height, fps, tmp), stdin=subprocess.PIPE)
    assert process.stdin is not None
    for frame in frames:
        process.stdin.write(np.ascontiguousarray(frame).tobytes())
    process.stdin.close()
    if process.wait() != 0:
        tmp.unlink(missing_ok=True)
        raise RuntimeError(f"ffmpeg failed writing {out}")
    tmp.replace(out)


def write_frames(frames: list[np.ndarray], out: Path) -> None:
    from PIL import Image

    out.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(frames):
        Image.fromarray(frame).save(out / f"frame_{i:04d}.png", optimize=False, compress_level=6)


def generate(
    out_dir: Path, count: int, seed: int, scenario: str = "mixed", fmt: str = "mp4", width: int = 640,
    height: int = 360, frames: int = 30, fps: float = 30.0, first_index: int = 0,
    progress: Callable[[int, int], None] | None = None, without_lead: bool = False,
) -> list[dict[str, object]]:  # fmt: skip
    """Write the clips, labels.jsonl and gt.jsonl; returns the label records."""
    out_dir.mkdir(parents=True, exist_ok=True)
    records = []
    for n, index in enumerate(range(first_index, first_index + count)):
        clip = make_clip(seed, index, scenario, width, height, frames, fps, without_lead)
        pictures = render_clip(clip)
        name = f"clip_{index:05d}" + (".mp4" if fmt == "mp4" else "")
        if fmt == "mp4":
            write_mp4(pictures, fps, out_dir / name)
        else:
            write_frames(pictures, out_dir / name)
        records.append({"clip": name, "scenario": clip.scene.scenario, "seed": seed, "index": index,
                        "width": width, "height": height, "frames": frames, "objects": clip.objects}
                       | ({"lead_removed": True} if without_lead else {}))  # fmt: skip
        if progress:
            progress(n + 1, count)
    with open(out_dir / "labels.jsonl", "w") as labels, open(out_dir / "gt.jsonl", "w") as gt:
        for record in records:
            labels.write(json.dumps(record) + "\n")
            important = [o["box"] for o in record["objects"] if o["important"]]  # type: ignore[attr-defined]
            gt.write(json.dumps({"clip": record["clip"], "important": important}) + "\n")
    return records
