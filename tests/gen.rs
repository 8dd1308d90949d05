//! The task generator: ALFRED's parameter rules (no impossible task is ever
//! sampled, checked against the object tables of sim_bridge/vocab.json read
//! here independently), the language grammar's variety, and determinism, both
//! of the pure parts and of a whole `gen` run on procedural floor plans, whose
//! output the expert replays with success.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use serde_json::Value;

use etclip::env::{AlfredEnv, EnvSettings};
use etclip::episode::{PlannerAction, Vec3};
use etclip::eval::{run_episode, Reporter};
use etclip::gen::expert::{Step, StepKind};
use etclip::gen::nav::Move;
use etclip::gen::rng::Rng;
use etclip::gen::rules::Room;
use etclip::gen::task::{self, TaskSpec};
use etclip::gen::{self, lang, FloorPlan, GenConfig};
use etclip::loader::{self, Source};
use etclip::policy::expert::ExpertPolicy;
use etclip::sim::{Backend, ObjectMeta, PySim, SimConfig, Simulator};
use etclip::vocab::TaskType;

fn vocab() -> Value {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("sim_bridge/vocab.json"),
    )
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

fn fits_in(v: &Value, object: &str, recep: &str) -> bool {
    v["object_types"][object]["fits_in"]
        .as_array()
        .is_some_and(|a| a.iter().any(|r| r == recep))
}

fn in_class(v: &Value, class: &str, object: &str) -> bool {
    v["action_classes"][class]
        .as_array()
        .is_some_and(|a| a.iter().any(|o| o == object))
}

/// A scene holding one instance of every THOR type the tables know, each
/// pickupable lying in the desk, flags as the tables give them.
fn everything_scene(v: &Value) -> Vec<ObjectMeta> {
    let types = v["object_types"].as_object().unwrap();
    let id = |i: usize, t: &str| format!("{t}|+{i:02}.00|+00.00|+00.00");
    let whole: Vec<(&String, &Value)> = types
        .iter()
        .filter(|(t, _)| !t.ends_with("Sliced"))
        .collect();
    let desk = whole
        .iter()
        .position(|(t, _)| *t == "Desk")
        .map(|i| id(i, "Desk"))
        .unwrap();
    whole
        .into_iter()
        .enumerate()
        .map(|(i, (t, f))| {
            let flag = |k: &str| f[k].as_bool().unwrap_or(false);
            let pickupable = flag("pickupable");
            ObjectMeta {
                object_id: id(i, t),
                object_type: t.clone(),
                position: Vec3 {
                    x: i as f64,
                    y: 0.9,
                    z: 0.0,
                },
                receptacle: flag("receptacle"),
                pickupable,
                openable: flag("openable"),
                toggleable: flag("toggleable"),
                sliceable: flag("sliceable"),
                dirtyable: flag("dirtyable"),
                parent_receptacles: Some(if pickupable {
                    vec![desk.clone()]
                } else {
                    vec![]
                }),
                receptacle_object_ids: Some(Some(vec![])),
                ..Default::default()
            }
        })
        .collect()
}

const ROOMS: [Room; 4] = [
    Room::Kitchen,
    Room::LivingRoom,
    Room::Bedroom,
    Room::Bathroom,
];

