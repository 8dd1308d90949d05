"""Numpy software renderer for the stub simulator: RGB, instance ids and depth from one z-buffer.

The world is a room (floor, walls, ceiling, optional solid wall blocks and plinths) plus oriented boxes. Every box
carries a THOR class; the class picks a primitive inscribed in the box (box, ellipsoid, upright cylinder,
lying rod, or a few sub-boxes for furniture), two colours and a surface pattern (STYLES), so the 82 E.T.
classes differ in shape, colour and texture. Per-instance seeds jitter colour and pattern phase; the
scene's palette seed picks wall colour and floor finish (planks or tiles).

Rendering is ray casting restricted to each primitive's screen rectangle: every pixel of that rectangle is
intersected analytically with the primitive (slabs, quadrics) and kept where it is nearer than the
z-buffer, so RGB, instance map and depth always agree. With the camera's yaw a multiple of 90 degrees
(always so in ALFRED) each world component of the ray direction varies along rows only or columns only,
so most of that work is 1-D and broadcast to 2-D once. Primitives are drawn nearest first and skipped
when wholly behind what is drawn (objects in closed cabinets).

Caching: the room and the first `static_count` boxes are drawn once per discrete camera pose (a static
layer); every frame copies that layer and draws the movable boxes on top (few and small, so cheap).
ALFRED expert steps mostly reach poses not seen before, so the cost of a new pose is what counts: at
300x300 in a kitchen, about 1 ms of CPU natively, 4-5 ms in numpy; a revisited pose well under 1 ms.

Two backends draw the same pictures: the numpy code below (the reference, always there) and
sim_bridge._native, a Rust build of the same hot loops (room, visibility, hit tests, shading, patterns,
z-buffer; sim_bridge/native/, built by `pip install ./sim_bridge`) with the same float32 /
float64 arithmetic step for step, so both give bit-identical frames. The native one is used when built;
`SIM_BRIDGE_RENDERER=numpy` (or Renderer(backend="numpy")) forces the reference. BACKEND names the default.

Conventions (THOR's): y is up, yaw 0 looks along +z and yaw 90 along +x, positive horizon looks down,
`fov` is the vertical field of view in degrees. Depth is z-depth along the optical axis, in metres.
The camera must be inside the room rectangle. The only caller is sim_bridge.controller:
`Renderer(width, height, fov).render(RenderView(...), colors=...)` (see RenderView and Renderer.render).
"""

from __future__ import annotations

import json
import math
import os
import zlib
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

try:
    from sim_bridge import _native
except ImportError:  # not built: the numpy reference draws everything
    _native = None

VOCAB_PATH = Path(__file__).with_name("vocab.json")

# Primitive shapes inscribed in a box.
BOX, ELLIPSOID, CYLINDER, ROD = 0, 1, 2, 3
# Surface patterns: where the pattern is 1 the surface takes colour B, else colour A.
(SOLID, HBANDS, VSTRIPES, CHECKER, FRAME, TOP, BAND, LONG, SPOTS, RINGS, SPECKLE, GRID) = range(12)

# Sub-boxes for furniture, in the parent's normalised local frame ([-1, 1] per axis; -z is the back):
# (centre x, y, z, half size x, y, z).
_LEGS = [(sx * 0.9, -0.1, sz * 0.9, 0.08, 0.9, 0.08) for sx in (-1, 1) for sz in (-1, 1)]
PARTS = {
    "table": [(0.0, 0.9, 0.0, 1.0, 0.1, 1.0)] + _LEGS,
    "chair": [(0.0, -0.1, 0.1, 1.0, 0.07, 0.9), (0.0, 0.45, -0.9, 1.0, 0.55, 0.1)]
    + [(sx * 0.85, -0.6, sz * 0.8, 0.1, 0.4, 0.1) for sx in (-1, 1) for sz in (-1, 1)],
    "sofa": [(0.0, -0.45, 0.1, 1.0, 0.45, 0.9), (0.0, 0.1, -0.8, 1.0, 0.9, 0.2),
             (-0.88, -0.2, 0.1, 0.12, 0.6, 0.9), (0.88, -0.2, 0.1, 0.12, 0.6, 0.9)],
    "bed": [(0.0, -0.45, 0.05, 1.0, 0.55, 0.95), (0.0, 0.0, -0.95, 1.0, 1.0, 0.05)],
    "shelf": [(-0.95, 0.0, 0.0, 0.05, 1.0, 1.0), (0.95, 0.0, 0.0, 0.05, 1.0, 1.0)]
    + [(0.0, y, 0.0, 0.9, 0.05, 1.0) for y in (-0.95, -0.3, 0.35, 0.95)],
    "toilet": [(0.0, -0.35, 0.2, 0.7, 0.65, 0.8), (0.0, 0.3, -0.8, 0.9, 0.7, 0.2)],
    # A rim around an open top: what lies in a sink's or a bathtub's basin (a slab inside it) shows from above.
    "tub": [(sx * 0.93, 0.0, 0.0, 0.07, 1.0, 1.0) for sx in (-1, 1)] + [(0.0, 0.0, sz * 0.93, 0.86, 1.0, 0.07) for sz in (-1, 1)],
}

