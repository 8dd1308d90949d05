"""Renderer: outputs, determinism, occlusion, camera, scale, class distinctness, caching; every test runs
on the numpy reference and on the native build (skipped when it is not built); the native build gives
the numpy pictures bit for bit."""

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from sim_bridge import render
from sim_bridge.bench import random_walk, synthetic_kitchen
from sim_bridge.controller import DRAWER_PULL, _drawn_parts, _off_the_floor
from sim_bridge.render import Renderer, RenderView, Room, class_names

NAMES = class_names()
CLS = {n: i for i, n in enumerate(NAMES)}
EYE = 1.576  # THOR's camera height over the floor (agent y 0.901 + 0.675)
ROOM = Room(-3.0, 3.0, -3.0, 3.0, 2.6)


def box(name, x, y, z, sx, sy, sz, yaw=0.0):
    return [x, y, z, sx, sy, sz, yaw, CLS[name]]


def view(rows, camera=(0.0, EYE, 0.0, 0.0, 0.0), static_count=0, room=ROOM, seeds=None, palette_seed=3):
    boxes = np.asarray(rows, np.float32).reshape(-1, 8)
    seeds = np.arange(len(boxes)) if seeds is None else np.asarray(seeds)
    return RenderView(boxes, seeds, static_count, room, palette_seed, camera)


@pytest.fixture(scope="module", params=["numpy", "native"], autouse=True)
def backend(request):
    """Run the module once per backend: Renderer() picks render.BACKEND."""
    if request.param == "native" and render._native is None:
        pytest.skip(f"native renderer not built (run `{render.BUILD_NATIVE}`)")
    mp = pytest.MonkeyPatch()
    mp.setattr(render, "BACKEND", request.param)
    yield request.param
    mp.undo()


@pytest.fixture(scope="module")
def renderer(backend):
    return Renderer(300, 300)


@pytest.fixture(scope="module")
def kitchen():
    return synthetic_kitchen(0)


def test_shapes_and_dtypes(renderer, kitchen):
    boxes, seeds, s, room, cells = kitchen
    f = renderer.render(RenderView(boxes, seeds, s, room, 1, (0.5, EYE, 0.5, 0.0, 30.0)))
    assert f.rgb.shape == (300, 300, 3) and f.rgb.dtype == np.uint8
    assert f.instance.shape == (300, 300) and f.instance.dtype == np.int32
    assert f.depth.shape == (300, 300) and f.depth.dtype == np.float32
    assert f.instance.min() >= -1 and f.instance.max() < len(boxes)
    assert np.isfinite(f.depth).all() and (f.depth > 0).all()
    assert len(np.unique(f.instance)) > 10  # a kitchen view shows many objects
    g = renderer.render(RenderView(boxes, seeds, s, room, 1, (0.5, EYE, 0.5, 0.0, 30.0)), rgb=False, depth=False)
    assert g.rgb is None and g.depth is None and np.array_equal(g.instance, f.instance)
    wide = Renderer(400, 200).render(view([box("Apple", 0, 1.0, 1.0, 0.1, 0.1, 0.1)]))
    assert wide.rgb.shape == (200, 400, 3) and wide.instance.shape == (200, 400)


def test_deterministic_and_cache_consistent(kitchen):
    boxes, seeds, s, room, cells = kitchen
    cams = [(0.5, EYE, 0.5, 0.0, 30.0), (-1.0, EYE, 0.5, 270.0, 15.0), (0.5, EYE, 0.5, 0.0, 30.0)]
    a = [Renderer().render(RenderView(boxes, seeds, s, room, 4, c)) for c in cams]
    r = Renderer()
    b = [r.render(RenderView(boxes, seeds, s, room, 4, c)) for c in cams]  # last one is a cache hit
    for fa, fb in zip(a, b):
        for k in ("rgb", "instance", "depth"):
            assert np.array_equal(getattr(fa, k), getattr(fb, k))
    # the cached static layer + movable boxes give the same picture as drawing everything each frame
    flat = r.render(RenderView(boxes, seeds, 0, room, 4, cams[0]))
    assert np.array_equal(flat.instance, a[0].instance)
    assert np.array_equal(flat.rgb, a[0].rgb)
    # returned arrays are the caller's: writing to them leaves the cache intact
    b[2].rgb[:] = 0
    assert np.array_equal(r.render(RenderView(boxes, seeds, s, room, 4, cams[0])).rgb, a[0].rgb)


