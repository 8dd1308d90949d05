//! AlfredEnv over the scripted fake simulator: the restore sequence, THOR calls,
//! target resolution (mask IoU, class rule, objectId), derived state sets,
//! failure counting, limits and step-count conventions. No Python needed.

use etclip::agent::{Decision, Mask, Target};
use etclip::env::{AlfredEnv, EndReason, EnvSettings, InstanceRule, StepCount};
use etclip::episode::{Episode, TrajData};
use etclip::sim::{InstanceMap, InventoryObject, Metadata, ObjectMeta};
use etclip::sim::fake::FakeSim;
use etclip::vocab::Action;
use serde_json::Value;
use std::sync::Arc;

const APPLE: &str = "Apple|+01.00|+00.90|+01.00";
const APPLE2: &str = "Apple|+02.00|+00.90|+01.00";
const SINK: &str = "Sink|+01.00|+00.90|+00.00";
const BASIN: &str = "Sink|+01.00|+00.90|+00.00|SinkBasin";
const FAUCET: &str = "Faucet|+01.00|+01.00|+00.00";
const KNIFE: &str = "Knife|+03.00|+00.90|+00.00";
const FRIDGE: &str = "Fridge|+04.00|+00.00|+00.00";
const MICRO: &str = "Microwave|+05.00|+01.00|+00.00";

fn object(id: &str) -> ObjectMeta {
    let t = id
        .rsplit('|')
        .next()
        .filter(|s| !s.starts_with(['+', '-']))
        .unwrap_or(id.split('|').next().unwrap());
    ObjectMeta {
        object_id: id.into(),
        object_type: t.into(),
        visible: true,
        receptacle_object_ids: Some(None),
        ..ObjectMeta::default()
    }
}

/// An 8x4 frame: columns 0-1 nothing, 2-3 Apple, 4 Sink, 5-6 SinkBasin, 7 Apple2 (row 0 only: Poster).
fn world() -> FakeSim {
    let ids = vec![
        None,
        Some(APPLE.to_string()),
        Some(SINK.to_string()),
        Some(BASIN.to_string()),
        Some(APPLE2.to_string()),
        Some("Poster|+0|+0|+0".to_string()),
    ];
    let mut labels = Vec::new();
    for y in 0..4 {
        for x in 0..8 {
            labels.push(match (x, y) {
                (_, 0) => 5,
                (0 | 1, _) => 0,
                (2 | 3, _) => 1,
                (4, _) => 2,
                (5 | 6, _) => 3,
                _ => 4,
            });
        }
    }
    let instances = InstanceMap {
        width: 8,
        height: 4,
        labels,
        ids,
    };
    let mut objects = vec![
        ObjectMeta {
            pickupable: true,
            sliceable: true,
            dirtyable: true,
            is_dirty: true,
            ..object(APPLE)
        },
        ObjectMeta {
            pickupable: true,
            ..object(APPLE2)
        },
        ObjectMeta {
            receptacle: true,
            receptacle_object_ids: Some(Some(vec![])),
            ..object(SINK)
        },
        ObjectMeta {
            receptacle: true,
            receptacle_object_ids: Some(Some(vec![APPLE.into()])),
            ..object(BASIN)
        },
        ObjectMeta {
            toggleable: true,
            ..object(FAUCET)
        },
        ObjectMeta {
            pickupable: true,
            ..object(KNIFE)
        },
        ObjectMeta {
            receptacle: true,
            openable: true,
            receptacle_object_ids: Some(Some(vec![APPLE2.into()])),
            ..object(FRIDGE)
        },
        ObjectMeta {
            receptacle: true,
            toggleable: true,
            receptacle_object_ids: Some(None),
            ..object(MICRO)
        },
        object("Poster|+0|+0|+0"),
    ];
    objects[3].position.x = 1.0;
    objects[4].position.x = 1.0;
    let state = Metadata {
        last_action_success: true,
        objects,
        ..Metadata::default()
    };
    FakeSim::new(
        state,
        instances,
        Box::new(|call: &Value, m: &mut Metadata| {
            let id = call["objectId"].as_str().unwrap_or_default().to_string();
            match call["action"].as_str().unwrap() {
                "PickupObject" => {
                    m.inventory_objects = vec![InventoryObject {
                        object_id: id.clone(),
                        object_type: id.split('|').next().unwrap().into(),
                    }];
                    true
                }
                "CleanObject" => {
                    if let Some(o) = m.objects.iter_mut().find(|o| o.object_id == id) {
                        o.is_dirty = false;
                    }
                    true
                }
                "MoveAhead" => m.agent.position.z < 0.5,
                _ => true,
            }
        }),
    )
}

