"""Occlusion: an object behind a wall is neither visible nor in the instance mask; one in front is both."""

import numpy as np

from sim_bridge import Controller
from sim_bridge.scene import Scene


def walled_room():
    cells = frozenset((ix, iz) for ix in range(8) for iz in range(8))  # walls at x, z = -0.125 and 1.875
    poses = ({"objectName": "Apple_inside", "position": {"x": 1.05, "y": 0.05, "z": 1.6}, "rotation": {"x": 0, "y": 0, "z": 0}},
             {"objectName": "Apple_behind", "position": {"x": 0.75, "y": 0.05, "z": 2.1}, "rotation": {"x": 0, "y": 0, "z": 0}})
    return Scene(name="WalledRoom", floor_plan=1, room_type="kitchen", source="procedural", agent_y=0.9,
                 reachable=cells, room_cells=cells, statics=(), poses=poses,
                 start={"x": 0.75, "z": 1.25, "rotation": 0.0, "horizon": 45.0})


def test_object_behind_wall_is_hidden():
    c = Controller()
    ev = c.reset(walled_room())
    objs = {o["name"]: o for o in ev.metadata["objects"]}
    inside, behind = objs["Apple_inside"], objs["Apple_behind"]
    assert inside["visible"] and not behind["visible"]
    masks = ev.instance_masks
    assert inside["objectId"] in masks and masks[inside["objectId"]].sum() > 20
    assert behind["objectId"] not in masks
    # the colour map agrees with the masks
    col = ev.object_id_to_color[inside["objectId"]]
    assert ev.color_to_object_id[col] == inside["objectId"]
    assert np.all(ev.instance_segmentation_frame[masks[inside["objectId"]]] == col)
    assert ev.depth_frame.shape == (300, 300) and ev.frame.dtype == np.uint8


def test_open_fridge_shows_its_contents():
    from conftest import go_see, of_type
    c = Controller(scene_source="procedural")
    ev = c.reset("ProcFloorPlan4")
    fridge = of_type(ev, "Fridge")[0]["objectId"]
    inside = [o["objectId"] for o in ev.metadata["objects"] if fridge in o["parentReceptacles"]]
    assert inside
    ev = go_see(c, fridge)
    assert not set(inside) & set(ev.instance_masks)
    ev = c.step(action="OpenObject", objectId=fridge)
    seen = {o["objectId"] for o in ev.metadata["objects"] if o["visible"]}
    assert set(inside) & seen & set(ev.instance_masks)


def test_visible_object_hidden_by_a_box_keeps_its_segmentation():
    """THOR's rule sees the apple; the stub's box hides it from the camera: it is drawn in the instance map
    (so a perfect detector's mask reaches it, as on THOR) but not in RGB."""
    from sim_bridge.scene import StaticObject
    cells = frozenset((ix, iz) for ix in range(8) for iz in range(8))
    box = StaticObject("Dresser|+00.75|+00.60|+01.52", "Dresser", (0.4, 0.0, 1.45), (1.1, 1.2, 1.6),
                       place_points=np.zeros((0, 3)))
    apple = {"objectName": "Apple_hidden", "position": {"x": 0.75, "y": 0.05, "z": 1.7}, "rotation": {"x": 0, "y": 0, "z": 0}}
    scene = Scene(name="HiddenApple", floor_plan=1, room_type="kitchen", source="procedural", agent_y=0.9,
                  reachable=cells - {(ix, iz) for ix in range(2, 5) for iz in range(6, 7)}, room_cells=cells,
                  statics=(box,), poses=(apple,), start={"x": 0.75, "z": 1.25, "rotation": 0.0, "horizon": 45.0})
    ev = Controller().reset(scene)
    o = next(o for o in ev.metadata["objects"] if o["name"] == "Apple_hidden")
    assert o["visible"]
    mask = ev.instance_masks[o["objectId"]]
    assert mask.sum() > 20
    # depth (like RGB) is still the dresser's: the apple, about 1.4 m deep, lies behind it
    assert box.object_id in ev.instance_masks
    assert float(np.asarray(ev.depth_frame)[mask].max()) < 1.0
