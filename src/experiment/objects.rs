//! Object errors, the paper's subject, measured two ways.
//!
//! - Teacher-forced ([`teacher_forced`]): the policy is fed the expert's frames and actions (as in
//!   validation during training) and its object head is read at the expert's interaction steps: the
//!   predicted class (argmax but None, as the policy decides) against the expert's (the objectId's class; the receptacle's for
//!   PutObject). Written per episode to `objects.json` in the evaluation folder, so the report can pool
//!   it per subset and per object class.
//! - Closed loop: the `interactions` counts of each results line (`eval::Interactions`): interactions
//!   tried, refused by the simulator, and aimed at a class the expert never interacts with in the episode.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::episode::Episode;
use crate::nn::Mode;
use crate::policy::checkpoint;
use crate::train::data::{self, collate, FeatureStore, Sample};
use crate::train::loss::predicted_objects;
use crate::vocab::vocab;

pub const OBJECTS_FILE: &str = "objects.json";

/// One interaction step: the expert's class and the policy's argmax.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObjectStep {
    pub target: String,
    pub predicted: String,
}

/// `objects.json`: teacher-forced object predictions of one checkpoint on one split.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TeacherForced {
    pub checkpoint: String,
    pub split: String,
    /// Episodes of the split without cached features (not measured).
    pub missing_features: usize,
    /// Episodes whose targets could not be read (with the reason).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub skipped: Vec<String>,
    /// episode id -> its interaction steps.
    pub episodes: BTreeMap<String, Vec<ObjectStep>>,
}

impl TeacherForced {
    pub fn load(dir: &Path) -> Result<Option<TeacherForced>> {
        let path = dir.join(OBJECTS_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).with_context(|| path.display().to_string())?;
        Ok(Some(serde_json::from_str(&text).with_context(|| format!("{}: not an objects.json", path.display()))?))
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join(OBJECTS_FILE);
        std::fs::write(&path, serde_json::to_string_pretty(self)? + "\n").with_context(|| path.display().to_string())
    }

    /// (hits, steps) of one episode, if measured.
    pub fn episode(&self, id: &str) -> Option<(usize, usize)> {
        self.episodes.get(id).map(|s| (s.iter().filter(|x| x.target == x.predicted).count(), s.len()))
    }
}

/// Teacher-forced object predictions of a checkpoint on episodes whose features are cached in `features`.
pub fn teacher_forced(ckpt: &Path, features: &Path, split: &str, episodes: &[Episode], batch_size: usize) -> Result<TeacherForced> {
    let ck = checkpoint::load(ckpt)?;
    let mut samples: Vec<Sample> = Vec::new();
    let (mut missing, mut skipped) = (0, Vec::new());
    for ep in episodes {
        if !FeatureStore::file_for(features, &data::traj_key(ep)).exists() {
            missing += 1;
            continue;
        }
        match data::sample(ep, &ck.words) {
            Ok(s) => samples.push(s),
            Err(e) => skipped.push(e.to_string()),
        }
    }
    let store = FeatureStore::load(features, &samples)?;
    let classes = &vocab().object_classes;
    let mut out = TeacherForced { checkpoint: ck.dir.display().to_string(), split: split.to_string(), missing_features: missing, skipped, ..Default::default() };
    for chunk in samples.chunks(batch_size.max(1)) {
        let refs: Vec<&Sample> = chunk.iter().collect();
        let (batch, targets) = collate(&refs, &store)?;
        if targets.object_pos.dim(0)? == 0 {
            continue;
        }
        let predicted = predicted_objects(&ck.model.forward(&batch, &mut Mode::Eval)?, &targets)?;
        let mut k = 0;
        for s in chunk {
            let steps = out.episodes.entry(s.id.clone()).or_default();
            for class in s.objects.iter().flatten() {
                steps.push(ObjectStep { target: classes[*class as usize].clone(), predicted: classes[predicted[k] as usize].clone() });
                k += 1;
            }
        }
    }
    Ok(out)
}
