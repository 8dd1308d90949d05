//! The simulator boundary: THOR-style metadata types, the [`Simulator`] trait,
//! the pyo3 backend that drives `sim_bridge/bridge.py` (stub or real THOR), and
//! a scripted fake for tests that need no Python.
//!
//! A step returns parsed metadata only; frames and instance segmentation of the
//! last event are fetched on request ([`Simulator::frame`],
//! [`Simulator::instances`]), so a client that never looks pays nothing (the stub
//! renders lazily). ALFRED semantics (which calls to send) live in `env`, not here.

use std::path::PathBuf;

use serde::{Deserialize, Deserializer, Serialize};
use serde_json::Value;

use crate::episode::{checked_coordinate, Vec3};
use crate::timing::{Span, Stopwatch, Timing};

/// The parts of THOR's `event.metadata` that etclip reads; other keys are ignored.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
#[serde(rename_all = "camelCase")]
pub struct Metadata {
    pub last_action_success: bool,
    #[serde(default, deserialize_with = "null_as_default")]
    pub error_message: String,
    #[serde(default, deserialize_with = "null_as_default")]
    pub last_action: String,
    /// What the last action returned (GetReachablePositions: a list of {x, y, z}); null for most.
    #[serde(default, skip_serializing_if = "Value::is_null")]
    pub action_return: Value,
    pub agent: Agent,
    #[serde(default)]
    pub inventory_objects: Vec<InventoryObject>,
    #[serde(default)]
    pub objects: Vec<ObjectMeta>,
}

#[derive(Debug, Clone, Serialize, Deserialize, Default)]
#[serde(rename_all = "camelCase")]
pub struct Agent {
    pub position: Vec3,
    pub rotation: Vec3,
    pub camera_horizon: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, Default)]
#[serde(rename_all = "camelCase")]
pub struct InventoryObject {
    pub object_id: String,
    #[serde(default)]
    pub object_type: String,
}

/// One entry of `metadata.objects`.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
#[serde(rename_all = "camelCase", default)]
pub struct ObjectMeta {
    /// The scene's name for the object ("Apple_4f12a6e3"), what SetObjectPoses matches.
    pub name: String,
    pub object_id: String,
    pub object_type: String,
    pub visible: bool,
    pub position: Vec3,
    pub rotation: Vec3,
    pub distance: f64,
    pub receptacle: bool,
    /// Outer `None`: the key is absent; inner `None`: THOR sent null
    /// (ALFRED's movable-receptacle check tests for the key itself).
    #[serde(deserialize_with = "present")]
    pub receptacle_object_ids: Option<Option<Vec<String>>>,
    #[serde(deserialize_with = "null_as_default")]
    pub parent_receptacles: Option<Vec<String>>,
    pub pickupable: bool,
    pub openable: bool,
    pub is_open: bool,
    pub toggleable: bool,
    pub is_toggled: bool,
    pub sliceable: bool,
    pub is_sliced: bool,
    pub dirtyable: bool,
    pub is_dirty: bool,
}

impl ObjectMeta {
    /// `receptacleObjectIds`, with absent and null both read as `None`.
    pub fn contents(&self) -> Option<&[String]> {
        self.receptacle_object_ids
            .as_ref()
            .and_then(|o| o.as_deref())
    }
    /// ALFRED's `prune_by_any_interaction`: objects a policy can act on at all.
    pub fn is_interactive(&self) -> bool {
        self.pickupable || self.receptacle || self.openable || self.toggleable || self.sliceable
    }
}

impl Metadata {
    pub fn object(&self, id: &str) -> Option<&ObjectMeta> {
        self.objects.iter().find(|o| o.object_id == id)
    }
    /// The held object's id, if any.
    pub fn held(&self) -> Option<&str> {
        self.inventory_objects.first().map(|o| o.object_id.as_str())
    }
}

fn null_as_default<'de, D: Deserializer<'de>, T: Default + Deserialize<'de>>(
    d: D,
) -> Result<T, D::Error> {
    Ok(Option::<T>::deserialize(d)?.unwrap_or_default())
}

