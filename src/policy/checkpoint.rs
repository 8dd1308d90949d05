//! Checkpoint folders: `config.json` (model config, vocabularies, training state), `words.json` (the word
//! vocabulary), `model.safetensors` (weights), `optim.safetensors` (AdamW moments, for resuming).
//!
//! Loading checks everything a mismatch could silently break: the format version, the action and object
//! vocabularies against `vocab.json`, the word-vocabulary size against the embedding, every tensor's
//! presence and shape, and (on resume) the model config against the requested one, field by field.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use crate::nn::{named_vars, var_builder, AdamW};
use crate::policy::et::{Config, EpisodicTransformer};
use crate::tokenize::WordVocab;
use crate::vision::BackboneConfig;
use crate::vocab::vocab;

pub const FORMAT: u32 = 1;
pub const CONFIG_FILE: &str = "config.json";
pub const WORDS_FILE: &str = "words.json";
pub const MODEL_FILE: &str = "model.safetensors";
pub const OPTIM_FILE: &str = "optim.safetensors";
pub const BACKBONE_FILE: &str = "backbone.safetensors";
/// In a run folder: names the newest epoch folder.
pub const LATEST_FILE: &str = "latest";

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Json { path: PathBuf, message: String },
    #[error("{}: checkpoint format {found}, this build reads format {FORMAT}", path.display())]
    Format { path: PathBuf, found: u32 },
    #[error("{}: field `{field}` does not match this build's vocabulary: {detail}", path.display())]
    Vocab { path: PathBuf, field: &'static str, detail: String },
    #[error("{}: config field `{field}` is {found} in the checkpoint but {expected} was requested", path.display())]
    Config { path: PathBuf, field: String, found: String, expected: String },
    #[error("{}: tensor `{name}`: {message}", path.display())]
    Tensor { path: PathBuf, name: String, message: String },
}

/// `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: u32,
    pub model: Config,
    /// The frozen backbone whose features the model reads (weights in `backbone.safetensors`).
    pub backbone: BackboneConfig,
    pub action_vocab: Vec<String>,
    pub object_classes: Vec<String>,
    /// Epochs completed.
    pub epoch: usize,
    /// Optimiser steps completed.
    pub step: usize,
    pub seed: u64,
}

impl Manifest {
    pub fn new(model: Config, backbone: BackboneConfig, seed: u64) -> Self {
        Self {
            format: FORMAT,
            model,
            backbone,
            action_vocab: vocab().action_vocab.clone(),
            object_classes: vocab().object_classes.clone(),
            epoch: 0,
            step: 0,
            seed,
        }
    }
}

/// A loaded checkpoint: the model over its own VarMap, plus what was saved with it.
pub struct Checkpoint {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub words: WordVocab,
    pub varmap: VarMap,
    pub model: EpisodicTransformer,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io { path: path.to_path_buf(), source }
}

pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), CheckpointError> {
    let text = serde_json::to_string_pretty(value).expect("checkpoint types serialise");
    std::fs::write(path, text).map_err(io(path))
}

pub(crate) fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, CheckpointError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let de = &mut serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(de)
        .map_err(|e| CheckpointError::Json { path: path.into(), message: format!("field `{}`: {}", e.path(), e.inner()) })
}

fn tensor_err(path: &Path, name: &str, e: impl std::fmt::Display) -> CheckpointError {
    CheckpointError::Tensor { path: path.into(), name: name.into(), message: e.to_string() }
}

/// Write a complete checkpoint folder (created if needed).
pub fn save(
    dir: &Path,
    manifest: &Manifest,
    words: &WordVocab,
    varmap: &VarMap,
    backbone: &VarMap,
    optim: Option<&AdamW>,
) -> Result<(), CheckpointError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let model_path = dir.join(MODEL_FILE);
    varmap.save(&model_path).map_err(|e| tensor_err(&model_path, "*", e))?;
    let bb_path = dir.join(BACKBONE_FILE);
    backbone.save(&bb_path).map_err(|e| tensor_err(&bb_path, "*", e))?;
    if let Some(opt) = optim {
        let p = dir.join(OPTIM_FILE);
        opt.save(&p).map_err(|e| tensor_err(&p, "*", e))?;
    }
    write_json(&dir.join(WORDS_FILE), words)?;
    // The manifest goes last: a folder with a config.json is complete.
    write_json(&dir.join(CONFIG_FILE), manifest)
}

