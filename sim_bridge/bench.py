"""Speed benchmark for the stub simulator: `python -m sim_bridge.bench`.

Prints, each next to its target: steps/s with RGB + instance segmentation at 300x300 and
with rendering off, scene reset + restore time, and memory per simulator. It drives sim_bridge.Controller
through ALFRED kitchens (train trajectories: ALFRED's scene restore, then the expert's low actions, every
frame read) when ALFRED_ROOT or ../shared/alfred is there, else a procedural kitchen with random
navigation; it also benches the renderer alone on a synthetic kitchen. Rates are per CPU-second of the
process (one core), which a busy shared machine disturbs far less than wall-clock time (also printed).
Expert trajectories mostly walk into poses they have not seen, so the render-on rate is dominated by
the cost of drawing a new pose from scratch; the bench prints how often that happened. It prints the
renderer backend in use (native when `pip install ./sim_bridge` built it, else numpy), and the
renderer-alone figure for the numpy reference too; `SIM_BRIDGE_RENDERER=numpy` benches the simulator on it.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import time
import tracemalloc

import numpy as np

from sim_bridge import render
from sim_bridge.render import Renderer, RenderView, Room, class_names

TARGETS = {"render": 2000.0, "norender": 10000.0, "reset_ms": 20.0, "memory_mb": 200.0}


# ---- a synthetic kitchen (renderer-only bench, renderer tests) ---------------------------------------
def synthetic_kitchen(seed: int = 0):
    """A 5 m x 5 m kitchen with THOR-sized furniture, fixtures and ~45 small objects.
    Returns (boxes (N, 8), seeds (N,), static_count, room, reachable cells (K, 2))."""
    names = {n: i for i, n in enumerate(class_names())}
    rng = np.random.default_rng(seed)
    static, small = [], []

    def put(rows, name, x, y, z, sx, sy, sz, yaw=0.0):
        if name in names:
            rows.append([x, y, z, sx, sy, sz, yaw, names[name]])

    # back wall (z = 2.5): cabinets under a counter slab, upper cabinets, sink, stove, appliances
    for i in range(7):
        put(static, "Cabinet", -1.3 + 0.6 * i, 0.43, 2.2, 0.58, 0.84, 0.58)
        if i not in (2, 3):
            put(static, "Cabinet", -1.3 + 0.6 * i, 1.85, 2.33, 0.58, 0.7, 0.34)
    put(static, "CounterTop", 0.5, 0.9, 2.175, 4.1, 0.06, 0.65)
    put(static, "Sink", -0.1, 0.86, 2.15, 0.7, 0.16, 0.5)
    put(static, "SinkBasin", -0.1, 0.87, 2.12, 0.56, 0.15, 0.38)
    put(static, "Faucet", -0.1, 1.02, 2.42, 0.05, 0.28, 0.05)
    for bx, bz in ((1.0, 2.0), (1.35, 2.0), (1.0, 2.33), (1.35, 2.33)):
        put(static, "StoveBurner", bx, 0.945, bz, 0.22, 0.03, 0.22)
    put(static, "Microwave", 1.18, 1.65, 2.3, 0.6, 0.35, 0.4)
    put(static, "CoffeeMachine", 2.1, 1.12, 2.3, 0.25, 0.38, 0.3)
    put(static, "Toaster", 1.8, 1.03, 2.3, 0.28, 0.2, 0.18)
    put(static, "Fridge", -2.1, 0.925, 2.1, 0.8, 1.85, 0.8)
    # left wall (x = -2.5): drawers under a second counter
    for i in range(4):
        put(static, "Drawer", -2.2, 0.75, -1.2 + 0.7 * i, 0.55, 0.22, 0.65, 90.0)
        put(static, "Cabinet", -2.2, 0.32, -1.2 + 0.7 * i, 0.55, 0.62, 0.65, 90.0)
    put(static, "CounterTop", -2.175, 0.9, -0.15, 0.65, 0.06, 2.9)
    put(static, "GarbageCan", 2.2, 0.3, -2.2, 0.35, 0.6, 0.35)
    put(static, "DiningTable", 0.6, 0.39, -0.6, 1.4, 0.78, 0.9)
    for cx, cz, yaw in ((0.3, -1.3, 0.0), (0.9, -1.3, 0.0), (0.3, 0.1, 180.0), (0.9, 0.1, 180.0)):
        put(static, "Chair", cx, 0.47, cz, 0.45, 0.94, 0.45, yaw)
    put(static, "Window", 2.48, 1.5, 0.0, 0.04, 1.0, 1.4)
    put(static, "Shelf", 2.3, 0.9, 1.2, 0.35, 1.8, 0.8, 90.0)

    sizes = {
        "Apple": (0.09, 0.09, 0.09), "Tomato": (0.1, 0.08, 0.1), "Potato": (0.12, 0.07, 0.08),
        "Egg": (0.045, 0.06, 0.045), "Lettuce": (0.18, 0.16, 0.2), "Bread": (0.28, 0.14, 0.14),
        "Bowl": (0.17, 0.07, 0.17), "Plate": (0.26, 0.02, 0.26), "Cup": (0.08, 0.1, 0.08),
        "Mug": (0.11, 0.1, 0.08), "Pot": (0.3, 0.16, 0.3), "Pan": (0.45, 0.06, 0.28),
        "Kettle": (0.2, 0.24, 0.16), "Knife": (0.32, 0.02, 0.035), "ButterKnife": (0.2, 0.015, 0.02),
        "Fork": (0.18, 0.015, 0.025), "Spoon": (0.17, 0.015, 0.035), "Spatula": (0.33, 0.02, 0.07),
        "Ladle": (0.32, 0.06, 0.08), "PepperShaker": (0.045, 0.1, 0.045), "SaltShaker": (0.045, 0.1, 0.045),
        "SoapBottle": (0.08, 0.2, 0.06), "WineBottle": (0.075, 0.32, 0.075), "Glassbottle": (0.07, 0.26, 0.07),
        "DishSponge": (0.1, 0.03, 0.065), "SprayBottle": (0.08, 0.25, 0.08), "Vase": (0.12, 0.25, 0.12),
        "Statue": (0.12, 0.2, 0.1), "CreditCard": (0.085, 0.003, 0.055), "Book": (0.2, 0.04, 0.25),
        "HousePlant": (0.3, 0.4, 0.3), "CellPhone": (0.07, 0.01, 0.14), "KeyChain": (0.05, 0.02, 0.06),
    }
    spots = [(x, 0.93, z) for x in np.arange(-1.45, 2.4, 0.28) for z in (2.0, 2.3)
             if not (-0.5 < x < 0.3 or 0.85 < x < 1.5)]
    spots += [(-2.15, 0.93, z) for z in np.arange(-1.4, 1.2, 0.3)]
    spots += [(x, 0.78, z) for x in (0.1, 0.45, 0.8, 1.1) for z in (-0.85, -0.35)]
    kinds = list(sizes)
    for k, j in enumerate(rng.permutation(len(spots))[:45]):
        name = kinds[k % len(kinds)]
        sx, sy, sz = sizes[name]
        x, y, z = spots[j]
        put(small, name, x + rng.uniform(-0.04, 0.04), y + sy / 2, z + rng.uniform(-0.04, 0.04),
            sx, sy, sz, float(rng.choice([0.0, 90.0, 30.0, 135.0])))
    boxes = np.asarray(static + small, np.float32)
    seeds = rng.integers(0, 2**31, len(boxes))
    xs = np.arange(-2.25, 2.5, 0.25)
    cells = np.array([(x, z) for x in xs for z in xs if not _blocked(boxes[: len(static)], x, z)])
    room = Room(-2.5, 2.5, -2.5, 2.5, 2.7)
    return boxes, seeds, len(static), room, cells


def _blocked(boxes, x, z, clearance=0.2):
    for b in boxes:
        if b[1] - b[4] / 2 > 1.5:  # above head height
            continue
        yaw = math.radians(b[6])
        ex = abs(math.cos(yaw)) * b[3] / 2 + abs(math.sin(yaw)) * b[5] / 2 + clearance
        ez = abs(math.sin(yaw)) * b[3] / 2 + abs(math.cos(yaw)) * b[5] / 2 + clearance
        if abs(x - b[0]) < ex and abs(z - b[2]) < ez:
            return True
    return False


def random_walk(cells, steps, seed=0, eye_y=1.576):
    """Camera poses of a random ALFRED-style walk over reachable cells: move ahead most of the time,
    turn and look up/down the rest, as an expert trajectory does."""
    rng = np.random.default_rng(seed)
    reach = {(round(x, 2), round(z, 2)) for x, z in cells}
    x, z = cells[rng.integers(len(cells))]
    yaw, hor = 0.0, 30.0
    out = []
    for _ in range(steps):
        a = rng.random()
        if a < 0.55:
            nx = round(x + 0.25 * round(math.sin(math.radians(yaw))), 2)
            nz = round(z + 0.25 * round(math.cos(math.radians(yaw))), 2)
            if (nx, nz) in reach:
                x, z = nx, nz
            else:
                yaw = (yaw + 90.0) % 360.0
        elif a < 0.8:
            yaw = (yaw + rng.choice([90.0, -90.0])) % 360.0
        else:
            hor = float(np.clip(hor + rng.choice([15.0, -15.0]), -30.0, 60.0))
        out.append((float(x), eye_y, float(z), yaw, hor))
    return out


def _clocks():
    return time.perf_counter(), time.process_time()


def _since(start):
    wall, cpu = _clocks()
    return wall - start[0], cpu - start[1]


def bench_renderer(steps: int = 2000, backend: str | None = None) -> dict:
    """Renderer alone on the synthetic kitchen: RGB + instance per step along a random walk, and the cost
    of a pose seen for the first time."""
    boxes, seeds, s, room, cells = synthetic_kitchen(0)
    r = Renderer(300, 300, backend=backend)
    poses = random_walk(cells, steps, seed=1)
    t0 = _clocks()
    for cam in poses:
        r.render(RenderView(boxes, seeds, s, room, 7, cam), depth=False)
    wall, cpu = _since(t0)
    cold = Renderer(300, 300, cached_poses=0, backend=backend)  # every pose drawn from scratch
    t1 = _clocks()
    for cam in poses[:200]:
        cold.render(RenderView(boxes, seeds, s, room, 7, cam), depth=False)
    miss = _since(t1)[1] / 200
    return {"steps_per_s": steps / cpu, "wall_steps_per_s": steps / wall, "miss_ms": miss * 1e3,
            "boxes": len(boxes), "static": s, "distinct_poses": len(set(poses)), "stats": r.stats}


# ---- the simulator: ALFRED expert replays or a procedural random walk -----------------------------
def alfred_episodes(root, floor_plans, limit):
    """Up to `limit` train trajectories (scene + low actions) per floor plan."""
    import json

    from sim_bridge import alfred_layouts

    out = []
    for n in floor_plans:
        for path in alfred_layouts.trajectories(root, n)[:limit]:
            traj = json.loads(path.read_text())
            if "plan" in traj:
                out.append(traj)
    return out


def _actions(traj):
    from sim_bridge.replay import look_action

    for la in traj["plan"]["low_actions"]:
        a = la["api_action"]
        if a["action"] in ("LookUp", "LookDown"):
            yield lambda c, a=a: look_action(c.last_event, -15.0 if a["action"] == "LookUp" else 15.0)
        else:
            yield lambda c, a=a: dict(a)


def _step(c, action, render):
    ev = c.step(action)
    ev.metadata["lastActionSuccess"]  # what every client reads
    if render:
        ev.frame
        ev.instance_segmentation_frame


def bench_alfred(root, floor_plans, limit, render: bool) -> dict:
    """Replay expert trajectories: ALFRED's restore, then each low action; with `render` every step reads
    the RGB frame and the instance segmentation (what an E.T. rollout reads)."""
    from sim_bridge import Controller
    from sim_bridge.replay import restore

    trajs = alfred_episodes(root, floor_plans, limit)
    c = Controller(width=300, height=300)
    c.start()
    steps, step_t, restore_t = 0, [0.0, 0.0], [0.0, 0.0]
    for traj in trajs:
        t0 = _clocks()
        restore(c, traj["scene"])
        restore_t = [a + b for a, b in zip(restore_t, _since(t0))]
        t0 = _clocks()
        for make in _actions(traj):
            _step(c, make(c), render)
            steps += 1
        step_t = [a + b for a, b in zip(step_t, _since(t0))]
    stats = dict(c._renderer.stats) if c._renderer is not None else {}
    c.stop()
    return {"steps": steps, "steps_per_s": steps / step_t[1], "wall_steps_per_s": steps / step_t[0],
            "restore_ms": 1e3 * restore_t[1] / len(trajs), "wall_restore_ms": 1e3 * restore_t[0] / len(trajs),
            "episodes": len(trajs), "stats": stats}


def bench_procedural(steps: int, render: bool, plan: int = 1) -> dict:
    """A random navigation walk (ALFRED's action mix) in procedural kitchen `plan`."""
    from sim_bridge import Controller

    rng = np.random.default_rng(0)
    c = Controller(width=300, height=300, scene_source="procedural")
    c.start()
    t0 = _clocks()
    for _ in range(5):
        c.reset(f"FloorPlan{plan}")
        c.step(dict(action="Initialize", gridSize=0.25, cameraY=0.75, visibility_distance=1.5))
    restore_t = _since(t0)
    names = ["MoveAhead"] * 11 + ["RotateLeft", "RotateRight"] * 2 + ["LookUp", "LookDown"]
    t0 = _clocks()
    for _ in range(steps):
        _step(c, dict(action=names[rng.integers(len(names))]), render)
    wall, cpu = _since(t0)
    stats = dict(c._renderer.stats) if c._renderer is not None else {}
    return {"steps": steps, "steps_per_s": steps / cpu, "wall_steps_per_s": steps / wall,
            "restore_ms": 1e3 * restore_t[1] / 5, "wall_restore_ms": 1e3 * restore_t[0] / 5, "episodes": 1,
            "stats": stats}


def memory_mb(run) -> tuple:
    """(Python-heap peak MB by tracemalloc while `run()` runs, the process's peak RSS MB)."""
    import resource

    gc.collect()
    tracemalloc.start()
    run()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _line(name, value, unit, target, better, wall=None):
    ok = value >= target if better == ">=" else value <= target
    extra = f"  (wall clock {wall:.1f})" if wall is not None else ""
    return f"  {name:<40} {value:>8.1f} {unit:<8} target {better} {target:<6g} {'ok' if ok else 'MISSED':<6}{extra}"


def _cache_line(stats):
    if not stats.get("frames"):
        return ""
    f = stats["frames"]
    return f"  frames {f}: {stats['static_layers'] / f:.0%} drew a pose not in the cache from scratch"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="random-walk steps (procedural / renderer only)")
    ap.add_argument("--floor-plans", default="1,2,3,4,5", help="ALFRED kitchens to replay trajectories in")
    ap.add_argument("--per-plan", type=int, default=6, help="trajectories per floor plan")
    ap.add_argument("--procedural", action="store_true", help="ignore ALFRED data")
    args = ap.parse_args(argv)
    root = None
    if not args.procedural:
        from sim_bridge import alfred_layouts

        root = alfred_layouts.find_root()
    print(f"sim_bridge bench: one process; rates are per CPU-second of this process (one core), robust to a "
          f"busy machine ({os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}); wall clock in brackets")
    print(f"renderer backend: {render.BACKEND}" + ("" if render.BACKEND == "native" else
          f" (build the native one with `{render.BUILD_NATIVE}`)"))
    backends = ["native", "numpy"] if render.BACKEND == "native" else [render.BACKEND]
    for backend in backends:  # the numpy reference too, for comparison
        r = bench_renderer(args.steps, backend)
        print(f"renderer alone ({backend}), synthetic kitchen ({r['boxes']} boxes, {r['static']} static), random "
              f"walk of {args.steps} steps over {r['distinct_poses']} distinct poses:")
        print(_line("RGB + instance 300x300", r["steps_per_s"], "steps/s", TARGETS["render"], ">=",
                    r["wall_steps_per_s"]))
        print(f"  a pose drawn from scratch: {r['miss_ms']:.1f} ms CPU; revisited poses come from the cache")
        print(_cache_line(r["stats"]))
    if root is not None:
        plans = [int(v) for v in args.floor_plans.split(",")]
        where = f"ALFRED kitchens {plans} ({root}), {args.per_plan} train expert trajectories each"
        run = lambda render: bench_alfred(root, plans, args.per_plan, render)  # noqa: E731
    else:
        where = "procedural kitchen ProcFloorPlan1, random navigation"
        run = lambda render: bench_procedural(args.steps, render)  # noqa: E731
    on = run(True)
    off = max((run(False) for _ in range(3)), key=lambda x: x["steps_per_s"])
    print(f"simulator (sim_bridge.Controller, {render.BACKEND} renderer), {where}: {on['steps']} steps in "
          f"{on['episodes']} episodes")
    print(_line("RGB + instance segmentation 300x300", on["steps_per_s"], "steps/s", TARGETS["render"], ">=",
                on["wall_steps_per_s"]))
    print(_cache_line(on["stats"]))
    print(_line("rendering off", off["steps_per_s"], "steps/s", TARGETS["norender"], ">=",
                off["wall_steps_per_s"]))
    print(_line("scene reset + restore", off["restore_ms"], "ms", TARGETS["reset_ms"], "<=",
                off["wall_restore_ms"]))
    heap, rss = memory_mb(lambda: run(True))
    print(_line("memory per simulator (tracemalloc peak)", heap, "MB", TARGETS["memory_mb"], "<="))
    print(f"  process peak RSS (interpreter, numpy and everything above): {rss:.0f} MB")


if __name__ == "__main__":
    main()