def test_box_behind_wall_block_is_hidden(renderer):
    walled = Room(-3.0, 3.0, -3.0, 3.0, 2.6, blocks=np.array([[-1.0, 1.0, 1.0, 1.2]], np.float32))
    apple = box("Apple", 0.0, 1.4, 2.0, 0.3, 0.3, 0.3)
    seen = renderer.render(view([apple]))
    assert (seen.instance == 0).sum() > 100
    hidden = renderer.render(view([apple], room=walled))
    assert (hidden.instance == 0).sum() == 0
    assert hidden.depth[150, 150] == pytest.approx(1.0, abs=0.01)  # the wall block's face at z = 1


def test_box_behind_box_is_hidden_and_depth_matches(renderer):
    front = box("Cabinet", 0.0, 1.4, 1.5, 0.8, 0.8, 0.2)
    back = box("Apple", 0.0, 1.4, 2.5, 0.2, 0.2, 0.2)
    for static_count in (0, 1, 2):
        f = renderer.render(view([front, back], static_count=static_count))
        assert (f.instance == 1).sum() == 0
        face = f.instance == 0
        assert face.sum() > 1000
        # the cabinet's front face is the plane z = 1.4: z-depth 1.4 everywhere on it
        assert np.allclose(f.depth[face], 1.4, atol=1e-3)
    f = renderer.render(view([front, box("Apple", 0.0, 1.4, 1.0, 0.2, 0.2, 0.2)]))
    apple = f.instance == 1
    assert apple.sum() > 100 and f.depth[apple].min() == pytest.approx(0.9, abs=0.01)
    assert (f.depth[f.instance == 0] > f.depth[apple].max()).all()


def test_room_depth_is_z_depth(renderer):
    f = renderer.render(view([]))
    # looking along +z at horizon 0 from z = 0: the far wall is at z = 3, the same z-depth at every pixel
    wall = f.depth[140:160, 100:200]
    assert np.allclose(wall, 3.0, atol=1e-3)
    # the floor below: z-depth = eye height / tan(angle below the axis) along the centre column
    row = 290
    v = (1 - 2 * (row + 0.5) / 300)  # tan of the ray's angle above the axis (fov 90)
    assert f.depth[row, 150] == pytest.approx(EYE / -v, rel=1e-3)


def test_horizon_tilt_moves_image(renderer):
    mug = box("Mug", 0.0, EYE, 1.5, 0.3, 0.3, 0.3)
    rows = {}
    for hor in (0.0, 30.0, -30.0):
        f = renderer.render(view([mug], camera=(0.0, EYE, 0.0, 0.0, hor)))
        rows[hor] = np.nonzero(f.instance == 0)[0].mean()
    assert abs(rows[0.0] - 149.5) < 2  # on the optical axis
    assert rows[30.0] < rows[0.0] - 50  # looking down lifts what is ahead
    assert rows[-30.0] > rows[0.0] + 50


def test_yaw_follows_thor_convention(renderer):
    apple = box("Apple", 1.5, EYE, 0.0, 0.3, 0.3, 0.3)  # on +x
    assert (renderer.render(view([apple], camera=(0.0, EYE, 0.0, 90.0, 0.0))).instance[140:160, 140:160] == 0).all()
    assert (renderer.render(view([apple], camera=(0.0, EYE, 0.0, 0.0, 0.0))).instance == 0).sum() == 0
    f = renderer.render(view([apple], camera=(0.0, EYE, -1.0, 45.0, 0.0)))  # off-grid yaw: apple to the right
    cols = np.nonzero(f.instance == 0)[1]
    assert len(cols) and cols.mean() > 150