/// Point a run folder's `latest` at one of its epoch folders.
pub fn mark_latest(run_dir: &Path, epoch_dir_name: &str) -> Result<(), CheckpointError> {
    let p = run_dir.join(LATEST_FILE);
    std::fs::write(&p, epoch_dir_name).map_err(io(&p))
}

/// A checkpoint folder, or a run folder whose `latest` names one.
pub fn resolve(path: &Path) -> Result<PathBuf, CheckpointError> {
    let latest = path.join(LATEST_FILE);
    if !path.join(CONFIG_FILE).exists() && latest.exists() {
        let name = std::fs::read_to_string(&latest).map_err(io(&latest))?;
        return Ok(path.join(name.trim()));
    }
    Ok(path.to_path_buf())
}

/// Set every variable of `vm` from a safetensors file; missing, extra or misshapen tensors are errors.
pub fn load_vars(vm: &VarMap, path: &Path) -> Result<(), CheckpointError> {
    let mut tensors: HashMap<String, Tensor> =
        candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| tensor_err(path, "*", e))?;
    for (name, var) in named_vars(vm) {
        let t = tensors.remove(&name).ok_or_else(|| tensor_err(path, &name, "missing from the file"))?;
        if t.shape() != var.shape() {
            return Err(tensor_err(path, &name, format!("shape {:?} in the file, the model needs {:?}", t.dims(), var.dims())));
        }
        var.set(&t.to_dtype(var.dtype()).map_err(|e| tensor_err(path, &name, e))?).map_err(|e| tensor_err(path, &name, e))?;
    }
    if let Some(extra) = tensors.keys().min() {
        return Err(tensor_err(path, extra, "not a variable of this model"));
    }
    Ok(())
}

/// Load and validate a checkpoint folder (or a run folder's latest).
pub fn load(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let dir = resolve(path)?;
    let cfg_path = dir.join(CONFIG_FILE);
    let format: serde_json::Value = read_json(&cfg_path)?;
    let found = format.get("format").and_then(|f| f.as_u64()).unwrap_or(0) as u32;
    if found != FORMAT {
        return Err(CheckpointError::Format { path: cfg_path, found });
    }
    let manifest: Manifest = read_json(&cfg_path)?;
    let v = vocab();
    for (field, have, want) in [
        ("action_vocab", &manifest.action_vocab, &v.action_vocab),
        ("object_classes", &manifest.object_classes, &v.object_classes),
    ] {
        if have != want {
            let at = have.iter().zip(want).position(|(a, b)| a != b).unwrap_or(have.len().min(want.len()));
            let detail = format!(
                "{} entries vs {} in vocab.json, first difference at index {at} ({:?} vs {:?})",
                have.len(),
                want.len(),
                have.get(at),
                want.get(at)
            );
            return Err(CheckpointError::Vocab { path: cfg_path, field, detail });
        }
    }
    for (field, n, want) in [
        ("model.n_actions", manifest.model.n_actions, v.action_vocab.len()),
        ("model.n_object_classes", manifest.model.n_object_classes, v.object_classes.len()),
    ] {
        if n != want {
            return Err(CheckpointError::Vocab { path: cfg_path, field: "model", detail: format!("{field} = {n}, vocab.json has {want}") });
        }
    }
    let words_path = dir.join(WORDS_FILE);
    let words: WordVocab = read_json(&words_path)?;
    if words.len() != manifest.model.word_vocab {
        return Err(CheckpointError::Vocab {
            path: words_path,
            field: "words",
            detail: format!("{} words, but config.json model.word_vocab = {}", words.len(), manifest.model.word_vocab),
        });
    }
    let varmap = VarMap::new();
    let model = EpisodicTransformer::new(&manifest.model, var_builder(&varmap))
        .map_err(|e| CheckpointError::Json { path: cfg_path.clone(), message: format!("field `model`: {e}") })?;
    load_vars(&varmap, &dir.join(MODEL_FILE))?;
    Ok(Checkpoint { dir, manifest, words, varmap, model })
}

/// The first field where two model configs differ.
pub fn check_config(path: &Path, found: &Config, expected: &Config) -> Result<(), CheckpointError> {
    let (a, b) = (serde_json::to_value(found).unwrap(), serde_json::to_value(expected).unwrap());
    let (a, b) = (a.as_object().unwrap(), b.as_object().unwrap());
    for (field, va) in a {
        let vb = &b[field];
        if va != vb {
            return Err(CheckpointError::Config {
                path: path.to_path_buf(),
                field: field.clone(),
                found: va.to_string(),
                expected: vb.to_string(),
            });
        }
    }
    Ok(())
}
