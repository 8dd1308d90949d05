//! Training samples (one trajectory x one annotation), their E.T. targets, frame features, and batching.
//!
//! Targets follow alexpashevich/E.T. alfred/data/zoo/alfred.py: actions are the expert's low-level actions
//! plus `<<stop>>` (T = N + 1, one per frame); the object class of an interaction is the objectId prefix
//! before the first `|` (the receptacle's for PutObject); progress is (i+1)/T; subgoal is high_idx / 25.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use crate::episode::Episode;
use crate::policy::et::Batch;
use crate::tokenize::WordVocab;
use crate::vocab::{object_id_class, Action};

/// E.T.'s MAX_SUBGOALS (alfred/gen/constants.py).
pub const MAX_SUBGOALS: f32 = 25.0;

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("episode {episode}: no plan (test split?)")]
    NoPlan { episode: String },
    #[error("episode {episode}: field `plan.low_actions[{index}].discrete_action.action`: unknown action {name:?}")]
    UnknownAction { episode: String, index: usize, name: String },
    #[error("episode {episode}: field `plan.low_actions[{index}].api_action`: interaction without {key}")]
    NoObject { episode: String, index: usize, key: &'static str },
    #[error("episode {episode}: field `plan.low_actions[{index}].api_action`: {object_id:?} is not one of the 82 object classes")]
    UnknownClass { episode: String, index: usize, object_id: String },
    #[error("episode {episode}: features have {got} frames, the trajectory needs {want}")]
    FrameCount { episode: String, got: usize, want: usize },
    #[error("episode {episode}: no cached features for {key:?} in {}", dir.display())]
    MissingFeatures { episode: String, key: String, dir: PathBuf },
    #[error("{}: {source}", path.display())]
    Tensor { path: PathBuf, source: candle_core::Error },
}

/// One training sample with its targets; frames are looked up by `traj_key`.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub id: String,
    /// The trajectory (episode id without `:repeat_idx`): annotations of one trajectory share frames.
    pub traj_key: String,
    pub lang: Vec<u32>,
    /// Action vocabulary ids, T = N + 1 (the last is `<<stop>>`).
    pub actions: Vec<u32>,
    /// Object class per step, on interaction steps only.
    pub objects: Vec<Option<u32>>,
    pub progress: Vec<f32>,
    pub subgoal: Vec<f32>,
    /// Feature row (trajectory frame) shown at each step: 0..T unless failed moves were injected.
    pub frames: Vec<u32>,
    /// Whether each step's targets are trained (an injected failed move is an input only).
    pub supervised: Vec<bool>,
    /// Per trajectory frame: MoveAhead from there is blocked (see [`crate::train::failed_moves`]);
    /// empty where unknown.
    pub blocked: Vec<bool>,
}

impl Sample {
    /// Expert steps as recorded: frame t at step t, every step supervised, blocking unknown.
    pub fn expert(id: String, traj_key: String, lang: Vec<u32>, actions: Vec<u32>, objects: Vec<Option<u32>>, progress: Vec<f32>, subgoal: Vec<f32>) -> Self {
        let n = actions.len();
        Self { id, traj_key, lang, actions, objects, progress, subgoal, frames: (0..n as u32).collect(), supervised: vec![true; n], blocked: vec![] }
    }

    pub fn steps(&self) -> usize {
        self.actions.len()
    }
}

/// The trajectory part of an episode id.
pub fn traj_key(episode: &Episode) -> String {
    episode.id.rsplit_once(':').map_or(episode.id.clone(), |(k, _)| k.to_string())
}

