"""``Controller`` and ``Event``: the ai2thor 2.1.0 call surface over ``world.World``.

Lifecycle as in ai2thor 2.1.0: ``Controller(quality=...)``, ``start(x_display=..., player_screen_height=...,
player_screen_width=...)``, ``reset('FloorPlanN')``, ``step(dict(action=...))`` or ``step(action=..., **kw)``,
``last_event``, ``stop()``. Clients subclass it (ALFRED's ThorEnv overrides ``reset`` and ``step``), so the
Controller never calls ``self.reset``/``self.step`` itself and keeps its state in underscore names.

Scenes: "FloorPlanN" is ALFRED floor plan N when ALFRED data is found (``alfred_root`` argument, then
ALFRED_ROOT, then ../shared/alfred next to the repository), else — or always with
``scene_source='procedural'`` — the procedural plan N; "ProcFloorPlanN" is always procedural. An unknown
scene raises ValueError naming it; everything wrong inside ``step`` gives lastActionSuccess False with an
errorMessage instead.

Frames are rendered lazily by ``sim_bridge.render.Renderer`` the first time an Event's frame,
instance_segmentation_frame, depth_frame or masks are read, so clients that never look pay nothing.
``depth_frame`` is in metres (``depth_format`` DepthFormat.Meters, the default), millimetres
(Millimeters) or metres / 10 (Normalized). Metadata dicts are built on first access; treat them as
read-only (nested position dicts may be shared between events).
"""

import math
import zlib

import numpy as np

from . import constants as C
from .render import overlay, paint, rectangles
from .scene import Scene
from .sources import load_scene
from .world import World

DEFAULT_QUALITY = "Ultra"
QUALITY_SETTINGS = {"DONOTUSE": 0, "High": 5, "High WebGL": 8, "Low": 2, "Medium": 3, "MediumCloseFitShadows": 4,
                    "Ultra": 7, "Very High": 6, "Very Low": 1}
NORMALIZED_DEPTH_RANGE = 10.0  # metres mapped to 1.0 by DepthFormat.Normalized
DRAWER_PULL = 0.7  # share of its depth an open drawer slides out
WORKTOP_TOP = 1.0  # metres above the floor: an enclosed fixture whose box starts higher hangs on a wall
WALL_CABINET_GAP = 0.3  # metres from a reachable cell's centre to the nearest drawn part of a wall cabinet


def _off_the_floor(lo, hi, reachable) -> list:
    """A fixture's box as drawn, (lo, hi) parts. An ALFRED counter's box bounds everything that stood on
    it, so an L-shaped worktop's box spans the floor between its arms; the agent walks there, and its
    frames must show floor, not worktop. A box over the centre of a reachable cell is drawn less the grid
    squares of all the reachable cells it touches; any other box is drawn whole."""
    g, eps = C.GRID_SIZE, 1e-6
    i0, j0 = (int(math.floor(lo[a] / g - 0.5 + eps)) + 1 for a in (0, 2))
    i1, j1 = (int(math.ceil(hi[a] / g + 0.5 - eps)) - 1 for a in (0, 2))
    cells = [(i, j) for i in range(i0, i1 + 1) for j in range(j0, j1 + 1)]
    if not any(c in reachable and lo[0] <= c[0] * g <= hi[0] and lo[2] <= c[1] * g <= hi[2] for c in cells):
        return [(lo, hi)]
    free = np.array([c not in reachable for c in cells], int).reshape(i1 - i0 + 1, j1 - j0 + 1)
    parts = []
    for x0, z0, x1, z1, _ in rectangles(free, ((i0 - 0.5) * g, (j0 - 0.5) * g), g):
        plo, phi = lo.copy(), hi.copy()
        plo[0], plo[2], phi[0], phi[2] = max(lo[0], x0), max(lo[2], z0), min(hi[0], x1), min(hi[2], z1)
        parts.append((plo, phi))
    return parts


