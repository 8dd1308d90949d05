"""ALFRED floor plans: restore from every full sample, expert replay, ids, initial containment (needs data)."""

import json

import pytest

from sim_bridge import Controller, constants as C, replay


def samples(root):
    paths = sorted((root / "full_samples").glob("**/traj_data.json"))
    if not paths:
        pytest.skip(f"no full_samples under {root}")
    return paths


@pytest.fixture(scope="module")
def alfred_ctl(alfred_root):
    c = Controller(scene_source="alfred", alfred_root=str(alfred_root))
    c.start(x_display="0", player_screen_height=300, player_screen_width=300)
    return c


def test_restore_every_full_sample(alfred_root, alfred_ctl):
    for path in samples(alfred_root):
        traj = json.loads(path.read_text())
        evs = replay.restore(alfred_ctl, traj["scene"])
        assert all(e.metadata["lastActionSuccess"] for e in evs), (path, [e.metadata["errorMessage"] for e in evs])
        m = evs[-1].metadata
        ids = {o["objectId"] for o in m["objects"]}
        for p in traj["scene"]["object_poses"]:
            assert C.object_id(p["objectName"].split("_")[0], *(p["position"][a] for a in "xyz")) in ids
        a = m["agent"]
        ia = traj["scene"]["init_action"]
        assert (a["position"]["x"], a["position"]["z"], a["rotation"]["y"], a["cameraHorizon"]) == \
            (ia["x"], ia["z"], ia["rotation"], ia["horizon"])
        assert evs[-1].pose_discrete[:2] == (int(ia["x"] / 0.25), int(ia["z"] / 0.25))


def test_expert_replay_of_full_samples(alfred_root, alfred_ctl):
    for path in samples(alfred_root):
        assert replay.replay(alfred_ctl, json.loads(path.read_text())) is None, path


def test_spoon_already_in_cup(alfred_root, alfred_ctl):
    hits = sorted((alfred_root / "data/json_2.1.0/valid_seen").glob(
        "*Spoon-Cup-SinkBasin-6/trial_T20190907_054459_336922/traj_data.json"))
    if not hits:
        pytest.skip("valid_seen trajectory Spoon-Cup-SinkBasin-6/trial_T20190907_054459_336922 not in the data")
    traj = json.loads(hits[0].read_text())
    m = replay.restore(alfred_ctl, traj["scene"])[-1].metadata
    cups = [o for o in m["objects"] if o["objectType"] == "Cup"]
    spoons = {o["objectId"] for o in m["objects"] if o["objectType"] == "Spoon"}
    assert any(spoons & set(c["receptacleObjectIds"]) for c in cups)


def test_ids_format_coordinates_as_unity_does():
    assert C.object_id("Knife", -0.0037, 0.79, 6.54) == "Knife|00.00|+00.79|+06.54"  # negative zero: no sign
    assert C.object_id("Knife", 0.0004, -1.2, 0.0) == "Knife|+00.00|-01.20|+00.00"
    assert C.object_id("Cloth", 0.705, -0.235, 0.166) == "Cloth|+00.71|-00.24|+00.17"  # halves away from zero


def test_every_pickup_id_of_the_valid_splits_comes_from_the_poses(alfred_root):
    from sim_bridge.scene import pickupable_id
    n = 0
    for split in ("valid_seen", "valid_unseen"):
        for path in (alfred_root / "data/json_2.1.0" / split).glob("*/*/traj_data.json"):
            traj = json.loads(path.read_text())
            ids = {pickupable_id(p["objectName"], p["position"]) for p in traj["scene"]["object_poses"]}
            for la in traj["plan"]["low_actions"]:
                a = la["api_action"]
                if a["action"] == "PickupObject" and a["objectId"].count("|") == 3:
                    assert a["objectId"] in ids, (path, a["objectId"])
                    n += 1
    assert n > 500


def test_alfred_floor_plans_load_with_receptacles(alfred_root):
    c = Controller(scene_source="alfred", alfred_root=str(alfred_root))
    for n in (1, 10, 219, 308, 424):
        m = c.reset(f"FloorPlan{n}").metadata
        assert any(o["receptacle"] for o in m["objects"]), n
        assert c.step(action="GetReachablePositions").metadata["actionReturn"]


HEADINGS = ((0, (0, 1)), (90, (1, 0)), (180, (0, -1)), (270, (-1, 0)))  # rotation, the grid step it faces


def cell_poses(ctl, plans, stride=1):
    """(plan, reachable cells, ix, iz, rotation, dx, dz) at every stride-th reachable cell of each plan, facing
    each heading."""
    for n in plans:
        ctl.reset(f"FloorPlan{n}")
        cells = ctl.step(action="GetReachablePositions").metadata["actionReturn"]
        reach = {(round(p["x"] / C.GRID_SIZE), round(p["z"] / C.GRID_SIZE)) for p in cells}
        for ix, iz in sorted(reach)[::stride]:
            for rot, (dx, dz) in HEADINGS:
                yield n, reach, ix, iz, rot, dx, dz


def look(ctl, ix, iz, rot):
    """Stand on cell (ix, iz) facing rot, looking down 30 degrees as ALFRED's agents do."""
    return ctl.step(action="TeleportFull", x=ix * C.GRID_SIZE, y=C.DEFAULT_AGENT_Y, z=iz * C.GRID_SIZE,
                    rotation=rot, horizon=30)


def something_near(depth) -> bool:
    """More than a fifth of the frame's lower centre is within 0.6 m."""
    h, w = depth.shape
    return (depth[h // 4:, w // 4: 3 * w // 4] < 0.6).mean() > 0.2


def test_a_blocked_move_faces_something_in_view(alfred_ctl):
    """At the edge of the walkable floor something stands within 0.6 m in the centre of the frame (walls,
    plinths, furniture) at half the edges (206 of 400); with the walls 1 m out and nothing under the worktops
    the stub showed that at 104 of them."""
    near, edges = 0, 0
    for n, reach, ix, iz, rot, dx, dz in cell_poses(alfred_ctl, (1, 201, 301, 401)):
        if (ix + dx, iz + dz) in reach:
            continue
        ev = look(alfred_ctl, ix, iz, rot)
        assert ev.metadata["lastActionSuccess"], (n, ix, iz, ev.metadata["errorMessage"])
        assert not alfred_ctl.step(action="MoveAhead").metadata["lastActionSuccess"], (n, ix, iz, rot)
        near += something_near(ev.depth_frame)
        edges += 1
    assert edges > 300 and near / edges > 0.45, f"{near} of {edges} edges show something near"


def test_an_open_move_faces_open_floor(alfred_ctl):
    """Where two moves ahead are free, the centre of the frame is floor, not a worktop within 0.6 m. In
    the kitchens whose counter box spans the floor (the bounds of all it held) that held at 354 of 583
    poses when the box was drawn whole, and holds at 571 now that the cells the agent stands on are cut
    out of it."""
    near, poses = 0, 0
    for _, reach, ix, iz, rot, dx, dz in cell_poses(alfred_ctl, (2, 3, 13, 21), stride=3):
        if (ix + dx, iz + dz) not in reach or (ix + 2 * dx, iz + 2 * dz) not in reach:
            continue
        near += something_near(look(alfred_ctl, ix, iz, rot).depth_frame)
        poses += 1
    assert poses > 500 and near / poses < 0.05, f"{near} of {poses} open moves face something near"
