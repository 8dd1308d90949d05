//! The frames CLIP sees during ET-CLIP training: each trajectory's interaction-step frames (the frame
//! before each interaction, E.T.'s object targets) at CLIP's input size, cached beside the backbone
//! features (`<vision>/features/<split>-clip<S>/`, one safetensors file per trajectory: `rows` u32 (K)
//! trajectory frame indices, `pixels` u8 (K, 3, S, S)), so training renders nothing. A corrective
//! rollout sees its expert's frames: its navigation is perturbed, but the expert re-plans each
//! GotoLocation to the pose it ended in, so every interaction is made from the expert's pose, in order.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use crate::agent::Sight;
use crate::env::AlfredEnv;
use crate::episode::Episode;
use crate::sim::Simulator;
use crate::train::corrective::store::expert_key;
use crate::train::data::{traj_key, DataError, FeatureStore, Sample};
use crate::train::frames::{replay, ReplayError};

/// The cache folder for a split's features folder and CLIP's image size.
pub fn dir_for(features_dir: &Path, size: usize) -> PathBuf {
    let name = features_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    features_dir.with_file_name(format!("{name}-clip{size}"))
}

/// Interaction frames per trajectory, in memory.
#[derive(Debug, Default)]
pub struct ClipFrames {
    size: usize,
    /// traj_key -> (trajectory frame row -> index into pixels), pixels (K * 3 * S * S).
    trajs: HashMap<String, (HashMap<u32, usize>, Vec<u8>)>,
}

fn tensor_err(path: &Path, e: impl std::fmt::Display) -> DataError {
    DataError::Tensor { path: path.into(), source: candle_core::Error::Msg(e.to_string()) }
}

impl ClipFrames {
    /// An empty store for frames of `size` px.
    pub fn new(size: usize) -> Self {
        Self { size, trajs: HashMap::new() }
    }

    /// Add a trajectory's interaction frames: trajectory frame rows and (K, 3, S, S) u8 pixels.
    pub fn insert(&mut self, traj_key: &str, rows: &[u32], pixels: Vec<u8>) {
        let index = rows.iter().enumerate().map(|(i, &r)| (r, i)).collect();
        self.trajs.insert(traj_key.to_string(), (index, pixels));
    }

    /// Render and save the interaction frames of every sample's trajectory not yet in `dir` (replaying
    /// `episodes`, matched by trajectory); returns how many were rendered.
    pub fn fill<S: Simulator>(
        env: &mut AlfredEnv<S>,
        episodes: &[Episode],
        samples: &[Sample],
        dir: &Path,
        size: usize,
        mut progress: impl FnMut(usize, usize),
    ) -> Result<usize, ReplayError> {
        std::fs::create_dir_all(dir).map_err(|e| tensor_err(dir, e))?;
        let by_key: HashMap<String, &Episode> = episodes.iter().map(|e| (traj_key(e), e)).collect();
        let mut todo: Vec<&Sample> = Vec::new();
        let mut seen = std::collections::HashSet::new();
        for s in samples.iter().filter(|s| expert_key(&s.traj_key) == s.traj_key) {
            if seen.insert(s.traj_key.clone()) && !FeatureStore::file_for(dir, &s.traj_key).exists() {
                todo.push(s);
            }
        }
        for (i, s) in todo.iter().enumerate() {
            progress(i, todo.len());
            let ep = *by_key.get(&s.traj_key).ok_or_else(|| DataError::MissingFeatures { episode: s.id.clone(), key: s.traj_key.clone(), dir: dir.into() })?;
            let (frames, _) = replay(env, ep, Sight::Rgb, None)?;
            let rows: Vec<u32> = s.objects.iter().zip(&s.frames).filter(|(o, _)| o.is_some()).map(|(_, &r)| r).collect();
            let mut pixels = Vec::with_capacity(rows.len() * 3 * size * size);
            for &r in &rows {
                let f = frames.get(r as usize).ok_or_else(|| DataError::FrameCount { episode: ep.id.clone(), got: frames.len(), want: r as usize + 1 })?;
                pixels.extend(crate::vision::resize_area_chw(&f.frame, size).into_iter().map(|v| (v * 255.0).round() as u8));
            }
            save(dir, &s.traj_key, &rows, &pixels, size)?;
        }
        Ok(todo.len())
    }