fn episode(toggles: bool, dirty: bool, plan_len: usize) -> Episode {
    let toggles = if toggles {
        r#"[{"objectType":"DeskLamp","isOn":true}]"#
    } else {
        "[]"
    };
    let low = r#"{"high_idx":0,"api_action":{"action":"MoveAhead","forceAction":true},"discrete_action":{"action":"MoveAhead_25","args":{}}}"#;
    let text = format!(
        r#"{{"task_id":"t","task_type":"pick_and_place_simple",
        "pddl_params":{{"object_target":"Apple","parent_target":"Sink","mrecep_target":"","toggle_target":"","object_sliced":false}},
        "scene":{{"floor_plan":"FloorPlan7","scene_num":7,"init_action":{{"action":"TeleportFull","x":1.0,"y":0.9,"z":-1.5,"rotation":90,"horizon":30,"rotateOnTeleport":true}},
        "object_poses":[{{"objectName":"Apple_1","position":{{"x":1,"y":1,"z":1}},"rotation":{{"x":0,"y":0,"z":0}}}}],"object_toggles":{toggles},"dirty_and_empty":{dirty}}},
        "plan":{{"high_pddl":[],"low_actions":[{}]}},
        "turk_annotations":{{"anns":[{{"task_desc":"put an apple in the sink","high_descs":["a"]}}]}}}}"#,
        vec![low; plan_len].join(",")
    );
    let traj = TrajData::parse(&text, std::path::Path::new("e.json")).unwrap();
    Episode {
        id: "t:0".into(),
        repeat_idx: 0,
        path: "e.json".into(),
        traj: Arc::new(traj),
    }
}

fn env(settings: EnvSettings) -> AlfredEnv<FakeSim> {
    let mut e = AlfredEnv::new(world(), settings);
    e.reset(&episode(false, false, 3)).unwrap();
    e.sim().calls.clear();
    e
}

fn names(calls: &[Value]) -> Vec<&str> {
    calls
        .iter()
        .map(|c| c["action"].as_str().unwrap())
        .collect()
}

fn columns(cols: &[usize]) -> Mask {
    let mut pixels = vec![false; 32];
    for y in 1..4 {
        for &x in cols {
            pixels[y * 8 + x] = true;
        }
    }
    Mask {
        width: 8,
        height: 4,
        pixels,
    }
}

fn act(e: &mut AlfredEnv<FakeSim>, a: Action, t: Option<Target>) -> etclip::env::StepRecord {
    e.step(&Decision::new(a, t)).unwrap()
}

#[test]
fn restore_sequence_matches_thorenv() {
    let mut e = AlfredEnv::new(world(), EnvSettings::default());
    e.reset(&episode(true, true, 1)).unwrap();
    let calls = e.sim().calls.clone();
    assert_eq!(e.sim().scene, "FloorPlan7");
    assert_eq!(
        names(&calls),
        [
            "Initialize",
            "Initialize",
            "SetObjectToggles",
            "SetStateOfAllObjects",
            "SetStateOfAllObjects",
            "SetObjectPoses",
            "TeleportFull"
        ]
    );
    assert_eq!(calls[0]["visibility_distance"], 1.5);
    assert_eq!(calls[3]["StateChange"], "CanBeDirty");
    assert_eq!(calls[3]["forceAction"], true);
    assert_eq!(calls[4]["StateChange"], "CanBeFilled");
    assert_eq!(calls[4]["forceAction"], false);
    assert_eq!(calls[5]["objectPoses"][0]["objectName"], "Apple_1");
    // The teleport's rotation stays an integer, as in traj_data.
    assert!(calls[6]["rotation"].is_i64());
    assert_eq!(calls[6]["rotateOnTeleport"], true);
    let mut e = AlfredEnv::new(world(), EnvSettings::default());
    e.reset(&episode(false, false, 1)).unwrap();
    assert_eq!(
        names(&e.sim().calls),
        ["Initialize", "Initialize", "SetObjectPoses", "TeleportFull"]
    );
}

