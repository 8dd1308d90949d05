//! Corrective trajectories on disk, beside the expert features of a vision folder: one safetensors file
//! per trajectory holding its frame features and its steps (actions, object classes, subgoals, which
//! steps were perturbed), written whole or not at all; `corrective.json`, the settings every file of the
//! folder was made with; `dropped*.tsv`, the rollouts that did not complete their task (so a resumed run
//! does not roll them out again). Training reads them back as [`Sample`]s.

use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::episode::Episode;
use crate::tokenize::WordVocab;
use crate::train::data::{traj_key, DataError, FeatureStore, Sample, MAX_SUBGOALS};
use crate::vocab::Action;

use super::rollout::Step;

pub const MANIFEST_FILE: &str = "corrective.json";

/// `object` for steps without one.
const NO_OBJECT: u32 = u32::MAX;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {source}", path.display())]
    Json { path: PathBuf, source: serde_json::Error },
    #[error("{}: field `{field}`: the folder was made with {have}, this run asks for {want}; use another folder", path.display())]
    Mismatch { path: PathBuf, field: &'static str, have: String, want: String },
    #[error("{}: field `{field}`: {detail}", path.display())]
    Field { path: PathBuf, field: String, detail: String },
}

/// What perturbs the expert's navigation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Perturbation {
    /// DART: a random wrong navigation action with this chance per navigation step.
    Noise { chance: f32 },
    /// DAgger: the checkpoint's own navigation action, with chance `beta` per navigation step.
    Policy { checkpoint: PathBuf, beta: f32 },
}

/// The settings of a corrective folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub split: String,
    pub perturbation: Perturbation,
    pub seed: u64,
    /// Rollouts per trajectory asked for so far (files `<trajectory>#0` .. `#K-1`).
    pub per_trajectory: usize,
    /// FNV-1a of the backbone weights the features were computed with.
    pub backbone: String,
}

impl Manifest {
    /// Checks `self` against the folder's manifest, if any, and writes it (keeping the larger
    /// `per_trajectory`): a folder holds rollouts of one setting only.
    pub fn open(&self, dir: &Path) -> Result<(), StoreError> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::Io { path: dir.into(), source })?;
        let path = dir.join(MANIFEST_FILE);
        let mut merged = self.clone();
        if let Some(have) = Self::read(dir)? {
            let differs = |field, have: String, want: String| (have != want).then(|| StoreError::Mismatch { path: path.clone(), field, have, want });
            let checks = [
                differs("split", have.split.clone(), self.split.clone()),
                differs("perturbation", format!("{:?}", have.perturbation), format!("{:?}", self.perturbation)),
                differs("seed", have.seed.to_string(), self.seed.to_string()),
                differs("backbone", have.backbone.clone(), self.backbone.clone()),
            ];
            if let Some(e) = checks.into_iter().flatten().next() {
                return Err(e);
            }
            merged.per_trajectory = have.per_trajectory.max(self.per_trajectory);
        }
        let text = serde_json::to_string_pretty(&merged).expect("a manifest serialises");
        // shards of one folder open it at once: each writes its own part file, so no rename finds another's gone
        let part = path.with_extension(format!("{}.part", std::process::id()));
        std::fs::write(&part, text + "\n").and_then(|_| std::fs::rename(&part, &path)).map_err(|source| StoreError::Io { path, source })
    }

    pub fn read(dir: &Path) -> Result<Option<Manifest>, StoreError> {
        let path = dir.join(MANIFEST_FILE);
        match std::fs::read_to_string(&path) {
            Ok(text) => serde_json::from_str(&text).map(Some).map_err(|source| StoreError::Json { path, source }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(source) => Err(StoreError::Io { path, source }),
        }
    }
}

/// FNV-1a (64 bit) of a file, in hex: which backbone made a folder's features.
pub fn fingerprint(path: &Path) -> Result<String, StoreError> {
    let bytes = std::fs::read(path).map_err(|source| StoreError::Io { path: path.into(), source })?;
    let hash = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3));
    Ok(format!("{hash:016x}"))
}

/// The trajectory key of rollout `k` of a trajectory.
pub fn rollout_key(traj_key: &str, k: usize) -> String {
    format!("{traj_key}#{k}")
}

/// The expert trajectory a key's rollout was made from (the key itself for an expert trajectory).
pub fn expert_key(key: &str) -> &str {
    key.split_once('#').map_or(key, |(traj, _)| traj)
}

/// Saves one rollout's features `(T, cells, channels)` and steps.
pub fn save(dir: &Path, key: &str, features: &Tensor, steps: &[Step]) -> Result<(), StoreError> {
    let t = steps.len();
    let column = |name: &str, values: Vec<u32>| -> Result<(String, Tensor), DataError> {
        let tensor = Tensor::from_vec(values, t, &Device::Cpu).map_err(|source| DataError::Tensor { path: FeatureStore::file_for(dir, key), source })?;
        Ok((name.to_string(), tensor))
    };
    let tensors = HashMap::from([
        column("actions", steps.iter().map(|s| s.action.vocab_index() as u32).collect())?,
        column("objects", steps.iter().map(|s| s.object.unwrap_or(NO_OBJECT)).collect())?,
        column("high_idx", steps.iter().map(|s| s.high_idx as u32).collect())?,
        column("perturbed", steps.iter().map(|s| s.perturbed as u32).collect())?,
    ]);
    Ok(FeatureStore::save_with(dir, key, features, tensors)?)
}

