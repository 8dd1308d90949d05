//! ALFRED's ThorEnv semantics in Rust: the scene-restore sequence, the 13
//! actions as THOR calls (`to_thor_api_exec`), interaction targets (mask,
//! class or objectId) resolved to an objectId (`va_interact`), the cleaned /
//! heated / cooled sets (`update_states`, `check_clean`), failure counting and
//! episode end. The world's rules are the simulator's; this module only says
//! which calls a policy's decision becomes, as ALFRED and E.T. do.
//!
//! Where ALFRED raises an exception inside an action (no knife for a slice,
//! nothing held for a put, no visible sink basin), the step is a failure with
//! that reason, as ALFRED's `va_interact` reports it.

use std::collections::{BTreeSet, HashMap};

use serde::Serialize;
use serde_json::{json, Value};

use crate::agent::{Decision, Mask, Observation, Sight, Target};
use crate::episode::Episode;
use crate::episode::Vec3;
use crate::sim::{Frame, InstanceMap, Metadata, ObjectMeta, SimError, Simulator, EYE_ABOVE_AGENT};
use crate::vocab::Action;

/// How steps are counted for path-length weighting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepCount {
    /// ALFRED's eval: neither the stop step nor the failure that hits max_fails counts.
    Alfred,
    /// E.T.'s eval: every decision counts, the stop included.
    Et,
}

/// Every behaviour a policy's score depends on; recorded in each results file.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct EnvSettings {
    pub max_steps: usize,
    pub max_fails: usize,
    pub step_count: StepCount,
    /// E.T.'s obstruction fix: a MoveAhead right after a failed action becomes
    /// the better-ranked rotation.
    pub obstruction_fix: bool,
    /// E.T.'s va_interact fix: a Sink/Bathtub winner becomes its basin when the basin is a candidate.
    pub basin_fix: bool,
    /// How a class target picks an instance (see [`InstanceRule`]).
    pub instance_rule: InstanceRule,
}

/// Class target -> instance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum InstanceRule {
    /// What a perfect class detector plus ALFRED's `va_interact` would give on THOR. The candidates are the
    /// class's instances that THOR could act on (interactive, not held) and that the frame shows or THOR's
    /// metadata calls visible (a stub frame can hide a thin or tucked-in object that THOR counts visible).
    /// They are ordered: those whose state admits the action first (an open receptacle for PutObject, a
    /// closed openable one for OpenObject, a sliceable one for SliceObject...), then THOR-visible ones, then
    /// shown ones; then E.T.'s rule: the same class as the last interaction gives the instance nearest that
    /// one (the drawer just opened); else the one the agent faces (the shown instance whose centroid is
    /// nearest the frame's centre, a hidden one by its direction). Sink and Bathtub give their basin.
    ValidForAction,
    /// E.T.'s rule over pixels alone: same class as the last interaction -> the instance whose mask centroid
    /// is nearest the last interaction mask's centroid; otherwise the largest visible instance (E.T. takes
    /// the highest detector score; ground-truth segmentation has no scores, so size stands in). Its mask then
    /// goes through `va_interact`. Rims, held objects and closed drawers compete with what the action needs.
    #[serde(rename = "et_nearest_else_largest")]
    PixelsOnly,
}