#[test]
fn navigation_calls_follow_to_thor_api_exec() {
    let mut e = env(EnvSettings::default());
    act(&mut e, Action::MoveAhead, None);
    act(&mut e, Action::RotateLeft, None);
    act(&mut e, Action::LookDown, None);
    let calls = &e.sim().calls;
    assert_eq!(
        calls[0],
        serde_json::json!({"action": "MoveAhead", "forceAction": true})
    );
    assert_eq!(
        calls[1],
        serde_json::json!({"action": "RotateLeft", "forceAction": true})
    );
    assert_eq!(calls[2]["action"], "TeleportFull");
    assert_eq!(calls[2]["horizon"], 15.0);
    assert_eq!(calls[2]["tempRenderChange"], true);
}

#[test]
fn mask_resolves_by_iou_best_first() {
    let mut e = env(EnvSettings::default());
    // Columns 2-4: apple covers 6/6 of its pixels (IoU 6/9), sink 3/3 (IoU 3/9).
    let r = act(
        &mut e,
        Action::PickupObject,
        Some(Target::Mask(columns(&[2, 3, 4]))),
    );
    assert_eq!(r.object_id.as_deref(), Some(APPLE));
    assert!(r.success);
    // The held apple is excluded: the same mask now picks the sink... basin fix on: the basin is not under the mask, so Sink.
    let r = act(
        &mut e,
        Action::PutObject,
        Some(Target::Mask(columns(&[2, 3, 4]))),
    );
    assert_eq!(r.object_id.as_deref(), Some(SINK));
    assert_eq!(e.sim().calls[1]["objectId"], APPLE);
    assert_eq!(e.sim().calls[1]["receptacleObjectId"], SINK);
}

#[test]
fn sink_becomes_its_basin_when_both_are_candidates() {
    let mut e = env(EnvSettings::default());
    let r = act(
        &mut e,
        Action::PutObject,
        Some(Target::Mask(columns(&[4, 5]))),
    );
    // The sink wins on IoU (3/6 against the basin's 3/9); E.T.'s fix takes the basin.
    assert_eq!(r.object_id.as_deref(), Some(BASIN));
    let mut e = env(EnvSettings {
        basin_fix: false,
        ..EnvSettings::default()
    });
    let r = act(
        &mut e,
        Action::OpenObject,
        Some(Target::Mask(columns(&[4]))),
    );
    assert_eq!(r.object_id.as_deref(), Some(SINK));
}

#[test]
fn non_interactive_and_empty_masks_fail_without_a_thor_call() {
    let mut e = env(EnvSettings::default());
    let mut poster = Mask {
        width: 8,
        height: 4,
        pixels: vec![false; 32],
    };
    poster.pixels[..8].iter_mut().for_each(|p| *p = true);
    let r = act(&mut e, Action::PickupObject, Some(Target::Mask(poster)));
    assert!(!r.success);
    assert!(r.error.contains("Bad interact mask"), "{}", r.error);
    let r = act(
        &mut e,
        Action::PickupObject,
        Some(Target::Mask(columns(&[0, 1]))),
    );
    assert!(!r.success);
    assert!(e.sim().calls.is_empty());
    assert_eq!(e.fails(), 2);
}