def test_small_objects_cover_fewer_pixels(renderer):
    def pixels(name, size):
        f = renderer.render(view([box(name, 0.0, 1.0, 1.5, *size)], camera=(0.0, EYE, 0.0, 0.0, 30.0)))
        return (f.instance == 0).sum()

    egg, apple, microwave, fridge = (pixels("Egg", (0.045, 0.06, 0.045)), pixels("Apple", (0.09, 0.09, 0.09)),
                                     pixels("Microwave", (0.6, 0.35, 0.4)), pixels("Fridge", (0.8, 1.85, 0.8)))
    assert 0 < egg < apple < microwave < fridge
    assert apple < microwave / 10


def _signature(renderer, name, seed):
    """Mean and spread of colour, silhouette fill and the 2 x 2 layout of colour of one class's box."""
    f = renderer.render(view([box(name, 0.0, 1.1, 1.2, 0.4, 0.4, 0.4, 30.0)], seeds=[seed],
                             camera=(0.0, EYE, 0.0, 0.0, 30.0)))
    m = f.instance == 0
    rows, cols = np.nonzero(m)
    px = f.rgb[rows, cols].astype(np.float64) / 255
    fill = m.sum() / ((np.ptp(rows) + 1) * (np.ptp(cols) + 1))  # box ~1, round shapes less
    top, left = rows < rows.mean(), cols < cols.mean()
    quads = [px[(top == a) & (left == b)].mean(0) for a in (0, 1) for b in (0, 1)]
    return np.concatenate([px.mean(0), px.std(0), [fill]] + quads)


def test_each_et_class_looks_different(renderer):
    """Every pair of the 82 E.T. classes differs (mean colour, texture spread, silhouette, colour histogram)
    by more than one instance of a class differs from another in seed and yaw, so pixels tell them apart."""
    import json
    from sim_bridge.render import VOCAB_PATH

    et = [n for n in json.loads(VOCAB_PATH.read_text())["object_classes"] if n != "None"]
    assert len(et) == 81 and all(n in CLS for n in et)
    sig = {n: [_signature(renderer, n, seed) for seed in (1, 2, 3)] for n in et}
    within = max(np.linalg.norm(a - b) for v in sig.values() for a, b in itertools.combinations(v, 2))
    centre = {n: np.mean(v, 0) for n, v in sig.items()}
    dist = {(a, b): np.linalg.norm(centre[a] - centre[b]) for a, b in itertools.combinations(et, 2)}
    closest = min(dist, key=dist.get)
    assert dist[closest] > within, f"{closest} look alike ({dist[closest]:.3f} apart, instances vary {within:.3f})"
    # nearest class centre classifies every rendered instance correctly
    for n, ss in sig.items():
        for s_ in ss:
            assert min(centre, key=lambda m: np.linalg.norm(centre[m] - s_)) == n


def test_instances_vary_within_a_class(renderer):
    frames = [renderer.render(view([box("Apple", 0.0, 1.2, 1.0, 0.3, 0.3, 0.3)], seeds=[s])) for s in range(4)]
    means = [f.rgb[f.instance == 0].mean(0) for f in frames]
    gaps = [np.abs(a - b).max() for a, b in itertools.combinations(means, 2)]
    assert min(gaps) > 0.1 and max(gaps) > 3  # every instance differs, some visibly


def test_palette_changes_walls_and_floor(renderer):
    a = renderer.render(view([], palette_seed=1)).rgb
    b = renderer.render(view([], palette_seed=2)).rgb
    assert np.abs(a[150, 150].astype(int) - b[150, 150]).max() > 5  # wall
    assert np.abs(a.astype(int)[250:].mean((0, 1)) - b[250:].mean((0, 1))).max() > 5  # floor


def test_moving_a_box_updates_the_frame(renderer):
    cab = box("Cabinet", 0.0, 0.5, 2.0, 1.0, 1.0, 0.5)
    apple = box("Apple", -0.5, 1.3, 1.5, 0.2, 0.2, 0.2)
    moved = box("Apple", 0.5, 1.3, 1.5, 0.2, 0.2, 0.2)
    f1 = renderer.render(view([cab, apple], static_count=1))
    f2 = renderer.render(view([cab, moved], static_count=1))
    c1, c2 = (np.nonzero(f.instance == 1)[1].mean() for f in (f1, f2))
    assert c2 > c1 + 30
    assert (f1.instance == 0).sum() > 0 and (f2.instance == 0).sum() > 0