fn present<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
) -> Result<Option<Option<T>>, D::Error> {
    Option::<T>::deserialize(d).map(Some)
}

/// An RGB frame, row-major HxWx3.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

/// Instance segmentation as labels: `labels[y * width + x]` indexes `ids`;
/// `ids[k]` is the objectId of that colour, `None` for colours THOR maps to no
/// object (walls, floor...).
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceMap {
    pub width: usize,
    pub height: usize,
    pub labels: Vec<u32>,
    pub ids: Vec<Option<String>>,
}

/// The camera's height above the agent's reported position y (THOR's default agent).
pub const EYE_ABOVE_AGENT: f64 = 0.675;

impl InstanceMap {
    /// How far a pixel (x, y) lies from the frame's centre, in frame widths and heights.
    pub fn off_centre(&self, (x, y): (f64, f64)) -> f64 {
        ((x / self.width as f64 - 0.5).powi(2) + (y / self.height as f64 - 0.5).powi(2)).sqrt()
    }

    /// The label whose colour is this object's.
    pub fn label_of(&self, object_id: &str) -> Option<usize> {
        self.ids.iter().position(|id| id.as_deref() == Some(object_id))
    }

    /// Per label, its pixel count and the centroid (x, y) of its pixels.
    pub fn pixel_stats(&self) -> (Vec<usize>, Vec<Option<(f64, f64)>>) {
        let n = self.ids.len();
        let (mut count, mut sx, mut sy) = (vec![0usize; n], vec![0.0f64; n], vec![0.0f64; n]);
        for (i, &l) in self.labels.iter().enumerate() {
            let l = l as usize;
            count[l] += 1;
            sx[l] += (i % self.width) as f64;
            sy[l] += (i / self.width) as f64;
        }
        let centroids =
            (0..n).map(|k| (count[k] > 0).then(|| (sx[k] / count[k] as f64, sy[k] / count[k] as f64))).collect();
        (count, centroids)
    }
}

/// Depth as THOR's `depth_frame`: z-depth in metres, row-major HxW.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    pub width: usize,
    pub height: usize,
    pub metres: Vec<f32>,
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The Python side raised; `message` holds the traceback.
    #[error("simulator raised: {message}")]
    Python { message: String },
    /// The simulator answered something etclip can't read.
    #[error("simulator protocol: {0}")]
    Protocol(String),
    /// The simulator process died or stopped answering.
    #[error("simulator crashed: {0}")]
    Crashed(String),
}

/// What `env` needs from a simulator: ai2thor 2.1.0's reset/step, plus frames on request.
pub trait Simulator {
    /// Loads a scene ("FloorPlanN" / "ProcFloorPlanN").
    fn reset(&mut self, scene: &str) -> Result<Metadata, SimError>;
    /// Sends one THOR call (a JSON object with `action` and its keys).
    fn step(&mut self, action: &Value) -> Result<Metadata, SimError>;
    /// RGB frame of the last event.
    fn frame(&mut self) -> Result<Frame, SimError>;
    /// Instance segmentation of the last event, as interactions resolve against it: on the stub every
    /// object THOR's visibility rule sees has pixels, even where the stub's boxes hide it.
    fn instances(&mut self) -> Result<InstanceMap, SimError>;
    /// The segmentation of what the RGB frame shows (perception labels, the oracle); on AI2-THOR the same.
    fn drawn_instances(&mut self) -> Result<InstanceMap, SimError> {
        self.instances()
    }
    /// Depth of the last event (pretraining targets; the agent never sees it).
    fn depth(&mut self) -> Result<DepthMap, SimError>;
    /// Running totals of simulator and bridge time (zero where not measured).
    fn timing(&self) -> Timing {
        Timing::default()
    }
}

/// Which Python controller the bridge drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// `sim_bridge.Controller`, the stub simulator.
    Stub,
    /// `sim_bridge.thor`, real AI2-THOR.
    Thor,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Stub => "stub",
            Backend::Thor => "thor",
        }
    }
}