pub fn sample(episode: &Episode, words: &WordVocab) -> Result<Sample, DataError> {
    let id = episode.id.clone();
    let plan = episode.traj.plan.as_ref().ok_or_else(|| DataError::NoPlan { episode: id.clone() })?;
    let n = plan.low_actions.len() + 1;
    let (mut actions, mut objects, mut subgoal) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
    for (i, low) in plan.low_actions.iter().enumerate() {
        let name = &low.discrete_action.action;
        let action = Action::from_name(name).filter(|a| *a != Action::Stop).ok_or_else(|| {
            DataError::UnknownAction { episode: id.clone(), index: i, name: name.clone() }
        })?;
        actions.push(action.vocab_index() as u32);
        subgoal.push(low.high_idx as f32 / MAX_SUBGOALS);
        objects.push(if action.is_interaction() {
            let key = if action == Action::PutObject { "receptacleObjectId" } else { "objectId" };
            let object_id = low.api_action.rest.get(key).and_then(|v| v.as_str()).ok_or_else(|| {
                DataError::NoObject { episode: id.clone(), index: i, key }
            })?;
            let class = object_id_class(object_id).ok_or_else(|| DataError::UnknownClass {
                episode: id.clone(),
                index: i,
                object_id: object_id.to_string(),
            })?;
            Some(class as u32)
        } else {
            None
        });
    }
    // The stop step belongs to the final (NoOp) subgoal.
    let last_high = plan.high_pddl.last().map_or(0, |h| h.high_idx);
    actions.push(Action::Stop.vocab_index() as u32);
    objects.push(None);
    subgoal.push(last_high as f32 / MAX_SUBGOALS);
    let progress = (1..=n).map(|i| i as f32 / n as f32).collect();
    Ok(Sample::expert(id, traj_key(episode), words.encode(episode), actions, objects, progress, subgoal))
}

/// Frame features per trajectory, `(T, cells, channels)`, kept as f16 in memory (half the size).
#[derive(Debug, Default)]
pub struct FeatureStore {
    features: HashMap<String, Tensor>,
}

impl FeatureStore {
    pub fn insert(&mut self, traj_key: &str, features: &Tensor) -> candle_core::Result<()> {
        self.features.insert(traj_key.to_string(), features.to_dtype(DType::F16)?);
        Ok(())
    }

    pub fn get(&self, traj_key: &str) -> Option<&Tensor> {
        self.features.get(traj_key)
    }

    pub fn len(&self) -> usize {
        self.features.len()
    }

    pub fn is_empty(&self) -> bool {
        self.features.is_empty()
    }

    /// File holding one trajectory's features inside a cache folder.
    pub fn file_for(dir: &Path, traj_key: &str) -> PathBuf {
        dir.join(format!("{}.safetensors", traj_key.replace(['/', '\\', ':'], "__")))
    }

    pub fn save_one(dir: &Path, traj_key: &str, features: &Tensor) -> Result<(), DataError> {
        Self::save_with(dir, traj_key, features, HashMap::new())
    }

    /// One trajectory's features and other tensors of it (`features` is reserved), in one file.
    pub fn save_with(dir: &Path, traj_key: &str, features: &Tensor, mut tensors: HashMap<String, Tensor>) -> Result<(), DataError> {
        let path = Self::file_for(dir, traj_key);
        tensors.insert("features".to_string(), features.to_dtype(DType::F16).map_err(|e| tensor_err(&path, e))?);
        // written aside, then renamed: an interrupted run leaves no half file that a resumed run would trust
        let part = path.with_extension("part");
        candle_core::safetensors::save(&tensors, &part).map_err(|e| tensor_err(&part, e))?;
        std::fs::rename(&part, &path).map_err(|e| tensor_err(&path, e.into()))
    }

    /// One trajectory's cached features.
    pub fn load_one(dir: &Path, traj_key: &str) -> Result<Tensor, DataError> {
        Ok(Self::load_with(dir, traj_key)?.remove("features").expect("load_with checks for features"))
    }

    /// Every tensor of one trajectory's file, `features` among them.
    pub fn load_with(dir: &Path, traj_key: &str) -> Result<HashMap<String, Tensor>, DataError> {
        let path = Self::file_for(dir, traj_key);
        let map = candle_core::safetensors::load(&path, &Device::Cpu).map_err(|e| tensor_err(&path, e))?;
        if !map.contains_key("features") {
            return Err(tensor_err(&path, candle_core::Error::Msg("no tensor `features`".into())));
        }
        Ok(map)
    }

    /// Load the cached features of every sample's trajectory.
    pub fn load(dir: &Path, samples: &[Sample]) -> Result<Self, DataError> {
        let mut store = Self::default();
        for s in samples {
            if store.features.contains_key(&s.traj_key) {
                continue;
            }
            if !Self::file_for(dir, &s.traj_key).exists() {
                return Err(DataError::MissingFeatures { episode: s.id.clone(), key: s.traj_key.clone(), dir: dir.into() });
            }
            store.features.insert(s.traj_key.clone(), Self::load_one(dir, &s.traj_key)?);
        }
        Ok(store)
    }
}