#[test]
fn every_candidate_task_is_possible_by_the_vocab_tables() {
    let v = vocab();
    let scene = everything_scene(&v);
    let present = |ty: &str| scene.iter().any(|o| o.object_type == ty);
    let mut seen_types = BTreeSet::new();
    for room in ROOMS {
        for tt in TaskType::ALL {
            let Ok(cands) = task::candidates(tt, room, &scene) else {
                continue;
            };
            for c in cands {
                seen_types.insert(tt);
                let target = c.target();
                let obj = v["object_types"][&c.object].clone();
                assert!(
                    obj["pickupable"].as_bool().unwrap(),
                    "{c:?}: object not pickupable"
                );
                if c.sliced {
                    assert!(
                        in_class(&v, "Sliceable", &c.object),
                        "{c:?}: sliced but not sliceable"
                    );
                    assert!(
                        present("Knife") || present("ButterKnife"),
                        "{c:?}: no knife"
                    );
                }
                match tt {
                    TaskType::LookAtObjInLight => {
                        assert!(
                            c.parent.is_empty() && in_class(&v, "Toggleable", &c.toggle),
                            "{c:?}"
                        );
                        assert!(
                            matches!(room, Room::LivingRoom | Room::Bedroom),
                            "{c:?} in {room:?}"
                        );
                    }
                    TaskType::PickAndPlaceWithMovableRecep => {
                        assert!(
                            v["object_types"][&c.mrecep]["movable_receptacle"]
                                .as_bool()
                                .unwrap(),
                            "{c:?}"
                        );
                        assert!(
                            fits_in(&v, &target, &c.mrecep),
                            "{c:?}: {target} does not fit in {}",
                            c.mrecep
                        );
                        assert!(
                            fits_in(&v, &c.mrecep, &c.parent),
                            "{c:?}: {} does not fit in {}",
                            c.mrecep,
                            c.parent
                        );
                        assert_ne!(room, Room::Bathroom);
                    }
                    _ => {
                        assert!(
                            fits_in(&v, &target, &c.parent),
                            "{c:?}: {target} does not fit in {}",
                            c.parent
                        );
                        assert!(c.mrecep.is_empty() && c.toggle.is_empty());
                    }
                }
                let (class, appliance, rooms): (&str, &str, &[Room]) = match tt {
                    TaskType::PickHeatThenPlaceInRecep => {
                        ("Heatable", "Microwave", &[Room::Kitchen])
                    }
                    TaskType::PickCoolThenPlaceInRecep => ("Coolable", "Fridge", &[Room::Kitchen]),
                    TaskType::PickCleanThenPlaceInRecep => {
                        ("Cleanable", "SinkBasin", &[Room::Kitchen, Room::Bathroom])
                    }
                    _ => continue,
                };
                assert!(
                    in_class(&v, class, &target),
                    "{c:?}: {target} is not {class}"
                );
                assert_ne!(
                    c.parent, appliance,
                    "{c:?}: the appliance is no final receptacle"
                );
                assert!(rooms.contains(&room), "{c:?} in {room:?}");
            }
        }
    }
    assert_eq!(
        seen_types.len(),
        7,
        "every task type has candidates somewhere: {seen_types:?}"
    );
}

#[test]
fn scenes_without_the_needed_objects_get_no_task() {
    let v = vocab();
    let all = everything_scene(&v);
    let without = |types: &[&str]| -> Vec<ObjectMeta> {
        all.iter()
            .filter(|o| !types.contains(&o.object_type.as_str()))
            .cloned()
            .collect()
    };
    let no = |tt, room, scene: &[ObjectMeta]| task::candidates(tt, room, scene).is_err();
    assert!(no(
        TaskType::PickHeatThenPlaceInRecep,
        Room::Kitchen,
        &without(&["Microwave"])
    ));
    assert!(no(
        TaskType::PickCoolThenPlaceInRecep,
        Room::Kitchen,
        &without(&["Fridge"])
    ));
    assert!(no(
        TaskType::PickCleanThenPlaceInRecep,
        Room::Kitchen,
        &without(&["Faucet"])
    ));
    assert!(no(
        TaskType::LookAtObjInLight,
        Room::Bedroom,
        &without(&["DeskLamp", "FloorLamp"])
    ));
    assert!(
        no(TaskType::PickHeatThenPlaceInRecep, Room::Bedroom, &all),
        "heat tasks are kitchen-only"
    );
    // Without knives nothing is sliced; with one instance per type, pick-two needs slicing.
    let knifeless = without(&["Knife", "ButterKnife"]);
    let two = task::candidates(TaskType::PickTwoObjAndPlace, Room::Kitchen, &knifeless);
    assert!(
        two.is_err(),
        "one instance each and no knife: no pick-two task"
    );
    let simple = task::candidates(TaskType::PickAndPlaceSimple, Room::Kitchen, &knifeless).unwrap();
    assert!(simple.iter().all(|c| !c.sliced));
    // A goal already met at the start is no task: the pen lies in the desk.
    let pens = task::candidates(TaskType::PickAndPlaceSimple, Room::Bedroom, &all).unwrap();
    assert!(
        pens.iter().all(|c| c.parent != "Desk"),
        "objects already lie in the desk"
    );
}