#[test]
fn class_target_picks_largest_then_nearest_to_last() {
    let mut e = env(EnvSettings { instance_rule: InstanceRule::PixelsOnly, ..EnvSettings::default() });
    // Two apples: columns 2-3 (6 px) and column 7 (3 px): the largest first.
    let r = act(
        &mut e,
        Action::OpenObject,
        Some(Target::Class("Apple".into())),
    );
    assert_eq!(r.object_id.as_deref(), Some(APPLE));
    // "Sink" covers the fixture and the basin (class = objectId's first field).
    let r = act(
        &mut e,
        Action::OpenObject,
        Some(Target::Class("Sink".into())),
    );
    assert_eq!(r.object_id.as_deref(), Some(BASIN));
    let r = act(
        &mut e,
        Action::OpenObject,
        Some(Target::Class("Fridge".into())),
    );
    assert!(!r.success && r.error.contains("no visible instance"));
}

#[test]
fn class_rule_prefers_the_instance_near_the_last_interaction() {
    let mut sim = world();
    // Make Apple2 the larger one: columns 5-7.
    for y in 1..4 {
        for x in 5..8 {
            sim.instances.labels[y * 8 + x] = 4;
        }
    }
    let mut e = AlfredEnv::new(sim, EnvSettings { instance_rule: InstanceRule::PixelsOnly, ..EnvSettings::default() });
    e.reset(&episode(false, false, 1)).unwrap();
    let r = act(
        &mut e,
        Action::OpenObject,
        Some(Target::Mask(columns(&[2, 3]))),
    );
    assert_eq!(r.object_id.as_deref(), Some(APPLE));
    // No class interaction yet: the largest.
    let r = act(
        &mut e,
        Action::CloseObject,
        Some(Target::Class("Apple".into())),
    );
    assert_eq!(r.object_id.as_deref(), Some(APPLE2));
    // The view changes: Apple grows to columns 0-3, Apple2 shrinks to column 7.
    for y in 1..4 {
        for x in 0..8 {
            e.sim().instances.labels[y * 8 + x] = match x {
                0..=3 => 1,
                4 => 2,
                7 => 4,
                _ => 0,
            };
        }
    }
    // Same class again: nearest to the last class mask's centroid (x = 6), not the largest.
    let r = act(
        &mut e,
        Action::OpenObject,
        Some(Target::Class("Apple".into())),
    );
    assert_eq!(r.object_id.as_deref(), Some(APPLE2));
    // Another class in between resets the rule.
    act(
        &mut e,
        Action::OpenObject,
        Some(Target::Class("Sink".into())),
    );
    let r = act(
        &mut e,
        Action::OpenObject,
        Some(Target::Class("Apple".into())),
    );
    assert_eq!(r.object_id.as_deref(), Some(APPLE));
}

#[test]
fn faucet_cleans_basin_contents_and_cleans_dirty_objects() {
    let mut e = env(EnvSettings::default());
    let r = act(
        &mut e,
        Action::ToggleObjectOn,
        Some(Target::ObjectId(FAUCET.into())),
    );
    assert!(r.success);
    assert!(e.states().cleaned.contains(APPLE));
    assert_eq!(
        names(&e.sim().calls),
        ["ToggleObjectOn", "Pass", "CleanObject"]
    );
    assert_eq!(e.sim().calls[2]["objectId"], APPLE);
}

#[test]
fn fridge_close_cools_and_microwave_null_contents_clear_heated() {
    let mut e = env(EnvSettings::default());
    act(
        &mut e,
        Action::CloseObject,
        Some(Target::ObjectId(FRIDGE.into())),
    );
    assert!(e.states().cooled.contains(APPLE2));
    let micro = e
        .sim()
        .state
        .objects
        .iter()
        .position(|o| o.object_id == MICRO)
        .unwrap();
    e.sim().state.objects[micro].receptacle_object_ids = Some(Some(vec![APPLE.into()]));
    act(
        &mut e,
        Action::ToggleObjectOn,
        Some(Target::ObjectId(MICRO.into())),
    );
    assert!(e.states().heated.contains(APPLE));
    // ALFRED's precedence quirk: null contents empty the set.
    e.sim().state.objects[micro].receptacle_object_ids = Some(None);
    act(
        &mut e,
        Action::ToggleObjectOn,
        Some(Target::ObjectId(MICRO.into())),
    );
    assert!(e.states().heated.is_empty());
    assert!(e.states().cooled.contains(APPLE2));
}