impl Default for EnvSettings {
    fn default() -> EnvSettings {
        EnvSettings {
            max_steps: 1000,
            max_fails: 10,
            step_count: StepCount::Alfred,
            obstruction_fix: false,
            basin_fix: true,
            instance_rule: InstanceRule::ValidForAction,
        }
    }
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EndReason {
    Stop,
    MaxSteps,
    MaxFails,
}

/// The derived states ThorEnv keeps (not THOR flags).
#[derive(Debug, Clone, Default, Serialize)]
pub struct StateSets {
    pub cleaned: BTreeSet<String>,
    pub heated: BTreeSet<String>,
    pub cooled: BTreeSet<String>,
}

/// What one step did.
#[derive(Debug, Clone, Serialize)]
pub struct StepRecord {
    /// Decision index in the episode (0-based).
    pub t: usize,
    /// The decided action.
    pub decided: Action,
    /// The executed action (differs only under the obstruction fix).
    pub action: Action,
    /// The objectId the target resolved to.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub object_id: Option<String>,
    pub success: bool,
    #[serde(skip_serializing_if = "String::is_empty")]
    pub error: String,
    /// The THOR call sent, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub thor: Option<Value>,
}

/// A closed-loop ALFRED episode over a simulator.
pub struct AlfredEnv<S: Simulator> {
    sim: S,
    settings: EnvSettings,
    meta: Metadata,
    /// The last frame rendered at this state, and what it shows.
    frame: Option<(Sight, Frame)>,
    instances: Option<InstanceMap>,
    states: StateSets,
    decisions: usize,
    fails: usize,
    sim_steps: usize,
    end: Option<EndReason>,
    last_action: Option<Action>,
    last_success: bool,
    /// The last class-targeted interaction, for E.T.'s same-class rule.
    last_interaction: Option<LastInteraction>,
}

impl<S: Simulator> AlfredEnv<S> {
    pub fn new(sim: S, settings: EnvSettings) -> AlfredEnv<S> {
        AlfredEnv {
            sim,
            settings,
            meta: Metadata::default(),
            frame: None,
            instances: None,
            states: StateSets::default(),
            decisions: 0,
            fails: 0,
            sim_steps: 0,
            end: None,
            last_action: None,
            last_success: true,
            last_interaction: None,
        }
    }

    pub fn settings(&self) -> &EnvSettings {
        &self.settings
    }
    pub fn sim(&mut self) -> &mut S {
        &mut self.sim
    }
    pub fn metadata(&self) -> &Metadata {
        &self.meta
    }
    pub fn states(&self) -> &StateSets {
        &self.states
    }
    pub fn fails(&self) -> usize {
        self.fails
    }
    pub fn end(&self) -> Option<EndReason> {
        self.end
    }
    /// THOR calls sent since the last reset began (restore included).
    pub fn sim_steps(&self) -> usize {
        self.sim_steps
    }
    /// Decisions taken so far (stop included).
    pub fn decisions(&self) -> usize {
        self.decisions
    }

    /// The episode's length T for path-length weighting, per [`StepCount`].
    pub fn path_len(&self) -> usize {
        match (self.settings.step_count, self.end) {
            (StepCount::Alfred, Some(EndReason::Stop | EndReason::MaxFails)) => self.decisions - 1,
            _ => self.decisions,
        }
    }

    /// Loads the episode's scene and restores it as ALFRED's eval does:
    /// reset, Initialize, restore_scene (Initialize, toggles, dirty/empty, poses),
    /// then the trajectory's TeleportFull.
    pub fn reset(&mut self, episode: &Episode) -> Result<(), SimError> {
        let scene = &episode.traj.scene;
        self.sim.reset(&scene.floor_plan)?;
        // Reset, 2 Initialize, the optional restore calls, poses and the teleport.
        self.sim_steps =
            5 + !scene.object_toggles.is_empty() as usize + 2 * scene.dirty_and_empty as usize;
        let initialize = json!({
            "action": "Initialize", "gridSize": 0.25, "cameraY": 0.75,
            "renderImage": true, "renderDepthImage": true, "renderClassImage": true, "renderObjectImage": true,
            "visibility_distance": 1.5, "makeAgentsVisible": false,
        });
        self.sim.step(&initialize)?;
        self.sim.step(&initialize)?;
        if !scene.object_toggles.is_empty() {
            self.sim.step(
                &json!({"action": "SetObjectToggles", "objectToggles": scene.object_toggles}),
            )?;
        }
        if scene.dirty_and_empty {
            self.sim.step(&json!({"action": "SetStateOfAllObjects", "StateChange": "CanBeDirty", "forceAction": true}))?;
            self.sim.step(&json!({"action": "SetStateOfAllObjects", "StateChange": "CanBeFilled", "forceAction": false}))?;
        }
        self.sim
            .step(&json!({"action": "SetObjectPoses", "objectPoses": scene.object_poses}))?;
        let ia = &scene.init_action;
        self.meta = self.sim.step(&json!({
            "action": ia.action, "x": ia.x, "y": ia.y, "z": ia.z,
            "rotation": int_if_whole(ia.rotation), "horizon": int_if_whole(ia.horizon),
            "rotateOnTeleport": ia.rotate_on_teleport,
        }))?;
        self.frame = None;
        self.instances = None;
        self.states = StateSets::default();
        self.decisions = 0;
        self.fails = 0;
        self.end = None;
        self.last_action = None;
        self.last_success = true;
        self.last_interaction = None;
        Ok(())
    }