# class -> (shape, colour A, colour B, pattern, pattern parameter[, parts]).
STYLES = {
    "AlarmClock": (BOX, (240, 240, 235), (200, 50, 40), FRAME, 0.3),
    "Apple": (ELLIPSOID, (200, 25, 35), (240, 200, 60), SPOTS, 3.0),
    "ArmChair": (BOX, (150, 50, 60), (120, 35, 45), CHECKER, 6.0, "sofa"),
    "BaseballBat": (ROD, (195, 150, 90), (40, 40, 40), LONG, 0.55),
    "BasketBall": (ELLIPSOID, (230, 110, 30), (40, 30, 20), VSTRIPES, 2.0),
    "Bathtub": (BOX, (225, 235, 245), (95, 140, 175), FRAME, 0.15, "tub"),
    "BathtubBasin": (BOX, (225, 232, 240), (200, 210, 220), SOLID, 0.0),
    "Bed": (BOX, (90, 110, 170), (245, 245, 245), FRAME, 0.15, "bed"),
    "Book": (BOX, (160, 40, 40), (240, 230, 200), FRAME, 0.15),
    "Bowl": (CYLINDER, (70, 120, 200), (240, 240, 240), TOP, 0.6),
    "Box": (BOX, (190, 150, 100), (150, 110, 70), BAND, 0.08),
    "Bread": (ELLIPSOID, (185, 115, 50), (235, 200, 140), BAND, 0.35),
    "ButterKnife": (BOX, (225, 225, 215), (150, 100, 60), LONG, 0.3),
    "CD": (CYLINDER, (200, 200, 215), (150, 100, 200), RINGS, 4.0),
    "Cabinet": (BOX, (150, 105, 65), (105, 70, 40), FRAME, 0.12),
    "Candle": (CYLINDER, (245, 240, 210), (250, 170, 50), TOP, 0.8),
    "Cart": (BOX, (60, 110, 170), (200, 200, 210), GRID, 2.0),
    "CellPhone": (BOX, (20, 20, 25), (60, 80, 150), FRAME, 0.2),
    "Chair": (BOX, (120, 85, 55), (90, 60, 35), VSTRIPES, 5.0, "chair"),
    "Cloth": (BOX, (230, 180, 60), (250, 250, 250), CHECKER, 4.0),
    "CoffeeMachine": (BOX, (30, 30, 35), (170, 30, 30), FRAME, 0.3),
    "CoffeeTable": (BOX, (70, 50, 40), (120, 90, 60), VSTRIPES, 3.0, "table"),
    "CounterTop": (BOX, (215, 210, 200), (188, 183, 176), SPECKLE, 40.0),
    "CreditCard": (BOX, (40, 120, 200), (230, 200, 60), LONG, 0.4),
    "Cup": (CYLINDER, (110, 190, 200), (40, 90, 140), HBANDS, 3.0),
    "Desk": (BOX, (200, 195, 185), (120, 120, 125), FRAME, 0.08, "table"),
    "DeskLamp": (CYLINDER, (60, 60, 60), (245, 225, 160), TOP, 0.1),
    "DiningTable": (BOX, (165, 115, 65), (130, 85, 45), VSTRIPES, 8.0, "table"),
    "DishSponge": (BOX, (240, 220, 40), (50, 150, 60), TOP, 0.2),
    "Drawer": (BOX, (110, 70, 45), (205, 205, 210), BAND, 0.2),
    "Dresser": (BOX, (120, 80, 60), (70, 45, 30), HBANDS, 3.0),
    "Egg": (ELLIPSOID, (245, 235, 215), (230, 215, 190), SOLID, 0.0),
    "Faucet": (CYLINDER, (200, 205, 215), (120, 130, 150), VSTRIPES, 2.0),
    "FloorLamp": (CYLINDER, (30, 30, 30), (250, 220, 150), TOP, 0.2),
    "Fork": (BOX, (200, 200, 210), (50, 60, 170), LONG, 0.2),
    "Fridge": (BOX, (230, 230, 235), (185, 190, 200), TOP, 0.35),
    "GarbageCan": (CYLINDER, (80, 80, 85), (50, 120, 60), TOP, 0.8),
    "Glassbottle": (CYLINDER, (120, 200, 170), (200, 240, 230), HBANDS, 2.0),
    "HandTowel": (BOX, (200, 90, 110), (240, 240, 240), HBANDS, 5.0),
    "HousePlant": (ELLIPSOID, (110, 75, 45), (40, 130, 50), TOP, -0.3),
    "Kettle": (CYLINDER, (190, 190, 200), (30, 30, 30), TOP, 0.55),
    "KeyChain": (ELLIPSOID, (215, 180, 60), (120, 120, 130), SPOTS, 2.0),
    "Knife": (BOX, (210, 215, 225), (25, 25, 25), LONG, 0.35),
    "Ladle": (BOX, (180, 180, 190), (170, 40, 40), LONG, -0.2),
    "Laptop": (BOX, (50, 50, 55), (170, 170, 180), GRID, 4.0),
    "Lettuce": (ELLIPSOID, (110, 190, 70), (200, 240, 150), VSTRIPES, 4.0),
    "Microwave": (BOX, (30, 30, 35), (200, 200, 205), FRAME, 0.35),
    "Mug": (CYLINDER, (200, 80, 40), (250, 240, 220), BAND, 0.25),
    "Newspaper": (BOX, (215, 210, 190), (90, 90, 90), HBANDS, 8.0),
    "Ottoman": (CYLINDER, (150, 60, 90), (120, 45, 70), CHECKER, 5.0),
    "Pan": (CYLINDER, (35, 35, 38), (120, 120, 125), RINGS, 2.0),
    "Pen": (ROD, (30, 60, 160), (240, 240, 240), LONG, 0.6),
    "Pencil": (ROD, (240, 200, 40), (230, 170, 130), LONG, 0.7),
    "PepperShaker": (CYLINDER, (60, 45, 40), (210, 210, 210), TOP, 0.6),
    "Pillow": (ELLIPSOID, (245, 240, 220), (200, 160, 120), CHECKER, 3.0),
    "Plate": (CYLINDER, (235, 235, 230), (70, 90, 170), RINGS, 3.0),
    "Plunger": (CYLINDER, (180, 30, 40), (60, 45, 35), TOP, -0.2),
    "Pot": (CYLINDER, (95, 100, 105), (30, 30, 30), TOP, 0.7),
    "Potato": (ELLIPSOID, (215, 185, 120), (165, 130, 80), SPECKLE, 60.0),
    "RemoteControl": (BOX, (35, 35, 35), (200, 50, 50), SPOTS, 4.0),
    "Safe": (BOX, (60, 65, 70), (180, 160, 60), FRAME, 0.3),
    "SaltShaker": (CYLINDER, (245, 245, 245), (160, 160, 170), TOP, 0.5),
    "Shelf": (BOX, (190, 170, 140), (150, 130, 100), SOLID, 0.0, "shelf"),
    "SideTable": (BOX, (100, 70, 50), (200, 190, 170), TOP, 0.8, "table"),
    "Sink": (BOX, (120, 130, 140), (210, 215, 220), FRAME, 0.15, "tub"),
    "SinkBasin": (BOX, (150, 155, 165), (130, 135, 145), SOLID, 0.0),
    "SoapBar": (ELLIPSOID, (240, 200, 220), (255, 255, 255), SOLID, 0.0),
    "SoapBottle": (CYLINDER, (230, 120, 190), (250, 250, 250), BAND, 0.3),
    "Sofa": (BOX, (70, 90, 130), (55, 70, 105), CHECKER, 6.0, "sofa"),
    "Spatula": (BOX, (30, 30, 30), (200, 170, 90), LONG, 0.0),
    "Spoon": (BOX, (205, 205, 215), (50, 140, 70), LONG, 0.2),
    "SprayBottle": (CYLINDER, (60, 150, 230), (250, 250, 250), TOP, 0.4),
    "Statue": (ELLIPSOID, (200, 190, 170), (150, 140, 120), SPECKLE, 30.0),
    "StoveBurner": (CYLINDER, (25, 25, 25), (160, 40, 30), RINGS, 3.0),
    "StoveKnob": (CYLINDER, (20, 20, 20), (220, 220, 220), RINGS, 2.0),
    "TVStand": (BOX, (80, 100, 120), (170, 180, 190), FRAME, 0.2),
    "Television": (BOX, (15, 15, 20), (60, 60, 65), FRAME, 0.08),
    "TennisRacket": (BOX, (40, 160, 90), (230, 230, 230), GRID, 5.0),
    "TissueBox": (BOX, (110, 170, 210), (250, 250, 250), TOP, 0.7),
    "Toaster": (BOX, (180, 180, 185), (40, 40, 40), TOP, 0.85),
    "Toilet": (BOX, (250, 250, 250), (120, 120, 130), RINGS, 2.0, "toilet"),
    "ToiletPaper": (CYLINDER, (245, 245, 240), (200, 185, 160), HBANDS, 10.0),
    "ToiletPaperHanger": (ROD, (160, 130, 60), (90, 70, 40), LONG, 0.5),
    "Tomato": (ELLIPSOID, (230, 50, 30), (60, 140, 40), TOP, 0.8),
    "Vase": (CYLINDER, (60, 50, 140), (210, 170, 60), HBANDS, 3.0),
    "Watch": (CYLINDER, (30, 30, 30), (210, 190, 120), RINGS, 2.0),
    "WateringCan": (CYLINDER, (60, 170, 80), (230, 230, 230), TOP, 0.7),
    "Window": (BOX, (180, 210, 240), (250, 250, 250), GRID, 2.0),
    "WineBottle": (CYLINDER, (40, 90, 40), (230, 220, 190), BAND, 0.25),
}

WALL_COLOURS = [(225, 220, 205), (200, 215, 225), (230, 210, 190), (205, 225, 200), (235, 235, 230),
                (215, 200, 215), (190, 190, 185), (240, 225, 200)]
FLOOR_COLOURS = [(150, 105, 70), (120, 80, 50), (190, 160, 120), (170, 170, 165), (90, 90, 95),
                 (200, 195, 185), (130, 110, 90), (160, 140, 150)]
CEILING = (235, 235, 232)
_LIGHT = tuple(np.array([0.35, 0.85, -0.4]) / np.linalg.norm([0.35, 0.85, -0.4]))  # one fixed light
NEAR = 0.02
BUILD_NATIVE = "pip install -e ./sim_bridge"  # from the repository root
BACKEND = os.environ.get("SIM_BRIDGE_RENDERER") or ("native" if _native is not None else "numpy")


def class_names(path: Path = VOCAB_PATH) -> list[str]:
    """THOR object types, index = the class column of RenderView.boxes (vocab.json "thor_object_types",
    falling back to the 82 E.T. classes until the THOR list exists)."""
    vocab = json.loads(path.read_text())
    return list(vocab.get("thor_object_types") or vocab["object_classes"])


# Inside colour of sliced / cracked pieces: mostly flesh with a rim of the whole object's skin.
FLESH = {"Apple": (240, 230, 180), "Bread": (235, 205, 150), "Tomato": (235, 80, 60),
         "Potato": (235, 220, 160), "Lettuce": (190, 235, 150), "Egg": (250, 190, 40)}