#[test]
fn slice_needs_a_knife_and_put_needs_a_held_object() {
    let mut e = env(EnvSettings::default());
    let r = act(
        &mut e,
        Action::SliceObject,
        Some(Target::ObjectId(APPLE.into())),
    );
    assert!(!r.success && r.error.contains("knife"));
    let r = act(
        &mut e,
        Action::PutObject,
        Some(Target::ObjectId(SINK.into())),
    );
    assert!(!r.success && r.error.contains("holds nothing"));
    assert!(e.sim().calls.is_empty());
    act(
        &mut e,
        Action::PickupObject,
        Some(Target::ObjectId(KNIFE.into())),
    );
    let r = act(
        &mut e,
        Action::SliceObject,
        Some(Target::ObjectId(APPLE.into())),
    );
    assert!(r.success);
}

#[test]
fn max_fails_ends_the_episode_and_alfred_does_not_count_that_step() {
    let mut e = env(EnvSettings {
        max_fails: 3,
        ..EnvSettings::default()
    });
    while e.end().is_none() {
        act(&mut e, Action::PickupObject, None);
    }
    assert_eq!(e.end(), Some(EndReason::MaxFails));
    assert_eq!((e.decisions(), e.path_len()), (3, 2));
    let mut e = env(EnvSettings {
        max_fails: 3,
        step_count: StepCount::Et,
        ..EnvSettings::default()
    });
    while e.end().is_none() {
        act(&mut e, Action::PickupObject, None);
    }
    assert_eq!(e.path_len(), 3);
}

#[test]
fn max_steps_and_stop_counting() {
    let mut e = env(EnvSettings {
        max_steps: 4,
        ..EnvSettings::default()
    });
    while e.end().is_none() {
        act(&mut e, Action::RotateLeft, None);
    }
    assert_eq!((e.end(), e.path_len()), (Some(EndReason::MaxSteps), 4));
    let mut e = env(EnvSettings::default());
    act(&mut e, Action::RotateLeft, None);
    let r = act(&mut e, Action::Stop, None);
    assert!(r.success && r.thor.is_none());
    assert_eq!((e.end(), e.path_len()), (Some(EndReason::Stop), 1));
    let mut e = env(EnvSettings {
        step_count: StepCount::Et,
        ..EnvSettings::default()
    });
    act(&mut e, Action::Stop, None);
    assert_eq!(e.path_len(), 1);
}

#[test]
fn obstruction_fix_turns_after_a_failed_action() {
    let mut e = env(EnvSettings {
        obstruction_fix: true,
        ..EnvSettings::default()
    });
    // The agent starts at z = -1.5 (MoveAhead succeeds while z < 0.5 in the fake world).
    e.sim().state.agent.position.z = 1.0;
    let r = act(&mut e, Action::MoveAhead, None);
    assert!(!r.success);
    let d = Decision {
        action: Action::MoveAhead,
        target: None,
        top_k: vec![Action::MoveAhead, Action::RotateLeft, Action::RotateRight],
    };
    let r = e.step(&d).unwrap();
    assert_eq!(
        (r.decided, r.action),
        (Action::MoveAhead, Action::RotateLeft)
    );
    // Off by default.
    let mut e = env(EnvSettings::default());
    e.sim().state.agent.position.z = 1.0;
    act(&mut e, Action::MoveAhead, None);
    assert_eq!(
        act(&mut e, Action::MoveAhead, None).action,
        Action::MoveAhead
    );
}

// ---- InstanceRule::ValidForAction: a class target reaches what a detector plus va_interact reaches on THOR.