def _cut_out(parts, hole_lo, hole_hi) -> list:
    """Parts less a vertical shaft over the hole's xz rectangle (up to four pieces around it per part)."""
    out = []
    for lo, hi in parts:
        if not (hole_lo[0] < hi[0] and lo[0] < hole_hi[0] and hole_lo[2] < hi[2] and lo[2] < hole_hi[2]):
            out.append((lo, hi))
            continue
        x0, x1 = max(lo[0], hole_lo[0]), min(hi[0], hole_hi[0])
        for plo_x, phi_x, plo_z, phi_z in ((lo[0], x0, lo[2], hi[2]), (x1, hi[0], lo[2], hi[2]),
                                           (x0, x1, lo[2], max(lo[2], hole_lo[2])), (x0, x1, min(hi[2], hole_hi[2]), hi[2])):
            if phi_x - plo_x > 1e-6 and phi_z - plo_z > 1e-6:
                plo, phi = lo.copy(), hi.copy()
                plo[0], phi[0], plo[2], phi[2] = plo_x, phi_x, plo_z, phi_z
                out.append((plo, phi))
    return out


def _facing(pose) -> tuple:
    """The horizontal axis (0 x, 2 z) an agent at interaction pose (x, z, yaw, horizon) looks along, and its
    sign (+1: towards larger coordinates)."""
    yaw = math.radians(pose[2])
    if int(round(pose[2] / 90.0)) % 2:
        return 0, 1.0 if math.sin(yaw) > 0 else -1.0
    return 2, 1.0 if math.cos(yaw) > 0 else -1.0


def _drawn_parts(o, is_open: bool, reachable, fixtures) -> list:
    """What the renderer draws of a fixture, (lo, hi) parts. The world's rules keep its whole box; these
    rules only keep ALFRED's boxes, which bound everything that stood on or in the fixture, from hiding
    what THOR's meshes show:
    - an open drawer: what shows of it closed, pulled out towards the agent by DRAWER_PULL of its depth
      (over the floor the agent stands on, as THOR's does); any other open enclosed receptacle: only its
      back wall, 4 cm deep;
    - a box over reachable floor: less those cells (_off_the_floor);
    - a worktop: a hole where a sink sits in it (the rim at its objectId's height, vocab.json's pivot), and
      no more than 3 cm of overhang in front of the doors and drawers below it (its box reaches over them
      to the things that stand at its front edge);
    - a cabinet above the worktop: nothing of it within 0.3 m of where an agent can stand (the box of what
      was taken out of it reaches out over the worktop; THOR's agent never stands under one)."""
    lo, hi = o.lo.copy(), o.hi.copy()
    pose = o.interaction_pose
    if pose and o.enclosed and is_open and o.type == "Drawer":  # what shows of it closed, pulled out
        axis, away = _facing(pose)
        step = np.zeros(3)
        step[axis] = -away * DRAWER_PULL * (hi[axis] - lo[axis])
        return [(plo + step, phi + step) for plo, phi in _off_the_floor(lo, hi, reachable)]
    if pose and o.enclosed and is_open:
        axis, away = _facing(pose)
        if away > 0:
            lo[axis] = hi[axis] - 0.04
        else:
            hi[axis] = lo[axis] + 0.04
    parts = _off_the_floor(lo, hi, reachable)
    if o.p["openable"] and lo[1] > WORKTOP_TOP:
        g, gap = C.GRID_SIZE, WALL_CABINET_GAP
        for i in range(int(math.floor((lo[0] - gap) / g)), int(math.ceil((hi[0] + gap) / g)) + 1):
            for j in range(int(math.floor((lo[2] - gap) / g)), int(math.ceil((hi[2] + gap) / g)) + 1):
                if (i, j) in reachable:
                    parts = _cut_out(parts, (i * g - gap, 0.0, j * g - gap), (i * g + gap, 0.0, j * g + gap))
    if o.type != "CounterTop":
        return parts
    for f in fixtures:
        if f.type == "Sink" and f.lo[1] < hi[1] and lo[1] - 0.15 < f.hi[1]:
            parts = _cut_out(parts, f.lo, f.hi)
        elif f.interaction_pose and f.p["openable"] and lo[1] - 0.7 <= f.hi[1] <= lo[1] + 0.02:
            shaft = _overhang(o, f)
            if shaft:
                parts = _cut_out(parts, *shaft)
    return parts


