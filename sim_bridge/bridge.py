"""The thin Python side that etclip's Rust code calls (src/sim.rs).

One Bridge owns one controller (the stub `sim_bridge.Controller` or real
AI2-THOR through `sim_bridge.thor`) and keeps its last event. Each call returns
plain data that is cheap to cross into Rust:

- reset(scene) / step(action_json) -> the event's metadata dict, which Rust reads only the keys of that
  it keeps (serialising all of it to JSON cost more than the step);
- frame() -> the last event's RGB frame as raw HxWx3 bytes (rendered on request);
- instances() -> (uint32 little-endian label bytes HxW, list of objectId or None
  per label), built from instance_segmentation_frame and color_to_object_id;
- drawn_instances() -> the same for what the RGB frame shows (the stub's drawn_instance_segmentation_frame);
- depth() -> the last event's depth frame in metres as float32 little-endian bytes HxW.

No ALFRED semantics live here: which calls to send is the Rust env's job.
"""

import json

import numpy as np


def make_controller(backend, width, height, alfred_root=None):
    """A started controller for `backend` ("stub" or "thor"). The stub resolves `FloorPlanN` from ALFRED data
    only (alfred_root, else $ALFRED_ROOT, else ../shared/alfred): an ALFRED episode must never run on the
    procedural plan of the same number because the data was not found."""
    if backend == "stub":
        from sim_bridge import Controller

        controller = Controller(quality="MediumCloseFitShadows", scene_source="alfred", alfred_root=alfred_root)
    elif backend == "thor":
        from sim_bridge.thor import Controller

        controller = Controller(quality="MediumCloseFitShadows")
    else:
        raise ValueError(f"unknown backend {backend!r} (want 'stub' or 'thor')")
    controller.start(player_screen_height=height, player_screen_width=width)
    return controller


class Bridge:
    def __init__(self, backend, width=300, height=300, alfred_root=None):
        self.controller = make_controller(backend, width, height, alfred_root)
        self.width, self.height = width, height
        self.event = None

    def reset(self, scene):
        self.event = self.controller.reset(scene)
        return self.event.metadata

    def step(self, action_json):
        self.event = self.controller.step(json.loads(action_json))
        return self.event.metadata

    def frame(self):
        return np.ascontiguousarray(self.event.frame, dtype=np.uint8).tobytes()

    def instances(self):
        return self._labels(self.event.instance_segmentation_frame)

    def drawn_instances(self):
        # the stub's segmentation of what RGB shows (its instance segmentation also shows the objects THOR's
        # rule sees that its boxes hide); on AI2-THOR the two are one
        seg = getattr(self.event, "drawn_instance_segmentation_frame", None)
        return self._labels(self.event.instance_segmentation_frame if seg is None else seg)

    def _labels(self, seg):
        seg = np.asarray(seg, dtype=np.uint8)
        key = (seg[..., 0].astype(np.uint32) << 16) | (seg[..., 1].astype(np.uint32) << 8) | seg[..., 2]
        colors, labels = np.unique(key.reshape(-1), return_inverse=True)
        lookup = self.event.color_to_object_id
        ids = [lookup.get(((int(c) >> 16) & 255, (int(c) >> 8) & 255, int(c) & 255)) for c in colors]
        return labels.astype("<u4").tobytes(), ids

    def depth(self):
        depth = self.event.depth_frame
        if depth is None:
            raise RuntimeError("the controller renders no depth frame (start it with renderDepthImage=True)")
        return np.ascontiguousarray(depth, dtype="<f4").tobytes()

    def stop(self):
        self.controller.stop()