    /// Load the cached frames of every sample's trajectory.
    pub fn load(dir: &Path, samples: &[Sample], size: usize) -> Result<Self, DataError> {
        let mut out = Self::new(size);
        for s in samples {
            let key = expert_key(&s.traj_key);
            if out.trajs.contains_key(key) {
                continue;
            }
            let path = FeatureStore::file_for(dir, key);
            if !path.exists() {
                return Err(DataError::MissingFeatures { episode: s.id.clone(), key: key.to_string(), dir: dir.into() });
            }
            let map = candle_core::safetensors::load(&path, &Device::Cpu).map_err(|e| tensor_err(&path, e))?;
            let get = |k: &str| map.get(k).ok_or_else(|| tensor_err(&path, format!("no tensor `{k}`")));
            let rows = get("rows")?.to_vec1::<u32>().map_err(|e| tensor_err(&path, e))?;
            let px = get("pixels")?;
            if px.dims() != [rows.len(), 3, size, size] {
                return Err(tensor_err(&path, format!("pixels {:?}, want ({}, 3, {size}, {size})", px.dims(), rows.len())));
            }
            let pixels = px.flatten_all().and_then(|t| t.to_vec1::<u8>()).map_err(|e| tensor_err(&path, e))?;
            out.insert(key, &rows, pixels);
        }
        Ok(out)
    }

    /// CLIP-normalised frames of a batch's interaction steps, in [`crate::train::data::collate`]'s
    /// `object_pos` order (sample by sample, step by step): (K, 3, S, S).
    pub fn batch(&self, samples: &[&Sample]) -> Result<Tensor, DataError> {
        let n = 3 * self.size * self.size;
        let mut px = Vec::new();
        for s in samples {
            let key = expert_key(&s.traj_key);
            let (index, pixels) = self.trajs.get(key).ok_or_else(|| DataError::MissingFeatures {
                episode: s.id.clone(),
                key: key.to_string(),
                dir: PathBuf::from("(clip frames)"),
            })?;
            let rollout = key != s.traj_key;
            let interactions = s.objects.iter().zip(&s.frames).filter(|(o, _)| o.is_some());
            for (m, (_, r)) in interactions.enumerate() {
                // a rollout's m-th interaction is its expert's m-th (rows are stored in order)
                let i = if rollout { Some(m).filter(|&m| m < index.len()) } else { index.get(r).copied() };
                let i = i.ok_or_else(|| tensor_err(Path::new(&s.id), format!("no CLIP frame for trajectory frame {r} (interaction {m})")))?;
                px.extend(pixels[i * n..(i + 1) * n].iter().map(|&v| v as f32 / 255.0));
            }
        }
        let k = px.len() / n.max(1);
        let t = Tensor::from_vec(px, (k, 3, self.size, self.size), &Device::Cpu).and_then(crate::clip::normalize);
        t.map_err(|e| tensor_err(Path::new("(clip batch)"), e))
    }
}

fn save(dir: &Path, key: &str, rows: &[u32], pixels: &[u8], size: usize) -> Result<(), DataError> {
    let path = FeatureStore::file_for(dir, key);
    let build = || -> candle_core::Result<HashMap<String, Tensor>> {
        Ok(HashMap::from([
            ("rows".to_string(), Tensor::new(rows, &Device::Cpu)?),
            ("pixels".to_string(), Tensor::from_vec(pixels.to_vec(), (rows.len(), 3, size, size), &Device::Cpu)?.to_dtype(DType::U8)?),
        ]))
    };
    let tensors = build().map_err(|e| tensor_err(&path, e))?;
    // written aside, then renamed, as the feature cache
    let part = path.with_extension("part");
    candle_core::safetensors::save(&tensors, &part).map_err(|e| tensor_err(&part, e))?;
    std::fs::rename(&part, &path).map_err(|e| tensor_err(&path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_corrective_rollout_sees_its_experts_interaction_frames_in_order() {
        let size = 2;
        let mut frames = ClipFrames::new(size);
        // expert trajectory T interacts at frames 3 and 7; pixel values say which
        frames.insert("T", &[3, 7], [vec![30u8; 12], vec![70u8; 12]].concat());
        let sample = |key: &str, objects: Vec<Option<u32>>| {
            let n = objects.len();
            Sample::expert(format!("{key}:0"), key.into(), vec![], vec![0; n], objects, vec![0.; n], vec![0.; n])
        };
        let mut expert = vec![None; 9];
        (expert[3], expert[7]) = (Some(5), Some(9));
        // the rollout took a detour: its interactions come at steps 5 and 11
        let mut rollout = vec![None; 13];
        (rollout[5], rollout[11]) = (Some(5), Some(9));
        let (expert, rollout) = (sample("T", expert), sample("T#0", rollout));
        let a = frames.batch(&[&expert]).unwrap();
        let b = frames.batch(&[&rollout]).unwrap();
        assert_eq!(a.dims(), &[2, 3, size, size]);
        assert_eq!(a.flatten_all().unwrap().to_vec1::<f32>().unwrap(), b.flatten_all().unwrap().to_vec1::<f32>().unwrap());
        let mut extra = sample("T#1", vec![Some(1), Some(2), Some(3)]);
        extra.id = "three interactions".into();
        assert!(frames.batch(&[&extra]).unwrap_err().to_string().contains("interaction 2"));
    }
}