def _overhang(top, f) -> tuple:
    """The shaft (lo, hi) of worktop `top` in front of fixture `f` below it, beyond 3 cm, less where things
    stood on the worktop (its place points, 8 cm around them); None where that leaves nothing."""
    axis, away = _facing(f.interaction_pose)
    side = 2 - axis
    lo, hi = np.array(top.lo, float), np.array(top.hi, float)
    lo[side], hi[side] = max(lo[side], f.lo[side]), min(hi[side], f.hi[side])
    pts = np.asarray(top.place_points if top.place_points is not None else np.zeros((0, 3)), float).reshape(-1, 3)
    pts = pts[(pts[:, side] >= lo[side]) & (pts[:, side] <= hi[side])]
    if away > 0:  # the agent stands at smaller coordinates: the front face is f.lo
        hi[axis] = min([f.lo[axis] - 0.03, *(pts[:, axis] - 0.08)])
    else:
        lo[axis] = max([f.hi[axis] + 0.03, *(pts[:, axis] + 0.08)])
    return (lo, hi) if hi[axis] > lo[axis] and hi[side] > lo[side] else None


class DepthFormat:
    """ai2thor.server.DepthFormat."""

    Meters, Normalized, Millimeters = 0, 1, 2


def instance_color(oid: str) -> tuple:
    h = zlib.crc32(oid.encode())
    return (h & 255, (h >> 8) & 255, (h >> 16) & 255)


class Event:
    """One step's result. ``metadata`` and the frames are computed on first access from a snapshot."""

    def __init__(self, snap, controller):
        self._snap = snap
        self._ctl = controller
        self._meta = None
        self._frames = None
        self._masks = None
        self.screen_width, self.screen_height = controller._width, controller._height

    # ---- metadata
    @property
    def metadata(self):
        if self._meta is None:
            self._meta = self._ctl._build_metadata(self._snap)
        return self._meta

    @metadata.setter
    def metadata(self, value):
        self._meta = value

    def get_object(self, object_id):
        for o in self.metadata["objects"]:
            if o["objectId"] == object_id:
                return o
        return None

    @property
    def pose(self):
        a = self.metadata["agent"]
        return (int(a["position"]["x"] * 1000), int(a["position"]["z"] * 1000), int(a["rotation"]["y"]),
                int(a["cameraHorizon"]))

    @property
    def pose_discrete(self):
        # ai2thor 2.1.0 truncates with int(): the stub keeps agents exactly on the grid
        a = self.metadata["agent"]
        g = C.GRID_SIZE
        return (int(a["position"]["x"] / g), int(a["position"]["z"] / g), int(a["rotation"]["y"] / 90.0),
                int(round(a["cameraHorizon"])))

    # ---- frames
    def _render(self):
        if self._frames is None:
            self._frames = self._ctl._render(self._snap)
        return self._frames

    def _frame(self, name):
        """One of the snapshot's frames. THOR's instance map is made on its first read (Controller._unhide):
        a step whose RGB alone is read, as a policy's navigation step, skips it."""
        f = self._render()
        if name == "instance" and name not in f:
            f[name] = self._ctl._unhide(f["view"], f["drawn"], f["ids"], self._snap)
        return f[name]

    @property
    def frame(self):
        return self._frame("rgb")

    @property
    def cv2img(self):
        return self.frame[..., ::-1]

    @property
    def depth_frame(self):
        return self._frame("depth")

    @property
    def instance_segmentation_frame(self):
        """THOR's: every object its visibility rule sees has pixels (see Controller._unhide)."""
        return self._painted("seg", "instance")

    @property
    def drawn_instance_segmentation_frame(self):
        """The stub's own: the segmentation of what the RGB frame shows, for perception labels."""
        return self._painted("drawn_seg", "drawn")

    def _painted(self, key, labels):
        f = self._render()
        if key not in f:
            f[key] = paint(self._frame(labels), f["colors"])  # -1 (no object) takes the last colour, black
        return f[key]

    def _color_maps(self):
        f = self._render()
        if "id_to_color" not in f:
            f["id_to_color"] = {i: tuple(int(v) for v in f["colors"][k]) for k, i in enumerate(f["ids"])}
            f["color_to_id"] = {c: i for i, c in f["id_to_color"].items()}
        return f

    @property
    def color_to_object_id(self):
        return self._color_maps()["color_to_id"]

    @property
    def object_id_to_color(self):
        return self._color_maps()["id_to_color"]

    @property
    def class_segmentation_frame(self):
        return self.instance_segmentation_frame

    @property
    def instance_masks(self):
        if self._masks is None:
            inst, ids = self._frame("instance"), self._render()["ids"]
            self._masks = {}
            for k in np.unique(inst):  # a fixture drawn in parts has one id on several rows
                if k >= 0:
                    m = inst == k
                    self._masks[ids[k]] = self._masks[ids[k]] | m if ids[k] in self._masks else m
        return self._masks

    @property
    def class_masks(self):
        out = {}
        for oid, m in self.instance_masks.items():
            t = C.type_of_id(oid)
            out[t] = out[t] | m if t in out else m
        return out

    @property
    def instance_detections2D(self):
        out = {}
        for oid, m in self.instance_masks.items():
            rows, cols = np.nonzero(m)
            out[oid] = (int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max()))
        return out