def test_history_does_not_change_the_picture():
    """Movable boxes are cached while at rest and redrawn while they move; every frame of a sequence
    (an apple carried about, then put down) equals a fresh renderer's frame of the same view."""
    cab = box("Cabinet", 0.0, 0.5, 2.0, 1.0, 1.0, 0.5)
    r = Renderer()
    cams = [(0.0, EYE, 0.0, 0.0, 30.0), (0.0, EYE, 0.25, 0.0, 30.0), (0.0, EYE, 0.25, 0.0, 30.0),
            (0.0, EYE, 0.0, 0.0, 30.0), (0.0, EYE, 0.0, 0.0, 15.0), (0.0, EYE, 0.0, 0.0, 30.0)]
    apples = [0.0, 0.1, 0.3, 0.3, 0.3, -0.2]
    for cam, ax in zip(cams, apples):
        rows = [cab, box("Apple", ax, 1.1, cam[2] + 0.8, 0.15, 0.15, 0.15), box("Bowl", -0.4, 1.07, 1.7, 0.2, 0.1, 0.2)]
        got = r.render(view(rows, camera=cam, static_count=1))
        want = Renderer().render(view(rows, camera=cam, static_count=1))
        assert np.array_equal(got.instance, want.instance) and np.array_equal(got.rgb, want.rgb)
        assert np.allclose(got.depth, want.depth)
        assert (got.instance == 1).sum() > 50


def test_seg_colors(renderer):
    colors = np.array([[10, 20, 30], [200, 100, 50]], np.uint8)
    v = view([box("Apple", -0.3, 1.4, 1.5, 0.3, 0.3, 0.3), box("Bowl", 0.3, 1.4, 1.5, 0.3, 0.2, 0.3)])
    f = renderer.render(v, colors=colors)
    for k in (0, 1):
        assert (f.seg[f.instance == k] == colors[k]).all()
    assert (f.seg[f.instance == -1] == 0).all()


def test_camera_next_to_big_box(renderer):
    """A counter the camera stands over and beside (it crosses the near plane) still occludes correctly."""
    counter = box("CounterTop", 0.0, 0.45, 1.0, 3.0, 0.9, 2.4)  # from z = -0.2 (behind the eye) to 2.2
    apple = box("Apple", 0.0, 0.4, 1.5, 0.2, 0.2, 0.2)  # inside the counter: never seen
    f = renderer.render(view([counter, apple], camera=(0.0, EYE, 0.0, 0.0, 60.0)))
    assert (f.instance == 0).sum() > 20000 and (f.instance == 1).sum() == 0


def inside(rects, x, z):
    return any(r[0] <= x <= r[2] and r[1] <= z <= r[3] for r in rects)


def test_room_from_cells_l_shape():
    cells = [(x * 0.25, z * 0.25) for x in range(12) for z in range(12) if not (x > 6 and z > 6)]
    room = Room.from_cells(cells, margin=0.5)
    assert room.x0 == pytest.approx(-0.5) and room.x1 == pytest.approx(2.75 + 0.5)
    # the missing corner is wall from one step beyond the last reachable cells (x = 1.5, z = 1.5)
    assert inside(room.blocks, 1.8, 1.8) and inside(room.blocks, 3.0, 3.0)
    assert not inside(room.blocks, 1.7, 2.5) and not inside(room.blocks, 2.5, 1.7)
    assert room.blocks[:, 2].max() <= room.x1 + 1e-6 and room.blocks[:, 3].max() <= room.z1 + 1e-6
    full = Room.from_cells([(x * 0.25, z * 0.25) for x in range(12) for z in range(12)], margin=0.25)
    assert len(full.blocks) == 0