def style_of(name: str) -> tuple:
    """The look of a class; unlisted classes get a stable look hashed from the name."""
    if name in STYLES:
        return STYLES[name]
    for suffix in ("Sliced", "Cracked"):
        base = name[: -len(suffix)]
        if name.endswith(suffix) and base in FLESH:
            shape, skin = STYLES[base][:2]
            return (shape, FLESH[base], skin, RINGS, 1.15)
    h = zlib.crc32(name.encode())
    rng = np.random.default_rng(h)
    a, b = (tuple(int(v) for v in rng.integers(30, 226, 3)) for _ in range(2))
    pattern = (h >> 4) % 12
    return (h % 3, a, b, pattern, float(rng.uniform(0.2, 4.0)) * (10.0 if pattern == SPECKLE else 1.0))


def rectangles(label: np.ndarray, lo, cell: float) -> list:
    """Rectangles (x0, z0, x1, z1, label) covering the cells of equal nonzero label of a grid whose cell
    (i, j) spans lo + (i, j) * cell .. lo + (i + 1, j + 1) * cell: runs along z, then equal runs across x."""
    nx, nz = label.shape
    out, runs = [], {}
    for i in range(nx + 1):
        new = {}
        j = 0
        while i < nx and j < nz:
            k = j
            while k < nz and label[i, k] == label[i, j]:
                k += 1
            if label[i, j]:
                new[(j, k, label[i, j])] = runs.pop((j, k, label[i, j]), i)
            j = k
        for (j, k, v), start in runs.items():
            out.append((lo[0] + start * cell, lo[1] + j * cell, lo[0] + i * cell, lo[1] + k * cell, v))
        runs = new
    return out


@dataclass
class Room:
    """The room shell: floor at `floor_y`, ceiling at floor_y + height, walls on the rectangle
    [x0, x1] x [z0, z1], plus `blocks` (M, 4) rows of x0, z0, x1, z1: solid floor-to-ceiling wall columns
    inside the rectangle (the missing parts of an L-shaped room, the edge of the walkable floor), and
    `plinths` (P, 5) rows of x0, z0, x1, z1, top y: solid bodies from the floor up to top (what stands
    under a countertop's slab)."""

    x0: float
    x1: float
    z0: float
    z1: float
    height: float = 2.6
    floor_y: float = 0.0
    blocks: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    plinths: np.ndarray = field(default_factory=lambda: np.zeros((0, 5), np.float32))

    @classmethod
    def from_cells(cls, cells, boxes=None, keep=None, margin: float = 0.5, height: float = 2.6,
                   clearance: float = 0.25, floor_y: float = 0.0, cell: float = 0.25, sight: float = 1.0,
                   fixtures=None) -> "Room":
        """Room around the reachable agent positions `cells` ((K, 2) x, z on the 0.25 m grid): the bounding
        rectangle grown by `margin` and by the footprints of `boxes` (RenderView layout). What blocks the
        agent must show in its frames, so every cell of that rectangle farther than `clearance` metres from
        the reachable cells and from the points `keep` ((J, 2) x, z: where objects rest) becomes wall,
        unless a box stands on it or next to it; one between one of the points `fixtures` ((F, 3) x, z,
        bottom) and a reachable cell within `sight` metres of it becomes a plinth 5 cm below that bottom; under a box that floats (a countertop's 3 cm slab) a
        plinth fills the space down to the floor."""
        cells = np.asarray(cells, np.float64).reshape(-1, 2)
        lo, hi = cells.min(0) - margin, cells.max(0) + margin
        feet, bottoms = np.zeros((0, 4)), np.zeros(0)
        if boxes is not None and len(boxes):
            b = np.asarray(boxes, np.float64)
            yaw = np.radians(b[:, 6])
            ex = np.abs(np.cos(yaw)) * b[:, 3] / 2 + np.abs(np.sin(yaw)) * b[:, 5] / 2
            ez = np.abs(np.sin(yaw)) * b[:, 3] / 2 + np.abs(np.cos(yaw)) * b[:, 5] / 2
            feet = np.stack([b[:, 0] - ex, b[:, 2] - ez, b[:, 0] + ex, b[:, 2] + ez], 1)
            bottoms = b[:, 1] - b[:, 4] / 2
            lo = np.minimum(lo, feet[:, :2].min(0))
            hi = np.maximum(hi, feet[:, 2:].max(0))
        nx, nz = (int(math.ceil((hi[i] - lo[i]) / cell - 1e-6)) for i in range(2))
        xs = lo[0] + (np.arange(nx) + 0.5) * cell
        zs = lo[1] + (np.arange(nz) + 0.5) * cell
        gx, gz = np.meshgrid(xs, zs, indexing="ij")
        clear = np.zeros((nx, nz), bool)
        rest = np.zeros((0, 2)) if keep is None else np.asarray(keep, np.float64).reshape(-1, 2)
        for cx, cz in np.vstack([cells, rest]):  # grids are small (< 50 x 50): a loop over points is cheap
            clear |= (np.abs(gx - cx) <= clearance) & (np.abs(gz - cz) <= clearance)
        # THOR showed each fixture to an agent standing near it: between them stands furniture below its
        # bottom (a plinth), not a wall
        low = np.full((nx, nz), np.inf)  # the lowest such fixture bottom over each cell
        for p in np.zeros((0, 3)) if fixtures is None else np.asarray(fixtures, np.float64).reshape(-1, 3):
            near = cells[np.abs(cells - p[:2]).max(1) <= sight]
            if len(near):
                f = np.linspace(0.0, 1.0, 11)[None, :, None]
                pts = (near[:, None, :] + f * (p[:2] - near[:, None, :])).reshape(-1, 2)
                ix = np.clip(((pts[:, 0] - lo[0]) / cell).astype(int), 0, nx - 1)
                iz = np.clip(((pts[:, 1] - lo[1]) / cell).astype(int), 0, nz - 1)
                low[ix, iz] = np.minimum(low[ix, iz], p[2])
        furnished = np.zeros((nx, nz), bool)
        bottom = np.full((nx, nz), np.inf)  # lowest box bottom over each cell
        grounded = np.zeros((nx, nz), bool)  # a cell some part of a box on the floor stands in
        h = cell / 2
        for (fx0, fz0, fx1, fz1), y in zip(feet, bottoms):
            furnished |= (gx >= fx0 - cell) & (gx <= fx1 + cell) & (gz >= fz0 - cell) & (gz <= fz1 + cell)
            under = (gx >= fx0) & (gx <= fx1) & (gz >= fz0) & (gz <= fz1)
            bottom[under] = np.minimum(bottom[under], y)
            if y - floor_y <= 0.2:
                grounded |= (gx + h > fx0) & (gx - h < fx1) & (gz + h > fz0) & (gz - h < fz1)
        seen = ~clear & ~furnished & np.isfinite(low)
        walls = ~clear & ~furnished & ~seen
        # a plinth where the lowest box floats at worktop height (not a wall cabinet's), and no cabinet or
        # drawer below it would be hidden in it; its top in cm
        lift = bottom - floor_y
        tops = np.where(~clear & ~grounded & (lift > 0.2) & (lift < 1.1), np.round(bottom * 100), 0)
        tops = np.where(seen, np.round(np.clip(low - 0.05 - floor_y, 0.05, None) * 100 + floor_y * 100), tops)

        blocks = [r[:4] for r in rectangles(walls.astype(int), lo, cell)]
        plinths = [(*r[:4], r[4] / 100) for r in rectangles(tops.astype(int), lo, cell)]
        return cls(float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]), height, floor_y,
                   np.asarray(blocks, np.float32).reshape(-1, 4), np.asarray(plinths, np.float32).reshape(-1, 5))

    def key(self) -> bytes:
        return np.asarray([self.x0, self.x1, self.z0, self.z1, self.height, self.floor_y],
                          np.float32).tobytes() + np.asarray(self.blocks, np.float32).tobytes() + b"|" + \
            np.asarray(self.plinths, np.float32).tobytes()