    /// The current observation; renders the frame only if a `sight` asks for one.
    pub fn observe(&mut self, sight: Option<Sight>) -> Result<Observation<'_>, SimError> {
        if let Some(s) = sight.filter(|&s| self.frame.as_ref().is_none_or(|(had, _)| *had != s)) {
            let frame = match s {
                Sight::Rgb => self.sim.frame()?,
                Sight::Oracle => {
                    let depth = self.sim.depth()?;
                    crate::vision::oracle_frame(&self.sim.drawn_instances()?, &depth)
                }
            };
            self.frame = Some((s, frame));
        }
        Ok(Observation {
            t: self.decisions,
            frame: sight.and(self.frame.as_ref().map(|(_, f)| f)),
            metadata: &self.meta,
            last_action: self.last_action,
            last_success: self.last_success,
        })
    }

    /// Moves the agent with one THOR `TeleportFull` outside the 13 actions (a skill executor's navigation, as
    /// EB-ALFRED's find does it): counted in `sim_steps`, not as a decision. Whether THOR accepted it.
    pub fn teleport(&mut self, call: &Value) -> Result<bool, SimError> {
        assert_eq!(call["action"], "TeleportFull", "teleport sends TeleportFull only");
        self.send(call)?;
        Ok(self.meta.last_action_success)
    }

    /// Executes one decision. `Err` only when the simulator itself fails;
    /// a refused action is a record with `success: false`.
    pub fn step(&mut self, decision: &Decision) -> Result<StepRecord, SimError> {
        assert!(self.end.is_none(), "step after the episode ended");
        let t = self.decisions;
        self.decisions += 1;
        let action = self.obstruction_fixed(decision);
        let mut rec = StepRecord {
            t,
            decided: decision.action,
            action,
            object_id: None,
            success: true,
            error: String::new(),
            thor: None,
        };
        if action == Action::Stop {
            self.end = Some(EndReason::Stop);
            return Ok(rec);
        }
        if let Err(reason) = self.execute(action, decision.target.as_ref(), &mut rec)? {
            rec.success = false;
            rec.error = reason;
        }
        self.last_action = Some(action);
        self.last_success = rec.success;
        if !rec.success {
            self.fails += 1;
            if self.fails >= self.settings.max_fails {
                self.end = Some(EndReason::MaxFails);
            }
        }
        if self.end.is_none() && self.decisions >= self.settings.max_steps {
            self.end = Some(EndReason::MaxSteps);
        }
        Ok(rec)
    }
}

/// A refused step: ALFRED's failure message.
type Refusal = Result<(), String>;

/// The last class-targeted interaction: its class, the instance it reached and its mask's centroid.
#[derive(Debug, Clone)]
struct LastInteraction {
    class: String,
    object_id: Option<String>,
    centroid: (f64, f64),
}

/// One instance a class target may reach, with what orders it.
struct Candidate {
    id: String,
    /// The action's preconditions on the object's own state hold.
    fits: bool,
    /// THOR's metadata calls it visible: THOR will let the action reach it.
    visible: bool,
    /// It has pixels in the frame.
    shown: bool,
    rank: f64,
    centroid: Option<(f64, f64)>,
}

/// Whether an object's state admits the action: what THOR would refuse it for, read from its metadata.
fn admits(action: Action, o: &ObjectMeta) -> bool {
    match action {
        Action::PickupObject => o.pickupable,
        Action::PutObject => o.receptacle && (!o.openable || o.is_open),
        Action::OpenObject => o.openable && !o.is_open,
        Action::CloseObject => o.openable && o.is_open,
        Action::ToggleObjectOn => o.toggleable && !o.is_toggled,
        Action::ToggleObjectOff => o.toggleable && o.is_toggled,
        Action::SliceObject => o.sliceable && !o.is_sliced,
        _ => true,
    }
}