def test_room_from_cells_keeps_objects_and_fills_under_floating_boxes():
    cells = [(x * 0.25, z * 0.25) for x in range(8) for z in range(4)]
    # a 3 cm countertop slab at 0.9 m beyond the far edge, a table reaching the floor beside it
    boxes = np.array([[0.5, 0.885, 1.75, 1.0, 0.03, 0.5, 0.0, 0], [1.5, 0.4, 1.75, 0.5, 0.8, 0.5, 0.0, 0]])
    room = Room.from_cells(cells, boxes=boxes, keep=[(-0.75, 0.25)], margin=1.0)
    assert inside(room.plinths, 0.5, 1.75) and room.plinths[:, 4].max() == pytest.approx(0.87)
    assert not inside(room.plinths, 1.5, 1.75) and not inside(room.blocks, 1.5, 1.75)
    assert not inside(room.blocks, -0.75, 0.25)  # an object rests there
    assert inside(room.blocks, 0.75, -0.6) and not inside(room.blocks, 0.75, -0.2)


def test_a_fixture_over_the_walkable_floor_is_drawn_without_it():
    lo, hi = np.array([0.0, 0.9, 0.0]), np.array([1.0, 0.95, 1.0])  # cells 0..4 on each axis
    assert _off_the_floor(lo, hi, {(9, 9), (4, 5)}) == [(lo, hi)]  # touches no reachable centre: whole
    reach = {(i, j) for i in range(1, 5) for j in range(1, 5)}  # an L of worktop along x = 0 and z = 0
    parts = _off_the_floor(lo, hi, reach)
    area = sum((h[0] - l[0]) * (h[2] - l[2]) for l, h in parts)
    assert area == pytest.approx(1.0 - 0.875 ** 2)
    for l, h in parts:
        assert (l[1], h[1]) == (0.9, 0.95)
        assert not any(l[0] < i * 0.25 < h[0] and l[2] < j * 0.25 < h[2] for i, j in reach)



def test_an_open_drawer_is_pulled_out_over_the_floor():
    """It slides out over the cells the agent stands on (as on THOR) instead of being cut away with them."""
    drawer = SimpleNamespace(lo=np.array([0.0, 0.1, 0.9]), hi=np.array([0.5, 0.3, 1.4]), type="Drawer",
                             enclosed=True, interaction_pose=(0.25, 0.25, 0.0, 30.0), p={"openable": True})
    reach = {(i, j) for i in range(-2, 4) for j in range(-2, 4)}  # the floor up to z = 0.875, in front of it
    (closed,) = _drawn_parts(drawer, False, reach, [])
    (pulled,) = _drawn_parts(drawer, True, reach, [])
    assert np.allclose(closed[0], drawer.lo) and np.allclose(closed[1], drawer.hi)
    assert np.allclose(pulled[0] - closed[0], [0.0, 0.0, -DRAWER_PULL * 0.5])
    assert np.allclose(pulled[1] - closed[1], [0.0, 0.0, -DRAWER_PULL * 0.5])

def test_in_view():
    r = Renderer()
    inside = r.in_view((0.0, EYE, 0.0, 0.0, 0.0), [[0.0, EYE, 1.0], [0.0, EYE, -1.0], [3.0, EYE, 1.0]])
    assert inside.tolist() == [True, False, False]


def test_backend_choice(monkeypatch, backend):
    assert Renderer().backend == backend
    with pytest.raises(ValueError, match="backend 'gpu'"):
        Renderer(backend="gpu")
    monkeypatch.setattr(render, "_native", None)
    with pytest.raises(ImportError, match="pip install"):
        Renderer(backend="native")