fn step(kind: StepKind, object: &str, recep: &str) -> Step {
    Step::new(kind, object, recep)
}

/// A few annotated plans per task type, seeds 0..n.
fn corpus(n: u64) -> Vec<String> {
    use Move::*;
    let routes: [&[Move]; 4] = [
        &[Left, Ahead, Ahead, Right, Ahead],
        &[Ahead, Ahead, Ahead, Ahead, Ahead, Ahead, Ahead],
        &[
            Right, Right, Ahead, Ahead, Left, Ahead, Ahead, Ahead, Right, LookDown,
        ],
        &[LookDown, Left],
    ];
    let specs = [
        (
            "Apple",
            false,
            "CounterTop",
            "",
            "",
            TaskType::PickHeatThenPlaceInRecep,
            StepKind::Heat,
        ),
        (
            "Tomato",
            true,
            "Fridge",
            "",
            "",
            TaskType::PickCoolThenPlaceInRecep,
            StepKind::Cool,
        ),
        (
            "Mug",
            false,
            "CoffeeMachine",
            "",
            "",
            TaskType::PickCleanThenPlaceInRecep,
            StepKind::Clean,
        ),
        (
            "Book",
            false,
            "Sofa",
            "",
            "",
            TaskType::PickTwoObjAndPlace,
            StepKind::Put,
        ),
        (
            "CellPhone",
            false,
            "",
            "",
            "DeskLamp",
            TaskType::LookAtObjInLight,
            StepKind::Toggle,
        ),
        (
            "Pencil",
            false,
            "Desk",
            "Mug",
            "",
            TaskType::PickAndPlaceWithMovableRecep,
            StepKind::Put,
        ),
        (
            "KeyChain",
            false,
            "Dresser",
            "",
            "",
            TaskType::PickAndPlaceSimple,
            StepKind::Put,
        ),
    ];
    let mut texts = Vec::new();
    for seed in 0..n {
        for (i, (o, sliced, p, m, t, tt, kind)) in specs.iter().enumerate() {
            let spec = TaskSpec {
                task_type: *tt,
                object: o.to_string(),
                sliced: *sliced,
                parent: p.to_string(),
                mrecep: m.to_string(),
                toggle: t.to_string(),
            };
            let r = |k: usize| routes[(seed as usize + i + k) % routes.len()].to_vec();
            let steps = vec![
                step(StepKind::Goto(r(0)), "DiningTable", ""),
                step(StepKind::Pickup, &spec.target(), "DiningTable"),
                step(StepKind::Goto(r(1)), if p.is_empty() { t } else { p }, ""),
                step(
                    kind.clone(),
                    &spec.target(),
                    if p.is_empty() { t } else { p },
                ),
            ];
            let room = if i < 3 {
                Room::Kitchen
            } else {
                Room::LivingRoom
            };
            let a = lang::annotate(&spec, &steps, room, &mut Rng::derive(seed, &[i as u64]));
            assert_eq!(
                a.high_descs.len(),
                steps.len(),
                "one instruction per subgoal"
            );
            texts.push(a.task_desc);
            texts.extend(a.high_descs);
        }
    }
    texts
}

fn words(texts: &[String]) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    for t in texts {
        for w in t
            .to_lowercase()
            .split(|c: char| !c.is_alphanumeric() && c != '\'')
            .filter(|w| !w.is_empty())
        {
            *counts.entry(w.to_string()).or_insert(0) += 1;
        }
    }
    counts
}

