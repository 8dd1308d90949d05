//! ALFRED's `traj_data.json` as serde types, and [`Episode`] = one trajectory x
//! one language annotation.
//!
//! Every field of the format is typed (et_alfred.md §4.4). Fields missing from
//! slimmed copies (`images`, `discrete_action.args.mask`) and from test splits
//! (`task_type`, `pddl_params`, `plan`, annotation `votes`) are `Option`s.
//! Free-form THOR calls (`api_action`, `planner_action`) keep their extra keys
//! in a JSON map so they can be replayed verbatim. Reading files is the
//! loader's job; this module only parses text.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Deserializer, Serialize};
use serde_json::{Map, Value};

use crate::vocab::{Action, TaskType};

/// A 3-vector as THOR writes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Vec3 {
    #[serde(deserialize_with = "coordinate")]
    pub x: f64,
    #[serde(deserialize_with = "coordinate")]
    pub y: f64,
    #[serde(deserialize_with = "coordinate")]
    pub z: f64,
}

impl Vec3 {
    pub fn sub(self, o: Vec3) -> Vec3 {
        Vec3 { x: self.x - o.x, y: self.y - o.y, z: self.z - o.z }
    }
    pub fn dot(self, o: Vec3) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    pub fn norm(self) -> f64 {
        self.dot(self).sqrt()
    }
}

/// The largest magnitude a position (metres) or angle (degrees) may have.
/// THOR's rooms span about 10 m; anything past this is a corrupt file, and
/// would otherwise fail far away (the simulator's two-decimal objectIds).
pub const MAX_COORDINATE: f64 = 1000.0;

/// A finite number within [`MAX_COORDINATE`]; the error names the value, and
/// the parser adds the file and field.
fn coordinate<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    checked_coordinate(f64::deserialize(d)?).map_err(serde::de::Error::custom)
}

/// `v` where it is a finite number within [`MAX_COORDINATE`], else the error naming it.
pub fn checked_coordinate(v: f64) -> Result<f64, String> {
    if v.is_finite() && v.abs() <= MAX_COORDINATE {
        return Ok(v);
    }
    // 1e308 prints as 309 digits with `{}`.
    let shown = if v.is_finite() && v.abs() >= 1e9 { format!("{v:e}") } else { v.to_string() };
    Err(format!("{shown} is out of range (want a finite number within ±{MAX_COORDINATE})"))
}

/// One `traj_data.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrajData {
    pub task_id: String,
    /// Absent in tests_seen / tests_unseen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task_type: Option<TaskType>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pddl_params: Option<PddlParams>,
    pub scene: Scene,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan: Option<Plan>,
    pub turk_annotations: TurkAnnotations,
    /// Frame list of the recorded expert video (absent in slimmed copies).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub images: Option<Vec<ImageEntry>>,
}