# ---- native vs numpy -----------------------------------------------------------------------------
def parity_views():
    """Views covering every path of the drawing code: a kitchen walk (on-grid and off-grid yaws, every
    horizon, the three floor finishes), each class at several yaws seen from above, below and inside its
    slabs, L-shaped rooms, boxes crossing the near plane and the camera inside primitives."""
    boxes, seeds, s, room, cells = synthetic_kitchen(0)
    out = [RenderView(boxes, seeds, s, room, k % 8, cam) for k, cam in enumerate(random_walk(cells, 40, seed=2))]
    out += [RenderView(boxes, seeds, s, room, k, (0.3 - 0.2 * k, EYE, 0.2, yaw, hor))
            for k, (yaw, hor) in enumerate([(45.0, 30.0), (135.0, -15.0), (200.5, 60.0), (300.0, 0.0), (10.0, 45.0)])]
    walled = Room(-3.0, 3.0, -3.0, 3.0, 2.6, blocks=np.array([[-3.0, 2.0, -1.5, 3.0], [1.0, -3.0, 3.0, -2.2]], np.float32))
    names = [n for n in NAMES if n in render.STYLES] + ["AppleSliced", "EggCracked", "NoSuchThing"]
    names = [n for n in names if n in CLS]
    for k in range(0, len(names), 10):  # a row of ten classes, yaws 0 .. 135, sizes of a small appliance
        rows = [box(n, -1.35 + 0.3 * i, 0.9 + 0.25 * (i % 3), 1.6, 0.22, 0.3, 0.16, 15.0 * i)
                for i, n in enumerate(names[k:k + 10])]
        for cam in [(0.0, EYE, 0.0, 0.0, 30.0), (0.0, 0.5, 0.0, 0.0, -30.0), (-1.0, EYE, 1.6, 90.0, 0.0),
                    (0.2, 1.0, 0.9, 0.0, 15.0)]:
            out.append(view(rows, camera=cam, room=walled, seeds=np.arange(len(rows)) * 7 + k))
    counter = box("CounterTop", 0.0, 0.45, 1.0, 3.0, 0.9, 2.4)
    inside = [box("Apple", 0.0, EYE, 0.1, 0.6, 0.6, 0.6), box("Pot", 0.5, EYE, 0.0, 1.4, 0.6, 1.4),
              box("Pen", 0.0, EYE, 0.0, 1.5, 0.1, 0.1), box("Fridge", 0.0, EYE, 0.0, 0.4, 0.4, 0.4)]
    out += [view([counter, box("Apple", 0.0, 0.4, 1.5, 0.2, 0.2, 0.2)], camera=(0.0, EYE, 0.0, 0.0, 60.0))]
    out += [view([b, box("Chair", 0.3, 0.47, 1.2, 0.45, 0.94, 0.45, 30.0)], camera=(0.0, EYE, 0.0, 0.0, 30.0))
            for b in inside]
    return out


def assert_same(a, b, what):
    """Frames a and b identical, pixel for pixel and bit for bit."""
    for k in ("rgb", "instance", "depth"):
        x, y = getattr(a, k), getattr(b, k)
        if k == "depth":
            x, y = x.view(np.uint32), y.view(np.uint32)
        diff = x != y
        assert not diff.any(), f"{k} differs on {diff.reshape(diff.shape[0], diff.shape[1], -1).any(2).sum()} pixels: {what}"


def _parity(views, colors=None):
    native, numpy = Renderer(backend="native"), Renderer(backend="numpy")
    for v in views:
        a, b = native.render(v, colors=colors), numpy.render(v, colors=colors)
        assert_same(a, b, f"camera {v.camera}, {len(v.boxes)} boxes")
        if colors is not None:
            assert np.array_equal(a.seg, b.seg)


@pytest.fixture
def native_only(backend):
    if backend != "native":
        pytest.skip("native vs numpy: run once, with the native backend")


def test_native_matches_numpy(native_only):
    views = parity_views()
    _parity(views)
    colors = np.random.default_rng(0).integers(0, 256, (len(views[0].boxes), 3)).astype(np.uint8)
    _parity(views[:5], colors=colors)


def _controller_views(monkeypatch, make, scenes, steps):
    """The RenderViews sim_bridge.Controller draws while `make()`'s controller walks each scene."""
    seen = []
    real = Renderer.render

    def record(self, v, *a, **k):
        seen.append(v)
        return real(self, v, *a, **k)

    monkeypatch.setattr(Renderer, "render", record)
    rng = np.random.default_rng(1)
    names = ["MoveAhead"] * 6 + ["RotateLeft", "RotateRight", "LookUp", "LookDown"]
    c = make()
    for scene in scenes:
        c.reset(scene)
        c.step(dict(action="Initialize", gridSize=0.25))
        for _ in range(steps):
            c.step(dict(action=names[rng.integers(len(names))])).frame
    monkeypatch.setattr(Renderer, "render", real)
    assert len(seen) > len(scenes) * steps // 2
    return seen