#[test]
fn grammar_has_a_long_tail_of_rare_words() {
    let texts = corpus(200);
    let counts = words(&texts);
    let total: usize = counts.values().sum();
    let rare = counts.values().filter(|&&c| c * 2000 <= total).count();
    assert!(counts.len() >= 250, "only {} distinct words", counts.len());
    assert!(
        rare * 4 >= counts.len(),
        "only {rare} of {} words are rare (<= 0.05% of tokens)",
        counts.len()
    );
    // Zipf-like: the most common word is far more frequent than the median one.
    let mut freq: Vec<usize> = counts.values().copied().collect();
    freq.sort_unstable_by(|a, b| b.cmp(a));
    assert!(
        freq[0] >= 20 * freq[freq.len() / 2],
        "head {} vs median {}",
        freq[0],
        freq[freq.len() / 2]
    );
    // Directions come from the route.
    assert!(texts.iter().any(|t| t.contains("left")) && texts.iter().any(|t| t.contains("around")));
    let distinct: BTreeSet<&String> = texts.iter().collect();
    assert!(
        distinct.len() * 2 > texts.len(),
        "paraphrases: {} distinct of {}",
        distinct.len(),
        texts.len()
    );
}

#[test]
fn grammar_is_deterministic() {
    assert_eq!(corpus(5), corpus(5));
}

#[test]
fn floor_plan_lists_parse() {
    let fps = FloorPlan::parse_list("procedural:1-3,201").unwrap();
    let names: Vec<&str> = fps.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "ProcFloorPlan1",
            "ProcFloorPlan2",
            "ProcFloorPlan3",
            "ProcFloorPlan201"
        ]
    );
    assert_eq!(FloorPlan::parse_list("10").unwrap()[0].name, "FloorPlan10");
    assert!(
        FloorPlan::parse_list("procedural:99").is_err(),
        "99 is no floor-plan number"
    );
    assert!(FloorPlan::parse_list("kitchen").is_err());
}

struct Quiet;
impl Reporter for Quiet {}