impl<S: Simulator> AlfredEnv<S> {
    /// E.T.'s `obstruction_detection`: MoveAhead after a failed THOR action turns instead.
    fn obstruction_fixed(&self, d: &Decision) -> Action {
        if !self.settings.obstruction_fix
            || d.action != Action::MoveAhead
            || self.meta.last_action_success
        {
            return d.action;
        }
        let rank = |a| d.top_k.iter().position(|&x| x == a).unwrap_or(usize::MAX);
        // E.T. compares the two logits with `>`, so a tie turns right.
        if rank(Action::RotateLeft) < rank(Action::RotateRight) {
            Action::RotateLeft
        } else {
            Action::RotateRight
        }
    }

    /// Resolves the target, sends the THOR call, updates the derived states.
    fn execute(
        &mut self,
        action: Action,
        target: Option<&Target>,
        rec: &mut StepRecord,
    ) -> Result<Refusal, SimError> {
        let object_id = if action.is_interaction() {
            match self.resolve(action, target)? {
                Ok(id) => Some(id),
                Err(reason) => return Ok(Err(reason)),
            }
        } else {
            None
        };
        rec.object_id = object_id.clone();
        let id = object_id.unwrap_or_default();
        let call = match self.thor_call(action, &id) {
            Ok(c) => c,
            Err(reason) => return Ok(Err(reason)),
        };
        self.send(&call)?;
        rec.thor = Some(call);
        if !self.meta.last_action_success {
            return Ok(Err(self.meta.error_message.clone()));
        }
        self.update_states(action, &id)
    }

    fn send(&mut self, call: &Value) -> Result<(), SimError> {
        self.sim_steps += 1;
        self.meta = self.sim.step(call)?;
        self.frame = None;
        self.instances = None;
        Ok(())
    }

    /// ALFRED's `to_thor_api_exec` (discrete navigation, no smoothing).
    fn thor_call(&self, action: Action, id: &str) -> Result<Value, String> {
        let agent = &self.meta.agent;
        let look = |delta: f64| {
            json!({
                "action": "TeleportFull",
                "rotation": round(agent.rotation.y, 4),
                "x": agent.position.x, "y": agent.position.y, "z": agent.position.z,
                "horizon": round(agent.camera_horizon + delta, 3),
                "tempRenderChange": true, "renderNormalsImage": false, "renderImage": true,
                "renderClassImage": false, "renderObjectImage": false, "renderDepthImage": false,
            })
        };
        let held = self.meta.inventory_objects.first();
        Ok(match action {
            Action::MoveAhead => json!({"action": "MoveAhead", "forceAction": true}),
            Action::RotateLeft => json!({"action": "RotateLeft", "forceAction": true}),
            Action::RotateRight => json!({"action": "RotateRight", "forceAction": true}),
            Action::LookUp => look(-15.0),
            Action::LookDown => look(15.0),
            Action::OpenObject => {
                json!({"action": "OpenObject", "objectId": id, "moveMagnitude": 1.0})
            }
            Action::CloseObject => {
                json!({"action": "CloseObject", "objectId": id, "forceAction": true})
            }
            Action::PickupObject => json!({"action": "PickupObject", "objectId": id}),
            Action::PutObject => {
                let held = held.ok_or("PutObject: the agent holds nothing")?;
                json!({"action": "PutObject", "objectId": held.object_id, "receptacleObjectId": id,
                       "forceAction": true, "placeStationary": true})
            }
            Action::ToggleObjectOn => json!({"action": "ToggleObjectOn", "objectId": id}),
            Action::ToggleObjectOff => json!({"action": "ToggleObjectOff", "objectId": id}),
            Action::SliceObject => {
                if !held.is_some_and(|h| {
                    h.object_type.contains("Knife") || type_of(&h.object_id).contains("Knife")
                }) {
                    return Err("Agent should be holding a knife before slicing.".into());
                }
                json!({"action": "SliceObject", "objectId": id})
            }
            Action::Stop => unreachable!("stop sends no THOR call"),
        })
    }