@dataclass
class RenderView:
    """What one frame shows. `boxes` (N, 8) float32 rows: centre x, y, z, size x, y, z (in the box's own
    frame), yaw degrees about +y, class index into class_names(). `seeds` (N,) ints vary each instance's
    look. The first `static_count` boxes must be the same for every frame of a scene (they are cached per
    camera pose). `camera` = (x, eye y, z, yaw degrees, horizon degrees)."""

    boxes: np.ndarray
    seeds: np.ndarray
    static_count: int
    room: Room
    palette_seed: int
    camera: tuple


@dataclass
class Frames:
    """rgb (H, W, 3) uint8; instance (H, W) int32, index into RenderView.boxes or -1 for room;
    depth (H, W) float32 z-depth in metres; seg (H, W, 3) uint8, the instance map painted with the
    `colors` given to render() (black where -1). Outputs not asked for are None."""

    rgb: np.ndarray | None
    instance: np.ndarray | None
    depth: np.ndarray | None
    seg: np.ndarray | None = None


def _keep_freed_frames() -> None:
    """Every frame hands out fresh ~0.3 MB arrays. glibc gives such blocks back to the kernel when they
    are freed and then faults the pages in again for the next frame, about 0.2 ms a frame; serving blocks
    under 4 MB from the heap and keeping up to 64 MB of it free removes that (Linux / glibc only; once)."""
    global _keep_freed_frames
    _keep_freed_frames = lambda: None  # noqa: E731
    if os.environ.get("SIM_BRIDGE_MALLOC") == "default" or not os.uname().sysname == "Linux":
        return
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 4 << 20)  # M_MMAP_THRESHOLD
        libc.mallopt(-1, 64 << 20)  # M_TRIM_THRESHOLD
    except (OSError, AttributeError):  # not glibc
        pass


def _lru_put(cache: OrderedDict, key, value, limit: int) -> None:
    cache[key] = value
    cache.move_to_end(key)
    while len(cache) > limit:
        cache.popitem(last=False)


def _hash01(seed, salt: int) -> float:
    """Deterministic value in [-1, 1] from an integer seed."""
    return ((zlib.crc32(f"{int(seed)}:{salt}".encode()) & 0xFFFF) / 32767.5) - 1.0


# Colours are drawn as packed little-endian RGBA uint32 looked up from small tables, so a pixel costs one
# 2-D write instead of three float channels; shading is quantised to SHADES levels in [SHADE_LO, SHADE_HI].
SHADES, SHADE_LO, SHADE_HI = 32, 0.25, 1.15  # SHADES: a power of two (see _shade_index)


def _pack(rgb) -> np.ndarray:
    c = np.clip(np.rint(np.asarray(rgb, np.float64)), 0, 255).astype(np.uint32)
    return c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16)


def _shade_table(colours) -> np.ndarray:
    """(K, 3) colours -> (K * SHADES,) packed colours, entry k * SHADES + s = colour k at shade level s."""
    levels = np.linspace(SHADE_LO, SHADE_HI, SHADES)
    return _pack(np.asarray(colours, np.float64)[:, None, :] * levels[None, :, None]).reshape(-1)


def _parity(x):
    """floor(x) mod 2 as int32 (numpy's float % is slow); NaN maps to 0."""
    return np.floor(x).astype(np.int32) & 1


def _frac(x):
    return x - np.floor(x)


def _shade_index(shade):
    """Shade factor(s) -> level index (scalar or array)."""
    s = (shade - SHADE_LO) * ((SHADES - 1) / (SHADE_HI - SHADE_LO)) + 0.5
    if isinstance(s, np.ndarray):
        return np.clip(s, 0, SHADES - 1).astype(np.int32) & (SHADES - 1)  # the mask maps NaN (missed rays) to 0
    return int(min(max(s, 0), SHADES - 1))


def _face_shade(cos: float, sin: float, axis: int, sign: float) -> float:
    """Shade factor of the (axis, sign) face of a box turned by (cos, sin) about +y."""
    n = [0.0, 0.0, 0.0]
    n[axis] = sign
    wx, wy, wz = cos * n[0] + sin * n[2], n[1], -sin * n[0] + cos * n[2]
    lam = wx * _LIGHT[0] + wy * _LIGHT[1] + wz * _LIGHT[2]
    return 0.62 + 0.38 * max(lam, 0.0) + 0.08 * (abs(wx) - abs(wz))


_ROW = 111  # length of _Prim.row
# corner index = x bit + 2 * z bit + 4 * y bit: the sign of each corner's offset along x, y, z
_CORNER_SIGNS = np.array([[-1.0, 1.0] * 4, [-1.0] * 4 + [1.0] * 4, [-1.0, -1.0, 1.0, 1.0] * 2])
_FACE_CODES: dict = {}  # (cos, sin) of a yaw -> shade level of each box face


class _Prim:
    """One primitive ready to draw: local frame, half sizes, colour table, pattern, the shade level of
    each box face (`codes`, index 2 * axis + (sign > 0)) and the 8 corners in world axes. `row` packs it
    all as float64 for the native drawer (layout: ROW in sim_bridge/native/src/prim.rs)."""

    __slots__ = ("inst", "shape", "c", "h", "cos", "sin", "lut", "pattern", "param", "phase", "long", "corners",
                 "codes", "light", "row")

    def __init__(self, inst, shape, c, h, yaw_deg, lut, pattern, param, phase):
        quarter = yaw_deg / 90.0
        if abs(quarter - round(quarter)) < 1e-4:  # axis-aligned: swap sizes instead of rotating rays
            if int(round(quarter)) % 2:
                h = (h[2], h[1], h[0])
            yaw_deg = 0.0
        t = math.radians(yaw_deg)
        self.inst, self.shape, self.c, self.h = inst, shape, c, tuple(max(v, 1e-3) for v in h)
        self.cos, self.sin = math.cos(t), math.sin(t)
        self.lut = lut  # _shade_table of colours A and B
        self.pattern, self.param, self.phase = pattern, param, phase
        self.long = 0 if self.h[0] >= self.h[2] else 2
        lx, ly, lz = _LIGHT
        self.light = (self.cos * lx - self.sin * lz, ly, self.sin * lx + self.cos * lz)  # in the local frame
        hx, hy, hz = self.h
        lx, ly, lz = _CORNER_SIGNS[0] * hx, _CORNER_SIGNS[1] * hy, _CORNER_SIGNS[2] * hz
        corners = np.stack([self.c[0] + self.cos * lx + self.sin * lz, self.c[1] + ly,
                            self.c[2] - self.sin * lx + self.cos * lz], 1)
        codes = _FACE_CODES.get((self.cos, self.sin))
        if codes is None:
            codes = _FACE_CODES[self.cos, self.sin] = [_shade_index(_face_shade(self.cos, self.sin, a, s))
                                                       for a in range(3) for s in (-1.0, 1.0)]
        self.row = np.concatenate([[inst, shape, *self.c, *self.h, self.cos, self.sin, pattern, param, phase,
                                    self.long, *self.light], codes, corners.reshape(-1), self.lut])
        self.codes = np.array(codes, np.int32)
        self.corners = self.row[23:47].reshape(8, 3)


class _Visible:
    """Primitives reaching the image: the k-th nearest is prims[order[k]], with its screen rectangle
    rects[k] = (r0, r1, c0, c1) and nearest z-depth near[k]; `table` stacks the prims' rows (native only)."""

    __slots__ = ("prims", "table", "order", "rects", "near")

    def __init__(self, prims, table, order, rects, near):
        self.prims, self.table, self.order, self.rects, self.near = prims, table, order, rects, near

    def __len__(self) -> int:
        return len(self.order)

    def instances(self) -> list:
        return sorted({self.prims[k].inst for k in self.order.tolist()})