/// Goal parameters; empty strings mean "not used by this task type".
#[derive(Debug, Clone, Serialize, Deserialize, Default, PartialEq)]
pub struct PddlParams {
    pub object_target: String,
    pub parent_target: String,
    pub mrecep_target: String,
    pub toggle_target: String,
    pub object_sliced: bool,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Scene {
    /// "FloorPlanN" (ALFRED) or "ProcFloorPlanN" (procedural stub scenes).
    pub floor_plan: String,
    pub scene_num: i64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub random_seed: Option<i64>,
    pub init_action: InitAction,
    pub object_poses: Vec<ObjectPose>,
    pub object_toggles: Vec<ObjectToggle>,
    pub dirty_and_empty: bool,
}

/// The TeleportFull that places the agent at the start.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct InitAction {
    pub action: String,
    #[serde(deserialize_with = "coordinate")]
    pub x: f64,
    #[serde(deserialize_with = "coordinate")]
    pub y: f64,
    #[serde(deserialize_with = "coordinate")]
    pub z: f64,
    #[serde(deserialize_with = "coordinate")]
    pub rotation: f64,
    #[serde(deserialize_with = "coordinate")]
    pub horizon: f64,
    #[serde(default)]
    pub rotate_on_teleport: bool,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ObjectPose {
    pub object_name: String,
    pub position: Vec3,
    pub rotation: Vec3,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ObjectToggle {
    pub object_type: String,
    pub is_on: bool,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Plan {
    pub high_pddl: Vec<HighPddl>,
    pub low_actions: Vec<LowAction>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HighPddl {
    pub high_idx: usize,
    pub discrete_action: HighDiscreteAction,
    pub planner_action: PlannerAction,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HighDiscreteAction {
    pub action: String,
    pub args: Vec<String>,
}

/// The planner's action: `action` plus free-form keys (location, objectId,
/// receptacleObjectId, coordinateObjectId, forceVisible, value, ...).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlannerAction {
    pub action: String,
    #[serde(flatten)]
    pub rest: Map<String, Value>,
}

impl PlannerAction {
    /// A string-valued key (e.g. "objectId", "location").
    pub fn str_key(&self, key: &str) -> Option<&str> {
        self.rest.get(key).and_then(Value::as_str)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LowAction {
    pub high_idx: usize,
    pub api_action: ApiAction,
    pub discrete_action: LowDiscreteAction,
}

/// A THOR call as recorded: `action` plus its keys (objectId, receptacleObjectId, ...).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ApiAction {
    pub action: String,
    #[serde(flatten)]
    pub rest: Map<String, Value>,
}

impl ApiAction {
    pub fn object_id(&self) -> Option<&str> {
        self.rest.get("objectId").and_then(Value::as_str)
    }
    pub fn receptacle_object_id(&self) -> Option<&str> {
        self.rest.get("receptacleObjectId").and_then(Value::as_str)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LowDiscreteAction {
    /// An E.T. action name, e.g. "LookDown_15" or "PickupObject".
    pub action: String,
    pub args: LowArgs,
}

impl LowDiscreteAction {
    /// The typed action, if the name is one of the 13.
    pub fn typed(&self) -> Option<Action> {
        Action::from_name(&self.action)
    }
}

/// Interaction arguments (empty for navigation).
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct LowArgs {
    /// [x1, y1, x2, y2] in the 300x300 frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bbox: Option<Vec<i64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub point: Option<Vec<i64>>,
    /// Run-length mask: [start, length] pairs over the row-major 300x300 image.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<Vec<[u64; 2]>>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TurkAnnotations {
    pub anns: Vec<Annotation>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Annotation {
    pub task_desc: String,
    pub high_descs: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub assignment_id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub votes: Option<Vec<i64>>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ImageEntry {
    pub high_idx: usize,
    pub low_idx: usize,
    pub image_name: String,
}

/// Why a traj_data text did not parse: `field` is the JSON path (e.g.
/// `plan.low_actions[3].high_idx`).
#[derive(Debug, Clone, thiserror::Error)]
#[error("{}: field `{field}`: {message}", path.display())]
pub struct ParseError {
    pub path: PathBuf,
    pub field: String,
    pub message: String,
}

impl TrajData {
    /// Parses traj_data text; `path` is only used to name the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<TrajData, ParseError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        serde_path_to_error::deserialize(de).map_err(|e| ParseError {
            path: path.to_path_buf(),
            field: match e.path().to_string() {
                p if p == "." => "(root)".to_string(),
                p => p,
            },
            message: e.inner().to_string(),
        })
    }

    /// Number of expert low-level actions (ALFRED's path-length weight L*).
    pub fn expert_len(&self) -> Option<usize> {
        self.plan.as_ref().map(|p| p.low_actions.len())
    }
}

/// One evaluation unit: a trajectory with one of its annotations.
#[derive(Debug, Clone)]
pub struct Episode {
    /// "task_path:repeat_idx", e.g.
    /// "pick_heat_then_place_in_recep-Apple-None-DiningTable-26/trial_T20190907_060234_011675:0".
    pub id: String,
    pub repeat_idx: usize,
    /// The file it came from.
    pub path: PathBuf,
    pub traj: Arc<TrajData>,
}

impl Episode {
    /// The annotation this episode uses.
    pub fn annotation(&self) -> &Annotation {
        &self.traj.turk_annotations.anns[self.repeat_idx]
    }
    /// Goal instruction (`task_desc`).
    pub fn goal(&self) -> &str {
        &self.annotation().task_desc
    }
    /// Step-by-step instructions (`high_descs`).
    pub fn instructions(&self) -> &[String] {
        &self.annotation().high_descs
    }
    pub fn task_type(&self) -> Option<TaskType> {
        self.traj.task_type
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIN: &str = r#"{"task_id":"t","scene":{"floor_plan":"FloorPlan1","scene_num":1,
        "init_action":{"action":"TeleportFull","x":0,"y":0.9,"z":0,"rotation":90,"horizon":30,"rotateOnTeleport":true},
        "object_poses":[],"object_toggles":[],"dirty_and_empty":false},
        "turk_annotations":{"anns":[{"task_desc":"do it","high_descs":["a"]}]}}"#;

    #[test]
    fn test_split_file_without_task_type_parses() {
        let t = TrajData::parse(MIN, Path::new("x.json")).unwrap();
        assert!(t.task_type.is_none() && t.plan.is_none() && t.expert_len().is_none());
    }

    #[test]
    fn error_names_file_and_field() {
        let bad = MIN.replace(r#""scene_num":1"#, r#""scene_num":"one""#);
        let e = TrajData::parse(&bad, Path::new("dir/traj_data.json")).unwrap_err();
        assert_eq!(e.field, "scene.scene_num");
        let msg = e.to_string();
        assert!(
            msg.contains("dir/traj_data.json") && msg.contains("scene.scene_num"),
            "{msg}"
        );
        let bad = MIN.replace(r#""task_id":"t","#, r#""task_id":"t","task_type":"fly","#);
        let e = TrajData::parse(&bad, Path::new("f")).unwrap_err();
        assert_eq!(e.field, "task_type");
    }

    #[test]
    fn out_of_range_numbers_are_named_like_a_wrong_type() {
        let pose = r#""object_poses":[{"objectName":"Apple_1","position":{"x":X,"y":0.9,"z":0},"rotation":{"x":0,"y":270,"z":0}}]"#;
        for (x, shown) in [("1e308", "1e308"), ("-1001", "-1001"), ("1e400", "")] {
            let bad = MIN.replace(r#""object_poses":[]"#, &pose.replace('X', x));
            let e = TrajData::parse(&bad, Path::new("dir/traj_data.json")).unwrap_err();
            assert_eq!(e.field, "scene.object_poses[0].position.x", "{x}");
            let msg = e.to_string();
            assert!(msg.starts_with("dir/traj_data.json: field `scene.object_poses[0].position.x`: "), "{msg}");
            assert!(msg.contains(shown), "{msg}");
        }
        let bad = MIN.replace(r#""horizon":30"#, r#""horizon":1e30"#);
        let e = TrajData::parse(&bad, Path::new("f")).unwrap_err();
        assert_eq!(e.field, "scene.init_action.horizon");
        assert!(TrajData::parse(&MIN.replace(r#""object_poses":[]"#, &pose.replace('X', "-0.25")), Path::new("f")).is_ok());
    }
}