    /// ThorEnv's `update_states` and `check_post_conditions` after a successful call.
    fn update_states(&mut self, action: Action, id: &str) -> Result<Refusal, SimError> {
        // ALFRED's `set_a | set(ids) if ids is not None else set()` binds as
        // `(set_a | set(ids)) if ... else set()`: null contents empty the set.
        fn absorb(set: &mut BTreeSet<String>, contents: Option<&[String]>) {
            match contents {
                Some(ids) => set.extend(ids.iter().cloned()),
                None => set.clear(),
            }
        }
        match action {
            Action::ToggleObjectOn if id.contains("Faucet") => {
                let Some(basin) = self.nearest_visible("SinkBasin", id) else {
                    return Ok(Err(format!("No closest SinkBasin found for {id}")));
                };
                let contents = self.meta.objects[basin].contents().map(<[String]>::to_vec);
                absorb(&mut self.states.cleaned, contents.as_deref());
                self.check_clean(id)?;
            }
            Action::ToggleObjectOn if id.contains("Microwave") => {
                if let Some(m) = self
                    .meta
                    .objects
                    .iter()
                    .find(|o| o.object_type == "Microwave")
                {
                    absorb(&mut self.states.heated, m.contents());
                }
            }
            Action::CloseObject if id.contains("Fridge") => {
                if let Some(f) = self.meta.objects.iter().find(|o| o.object_type == "Fridge") {
                    absorb(&mut self.states.cooled, f.contents());
                }
            }
            _ => {}
        }
        Ok(Ok(()))
    }

    /// ThorEnv's `check_clean`: after the faucet turns on, one `Pass`, then
    /// `CleanObject` on every dirty object in the nearest visible sink basin.
    fn check_clean(&mut self, faucet: &str) -> Result<(), SimError> {
        let main = self.meta.clone();
        self.send(&json!({"action": "Pass"}))?;
        if let Some(b) = self.nearest_visible("SinkBasin", faucet) {
            let inside: Vec<String> = self.meta.objects[b].contents().unwrap_or_default().to_vec();
            for oid in inside {
                if self
                    .meta
                    .object(&oid)
                    .is_some_and(|o| o.dirtyable && o.is_dirty)
                {
                    self.send(&json!({"action": "CleanObject", "objectId": oid}))?;
                }
            }
        }
        // The step's success is the faucet call's, as in va_interact.
        self.meta.last_action_success = main.last_action_success;
        self.meta.error_message = main.error_message;
        Ok(())
    }

    /// `get_obj_of_type_closest_to_obj`: the visible object of a type nearest to `ref_id`.
    fn nearest_visible(&self, object_type: &str, ref_id: &str) -> Option<usize> {
        let r = self.meta.object(ref_id)?.position;
        let d2 = |i: usize| {
            let p = self.meta.objects[i].position;
            (p.x - r.x).powi(2) + (p.y - r.y).powi(2) + (p.z - r.z).powi(2)
        };
        (0..self.meta.objects.len())
            .filter(|&i| {
                self.meta.objects[i].object_type == object_type && self.meta.objects[i].visible
            })
            .min_by(|&a, &b| d2(a).total_cmp(&d2(b)))
    }

    fn instance_map(&mut self) -> Result<&InstanceMap, SimError> {
        if self.instances.is_none() {
            self.instances = Some(self.sim.instances()?);
        }
        Ok(self.instances.as_ref().expect("just filled"))
    }

    /// Target -> objectId: exact ids pass through, masks resolve by IoU (va_interact), an instance's own
    /// mask is a perfect detector's, class targets pick an instance by the [`InstanceRule`].
    fn resolve(&mut self, action: Action, target: Option<&Target>) -> Result<Result<String, String>, SimError> {
        match target {
            None => Ok(Err("interaction without a target".into())),
            Some(Target::ObjectId(id)) => Ok(Ok(id.clone())),
            Some(Target::Mask(mask)) => self.resolve_mask(mask),
            Some(Target::InstanceMask(id)) => {
                let mask = Mask::of_instance(self.instance_map()?, id);
                self.resolve_mask(&mask)
            }
            Some(Target::Class(class)) => match self.settings.instance_rule {
                InstanceRule::ValidForAction => self.class_instance(action, class),
                InstanceRule::PixelsOnly => {
                    let Some(mask) = self.class_mask(class)? else {
                        return Ok(Err(format!("no visible instance of class {class}")));
                    };
                    if let Some(c) = mask.centroid() {
                        self.last_interaction =
                            Some(LastInteraction { class: class.clone(), object_id: None, centroid: c });
                    }
                    self.resolve_mask(&mask)
                }
            },
        }
    }