fn tensor_err(path: &Path, source: candle_core::Error) -> DataError {
    DataError::Tensor { path: path.to_path_buf(), source }
}

/// Padded targets matching a [`Batch`].
#[derive(Debug, Clone)]
pub struct Targets {
    /// (B, T) u32; padding is `<<pad>>` (0).
    pub actions: Tensor,
    /// (B, T) f32: 1 on real steps.
    pub step_mask: Tensor,
    /// Flat positions (b * T + t) of interaction steps, and their classes.
    pub object_pos: Tensor,
    pub object_cls: Tensor,
    pub progress: Tensor,
    pub subgoal: Tensor,
}

/// Pad samples into a model batch and its targets.
pub fn collate(samples: &[&Sample], features: &FeatureStore) -> Result<(Batch, Targets), DataError> {
    let b = samples.len();
    let l_max = samples.iter().map(|s| s.lang.len()).max().unwrap_or(0);
    let t_max = samples.iter().map(|s| s.steps()).max().unwrap_or(0);
    let dev = &Device::Cpu;
    let mut lang = vec![0u32; b * l_max];
    let mut actions = vec![0u32; b * t_max];
    let (mut mask, mut progress, mut subgoal) = (vec![0f32; b * t_max], vec![0f32; b * t_max], vec![0f32; b * t_max]);
    let (mut object_pos, mut object_cls) = (vec![], vec![]);
    let mut frames = Vec::with_capacity(b);
    for (i, s) in samples.iter().enumerate() {
        lang[i * l_max..i * l_max + s.lang.len()].copy_from_slice(&s.lang);
        let t = s.steps();
        let row = i * t_max;
        actions[row..row + t].copy_from_slice(&s.actions);
        progress[row..row + t].copy_from_slice(&s.progress);
        subgoal[row..row + t].copy_from_slice(&s.subgoal);
        for (m, &on) in mask[row..row + t].iter_mut().zip(&s.supervised) {
            *m = if on { 1.0 } else { 0.0 };
        }
        for (j, o) in s.objects.iter().enumerate() {
            if let Some(c) = o {
                object_pos.push((row + j) as u32);
                object_cls.push(*c);
            }
        }
        let f = features.get(&s.traj_key).ok_or_else(|| DataError::MissingFeatures {
            episode: s.id.clone(),
            key: s.traj_key.clone(),
            dir: PathBuf::from("(memory)"),
        })?;
        let (got, want) = (f.dim(0).unwrap_or(0), s.frames.last().map_or(0, |&r| r as usize + 1));
        if got != want {
            return Err(DataError::FrameCount { episode: s.id.clone(), got, want });
        }
        let rows = Tensor::new(s.frames.as_slice(), dev);
        let f = rows.and_then(|r| f.index_select(&r, 0)?.to_dtype(DType::F32)?.pad_with_zeros(0, 0, t_max - t));
        frames.push(f.map_err(|e| tensor_err(Path::new(&s.id), e))?);
    }
    let build = || -> candle_core::Result<(Batch, Targets)> {
        let n_obj = object_pos.len();
        Ok((
            Batch {
                lang: Tensor::from_vec(lang, (b, l_max), dev)?,
                lang_lens: samples.iter().map(|s| s.lang.len()).collect(),
                frames: Tensor::stack(&frames, 0)?,
                actions: Tensor::from_vec(actions.clone(), (b, t_max), dev)?,
                frame_lens: samples.iter().map(|s| s.steps()).collect(),
            },
            Targets {
                actions: Tensor::from_vec(actions, (b, t_max), dev)?,
                step_mask: Tensor::from_vec(mask, (b, t_max), dev)?,
                object_pos: Tensor::from_vec(object_pos, n_obj, dev)?,
                object_cls: Tensor::from_vec(object_cls, n_obj, dev)?,
                progress: Tensor::from_vec(progress, (b, t_max), dev)?,
                subgoal: Tensor::from_vec(subgoal, (b, t_max), dev)?,
            },
        ))
    };
    build().map_err(|e| tensor_err(Path::new("(batch)"), e))
}