/// A one-row frame whose columns show `shown` (objectId, columns); `objects` is the scene's metadata.
fn scene(objects: Vec<ObjectMeta>, shown: &[(&str, std::ops::Range<usize>)]) -> AlfredEnv<FakeSim> {
    let width = 10;
    let mut ids = vec![None];
    let mut labels = vec![0u32; width];
    for (id, cols) in shown {
        ids.push(Some(id.to_string()));
        for x in cols.clone() {
            labels[x] = ids.len() as u32 - 1;
        }
    }
    let state = Metadata { last_action_success: true, objects, ..Metadata::default() };
    let instances = InstanceMap { width, height: 1, labels, ids };
    let rules = Box::new(|call: &Value, m: &mut Metadata| {
        let id = call["objectId"].as_str().unwrap_or_default().to_string();
        let on = call.get("receptacleObjectId").and_then(Value::as_str).unwrap_or(&id).to_string();
        let o = m.objects.iter_mut().find(|o| o.object_id == on);
        match (call["action"].as_str().unwrap(), o) {
            ("PickupObject", _) => {
                let object_type = id.split('|').next().unwrap().into();
                m.inventory_objects = vec![InventoryObject { object_id: id, object_type }];
                true
            }
            ("OpenObject", Some(o)) => std::mem::replace(&mut o.is_open, true) == false,
            ("CloseObject", Some(o)) => std::mem::replace(&mut o.is_open, false),
            ("PutObject", Some(o)) => o.receptacle && (!o.openable || o.is_open),
            _ => true,
        }
    });
    let mut e = AlfredEnv::new(FakeSim::new(state, instances, rules), EnvSettings::default());
    e.reset(&episode(false, false, 1)).unwrap();
    e
}

fn class(e: &mut AlfredEnv<FakeSim>, a: Action, c: &str) -> etclip::env::StepRecord {
    act(e, a, Some(Target::Class(c.into())))
}

const RIM: &str = "Bathtub|+00.00|+00.30|+00.00";
const TUB: &str = "Bathtub|+00.00|+00.30|+00.00|BathtubBasin";

#[test]
fn a_basin_class_reaches_the_basin_not_the_rim_that_fills_the_frame() {
    let objects = || vec![
        ObjectMeta { pickupable: true, ..object(APPLE) },
        object(RIM),
        ObjectMeta { receptacle: true, ..object(TUB) },
    ];
    // The rim covers most of the frame and the basin two columns, as on the stub's sinks and bathtubs.
    let shown = [(APPLE, 0..1), (RIM, 1..8), (TUB, 8..10)];
    let mut e = scene(objects(), &shown);
    assert!(class(&mut e, Action::PickupObject, "Apple").success);
    let r = class(&mut e, Action::PutObject, "Bathtub");
    assert_eq!((r.success, r.object_id.as_deref()), (true, Some(TUB)), "{}", r.error);
    // E.T.'s rule over pixels alone takes the rim, which nothing can be put in.
    let mut e = scene(objects(), &shown);
    let pixels_only = EnvSettings { instance_rule: InstanceRule::PixelsOnly, ..EnvSettings::default() };
    e = AlfredEnv::new(std::mem::replace(e.sim(), world()), pixels_only);
    e.reset(&episode(false, false, 1)).unwrap();
    assert!(class(&mut e, Action::PickupObject, "Apple").success);
    assert!(!class(&mut e, Action::PutObject, "Bathtub").success);
}