    /// [`InstanceRule::ValidForAction`].
    fn class_instance(&mut self, action: Action, class: &str) -> Result<Result<String, String>, SimError> {
        let map = self.instance_map()?;
        let (pixels, centroids) = map.pixel_stats();
        let frame_centre = (map.width as f64 / 2.0, map.height as f64 / 2.0);
        // Per shown object: its pixel count, centroid and distance from the frame's centre.
        let shown: HashMap<String, (usize, (f64, f64), f64)> = (0..map.ids.len())
            .filter_map(|k| {
                let c = centroids[k]?;
                map.ids[k].clone().map(|id| (id, (pixels[k], c, map.off_centre(c))))
            })
            .collect();
        let held = self.meta.held();
        let last = self.last_interaction.as_ref().filter(|l| l.class == class);
        let last_pos = last.and_then(|l| l.object_id.as_deref()).and_then(|id| self.meta.object(id)).map(|o| o.position);
        let view = self.view_axis();
        let eye = self.eye();
        let mut candidates: Vec<Candidate> = self
            .meta
            .objects
            .iter()
            .filter(|o| type_of(&o.object_id) == class && Some(o.object_id.as_str()) != held && o.is_interactive())
            .filter_map(|o| {
                let seen = shown.get(&o.object_id);
                (seen.is_some() || o.visible).then(|| {
                    let centroid = seen.map(|s| s.1);
                    let d = o.position.sub(eye);
                    let off_axis = 1.0 - d.dot(view) / d.norm().max(1e-9);
                    // E.T.'s same-class rule: nearest the last instance (in the world: its mask may be gone).
                    // Otherwise the one the agent faces: shown ones by their centroid's distance from the
                    // frame's centre, hidden ones after them by their direction's.
                    let rank = match (last, last_pos) {
                        (Some(_), Some(p)) => o.position.sub(p).norm(),
                        (Some(l), None) => centroid.map_or(f64::MAX, |(x, y)| {
                            (x - l.centroid.0).powi(2) + (y - l.centroid.1).powi(2)
                        }),
                        (None, _) => seen.map_or(1.0 + off_axis, |s| s.2),
                    };
                    Candidate { id: o.object_id.clone(), fits: admits(action, o), visible: o.visible, shown: seen.is_some(), rank, centroid }
                })
            })
            .collect();
        // Stable: ties keep THOR's object order.
        candidates.sort_by(|a, b| {
            (b.fits, b.visible, b.shown).cmp(&(a.fits, a.visible, a.shown)).then(a.rank.total_cmp(&b.rank))
        });
        let Some(best) = candidates.first() else {
            return Ok(Err(format!("no visible instance of class {class}")));
        };
        let mut id = best.id.clone();
        if let Some(basin) = basin_of(&id).filter(|b| self.settings.basin_fix && candidates.iter().any(|c| &c.id == b)) {
            id = basin;
        }
        let centroid = best.centroid.unwrap_or(frame_centre);
        self.last_interaction = Some(LastInteraction { class: class.to_string(), object_id: Some(id.clone()), centroid });
        Ok(Ok(id))
    }

    /// The camera's position.
    fn eye(&self) -> Vec3 {
        let p = self.meta.agent.position;
        Vec3 { x: p.x, y: p.y + EYE_ABOVE_AGENT, z: p.z }
    }

    /// The unit view direction: yaw 0 looks along +z, 90 along +x; a positive horizon looks down.
    fn view_axis(&self) -> Vec3 {
        let (yaw, pitch) = (self.meta.agent.rotation.y.to_radians(), self.meta.agent.camera_horizon.to_radians());
        Vec3 { x: yaw.sin() * pitch.cos(), y: -pitch.sin(), z: yaw.cos() * pitch.cos() }
    }