/// How to start a Python simulator.
#[derive(Debug, Clone, Serialize)]
pub struct SimConfig {
    pub backend: Backend,
    pub width: usize,
    pub height: usize,
    /// A folder holding `sim_bridge`, put on `sys.path` only where the package is not installed
    /// (`pip install -e ./sim_bridge`): the checkout this binary was built from.
    pub python_path: PathBuf,
    /// ALFRED data for the stub's `FloorPlanN` scenes: the source's root, else `$ALFRED_ROOT`, else
    /// `../shared/alfred` from the current folder. The stub never turns a missing ALFRED plan into a
    /// procedural one.
    pub alfred_root: Option<PathBuf>,
}

impl SimConfig {
    pub fn new(backend: Backend) -> SimConfig {
        SimConfig {
            backend,
            width: 300,
            height: 300,
            python_path: PathBuf::from(env!("CARGO_MANIFEST_DIR")),
            alfred_root: crate::loader::default_alfred_root(std::path::Path::new(".")),
        }
    }

    /// The episodes' own ALFRED root, where they come from one.
    pub fn with_alfred_root(mut self, root: Option<PathBuf>) -> SimConfig {
        self.alfred_root = root.or(self.alfred_root);
        self
    }
}

pub use py::PySim;

mod py {
    //! The in-process pyo3 backend.
    use pyo3::prelude::*;
    use pyo3::types::{PyBytes, PyDict, PyList, PyString, PyTracebackMethods};
    use pyo3::intern;

    use super::*;

    /// A `sim_bridge.bridge.Bridge` in the embedded interpreter.
    pub struct PySim {
        bridge: Py<PyAny>,
        width: usize,
        height: usize,
        timing: Timing,
    }

    fn py_err(py: Python<'_>, e: PyErr) -> SimError {
        let tb = e
            .traceback(py)
            .and_then(|t| t.format().ok())
            .unwrap_or_default();
        SimError::Python {
            message: format!("{tb}{e}"),
        }
    }

    /// The event's metadata dict read straight into [`Metadata`], as serde reads its JSON: the same keys,
    /// defaults for those serde defaults; null reads as absent. `json.dumps` of the whole tree (about 50 KB,
    /// most of it keys etclip never reads) took more time than the simulator's step, render included. Keys
    /// are interned Python strings (`intern!`): a `&str` key would be a new string, hashed, at every lookup.
    pub(super) fn metadata(o: Bound<'_, PyAny>) -> Result<Metadata, SimError> {
        let py = o.py();
        let d = as_dict(&o, "metadata")?;
        let agent = as_dict(&required(&d, intern!(py, "agent"))?, "agent")?;
        Ok(Metadata {
            last_action_success: extract(&required(&d, intern!(py, "lastActionSuccess"))?, "lastActionSuccess")?,
            error_message: text(&d, intern!(py, "errorMessage"))?,
            last_action: text(&d, intern!(py, "lastAction"))?,
            action_return: match get(&d, intern!(py, "actionReturn"))? {
                // rare (GetReachablePositions) and of any shape: through JSON
                Some(v) => {
                    let dumps = |v| py.import("json")?.call_method1("dumps", (v,))?.extract::<String>();
                    let json = dumps(v).map_err(|e| py_err(py, e))?;
                    serde_json::from_str(&json).map_err(|e| SimError::Protocol(format!("metadata: actionReturn: {e}")))?
                }
                None => Value::Null,
            },
            agent: Agent {
                position: vec3(&agent, intern!(py, "position"))?,
                rotation: vec3(&agent, intern!(py, "rotation"))?,
                camera_horizon: extract(&required(&agent, intern!(py, "cameraHorizon"))?, "cameraHorizon")?,
            },
            inventory_objects: list(&d, intern!(py, "inventoryObjects"), |o| {
                Ok(InventoryObject {
                    object_id: extract(&required(o, intern!(py, "objectId"))?, "objectId")?,
                    object_type: text(o, intern!(py, "objectType"))?,
                })
            })?,
            objects: list(&d, intern!(py, "objects"), object)?,
        })
    }