def test_native_matches_numpy_in_procedural_scenes(native_only, monkeypatch):
    from sim_bridge import Controller

    def make():
        c = Controller(scene_source="procedural")
        c.start()
        return c

    _parity(_controller_views(monkeypatch, make, ["FloorPlan1", "FloorPlan7", "FloorPlan201", "FloorPlan305",
                                                  "FloorPlan418"], 25))


def test_native_matches_numpy_on_alfred_expert_steps(native_only, monkeypatch, alfred_root):
    """ALFRED kitchens and a living room: the scene restore, then the expert's own actions."""
    import json

    from sim_bridge import Controller, alfred_layouts, bench, replay

    views, real = [], Renderer.render
    monkeypatch.setattr(Renderer, "render", lambda self, v, *a, **k: views.append(v) or real(self, v, *a, **k))
    c = Controller(scene_source="alfred", alfred_root=str(alfred_root))
    c.start()
    for n in (1, 5, 201):
        paths = alfred_layouts.trajectories(alfred_root, n)[:1]
        for path in paths:
            traj = json.loads(path.read_text())
            replay.restore(c, traj["scene"])
            for make in itertools.islice(bench._actions(traj), 40):
                c.step(make(c)).frame
    monkeypatch.setattr(Renderer, "render", real)
    if not views:
        pytest.skip("no ALFRED train trajectories for floor plans 1, 5, 201")
    _parity(views)


def test_native_overlay_matches_numpy(native_only):
    """The silhouettes of hidden objects drawn over a frame's instance map: random maps, objects of several
    rows, some wholly covered (kept) and the room (-1) covered entirely (drawn over)."""
    rng = np.random.default_rng(3)
    for n_rows in (1, 5, 40):
        owner = np.concatenate([np.sort(rng.integers(0, max(1, n_rows // 2), n_rows)), [n_rows]]).astype(np.int64)
        for _ in range(20):
            instance = rng.integers(-1, n_rows, (30, 40)).astype(np.int32)
            over = np.where(rng.random((30, 40)) < rng.random(), rng.integers(0, n_rows, (30, 40)), -1).astype(np.int32)
            if rng.random() < 0.3:  # one object wholly covered
                over[instance == instance[0, 0]] = 0
            a, b = render.overlay(instance, over, owner, "native"), render.overlay(instance, over, owner, "numpy")
            assert a.dtype == b.dtype and np.array_equal(a, b)
    with pytest.raises(ValueError, match="outside"):
        render._native.overlay(np.full((2, 2), 7, np.int32), np.zeros((2, 2), np.int32), np.arange(3, dtype=np.int64))


def test_native_rejects_bad_input(native_only):
    h = w = 4
    img, ids, z = np.zeros((h, w), np.uint32), np.zeros((h, w), np.int16), np.ones((h, w), np.float32)
    d = [np.ones((h, 1), np.float32), np.ones((h, 1), np.float32), np.ones((1, w), np.float32)]
    no = np.zeros(0, np.int64)
    with pytest.raises(ValueError, match="primitive table"):
        render._native.draw(np.zeros((1, 5)), no, np.zeros((0, 4), np.int64), np.zeros(0), *d, (0.0, 0.0, 0.0), img, ids, z)
    with pytest.raises(ValueError, match="outside the table"):
        render._native.draw(np.zeros((1, 111)), np.array([3]), np.array([[0, 1, 0, 1]]), np.zeros(1), *d,
                            (0.0, 0.0, 0.0), img, ids, z)
    with pytest.raises(ValueError, match="does not broadcast"):
        render._native.room(np.ones((3, 1), np.float32), d[1], d[2], (0.0, 0.0, 0.0), (0.0,) * 6, 0,
                            np.zeros(8, np.uint32), img, ids, z)