class _Snapshot:
    """What an Event needs to describe its step later, unaffected by the steps after it."""

    __slots__ = ("templates", "positions", "visible", "agent", "held", "held_index", "held_rows", "hand",
                 "success", "error", "ret", "action", "reachable")


class Controller:
    """A drop-in for ai2thor 2.1.0's ``ai2thor.controller.Controller`` backed by the stub simulator."""

    def __init__(self, quality=DEFAULT_QUALITY, fullscreen=False, width=300, height=300, x_display=None,
                 depth_format=DepthFormat.Meters, scene_source="auto", alfred_root=None,
                 **unity_initialization_parameters):  # THOR's Unity options: accepted, meaningless here
        if scene_source not in ("auto", "alfred", "procedural"):
            raise ValueError(f"scene_source must be 'auto', 'alfred' or 'procedural', got {scene_source!r}")
        self.quality = quality
        self.fullscreen = fullscreen
        self.local_executable_path = None
        self.x_display = x_display
        self.depth_format = depth_format
        self._width, self._height = int(width), int(height)
        self._scene_source, self._alfred_root = scene_source, alfred_root
        self._world = None
        self._renderer = None
        self._room = None
        self._last_action = None
        self.last_event = None
        self.server = None

    # ---- lifecycle
    def start(self, port=0, start_unity=True, player_screen_width=None, player_screen_height=None,
              x_display=None, **kwargs):
        if player_screen_width is not None:
            self._width = int(player_screen_width)
        if player_screen_height is not None:
            self._height = int(player_screen_height)
        if self._width < 300 or self._height < 300:
            raise ValueError("Screen resolution must be >= 300x300")  # as ai2thor 2.1.0 start()
        if x_display is not None:
            self.x_display = x_display
        self._renderer = None

    def stop(self):
        self._world = None
        self._renderer = None

    def reset(self, scene_name=None):
        """Load a scene by name (or a ready ``scene.Scene``, e.g. one a test builds) in its initial state."""
        if isinstance(scene_name, Scene):
            scene = scene_name
        else:
            scene = load_scene(scene_name if scene_name is not None else "FloorPlan1", self._scene_source,
                               self._alfred_root)
        if self._world is not None and self._world.scene is scene:
            self._world.reset()
        else:
            self._world = World(scene)
            self._room = None
        self._last_action = "Reset"
        self.last_event = Event(self._snapshot(True, "", None), self)
        return self.last_event

    def step(self, action=None, **action_args):
        if isinstance(action, dict):
            action = dict(action, **action_args)  # the world reads the action, never writes into it
        else:
            action = dict(action_args, action=action)
        name = action.get("action")
        self._last_action = name if isinstance(name, str) else repr(name)
        if self._world is None:
            self.last_event = Event(self._snapshot_empty("no scene loaded: call reset('FloorPlanN') first"), self)
            return self.last_event
        ok, err, ret = self._world.step(action)
        self.last_event = Event(self._snapshot(ok, err, ret), self)
        return self.last_event

    # ---- snapshots and metadata
    def _snapshot_empty(self, err):
        s = _Snapshot()
        s.templates, s.visible, s.agent, s.held, s.hand, s.held_index = [], np.zeros(0, bool), None, [], None, None
        s.positions, s.held_rows = np.zeros((0, 3)), []
        s.success, s.error, s.ret, s.action, s.reachable = False, err, None, self._last_action, None
        return s

    def _snapshot(self, ok, err, ret):
        w = self._world
        s = _Snapshot()
        cache = self._templates()
        s.templates, s.positions = cache[2], cache[3]
        s.visible = w.visible_mask()
        s.agent = (w.x, w.y, w.z, w.rotation, w.horizon)
        s.held = w.carried()
        s.hand = w.hand_position() if w.held else None
        index = w.arrays()[1]
        s.held_index = index[w.held] if w.held else None
        s.held_rows = [index[i] for i in s.held]
        s.success, s.error, s.ret, s.action = ok, err, ret, self._last_action
        s.reachable = ret if self._last_action == "GetReachablePositions" else None
        return s

    def _templates(self):
        """Per-object metadata dicts without the pose-dependent fields; rebuilt only after a change."""
        w = self._world
        cache = getattr(self, "_tmpl_cache", None)
        if cache is not None and cache[0] is w and cache[1] == w.version:
            return cache
        out = []
        for oid in w.order:
            o = w.objects[oid]
            anc, p = [], o.parent
            while p:
                anc.append(p)
                p = w.objects[p].parent
            desc, todo = [], list(o.contents)
            while todo:
                c = todo.pop(0)
                desc.append(c)
                todo += w.objects[c].contents
            out.append({
                "name": o.name, "objectId": o.id, "objectType": o.type,
                "position": {"x": o.pos[0], "y": o.pos[1], "z": o.pos[2]},
                "rotation": {"x": 0.0, "y": o.yaw, "z": 0.0},
                "visible": False, "distance": 0.0,
                "receptacle": o.p["receptacle"], "receptacleObjectIds": desc, "parentReceptacles": anc,
                "parentReceptacle": anc[0] if anc else None,
                "pickupable": o.p["pickupable"], "isPickedUp": False,
                "openable": o.p["openable"], "isOpen": o.is_open,
                "toggleable": o.p["toggleable"], "isToggled": o.is_toggled,
                "sliceable": o.p["sliceable"], "isSliced": o.is_sliced,
                "dirtyable": o.p["dirtyable"], "isDirty": o.is_dirty,
                "cookable": o.p["cookable"], "isCooked": o.is_cooked,
                "canFillWithLiquid": o.p["can_fill"], "isFilledWithLiquid": o.filled,
                "breakable": False, "isBroken": False, "canBeUsedUp": False, "isUsedUp": False,
                "temperature": o.temperature, "ObjectTemperature": o.temperature,
                "canChangeTempToHot": o.p["cookable"] or o.type in C.ACCEPTS.get("Microwave", ()),
                "canChangeTempToCold": o.type in C.ACCEPTS.get("Fridge", ()),
                "isMoving": False, "mass": 0.0, "salientMaterials": [],
            })
        pos = np.array([[t["position"][a] for a in "xyz"] for t in out], np.float64).reshape(-1, 3)
        self._tmpl_cache = (w, w.version, out, pos, None)
        return self._tmpl_cache

    def _boxes_for(self, templates):
        """The box table for a snapshot's templates (one entry cached: frames are read for recent steps)."""
        cached = getattr(self, "_box_cache", None)
        if cached is None or cached[0] is not templates:
            cached = self._box_cache = (templates, self._box_table(templates))
        return cached[1]

    def _build_metadata(self, s):
        objects = []
        if s.agent is not None:
            ax, ay, az, rot, hor = s.agent
            pos = s.positions
            if s.hand is not None:  # the held object sits in the hand; what it carries moves along
                pos = pos.copy()
                k0 = s.held_index
                offset = np.asarray(s.hand) - pos[k0]
                carried = s.held_rows
                pos[carried] += offset
            dist = np.sqrt(((pos - (ax, ay, az)) ** 2).sum(1)).tolist() if len(pos) else []
            for t, v, dd in zip(s.templates, s.visible.tolist(), dist):
                d = t.copy()
                d["visible"] = v
                d["distance"] = dd
                objects.append(d)
            if s.hand is not None:
                for k in carried:
                    objects[k]["position"] = dict(zip("xyz", pos[k].tolist()))
                objects[k0]["isPickedUp"] = True
            agent = {"name": "agent", "position": {"x": ax, "y": ay, "z": az}, "rotation": {"x": 0.0, "y": rot, "z": 0.0},
                     "cameraHorizon": hor, "isStanding": True}
        else:
            agent = {"name": "agent", "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                     "rotation": {"x": 0.0, "y": 0.0, "z": 0.0}, "cameraHorizon": 0.0, "isStanding": True}
        inv = []
        if s.held:
            oid = s.held[0]
            inv = [{"objectId": oid, "objectType": C.type_of_id(oid)}]
        w = self._world
        return {
            "lastActionSuccess": bool(s.success), "errorMessage": s.error, "errorCode": "" if s.success else "",
            "actionReturn": s.ret, "lastAction": s.action, "agent": agent, "agentId": 0,
            "inventoryObjects": inv, "objects": objects,
            "sceneName": w.scene.name if w else "", "screenWidth": self._width, "screenHeight": self._height,
            "cameraPosition": {"x": agent["position"]["x"], "y": agent["position"]["y"] + C.EYE_HEIGHT,
                               "z": agent["position"]["z"]},
            "fov": C.FIELD_OF_VIEW, "isSceneAtRest": True, "reachablePositions": s.reachable or [],
            "colors": [], "colorBounds": [],
        }

    # ---- rendering
    def _render(self, s):
        """Frames for a snapshot: rgb, depth, instance (index into ids, -1 none), drawn (the same as RGB shows
        it), ids; seg and drawn_seg are made on demand."""
        h, w = self._height, self._width
        try:
            from .render import Renderer, RenderView, Room
        except ImportError:  # renderer not installed: black frames, nothing segmented
            return {"rgb": np.zeros((h, w, 3), np.uint8), "depth": np.zeros((h, w), np.float32),
                    "instance": np.full((h, w), -1, np.int32), "drawn": np.full((h, w), -1, np.int32), "ids": [],
                    "colors": np.zeros((1, 3), np.uint8)}
        world = self._world
        if self._renderer is None:
            self._renderer = Renderer(w, h, fov=C.FIELD_OF_VIEW)
        (boxes, ids, seeds, colors), where, static_rows = self._boxes_for(s.templates)
        if s.hand is not None:  # what is held is drawn in the hand
            boxes = boxes.copy()
            rows = [where[k] for k in s.held_rows if k in where]
            root = s.positions[s.held_index]
            boxes[rows, :3] += (np.asarray(s.hand) - root).astype(np.float32)
        if self._room is None or self._room[0] is not world.scene:
            self._room = (world.scene, self._make_room(Room, world.scene, boxes[:static_rows]))
        ax, ay, az, rot, hor = s.agent
        view = RenderView(boxes=boxes, seeds=seeds, static_count=static_rows, room=self._room[1],
                          palette_seed=world.scene.palette_seed, camera=(ax, ay + C.EYE_HEIGHT, az, rot, hor))
        fr = self._renderer.render(view)
        depth = fr.depth
        if self.depth_format == DepthFormat.Millimeters:
            depth = depth * 1000.0
        elif self.depth_format == DepthFormat.Normalized:
            depth = np.clip(depth / NORMALIZED_DEPTH_RANGE, 0.0, 1.0)
        return {"rgb": fr.rgb, "depth": depth.astype(np.float32, copy=False), "drawn": fr.instance, "ids": ids,
                "colors": colors, "view": view}  # "instance": Event._frame makes it when read

    def _unhide(self, view, instance, ids, s):
        """THOR counts an object visible when a ray reaches some part of it, so a visible object always has
        pixels in THOR's segmentation. The stub's boxes are coarser than THOR's meshes and can hide such an
        object entirely (a knife behind a toaster's box, a cup deep in a cabinet): its silhouette is then
        drawn over its occluders in the instance map, so a mask from the segmentation reaches it as on
        THOR, except over an object it would erase. RGB and depth stay as drawn."""
        wanted = {t["objectId"] for t, v in zip(s.templates, s.visible.tolist()) if v} - set(s.held)
        if not wanted:
            return instance
        drawn = np.flatnonzero(np.bincount(instance.ravel() + 1, minlength=len(ids) + 1)[1:])
        hidden = wanted - {ids[r] for r in drawn.tolist()}
        rows = [r for r, i in enumerate(ids) if i in hidden]
        if not rows:
            return instance
        # per object (a fixture's parts are one), not per row; the room is the last index
        index = {}
        owner = np.array([index.setdefault(i, len(index)) for i in ids] + [len(ids)], np.int64)
        return overlay(instance, self._renderer.silhouettes(view, rows), owner, self._renderer.backend)

    def _box_table(self, templates):
        """RenderView rows (statics first, sliced-away objects left out; a fixture may take several rows,
        see _off_the_floor), ids, seeds, instance colours, the first row of each template and the number
        of static rows; built once per world version."""
        w = self._world
        rows, ids, where, static_rows = [], [], {}, 0
        fixtures = [s for s in w.objects.values() if s.static]
        for k, t in enumerate(templates):
            if t["isSliced"]:
                continue
            o = w.objects[t["objectId"]]
            if o.static:
                parts = _drawn_parts(o, t["isOpen"], w.scene.reachable, fixtures)
                where[k] = len(ids)
                for plo, phi in parts:
                    c, size = (plo + phi) / 2, phi - plo
                    rows.append([c[0], c[1], c[2], size[0], size[1], size[2], 0.0, C.TYPE_INDEX[o.type]])
                    ids.append(t["objectId"])
                static_rows = len(rows)
                continue
            p = t["position"]
            rows.append([p["x"], p["y"], p["z"], *o.size, t["rotation"]["y"], C.TYPE_INDEX[o.type]])
            where[k] = len(ids)
            ids.append(t["objectId"])
        seeds = np.array([zlib.crc32(i.encode()) & 0xFFFF for i in ids], np.int64)
        colors = np.array([instance_color(i) for i in ids] + [(0, 0, 0)], np.uint8)  # row -1: nothing
        return (np.array(rows, np.float32).reshape(-1, 8), ids, seeds, colors), where, static_rows

    @staticmethod
    def _make_room(Room, scene, static_boxes):
        if scene.source == "procedural":
            xs = [c[0] for c in scene.room_cells]
            zs = [c[1] for c in scene.room_cells]
            g = C.GRID_SIZE
            return Room(x0=(min(xs) - 0.5) * g, x1=(max(xs) + 0.5) * g, z0=(min(zs) - 0.5) * g, z1=(max(zs) + 0.5) * g)
        cells = np.array(sorted(scene.reachable), np.float64) * C.GRID_SIZE
        # no wall swallows an object, or stands between a fixture and the floor it is used from
        rest = [(p["position"]["x"], p["position"]["z"]) for p in scene.poses] + list(scene.rest)
        fixtures = [(s.position[0], s.position[2], s.lo[1]) for s in scene.statics]
        return Room.from_cells(cells, boxes=static_boxes, keep=rest, fixtures=fixtures,
                               floor_y=scene.agent_y - C.DEFAULT_AGENT_Y)