    /// One of `metadata.objects`; absent keys take their defaults, as `ObjectMeta`'s serde does.
    fn object(o: &Bound<'_, PyDict>) -> Result<ObjectMeta, SimError> {
        let py = o.py();
        let flag = |key: &Bound<'_, PyString>| -> Result<bool, SimError> { get(o, key)?.map_or(Ok(false), |v| extract(&v, key)) };
        let ids = |key: &Bound<'_, PyString>| -> Result<Option<Vec<String>>, SimError> { get(o, key)?.map(|v| extract(&v, key)).transpose() };
        let vec3_or_default = |key: &Bound<'_, PyString>| -> Result<Vec3, SimError> {
            if get(o, key)?.is_some() { vec3(o, key) } else { Ok(Vec3::default()) }
        };
        let receptacle_ids = intern!(py, "receptacleObjectIds");
        Ok(ObjectMeta {
            name: text(o, intern!(py, "name"))?,
            object_id: text(o, intern!(py, "objectId"))?,
            object_type: text(o, intern!(py, "objectType"))?,
            visible: flag(intern!(py, "visible"))?,
            position: vec3_or_default(intern!(py, "position"))?,
            rotation: vec3_or_default(intern!(py, "rotation"))?,
            distance: get(o, intern!(py, "distance"))?.map_or(Ok(0.0), |v| extract(&v, "distance"))?,
            receptacle: flag(intern!(py, "receptacle"))?,
            // ALFRED tells an absent key from a null one here
            receptacle_object_ids: match o.contains(receptacle_ids).map_err(|e| py_err(py, e))? {
                true => Some(ids(receptacle_ids)?),
                false => None,
            },
            parent_receptacles: ids(intern!(py, "parentReceptacles"))?,
            pickupable: flag(intern!(py, "pickupable"))?,
            openable: flag(intern!(py, "openable"))?,
            is_open: flag(intern!(py, "isOpen"))?,
            toggleable: flag(intern!(py, "toggleable"))?,
            is_toggled: flag(intern!(py, "isToggled"))?,
            sliceable: flag(intern!(py, "sliceable"))?,
            is_sliced: flag(intern!(py, "isSliced"))?,
            dirtyable: flag(intern!(py, "dirtyable"))?,
            is_dirty: flag(intern!(py, "isDirty"))?,
        })
    }

    fn as_dict<'py>(o: &Bound<'py, PyAny>, what: impl std::fmt::Display) -> Result<Bound<'py, PyDict>, SimError> {
        o.cast::<PyDict>().cloned().map_err(|e| SimError::Protocol(format!("metadata: {what}: {e}")))
    }

    /// `key`'s value; `None` where it is absent or null.
    fn get<'py>(d: &Bound<'py, PyDict>, key: &Bound<'py, PyString>) -> Result<Option<Bound<'py, PyAny>>, SimError> {
        Ok(d.get_item(key).map_err(|e| py_err(d.py(), e))?.filter(|v| !v.is_none()))
    }

    fn required<'py>(d: &Bound<'py, PyDict>, key: &Bound<'py, PyString>) -> Result<Bound<'py, PyAny>, SimError> {
        get(d, key)?.ok_or_else(|| SimError::Protocol(format!("metadata: missing field `{key}`")))
    }

    fn extract<'py, T: for<'a> FromPyObject<'a, 'py, Error = PyErr>>(v: &Bound<'py, PyAny>, key: impl std::fmt::Display) -> Result<T, SimError> {
        v.extract().map_err(|e| SimError::Protocol(format!("metadata: {key}: {e}")))
    }

    /// A string field; absent or null reads as empty, as `null_as_default` does.
    fn text<'py>(d: &Bound<'py, PyDict>, key: &Bound<'py, PyString>) -> Result<String, SimError> {
        get(d, key)?.map_or(Ok(String::new()), |v| extract(&v, key))
    }

    fn vec3<'py>(d: &Bound<'py, PyDict>, key: &Bound<'py, PyString>) -> Result<Vec3, SimError> {
        let py = d.py();
        let v = as_dict(&required(d, key)?, key)?;
        let axis = |a: &Bound<'py, PyString>| -> Result<f64, SimError> {
            checked_coordinate(extract(&required(&v, a)?, a)?).map_err(|e| SimError::Protocol(format!("metadata: {key}.{a}: {e}")))
        };
        Ok(Vec3 { x: axis(intern!(py, "x"))?, y: axis(intern!(py, "y"))?, z: axis(intern!(py, "z"))? })
    }

    /// A list of dicts, each read by `item`; absent or null reads as empty.
    fn list<'py, T>(d: &Bound<'py, PyDict>, key: &Bound<'py, PyString>, item: impl Fn(&Bound<'py, PyDict>) -> Result<T, SimError>) -> Result<Vec<T>, SimError> {
        let Some(v) = get(d, key)? else { return Ok(Vec::new()) };
        let items = v.cast::<PyList>().map_err(|e| SimError::Protocol(format!("metadata: {key}: {e}")))?;
        items.iter().map(|o| item(&as_dict(&o, key)?)).collect()
    }

    impl PySim {
        /// Calls a bridge method with at most one argument and converts its answer; the call is simulator
        /// time, the rest (the GIL, the conversion, copies) bridge time.
        fn call<T>(
            &mut self,
            method: &str,
            arg: Option<&str>,
            convert: impl FnOnce(Bound<'_, PyAny>) -> Result<T, SimError>,
        ) -> Result<T, SimError> {
            let start = Stopwatch::start();
            let mut in_python = Span::default();
            let r = Python::attach(|py| {
                let bridge = self.bridge.bind(py);
                let called = Stopwatch::start();
                let answer = match arg {
                    Some(a) => bridge.call_method1(method, (a,)),
                    None => bridge.call_method0(method),
                };
                in_python = called.elapsed();
                convert(answer.map_err(|e| py_err(py, e))?)
            });
            self.timing.sim += in_python;
            self.timing.bridge += start.elapsed() - in_python;
            r
        }

        /// An instance map from the bridge's `method`.
        fn labels(&mut self, method: &str) -> Result<InstanceMap, SimError> {
            let (width, height) = (self.width, self.height);
            self.call(method, None, |o| {
                let (labels, ids): (Bound<'_, PyBytes>, Vec<Option<String>>) =
                    o.extract().map_err(|e| py_err(o.py(), e))?;
                let raw = labels.as_bytes();
                let n = width * height;
                if raw.len() != n * 4 {
                    return Err(SimError::Protocol(format!(
                        "instance labels have {} bytes, want {}",
                        raw.len(),
                        n * 4
                    )));
                }
                let labels: Vec<u32> = raw
                    .chunks_exact(4)
                    .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                if labels.iter().any(|&l| l as usize >= ids.len()) {
                    return Err(SimError::Protocol("instance label out of range".into()));
                }
                Ok(InstanceMap { width, height, labels, ids })
            })
        }

        pub fn start(cfg: &SimConfig) -> Result<PySim, SimError> {
            Python::attach(|py| {
                let r = (|| -> PyResult<Py<PyAny>> {
                    // The installed package first, so a binary run from any folder finds the stub.
                    let installed = !py.import("importlib.util")?.call_method1("find_spec", ("sim_bridge",))?.is_none();
                    let path = py.import("sys")?.getattr("path")?;
                    let root = cfg.python_path.to_string_lossy().into_owned();
                    if !installed && !path.contains(&root)? {
                        path.call_method1("append", (root,))?;
                    }
                    let m = py.import("sim_bridge.bridge")?;
                    Ok(m.getattr("Bridge")?
                        .call1((cfg.backend.name(), cfg.width, cfg.height, cfg.alfred_root.as_deref()))?
                        .unbind())
                })();
                r.map(|bridge| PySim {
                    bridge,
                    width: cfg.width,
                    height: cfg.height,
                    timing: Timing::default(),
                })
                .map_err(|e| py_err(py, e))
            })
        }
    }

    impl Simulator for PySim {
        fn reset(&mut self, scene: &str) -> Result<Metadata, SimError> {
            self.call("reset", Some(scene), metadata)
        }

        fn step(&mut self, action: &Value) -> Result<Metadata, SimError> {
            self.call("step", Some(&action.to_string()), metadata)
        }

        fn frame(&mut self) -> Result<Frame, SimError> {
            let (width, height) = (self.width, self.height);
            self.call("frame", None, |o| {
                let b = o
                    .cast::<PyBytes>()
                    .map_err(|e| SimError::Protocol(e.to_string()))?;
                let rgb = b.as_bytes().to_vec();
                if rgb.len() != width * height * 3 {
                    return Err(SimError::Protocol(format!(
                        "frame has {} bytes, want {height}x{width}x3",
                        rgb.len()
                    )));
                }
                Ok(Frame { width, height, rgb })
            })
        }

        fn instances(&mut self) -> Result<InstanceMap, SimError> {
            self.labels("instances")
        }
        fn drawn_instances(&mut self) -> Result<InstanceMap, SimError> {
            self.labels("drawn_instances")
        }

        fn depth(&mut self) -> Result<DepthMap, SimError> {
            let (width, height) = (self.width, self.height);
            self.call("depth", None, |o| {
                let raw = o.cast::<PyBytes>().map_err(|e| SimError::Protocol(e.to_string()))?.as_bytes();
                if raw.len() != width * height * 4 {
                    return Err(SimError::Protocol(format!("depth has {} bytes, want {height}x{width}x4", raw.len())));
                }
                let metres = raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
                Ok(DepthMap { width, height, metres })
            })
        }

        fn timing(&self) -> Timing {
            self.timing
        }
    }

    impl Drop for PySim {
        fn drop(&mut self) {
            Python::attach(|py| {
                let _ = self.bridge.bind(py).call_method0("stop");
            });
        }
    }

    /// Runs `code` in the embedded interpreter and returns `repr` of its last
    /// expression's value bound to `result` (used by tests and diagnostics).
    pub fn eval_python(code: &str) -> Result<String, SimError> {
        Python::attach(|py| {
            let globals = pyo3::types::PyDict::new(py);
            let c = std::ffi::CString::new(code).map_err(|e| SimError::Protocol(e.to_string()))?;
            py.run(&c, Some(&globals), None)
                .map_err(|e| py_err(py, e))?;
            let r = globals.get_item("result").map_err(|e| py_err(py, e))?;
            Ok(r.map(|v| v.to_string()).unwrap_or_default())
        })
    }
}

pub use py::eval_python;

pub mod fake {
    //! A scripted simulator for tests: a metadata state, a Rust closure that
    //! applies each call to it, and fixed frames. Records every call.
    use super::*;

    /// Applies one THOR call to the state; returns whether it succeeded.
    pub type Rules = Box<dyn FnMut(&Value, &mut Metadata) -> bool>;

    pub struct FakeSim {
        pub state: Metadata,
        pub rules: Rules,
        pub calls: Vec<Value>,
        pub instances: InstanceMap,
        /// Scene name of the last reset.
        pub scene: String,
    }

    impl FakeSim {
        pub fn new(state: Metadata, instances: InstanceMap, rules: Rules) -> FakeSim {
            FakeSim {
                state,
                rules,
                calls: Vec::new(),
                instances,
                scene: String::new(),
            }
        }
    }

    impl Simulator for FakeSim {
        fn reset(&mut self, scene: &str) -> Result<Metadata, SimError> {
            self.scene = scene.to_string();
            self.state.last_action_success = true;
            Ok(self.state.clone())
        }
        fn step(&mut self, action: &Value) -> Result<Metadata, SimError> {
            self.calls.push(action.clone());
            let ok = (self.rules)(action, &mut self.state);
            self.state.last_action_success = ok;
            self.state.last_action = action["action"].as_str().unwrap_or_default().to_string();
            Ok(self.state.clone())
        }
        fn frame(&mut self) -> Result<Frame, SimError> {
            let (w, h) = (self.instances.width, self.instances.height);
            Ok(Frame {
                width: w,
                height: h,
                rgb: vec![0; w * h * 3],
            })
        }
        fn instances(&mut self) -> Result<InstanceMap, SimError> {
            Ok(self.instances.clone())
        }
        /// A wall 1 m ahead everywhere.
        fn depth(&mut self) -> Result<DepthMap, SimError> {
            let (width, height) = (self.instances.width, self.instances.height);
            Ok(DepthMap { width, height, metres: vec![1.0; width * height] })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_parses_thor_json() {
        let m: Metadata = serde_json::from_str(
            r#"{"lastActionSuccess":true,"errorMessage":null,"agent":{"position":{"x":1,"y":0.9,"z":2},
            "rotation":{"x":0,"y":90,"z":0},"cameraHorizon":30},"inventoryObjects":[],
            "actionReturn":[{"x":0.25,"y":0.9,"z":-0.5}],
            "objects":[{"name":"Apple_1a2b","objectId":"Apple|+01.00|+00.90|+02.00","objectType":"Apple","visible":true,
            "position":{"x":1,"y":0.9,"z":2},"rotation":{"x":0,"y":270,"z":0},"receptacleObjectIds":null,"parentReceptacles":null,"pickupable":true,"extra":1},
            {"objectId":"Bowl|1","objectType":"Bowl","receptacleObjectIds":["a"]}]}"#,
        )
        .unwrap();
        assert_eq!(m.objects[0].receptacle_object_ids, Some(None));
        assert_eq!(
            (m.objects[0].name.as_str(), m.objects[0].rotation.y),
            ("Apple_1a2b", 270.0)
        );
        assert_eq!(m.action_return[0]["z"], -0.5);
        assert_eq!(m.objects[1].contents(), Some(&["a".to_string()][..]));
        assert!(m.error_message.is_empty());
        let no_key: ObjectMeta = serde_json::from_str(r#"{"objectId":"x"}"#).unwrap();
        assert_eq!(no_key.receptacle_object_ids, None);
    }

    #[test]
    fn metadata_dicts_read_as_their_json_parses() {
        use pyo3::prelude::*;
        let json = r#"{"lastActionSuccess":false,"errorMessage":"blocked","lastAction":null,"agent":{"position":{"x":1,"y":0.9,"z":2},
            "rotation":{"x":0,"y":90,"z":0},"cameraHorizon":30},"inventoryObjects":[{"objectId":"Mug|1"}],
            "actionReturn":[{"x":0.25,"y":0.9,"z":-0.5}],
            "objects":[{"name":"Apple_1a2b","objectId":"Apple|+01.00|+00.90|+02.00","objectType":"Apple","visible":true,
            "position":{"x":1,"y":0.9,"z":2},"rotation":{"x":0,"y":270,"z":0},"receptacleObjectIds":null,"parentReceptacles":null,"pickupable":true,"extra":1},
            {"objectId":"Bowl|1","objectType":"Bowl","receptacleObjectIds":["a"],"parentReceptacles":["Sink|2"],"distance":1.5}]}"#;
        let want = |json: &str| format!("{:?}", serde_json::from_str::<Metadata>(json).unwrap());
        Python::attach(|py| -> PyResult<()> {
            let loads = py.import("json")?.getattr("loads")?;
            let dumps = py.import("json")?.getattr("dumps")?;
            assert_eq!(format!("{:?}", py::metadata(loads.call1((json,))?).unwrap()), want(json));
            // and every event of a stub episode
            py.import("sys")?.getattr("path")?.call_method1("insert", (0, env!("CARGO_MANIFEST_DIR")))?;
            let bridge = py.import("sim_bridge.bridge")?.getattr("Bridge")?.call1(("stub", 300, 300))?;
            let mut events = vec![bridge.call_method1("reset", ("ProcFloorPlan1",))?];
            for a in ["MoveAhead", "RotateLeft", "MoveAhead", "LookDown", "MoveAhead", "RotateRight"] {
                events.push(bridge.call_method1("step", (format!(r#"{{"action":"{a}"}}"#),))?);
            }
            for meta in events {
                let json: String = dumps.call1((&meta,))?.extract()?;
                assert_eq!(format!("{:?}", py::metadata(meta).unwrap()), want(&json));
            }
            Ok(())
        })
        .unwrap();
    }
}