# corner pairs of a box's 12 edges (corner index = x bit + 2 * z bit + 4 * y bit, see _Prim.corners)
_EDGES = np.array([(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
                   (0, 4), (1, 5), (2, 6), (3, 7)])


def _basis(yaw: float, hor: float):
    """Camera forward, right and up in world axes (THOR: yaw 0 looks along +z, positive horizon looks
    down), with round-off zeros made exact (cos 90 degrees is 6e-17, not 0)."""
    a, h = math.radians(yaw), math.radians(hor)
    vecs = ((math.sin(a) * math.cos(h), -math.sin(h), math.cos(a) * math.cos(h)),
            (math.cos(a), 0.0, -math.sin(a)),
            (math.sin(a) * math.sin(h), math.cos(h), math.cos(a) * math.sin(h)))
    return tuple(np.array([0.0 if abs(x) < 1e-9 else x for x in v]) for v in vecs)


class _Pose:
    """Camera frame for one pose: origin, basis and per-pixel world ray directions with unit forward
    component (so a ray parameter t is z-depth)."""

    def __init__(self, renderer: "Renderer", camera):
        x, y, z, yaw, hor = (float(v) for v in camera)
        self.o = (x, y, z)
        self.dirs = renderer._dirs(yaw, hor)
        self.fwd, self.right, self.up = _basis(yaw, hor)


class Renderer:
    """Draws RenderViews at width x height with a vertical field of view of `fov` degrees.

    Caches (all bounded, least recently used first out): ray directions per (yaw, horizon); per camera
    pose, the static layer (`cached_poses` of them, about 0.9 MB apiece at 300x300: 160 hold the poses a
    closed loop comes back to, the same start poses across a floor plan's episodes and its own turns back,
    a simulator's step costing about half what it did with 48). `backend`: "native" or "numpy" (default
    BACKEND); the one in use is `self.backend`."""

    def __init__(self, width: int = 300, height: int = 300, fov: float = 90.0, cached_poses: int = 160,
                 backend: str | None = None):
        self.backend = backend or BACKEND
        if self.backend not in ("native", "numpy"):
            raise ValueError(f"renderer backend {self.backend!r}: expected 'native' or 'numpy'")
        if self.backend == "native" and _native is None:
            raise ImportError(f"sim_bridge._native is not built: run `{BUILD_NATIVE}` (or use backend='numpy')")
        _keep_freed_frames()
        self.width, self.height, self.fov = int(width), int(height), float(fov)
        self.tv = math.tan(math.radians(self.fov) / 2)
        self.tu = self.tv * self.width / self.height
        self.u = ((2 * (np.arange(self.width) + 0.5) / self.width - 1) * self.tu).astype(np.float32)
        self.v = ((1 - 2 * (np.arange(self.height) + 0.5) / self.height) * self.tv).astype(np.float32)
        self.names = class_names()
        self.styles = [style_of(n) for n in self.names]
        self.cached_poses = cached_poses
        self._dir_cache: OrderedDict = OrderedDict()
        self._layers: OrderedDict = OrderedDict()
        self.stats = {"frames": 0, "static_layers": 0}  # for the bench
        self._prim_cache: dict = {}
        self._runs: dict = {}  # (rows, seeds, first index) -> (prims, table)
        self._looks: dict = {}  # (class, seed) -> (colour table, pattern phase)
        self._walls: dict = {}  # (room, palette) -> wall block primitives
        self._palettes: dict = {}

    # ---- public API -------------------------------------------------------------------------------
    def render(self, view: RenderView, rgb: bool = True, instance: bool = True, depth: bool = True,
               colors=None) -> Frames:
        """Draw one view; the arrays returned are the caller's own (never the cache). `colors` ((N, 3)
        uint8, one per box) asks for Frames.seg too: THOR's instance_segmentation_frame, painted here (in
        native code when built) rather than by the caller."""
        with np.errstate(all="ignore"):
            return self._render(view, rgb, instance, depth, colors)

    def clear(self) -> None:
        """Drop every cache (not needed for correctness: a changed scene changes the cache keys)."""
        for c in (self._dir_cache, self._layers, self._prim_cache, self._runs, self._looks, self._walls):
            c.clear()

    def in_view(self, camera, points) -> np.ndarray:
        """Which world points (K, 3) project inside the image in front of the camera (a cheap frustum test
        for visibility rules; ignores occlusion)."""
        pose = _Pose(self, camera)
        xc, yc, zc = self._camera_coords(pose, np.asarray(points, np.float64).reshape(-1, 3))
        col, row = self._to_pixels(xc, yc, zc)
        return (zc > NEAR) & (col >= -0.5) & (col <= self.width - 0.5) & (row >= -0.5) & (row <= self.height - 0.5)

    def silhouettes(self, view: RenderView, rows) -> np.ndarray:
        """Instance map (H, W) int32 of boxes[rows] drawn alone, nothing in front of them (-1 elsewhere)."""
        boxes = np.asarray(view.boxes, np.float32).reshape(-1, 8)
        seeds = np.asarray(view.seeds, np.int64).reshape(-1)
        pose = _Pose(self, view.camera)
        shape = (self.height, self.width)
        img, ids, zbuf = np.zeros(shape, np.uint32), np.full(shape, -1, np.int16), np.full(shape, np.inf, np.float32)
        prims = [q for r in rows for q in self._prims(boxes, seeds, int(r), int(r) + 1)[0]]
        self._draw_all(self._visible(pose, prims), pose, img, ids, zbuf)
        return ids.astype(np.int32)

    # ---- caching ----------------------------------------------------------------------------------
    def _render(self, view, want_rgb, want_inst, want_depth, colors) -> Frames:
        boxes = np.asarray(view.boxes, np.float32).reshape(-1, 8)
        seeds = np.asarray(view.seeds, np.int64).reshape(-1)
        s = int(view.static_count)
        pose = _Pose(self, view.camera)
        base = self._static_layer(view, boxes, seeds, pose)
        # the movable boxes, drawn every frame over a copy of the static layer: few and small
        vis = self._visible(pose, *self._prims(boxes, seeds, s, len(boxes)))
        if self.backend == "native":  # copy, draw and convert in one go
            rgb, ids, zbuf = _native.compose(*base, vis.table if len(vis) else np.zeros((0, _ROW)), vis.order,
                                             vis.rects, vis.near, *pose.dirs, pose.o)
        else:
            img, ids, zbuf = (a.copy() for a in base)
            self._draw_all(vis, pose, img, ids, zbuf)
            rgb, ids = self._unpack(img), ids.astype(np.int32)
        self.stats["frames"] += 1
        seg = None
        if colors is not None:  # id -1 (nothing): black
            seg = paint(ids, np.concatenate([np.asarray(colors, np.uint8).reshape(-1, 3), np.zeros((1, 3), np.uint8)]),
                        self.backend)
        return Frames(rgb if want_rgb else None, ids if want_inst else None, zbuf if want_depth else None, seg)

    def _static_layer(self, view, boxes, seeds, pose):
        """Room + the first static_count boxes as (packed colours, int16 ids, z-depth), cached per pose."""
        s = int(view.static_count)
        key = (hash((boxes[:s].tobytes(), seeds[:s].tobytes(), view.room.key(), int(view.palette_seed))),
               tuple(round(float(v), 4) for v in view.camera))
        base = self._layers.get(key)
        if base is not None:
            self._layers.move_to_end(key)
            return base
        self.stats["static_layers"] += 1
        img, ids, zbuf = self._room(view, pose)
        prims = self._wall_prims(view) + self._prims(boxes, seeds, 0, s)[0]
        self._draw_all(self._visible(pose, prims), pose, img, ids, zbuf)
        base = (img, ids, zbuf)
        _lru_put(self._layers, key, base, self.cached_poses)
        return base

    def _unpack(self, img) -> np.ndarray:
        """Packed (H, W) uint32 -> (H, W, 3) uint8 (three shifted writes beat a strided 4 -> 3 byte copy)."""
        if self.backend == "native":
            return _native.unpack(img)
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        for ch in range(3):
            rgb[:, :, ch] = img >> (8 * ch)
        return rgb

    def _dirs(self, yaw: float, hor: float):
        """World ray directions (dx, dy, dz) per pixel. When yaw is a multiple of 90 degrees (always, in
        ALFRED) the camera's right vector lies on one world axis, so that component varies by column
        only and the other two by row only: they are kept as (1, W) and (H, 1) arrays and every
        intersection below costs mostly 1-D work, broadcast to 2-D once."""
        key = (round(yaw, 4) % 360.0, round(hor, 4))
        d = self._dir_cache.get(key)
        if d is None:
            fwd, right, up = (v.tolist() for v in _basis(yaw, hor))
            u, v = self.u[None, :], self.v[:, None]
            d = []
            for f, r, q in zip(fwd, right, up):
                if r == 0.0:
                    d.append((np.float32(f) + v * np.float32(q)).astype(np.float32))
                elif f == 0.0 and q == 0.0:
                    d.append((u * np.float32(r)).astype(np.float32))
                else:
                    d.append((np.float32(f) + u * np.float32(r) + v * np.float32(q)).astype(np.float32))
            d = tuple(d)
            _lru_put(self._dir_cache, key, d, 16)
        return d

    def _prims(self, boxes, seeds, lo, hi) -> tuple:
        """Primitives of boxes[lo:hi] and their table for the native drawer (None for numpy), cached per
        run of rows (the movable boxes rarely move between frames, and a key per box cost a fifth of a
        revisited pose's frame) and per row (the same box recurs frame after frame)."""
        run_key = (boxes[lo:hi].tobytes(), seeds[lo:hi].tobytes(), lo)
        run = self._runs.get(run_key)
        if run is not None:
            return run
        out = []
        for i in range(lo, hi):
            i = int(i)
            key = (boxes[i].tobytes(), int(seeds[i]), i)
            prims = self._prim_cache.get(key)
            if prims is None:
                prims = self._make_prims(i, boxes[i], int(seeds[i]))
                if len(self._prim_cache) > 4096:
                    self._prim_cache.clear()
                self._prim_cache[key] = prims
            out.extend(prims)
        table = np.stack([p.row for p in out]) if out and self.backend == "native" else None
        if len(self._runs) > 256:
            self._runs.clear()
        run = self._runs[run_key] = (out, table)
        return run

    def _make_prims(self, inst, box, seed) -> list:
        cls = int(box[7])
        st = self.styles[cls] if 0 <= cls < len(self.styles) else style_of(f"class{cls}")
        shape, a, b, pattern, param = st[:5]
        look = self._looks.get((cls, seed))
        if look is None:  # a moving box keeps its look: computed once per class and seed
            tone = 1.0 + 0.06 * _hash01(seed, 1)  # instances vary less than classes differ
            shift = np.array([_hash01(seed, 2), _hash01(seed, 3), _hash01(seed, 4)]) * 6.0
            ca = np.clip(np.array(a) * tone + shift, 0, 255)
            cb = np.clip(np.array(b) * tone + shift, 0, 255)
            phase = 0.06 + 0.04 * _hash01(seed, 5)  # pattern shift in periods, > 0 so box faces (q = +-1) keep their band
            if len(self._looks) > 4096:
                self._looks.clear()
            look = self._looks[cls, seed] = (_shade_table([ca, cb]), phase)
        lut, phase = look
        c = tuple(float(v) for v in box[:3])
        h = tuple(float(v) / 2 for v in box[3:6])
        yaw = float(box[6])
        if len(st) < 6:
            return [_Prim(inst, shape, c, h, yaw, lut, pattern, param, phase)]
        t = math.radians(yaw)
        cos, sin = math.cos(t), math.sin(t)
        prims = []
        for px, py, pz, sx, sy, sz in PARTS[st[5]]:
            lx, lz = px * h[0], pz * h[2]
            pc = (c[0] + cos * lx + sin * lz, c[1] + py * h[1], c[2] - sin * lx + cos * lz)
            prims.append(_Prim(inst, BOX, pc, (sx * h[0], sy * h[1], sz * h[2]), yaw, lut, pattern, param, phase))
        return prims

    # ---- geometry ---------------------------------------------------------------------------------
    def _camera_coords(self, pose: _Pose, pts: np.ndarray):
        rel = pts - np.asarray(pose.o)
        # written out, not `rel @ axis`: BLAS may fuse or reorder, and the native drawer must match
        return tuple(rel[:, 0] * a[0] + rel[:, 1] * a[1] + rel[:, 2] * a[2] for a in (pose.right, pose.up, pose.fwd))

    def _to_pixels(self, xc, yc, zc):
        col = (xc / zc / self.tu + 1) * self.width / 2 - 0.5
        row = (1 - yc / zc / self.tv) * self.height / 2 - 0.5
        return col, row

    def _visible(self, pose: _Pose, prims: list, table=None) -> "_Visible":
        """The primitives that reach the image, nearest first, with their screen rectangles. Boxes crossing
        the near plane are clipped to it (their edges' crossing points bound the rectangle). `table`: the
        prims' rows stacked, where the caller has them."""
        if not prims:
            return _Visible(prims, None, np.zeros(0, np.int64), np.zeros((0, 4), np.int64), np.zeros(0))
        if self.backend == "native":
            if table is None:
                table = np.stack([p.row for p in prims])
            order, rects, near = _native.visible(table, pose.o, pose.right, pose.up, pose.fwd, self.tu, self.tv,
                                                 self.width, self.height)
            return _Visible(prims, table, order, rects, near)
        pts = np.concatenate([p.corners for p in prims])
        xc, yc, zc = (a.reshape(-1, 8) for a in self._camera_coords(pose, pts))
        front = zc > NEAR
        col, row = self._to_pixels(xc, yc, zc)
        big = np.float64(1e9)
        cmin, cmax = np.where(front, col, big), np.where(front, col, -big)
        rmin, rmax = np.where(front, row, big), np.where(front, row, -big)
        z0, z1 = zc[:, _EDGES[:, 0]], zc[:, _EDGES[:, 1]]
        cross = (z0 > NEAR) != (z1 > NEAR)
        if cross.any():
            f = (NEAR - z0) / np.where(cross, z1 - z0, 1.0)
            ex = xc[:, _EDGES[:, 0]] + f * (xc[:, _EDGES[:, 1]] - xc[:, _EDGES[:, 0]])
            ey = yc[:, _EDGES[:, 0]] + f * (yc[:, _EDGES[:, 1]] - yc[:, _EDGES[:, 0]])
            ecol, erow = self._to_pixels(ex, ey, NEAR)
            cmin = np.concatenate([cmin, np.where(cross, ecol, big)], 1)
            cmax = np.concatenate([cmax, np.where(cross, ecol, -big)], 1)
            rmin = np.concatenate([rmin, np.where(cross, erow, big)], 1)
            rmax = np.concatenate([rmax, np.where(cross, erow, -big)], 1)
        c0 = np.clip(np.floor(cmin.min(1) + 0.5), 0, self.width).astype(int)
        c1 = np.clip(np.ceil(cmax.max(1) + 0.5), 0, self.width).astype(int)
        r0 = np.clip(np.floor(rmin.min(1) + 0.5), 0, self.height).astype(int)
        r1 = np.clip(np.ceil(rmax.max(1) + 0.5), 0, self.height).astype(int)
        keep = np.flatnonzero(front.any(1) & (c0 < c1) & (r0 < r1))
        near = np.maximum(zc.min(1), NEAR)
        keep = keep[np.argsort(near[keep], kind="stable")]  # front to back: occluders first
        return _Visible(prims, None, keep, np.stack([r0[keep], r1[keep], c0[keep], c1[keep]], 1), near[keep])

    def _wall_prims(self, view) -> list:
        """The room's wall blocks and plinths as primitives (cached per room and palette)."""
        key = (view.room.key(), int(view.palette_seed))
        prims = self._walls.get(key)
        if prims is None:
            if len(self._walls) > 64:
                self._walls.clear()
            wall = self._palette(view.palette_seed)[0]
            y0 = float(view.room.floor_y)
            top = y0 + float(view.room.height)
            blocks = [(*blk, top, wall) for blk in np.asarray(view.room.blocks, np.float64).tolist()]
            blocks += [(*blk, wall * 0.45) for blk in np.asarray(view.room.plinths, np.float64).tolist()]
            prims = self._walls[key] = [self._block_prim(y0, *blk) for blk in blocks]
        return prims

    @staticmethod
    def _block_prim(y0, x0, z0, x1, z1, y1, colour):
        """A solid block from the floor y0 up to y1 (Python floats, so it is drawn in float32 like the boxes),
        with a skirting band at its foot."""
        height = y1 - y0
        c = ((x0 + x1) / 2, y0 + height / 2, (z0 + z1) / 2)
        h = ((x1 - x0) / 2, height / 2, (z1 - z0) / 2)
        return _Prim(-1, BOX, c, h, 0.0, _shade_table([colour, colour * 0.6]), TOP, 0.1 / max(height, 0.1) - 1.0, 0.0)

    def _palette(self, seed: int):
        """Per-scene finishes: (wall colour, floor colour, floor kind, packed room colour table)."""
        seed = int(seed) & 0xFFFFFFFF
        pal = self._palettes.get(seed)
        if pal is None:
            rng = np.random.default_rng(seed)
            wall = np.array(WALL_COLOURS[rng.integers(len(WALL_COLOURS))], np.float64) + rng.uniform(-8, 8, 3)
            floor = np.array(FLOOR_COLOURS[rng.integers(len(FLOOR_COLOURS))], np.float64) + rng.uniform(-8, 8, 3)
            kind = int(rng.integers(3))  # 0 planks, 1 small tiles, 2 large tiles
            # room table: wall facing x / z, skirting facing x / z, ceiling, floor joint, floor tone A / B
            lut = _pack([wall * 0.9, wall * 0.8, wall * 0.54, wall * 0.48, np.array(CEILING) * 0.97,
                         floor * 0.65, floor * 0.9, floor * 1.0])
            pal = self._palettes[seed] = (wall, floor, kind, lut)
        return pal

    def _room(self, view: RenderView, pose: _Pose):
        """Floor, walls and ceiling seen from inside the room rectangle: (packed colours, ids, depth)."""
        r = view.room
        dx, dy, dz = pose.dirs
        ox, oy, oz = pose.o
        x0, x1, z0, z1 = (float(v) for v in (r.x0, r.x1, r.z0, r.z1))  # Python floats: float32 arithmetic
        y0 = float(r.floor_y)
        y1 = y0 + float(r.height)
        _, _, kind, lut = self._palette(view.palette_seed)
        if self.backend == "native":
            out = (np.empty((self.height, self.width), np.uint32), np.empty((self.height, self.width), np.int16),
                   np.empty((self.height, self.width), np.float32))
            _native.room(dx, dy, dz, pose.o, (x0, x1, z0, z1, y0, y1), kind, lut, *out)
            return out
        tx = np.maximum((x0 - ox) / dx, (x1 - ox) / dx)
        ty = np.maximum((y0 - oy) / dy, (y1 - oy) / dy)
        tz = np.maximum((z0 - oz) / dz, (z1 - oz) / dz)
        txz = np.minimum(tx, tz)
        t = np.minimum(txz, ty)
        np.minimum(t, np.float32(100.0), out=t)  # a ray along a wall never ends
        u8 = np.uint8
        # wall tone by facing (0 / 1), + 2 on the skirting board (below y0 + 0.1, i.e. beyond the row's t
        # of that height); uint8 codes keep these full-frame passes cheap
        t_skirt = np.where(dy < 0, (y0 + 0.1 - oy) / dy, np.float32(np.inf))
        code = (tx >= tz).view(u8) + ((t > t_skirt).view(u8) << u8(1))
        # the floor's hit point from its own plane's t: with separable rays z is per row, x per column
        pz = oz + ty * dz
        if kind == 0:  # planks 0.2 m wide, staggered butt joints, alternate planks a shade darker
            lane = pz * np.float32(5.0)
            lane_i = np.floor(lane)
            across = (ox + np.float32(0.37) * lane_i) * np.float32(1 / 1.2)
            joint = (np.abs(lane - lane_i - np.float32(0.5)) > 0.46) | (
                _frac(across + (ty * np.float32(1 / 1.2)) * dx) < 0.015)
            floor = np.where(joint, u8(5), (6 + _parity(lane)).astype(u8))
        else:  # tiles with grout lines, alternate tiles a shade darker
            size = np.float32(2.0 if kind == 1 else 1.25)
            fx, fz = (ox + ty * dx) * size, pz * size
            joint = (np.abs(fx - np.round(fx)) < 0.03) | (np.abs(fz - np.round(fz)) < 0.03)
            floor = np.where(joint, u8(5), (6 + (_parity(fx) ^ _parity(fz))).astype(u8))
        code = np.where(ty <= txz, np.where(dy < 0, floor, u8(4)), code)
        return lut[code], np.full(t.shape, -1, np.int16), t

    # ---- drawing ----------------------------------------------------------------------------------
    def _draw_all(self, vis: "_Visible", pose: _Pose, img, ids, zbuf) -> None:
        """Draw visible primitives nearest first into img (packed (H, W) uint32 colours), ids (int16: layers
        hold box indices as int16) and zbuf (float32), in place."""
        if not len(vis):
            return
        if self.backend == "native":
            _native.draw(vis.table, vis.order, vis.rects, vis.near, *pose.dirs, pose.o, img, ids, zbuf)
            return
        for k, rect, near in zip(vis.order.tolist(), vis.rects.tolist(), vis.near.tolist()):
            self._draw(vis.prims[k], rect, near, pose, img, ids, zbuf)

    def _draw(self, p: _Prim, rect, near: float, pose: _Pose, img, ids, zbuf) -> None:
        """Intersect one primitive with its rectangle's rays and write where it is nearest."""
        r0, r1, c0, c1 = rect
        zreg = zbuf[r0:r1, c0:c1]
        if near >= float(zreg.max()):  # wholly behind what is drawn already (inside a closed cabinet, say)
            return
        rows, cols = slice(r0, r1), slice(c0, c1)
        dx, dy, dz = (d[rows if d.shape[0] > 1 else slice(None), cols if d.shape[1] > 1 else slice(None)]
                      for d in pose.dirs)
        ox, oy, oz = pose.o[0] - p.c[0], pose.o[1] - p.c[1], pose.o[2] - p.c[2]
        if p.sin != 0.0 or p.cos != 1.0:  # into the primitive's frame
            dx, dz = p.cos * dx - p.sin * dz, p.sin * dx + p.cos * dz
            ox, oz = p.cos * ox - p.sin * oz, p.sin * ox + p.cos * oz
        o, d, h = (ox, oy, oz), (dx, dy, dz), p.h
        if p.shape == BOX:
            res = self._hit_box(o, d, h)
        elif p.shape == ELLIPSOID:
            res = self._hit_ellipsoid(o, d, h)
        else:
            res = self._hit_cylinder(o, d, h, 1 if p.shape == CYLINDER else p.long)
        if res is None:
            return
        t, hit, normal = res
        mask = hit & (t < zreg)
        if not mask.any():
            return
        np.copyto(zreg, t, where=mask)
        np.copyto(ids[r0:r1, c0:c1], p.inst, where=mask)
        point = {}

        def local(i):  # hit point in the primitive's frame, metres
            if i not in point:
                point[i] = o[i] + t * d[i]
            return point[i]

        code = self._shade_code(p, normal, o, d, t)
        pat = self._pattern(p, local)
        if pat is not None:
            code = code + pat * SHADES
        np.copyto(img[r0:r1, c0:c1], p.lut[code], where=mask)

    @staticmethod
    def _hit_box(o, d, h):
        """Slab test. Returns (t, hit, normal) with t the entry distance where hit, or None if the camera
        is inside the box (then nothing is drawn rather than a wall of box)."""
        tn = tf = None
        faces = []
        for i in range(3):
            if o[i] > h[i] or o[i] < -h[i]:  # outside this slab: its near face is the one facing us
                s = 1.0 if o[i] > 0 else -1.0
                near = (s * h[i] - o[i]) / d[i]
                far = (-s * h[i] - o[i]) / d[i]
                faces.append((i, s, near))
                tn = near if tn is None else np.maximum(tn, near)
            else:
                far = np.maximum((h[i] - o[i]) / d[i], (-h[i] - o[i]) / d[i])
            tf = far if tf is None else np.minimum(tf, far)
        if tn is None:
            return None
        if len(faces) == 1:
            return tn, tn < tf, ("face", faces[0][:2])
        which = (faces[1][2] >= tn).view(np.int8)
        if len(faces) == 3:
            which = np.where(faces[2][2] >= tn, np.int8(2), which)
        return tn, tn < tf, ("faces", tuple(f[:2] for f in faces), which)

    @staticmethod
    def _hit_ellipsoid(o, d, h):
        os_ = [o[i] / h[i] for i in range(3)]
        ds = [d[i] * np.float32(1.0 / h[i]) for i in range(3)]
        c = os_[0] * os_[0] + os_[1] * os_[1] + os_[2] * os_[2] - 1.0
        if c <= 0:
            return None
        a = ds[0] * ds[0] + ds[1] * ds[1] + ds[2] * ds[2]
        b = ds[0] * os_[0] + ds[1] * os_[1] + ds[2] * os_[2]
        disc = b * b - a * c
        t = (-b - np.sqrt(disc)) / a
        return t, (disc > 0) & (t > 0), ("round", None)

    @staticmethod
    def _hit_cylinder(o, d, h, axis):
        i, j = [k for k in range(3) if k != axis]
        oi, oj = o[i] / h[i], o[j] / h[j]
        di, dj = d[i] * np.float32(1.0 / h[i]), d[j] * np.float32(1.0 / h[j])
        c = oi * oi + oj * oj - 1.0
        t = None
        if c > 0:  # outside the infinite cylinder: the side can be hit
            a = di * di + dj * dj
            b = di * oi + dj * oj
            disc = b * b - a * c
            ts = (-b - np.sqrt(disc)) / a
            side = (disc > 0) & (ts > 0) & (np.abs(o[axis] + ts * d[axis]) <= h[axis])
            t = np.where(side, ts, np.float32(np.inf))
        cap = None
        s = 1.0 if o[axis] > 0 else -1.0
        if abs(o[axis]) > h[axis]:  # beyond one end: that cap can be hit
            tc = (s * h[axis] - o[axis]) / d[axis]
            ci, cj = oi + tc * di, oj + tc * dj
            cap = (tc > 0) & (ci * ci + cj * cj <= 1.0)
            if t is not None:
                cap &= tc < t
                t = np.where(cap, tc, t)
            else:
                t = np.where(cap, tc, np.float32(np.inf))
        if t is None:
            return None
        return t, t < np.float32(np.inf), ("round", (axis, cap, s))

    def _shade_code(self, p: _Prim, normal, o, d, t):
        """Shade level index (scalar or per pixel) from one fixed light and the surface normal."""
        if normal[0] == "face":
            axis, sign = normal[1]
            return p.codes[2 * axis + (sign > 0)]
        if normal[0] == "faces":
            return p.codes[[2 * a + (s > 0) for a, s in normal[1]]][normal[2]]
        # Round shapes: the unit normal in the scaled frame is q = (o + t d) / h (the cylinder's axis part
        # is 0 on the side, +-1 on a cap), so Lambert's n.L is affine in t: c0 + t * slope.
        L = p.light
        skip = normal[1][0] if normal[1] is not None else -1
        c0 = sum(L[i] * o[i] / p.h[i] for i in range(3) if i != skip)
        slope = sum(d[i] * np.float32(L[i] / p.h[i]) for i in range(3) if i != skip)
        lam = c0 + t * slope
        if normal[1] is not None and normal[1][1] is not None:
            axis, cap, sign = normal[1]
            lam = np.where(cap, np.float32(L[axis] * sign), lam)
        k = (SHADES - 1) / (SHADE_HI - SHADE_LO)
        return (np.maximum(lam, np.float32(0.0)) * np.float32(0.38 * k)
                + np.float32((0.62 - SHADE_LO) * k + 0.5)).astype(np.int32) & (SHADES - 1)

    def _pattern(self, p: _Prim, local):
        """0/1 per pixel (colour A / B) from the hit point, None for plain colour A."""
        if p.pattern == SOLID:
            return None
        h = p.h
        return _pattern(p.pattern, p.param, p.phase, p.long, lambda i: local(i) * np.float32(1.0 / h[i]), local)


def _pattern(k, f, ph, long, q, local):
    """Pattern `k` with parameter f and phase ph (scalars, or per-pixel arrays in a batch) from the
    normalised hit point q(i) in [-1, 1] and the hit point local(i) in metres; `long` is the longest
    horizontal axis (0 or 2, or an array of them)."""
    if k == HBANDS:
        v = _parity((q(1) + 1) * f + ph)
    elif k == VSTRIPES:
        v = _parity((q(0) + q(2) + 2) * f + ph)
    elif k == CHECKER:
        v = _parity((q(0) + 1) * f + ph) ^ _parity((q(1) + 1) * f) ^ _parity((q(2) + 1) * f + ph)
    elif k == FRAME:
        e = 1.0 - f
        v = ((np.abs(q(0)) > e).view(np.int8) + (np.abs(q(1)) > e).view(np.int8)
             + (np.abs(q(2)) > e).view(np.int8)) >= 2
    elif k == TOP:
        v = q(1) > f
    elif k == BAND:
        v = np.abs(q(1)) < f
    elif k == LONG:
        v = (q(long) if isinstance(long, int) else np.where(long == 0, q(0), q(2))) > f
    elif k == SPOTS:
        fx = _frac((q(0) + 1) * f + ph) - 0.5
        fy = _frac((q(1) + 1) * f) - 0.5
        fz = _frac((q(2) + 1) * f + ph) - 0.5
        v = fx * fx + fy * fy + fz * fz < 0.08
    elif k == RINGS:
        q0, q2 = q(0), q(2)
        v = _parity(np.sqrt(q0 * q0 + q2 * q2) * f)
    elif k == SPECKLE:  # hashed cells of 1/f metres, the same size on every object
        a, b, c = (np.floor(local(i) * f).astype(np.int32) for i in range(3))
        v = (a * 73856093) ^ (b * 19349663) ^ (c * 83492791)
        v = (((v ^ (v >> 13)) * 1274126177) >> 17) & 1
    else:  # GRID
        # lines at half-integer cells, so a box face (q = +-1 on its own axis) is not all line
        v = ((np.abs(_frac((q(0) + 1) * f) - 0.5) < 0.08) | (np.abs(_frac((q(1) + 1) * f) - 0.5) < 0.08)
             | (np.abs(_frac((q(2) + 1) * f) - 0.5) < 0.08))
    return v.astype(np.int32) & 1  # NaN from missed rays -> 0



def paint(instance: np.ndarray, colors: np.ndarray, backend: str | None = None) -> np.ndarray:
    """THOR's instance segmentation frame: colors[instance] as (H, W, 3) uint8, where an id of -1 takes
    the last colour (numpy indexing; callers put black there). Natively when built: several times faster
    than numpy's gather and 4 -> 3 byte copy."""
    lut = _pack(np.asarray(colors, np.uint8).reshape(-1, 3))
    if (backend or BACKEND) == "native" and _native is not None:
        return _native.paint(instance, lut)
    packed = lut[instance]
    rgb = np.empty(packed.shape + (3,), np.uint8)
    for ch in range(3):
        rgb[..., ch] = packed >> (8 * ch)
    return rgb


def overlay(instance: np.ndarray, over: np.ndarray, owner: np.ndarray, backend: str | None = None) -> np.ndarray:
    """`instance` (H, W) int32 with `over`'s ids drawn on it wherever over >= 0, except over an object that
    over would cover entirely: owner[id] groups ids into objects (several rows of one fixture), and
    owner[-1], the room's entry (instance -1), is never erased. Controller._unhide's per-pixel part."""
    if (backend or BACKEND) == "native" and _native is not None:
        return _native.overlay(instance, over, owner)
    cover = over >= 0
    of = owner[instance]  # instance -1 picks the room's entry
    n = len(owner)
    erased = np.bincount(of[cover], minlength=n) == np.bincount(of.ravel(), minlength=n)
    erased[owner[-1]] = False
    cover &= ~erased[of]
    return np.where(cover, over, instance)


def write_png(path, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as PNG (for looking at frames while debugging)."""
    rgb = np.ascontiguousarray(rgb, np.uint8)
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[i].tobytes() for i in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        body = tag + data
        return len(data).to_bytes(4, "big") + body + (zlib.crc32(body) & 0xFFFFFFFF).to_bytes(4, "big")

    head = w.to_bytes(4, "big") + h.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", head) + chunk(b"IDAT", zlib.compress(raw, 6))
                           + chunk(b"IEND", b""))