#[test]
fn a_sliced_class_reaches_a_slice_and_slicing_skips_what_is_sliced() {
    let slice = |k: usize| format!("{APPLE}|AppleSliced_{k}");
    let mut objects = vec![
        ObjectMeta { pickupable: true, ..object(KNIFE) },
        ObjectMeta { sliceable: true, is_sliced: true, visible: false, ..object(APPLE) }, // sliced already
        ObjectMeta { pickupable: true, sliceable: true, ..object(APPLE2) },
    ];
    objects.extend((0..3).map(|k| ObjectMeta { pickupable: true, ..object(&slice(k)) }));
    let (s0, s1, s2) = (slice(0), slice(1), slice(2));
    // Slices lie in the middle of the frame; the apple that can still be sliced stands at its edge.
    let shown = [(KNIFE, 0..1), (s0.as_str(), 2..4), (s1.as_str(), 4..6), (s2.as_str(), 6..8), (APPLE2, 9..10)];
    let mut e = scene(objects, &shown);
    assert!(class(&mut e, Action::PickupObject, "Knife").success);
    let r = class(&mut e, Action::SliceObject, "Apple");
    assert_eq!((r.success, r.object_id.as_deref()), (true, Some(APPLE2)), "{}", r.error);
    // Picking up "Apple" (E.T.'s label for a slice) reaches a slice: the sliced whole is gone.
    e.sim().state.inventory_objects.clear();
    e.sim().state.objects[2].is_sliced = true;
    e.sim().state.objects[2].visible = false;
    e.sim().instances.labels[9] = 0;
    let r = class(&mut e, Action::PickupObject, "Apple");
    assert!(r.success && r.object_id.as_deref().is_some_and(|id| id.contains("AppleSliced")), "{:?}", r.object_id);
}

#[test]
fn a_small_object_thor_calls_visible_is_reached_without_pixels() {
    let knife = "ButterKnife|+00.50|+00.90|+01.00";
    let far = "ButterKnife|+03.50|+00.90|+01.00";
    let objects = vec![
        ObjectMeta { pickupable: true, ..object(knife) },
        ObjectMeta { pickupable: true, visible: false, ..object(far) },
    ];
    // Neither knife has a pixel: the stub's frame hides the thin one that THOR's rule counts visible.
    let mut e = scene(objects.clone(), &[]);
    let r = class(&mut e, Action::PickupObject, "ButterKnife");
    assert_eq!((r.success, r.object_id.as_deref()), (true, Some(knife)));
    // A segmentation without its pixels gives an empty mask, which va_interact cannot resolve (the stub's
    // segmentation therefore draws what THOR's rule sees, even where its boxes hide it).
    let mut e = scene(objects.clone(), &[]);
    let r = act(&mut e, Action::PickupObject, Some(Target::InstanceMask(knife.into())));
    assert!(!r.success && r.error.contains("Bad interact mask"), "{}", r.error);
    // Nothing visible and nothing shown: refused, with the class in the reason.
    let mut e = scene(vec![ObjectMeta { visible: false, ..objects[0].clone() }], &[]);
    let r = class(&mut e, Action::PickupObject, "ButterKnife");
    assert!(!r.success && r.error.contains("no visible instance of class ButterKnife"), "{}", r.error);
}

#[test]
fn drawers_open_the_closed_one_then_take_the_put_and_close_in_the_one_opened() {
    let near = "Drawer|+00.50|+00.60|+01.00";
    let open = "Drawer|+01.50|+00.60|+01.00";
    let closed = "Drawer|+02.50|+00.30|+01.00";
    let drawer = |id: &str, is_open: bool| ObjectMeta { receptacle: true, openable: true, is_open, ..object(id) };
    let objects = vec![
        ObjectMeta { pickupable: true, ..object(APPLE) },
        drawer(near, false),
        drawer(open, true),
        drawer(closed, false),
    ];
    // `near` fills the centre of the frame; `open` stands open at the edge.
    let shown = [(APPLE, 0..1), (open, 1..2), (near, 2..8), (closed, 8..10)];
    let mut e = scene(objects, &shown);
    assert!(class(&mut e, Action::PickupObject, "Apple").success);
    // A put goes where a put can go: the open drawer, not the closed one the agent faces.
    let r = class(&mut e, Action::PutObject, "Drawer");
    assert_eq!((r.success, r.object_id.as_deref()), (true, Some(open)), "{}", r.error);
    // Opening goes to a closed drawer: the one faced.
    let r = class(&mut e, Action::OpenObject, "Drawer");
    assert_eq!(r.object_id.as_deref(), Some(near));
    // Closing right after: both are open now; the same class again takes the drawer just opened.
    let r = class(&mut e, Action::CloseObject, "Drawer");
    assert_eq!((r.success, r.object_id.as_deref()), (true, Some(near)));
}