/// One rollout's features and steps.
pub fn load(dir: &Path, key: &str) -> Result<(Tensor, Vec<Step>), StoreError> {
    let path = FeatureStore::file_for(dir, key);
    let mut map = FeatureStore::load_with(dir, key)?;
    let features = map.remove("features").expect("load_with checks for features");
    let t = features.dims().first().copied().unwrap_or(0);
    let mut column = |name: &str| -> Result<Vec<u32>, StoreError> {
        let field = |detail: String| StoreError::Field { path: path.clone(), field: name.to_string(), detail };
        let tensor = map.remove(name).ok_or_else(|| field("missing".into()))?;
        let values = tensor.to_dtype(DType::U32).and_then(|x| x.to_vec1::<u32>()).map_err(|e| field(e.to_string()))?;
        if values.len() != t {
            return Err(field(format!("{} steps for {t} frames", values.len())));
        }
        Ok(values)
    };
    let (actions, objects, high_idx, perturbed) = (column("actions")?, column("objects")?, column("high_idx")?, column("perturbed")?);
    let by_index: HashMap<u32, Action> = Action::ALL.iter().map(|&a| (a.vocab_index() as u32, a)).collect();
    let steps = (0..t)
        .map(|i| {
            let action = *by_index.get(&actions[i]).ok_or_else(|| StoreError::Field {
                path: path.clone(),
                field: format!("actions[{i}]"),
                detail: format!("{} is no action's vocabulary index", actions[i]),
            })?;
            Ok(Step { action, object: (objects[i] != NO_OBJECT).then_some(objects[i]), high_idx: high_idx[i] as usize, perturbed: perturbed[i] != 0 })
        })
        .collect::<Result<Vec<_>, StoreError>>()?;
    Ok((features, steps))
}

/// A training sample of one rollout under one annotation: every expert step is a target (object,
/// progress and subgoal as for expert samples), a perturbed step only an input.
pub fn sample(episode: &Episode, k: usize, lang: Vec<u32>, steps: &[Step]) -> Sample {
    let n = steps.len();
    Sample {
        id: format!("{}#{k}", episode.id),
        traj_key: rollout_key(&traj_key(episode), k),
        lang,
        actions: steps.iter().map(|s| s.action.vocab_index() as u32).collect(),
        objects: steps.iter().map(|s| s.object).collect(),
        progress: (1..=n).map(|i| i as f32 / n as f32).collect(),
        subgoal: steps.iter().map(|s| s.high_idx as f32 / MAX_SUBGOALS).collect(),
        frames: (0..n as u32).collect(),
        supervised: steps.iter().map(|s| !s.perturbed).collect(),
        blocked: vec![],
    }
}

/// The samples of every rollout in `dir` of the given episodes' trajectories (each rollout once per
/// annotation), their features added to `features`.
pub fn samples(dir: &Path, episodes: &[Episode], words: &WordVocab, features: &mut FeatureStore) -> Result<Vec<Sample>, StoreError> {
    let manifest = Manifest::read(dir)?.ok_or_else(|| StoreError::Io {
        path: dir.join(MANIFEST_FILE),
        source: std::io::Error::new(std::io::ErrorKind::NotFound, "no corrective folder here: run `etclip corrective` first"),
    })?;
    let mut steps: HashMap<String, Vec<Step>> = HashMap::new();
    let mut out = Vec::new();
    for ep in episodes {
        for k in 0..manifest.per_trajectory {
            let key = rollout_key(&traj_key(ep), k);
            // Rollout k of a trajectory has one name in every folder (DART's, DAgger's): in the store it
            // is keyed by its folder too, so folders given to one `train` never read each other's features.
            let stored = format!("{key}@{}", dir.display());
            if !steps.contains_key(&key) {
                if !FeatureStore::file_for(dir, &key).exists() {
                    continue;
                }
                let (f, s) = load(dir, &key)?;
                features.insert(&stored, &f).map_err(|source| DataError::Tensor { path: FeatureStore::file_for(dir, &key), source })?;
                steps.insert(key.clone(), s);
            }
            out.push(Sample { traj_key: stored, ..sample(ep, k, words.encode(ep), &steps[&key]) });
        }
    }
    Ok(out)
}

/// The rollouts recorded as dropped in `dir` (any shard's list).
pub fn dropped(dir: &Path) -> Result<HashSet<String>, StoreError> {
    let mut keys = HashSet::new();
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(keys) };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        if name.starts_with("dropped") && name.ends_with(".tsv") {
            let text = std::fs::read_to_string(entry.path()).map_err(|source| StoreError::Io { path: entry.path(), source })?;
            keys.extend(text.lines().filter_map(|l| l.split('\t').next()).map(str::to_string));
        }
    }
    Ok(keys)
}

/// Appends one dropped rollout to a shard's list.
pub fn record_dropped(path: &Path, key: &str, reason: &str) -> Result<(), StoreError> {
    let io = |source| StoreError::Io { path: path.into(), source };
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(io)?;
    writeln!(f, "{key}\t{}", reason.replace(['\t', '\n'], " ")).map_err(io)
}