    /// E.T.'s instance choice among the shown instances of a class (class =
    /// the objectId's first field, so "Sink" covers the basin and "Apple" the slices).
    fn class_mask(&mut self, class: &str) -> Result<Option<Mask>, SimError> {
        let last = self.last_interaction.clone();
        let map = self.instance_map()?;
        let masks: Vec<Mask> = (0..map.ids.len())
            .filter_map(|k| map.ids[k].as_deref().filter(|id| type_of(id) == class))
            .map(|id| Mask::of_instance(map, id))
            .filter(|m| m.count() > 0)
            .collect();
        let chosen = match last {
            Some(LastInteraction { class: c, centroid: (lx, ly), .. }) if c == class => {
                masks.into_iter().min_by(|a, b| {
                    let d = |m: &Mask| {
                        m.centroid().map_or(f64::MAX, |(x, y)| (x - lx).powi(2) + (y - ly).powi(2))
                    };
                    d(a).total_cmp(&d(b))
                })
            }
            _ => masks.into_iter().rev().max_by_key(Mask::count),
        };
        Ok(chosen)
    }

    /// ALFRED's va_interact: IoU of every instance under the mask, best first;
    /// held and non-interactive objects dropped; no threshold.
    fn resolve_mask(&mut self, mask: &Mask) -> Result<Result<String, String>, SimError> {
        let held = self.meta.held().map(str::to_string);
        let map = self.instance_map()?.clone();
        if mask.width != map.width || mask.height != map.height {
            return Ok(Err(format!(
                "mask is {}x{}, frame is {}x{}",
                mask.width, mask.height, map.width, map.height
            )));
        }
        let mut inter = vec![0usize; map.ids.len()];
        let mut area = vec![0usize; map.ids.len()];
        let mut first_seen = Vec::new();
        for (i, &l) in map.labels.iter().enumerate() {
            area[l as usize] += 1;
            if mask.pixels[i] {
                if inter[l as usize] == 0 {
                    first_seen.push(l as usize);
                }
                inter[l as usize] += 1;
            }
        }
        let n_mask = mask.count();
        // Python: Counter.most_common (count desc, first seen on ties), then a stable sort by IoU.
        let mut order = first_seen;
        order.sort_by(|&a, &b| inter[b].cmp(&inter[a]));
        let iou = |k: usize| inter[k] as f64 / (area[k] + n_mask - inter[k]) as f64;
        order.sort_by(|&a, &b| iou(b).total_cmp(&iou(a)));
        let candidates: Vec<&str> = order
            .iter()
            .filter_map(|&k| map.ids[k].as_deref())
            .filter(|id| Some(*id) != held.as_deref())
            .filter(|id| self.meta.object(id).is_some_and(|o| o.is_interactive()))
            .collect();
        let Some(&winner) = candidates.first() else {
            return Ok(Err(
                "Bad interact mask. Couldn't locate target object".into()
            ));
        };
        // E.T.'s mask_to_object: "Sink|..." -> "Sink|...|SinkBasin" (likewise
        // Bathtub) when that basin is itself a candidate.
        if let Some(basin) = basin_of(winner).filter(|b| self.settings.basin_fix && candidates.contains(&b.as_str())) {
            return Ok(Ok(basin));
        }
        Ok(Ok(winner.to_string()))
    }
}

/// The basin of a Sink or Bathtub objectId (of the fixture or of the basin itself), whose id extends the
/// fixture's: "Sink|x|y|z" -> "Sink|x|y|z|SinkBasin".
pub fn basin_of(id: &str) -> Option<String> {
    let fixture = matches!(type_of(id), "Sink" | "Bathtub").then(|| id.split('|').take(4).collect::<Vec<_>>().join("|"))?;
    Some(format!("{fixture}|{}Basin", type_of(id)))
}

/// The object type encoded in a THOR objectId ("Apple|+1.00|..." -> "Apple").
pub fn type_of(object_id: &str) -> &str {
    object_id.split('|').next().unwrap_or(object_id)
}

/// numpy's `round(v, digits)`.
fn round(v: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (v * f).round() / f
}

fn int_if_whole(v: f64) -> Value {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        json!(v as i64)
    } else {
        json!(v)
    }
}
