"""bridge.py, the layer etclip's Rust code calls: metadata dicts, frames as raw bytes, instance labels, depth."""

import json

import numpy as np
import pytest

from sim_bridge.bridge import Bridge


@pytest.fixture(scope="module")
def bridge():
    b = Bridge("stub", 300, 300)
    yield b
    b.stop()


def test_reset_and_step_return_the_events_metadata(bridge):
    meta = bridge.reset("ProcFloorPlan1")
    assert "objects" in meta and "agent" in meta and meta is bridge.event.metadata
    meta = bridge.step(json.dumps({"action": "RotateLeft", "forceAction": True}))
    assert meta["lastActionSuccess"] is True


def test_frame_is_raw_rgb_bytes(bridge):
    bridge.reset("ProcFloorPlan1")
    raw = bridge.frame()
    assert isinstance(raw, bytes) and len(raw) == 300 * 300 * 3
    assert np.array_equal(np.frombuffer(raw, np.uint8).reshape(300, 300, 3), bridge.event.frame)


def test_instance_labels_map_pixels_to_object_ids(bridge):
    bridge.reset("ProcFloorPlan1")
    raw, ids = bridge.instances()
    labels = np.frombuffer(raw, "<u4").reshape(300, 300)
    assert labels.max() < len(ids)
    seg = bridge.event.instance_segmentation_frame
    lookup = bridge.event.color_to_object_id
    for y, x in [(0, 0), (150, 150), (299, 299), (200, 40)]:
        assert ids[labels[y, x]] == lookup.get(tuple(int(c) for c in seg[y, x]))


def test_depth_is_the_depth_frame_in_metres_as_float32_bytes(bridge):
    bridge.reset("ProcFloorPlan1")
    raw = bridge.depth()
    depth = np.frombuffer(raw, "<f4").reshape(300, 300)
    assert np.array_equal(depth, np.asarray(bridge.event.depth_frame, np.float32))
    assert 0.0 < depth.min() and depth.max() < 20.0  # inside a room, in metres


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="unknown backend"):
        Bridge("unity")