fn generate(out: &Path, seed: u64) -> gen::GenReport {
    let cfg = GenConfig {
        floor_plans: FloorPlan::parse_list("procedural:2,202,302,402,10").unwrap(),
        per_type: 1,
        seed,
        out: out.to_path_buf(),
        seen_split: "valid_seen".into(),
        tries_per_trajectory: 5,
        replay: false,
    };
    let sim = PySim::start(&SimConfig::new(Backend::Stub)).unwrap();
    let mut env = AlfredEnv::new(sim, EnvSettings::default());
    gen::run(&mut env, &cfg, &mut ()).unwrap()
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn gen_is_byte_identical_per_seed_and_the_expert_replays_it() {
    let tmp = std::env::temp_dir().join(format!("etclip-gen-test-{}", std::process::id()));
    let (a, b, c) = (tmp.join("a"), tmp.join("b"), tmp.join("c"));
    let report = generate(&a, 11);
    generate(&b, 11);
    generate(&c, 12);
    let (fa, fb, fc) = (files(&a), files(&b), files(&c));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    assert!(fa == fb, "same seed, different bytes");
    assert!(fa != fc, "another seed gives other trajectories");
    // Every task type in valid_seen; valid_unseen (kitchen 10) has the kitchen ones.
    let seen = &report.per_split_type["valid_seen"];
    assert_eq!(seen.len(), 7, "{report:?}");
    assert!(
        report.per_split_type["valid_unseen"].len() >= 5,
        "{report:?}"
    );

    let refs = loader::list(&Source::Dir {
        dir: a.clone(),
        split: Some("valid_seen".into()),
    })
    .unwrap();
    assert_eq!(refs.len(), 7 * gen::ANNOTATIONS);
    let sim = PySim::start(&SimConfig::new(Backend::Stub)).unwrap();
    let mut env = AlfredEnv::new(sim, EnvSettings::default());
    let mut cache = None;
    let v = vocab();
    for r in loader::list(&Source::Dir {
        dir: a.clone(),
        split: None,
    })
    .unwrap()
    {
        let ep = r.load(&mut cache).unwrap();
        // The written parameters obey the tables too.
        let p = ep.traj.pddl_params.as_ref().unwrap();
        let target = if p.object_sliced {
            format!("{}Sliced", p.object_target)
        } else {
            p.object_target.clone()
        };
        match ep.traj.task_type.unwrap() {
            TaskType::LookAtObjInLight => {
                assert!(in_class(&v, "Toggleable", &p.toggle_target), "{}", ep.id)
            }
            TaskType::PickAndPlaceWithMovableRecep => assert!(
                fits_in(&v, &target, &p.mrecep_target)
                    && fits_in(&v, &p.mrecep_target, &p.parent_target),
                "{}",
                ep.id
            ),
            _ => assert!(fits_in(&v, &target, &p.parent_target), "{}", ep.id),
        }
        let plan = ep.traj.plan.as_ref().unwrap();
        let subgoals = plan.high_pddl.len() - 1; // the final NoOp has no instruction
        assert_eq!(
            ep.instructions().len(),
            subgoals,
            "{}: instructions align with subgoals",
            ep.id
        );
        assert!(plan.low_actions.iter().all(|l| l.high_idx < subgoals));
        for h in &plan.high_pddl {
            assert_planner_action_has_alfreds_form(&h.planner_action, &ep.id);
        }
        // Real THOR's SetObjectPoses moves objects by name: the scene's own names.
        let names: Vec<String> = env
            .sim()
            .reset(&ep.traj.scene.floor_plan)
            .unwrap()
            .objects
            .into_iter()
            .map(|o| o.name)
            .collect();
        for pose in &ep.traj.scene.object_poses {
            assert!(
                names.contains(&pose.object_name),
                "{}: {}",
                ep.id,
                pose.object_name
            );
        }
        let res = run_episode(&mut env, &mut ExpertPolicy::new(), &ep, &mut Quiet).unwrap();
        assert!(
            res.score.success && res.fails == 0,
            "{}: expert replay {res:?}",
            ep.id
        );
        assert_eq!(
            res.last_subgoal + 1,
            res.subgoals as isize,
            "{}: the expert completes every subgoal",
            ep.id
        );
        assert_eq!(
            res.expert_prefix,
            Some(res.decisions),
            "{}: the expert never leaves its plan",
            ep.id
        );
    }
    std::fs::remove_dir_all(&tmp).ok();
}

/// The keys ALFRED's planner writes per subgoal (as in its traj_data.json files).
fn assert_planner_action_has_alfreds_form(a: &PlannerAction, id: &str) {
    let keys: Vec<&str> = a.rest.keys().map(String::as_str).collect();
    let want: &[&str] = match a.action.as_str() {
        "GotoLocation" => &["location"],
        "End" => &["value"],
        "PickupObject" if a.rest.contains_key("coordinateReceptacleObjectId") => &[
            "coordinateObjectId",
            "coordinateReceptacleObjectId",
            "forceVisible",
            "objectId",
        ],
        "PickupObject" | "SliceObject" => &["coordinateObjectId", "forceVisible", "objectId"],
        "PutObject" => &[
            "coordinateObjectId",
            "coordinateReceptacleObjectId",
            "forceVisible",
            "objectId",
            "receptacleObjectId",
        ],
        "HeatObject" | "CoolObject" => {
            &["coordinateReceptacleObjectId", "forceVisible", "objectId"]
        }
        "CleanObject" => &[
            "cleanObjectId",
            "coordinateObjectId",
            "coordinateReceptacleObjectId",
            "forceVisible",
            "objectId",
        ],
        "ToggleObject" => &[
            "coordinateObjectId",
            "coordinateReceptacleObjectId",
            "forceVisible",
            "objectId",
        ],
        other => panic!("{id}: unknown subgoal {other}"),
    };
    assert_eq!(keys, want, "{id}: {a:?}");
    let object = a.str_key("objectId").unwrap_or_default();
    let appliance = match a.action.as_str() {
        "HeatObject" => "Microwave|",
        "CoolObject" => "Fridge|",
        "CleanObject" => "SinkBasin",
        _ => "",
    };
    assert!(object.contains(appliance), "{id}: {a:?}");
    if let Some(c) = a.rest.get("coordinateObjectId") {
        // [type, [x, x, z, z, y, y]] in grid units.
        let b = c[1].as_array().unwrap();
        assert!(
            c[0].is_string() && b.len() == 6 && b[0] == b[1] && b[2] == b[3],
            "{id}: {a:?}"
        );
    }
}
