//! The trained E.T. as a closed-loop [`Policy`] (`etclip eval --policy PATH`): each step featurises the
//! frame with the checkpoint's frozen backbone, advances the model's key/value cache by one frame and
//! the previously executed action, and decides the argmax action and, for interactions, the argmax
//! object class, which the runner resolves to an instance by its class rule.
//!
//! Two choices differ from the released E.T., which takes the argmax over all 17 action tokens and all
//! 82 classes: special tokens (`<<pad>>`, `<<seg>>`, `<<goal>>`, `<<mask>>`) and the class `None` are
//! skipped here, because E.T. would only turn them into a failed step ("Invalid action" / no mask).
//!
//! [`EtAgent`] decides for any number of episodes at once, each with its own cache, from their frames'
//! features ([`EtBackbone`]); `eval --workers N --batch-policy` serves every worker's episode from one
//! (see `eval::batched`). [`EtPolicy`] is one episode's view of it.

use std::path::Path;
use std::sync::Mutex;

use candle_core::Tensor;
use candle_nn::VarMap;

use crate::agent::{Decision, Observation, Policy, PolicyError, Sight, Target};
use crate::episode::Episode;
use crate::nn::var_builder;
use crate::policy::checkpoint::{self, Manifest, BACKBONE_FILE, CONFIG_FILE};
use crate::policy::et::{EpisodeCache, EpisodicTransformer, StepOutput};
use crate::sim::Frame;
use crate::timing::{Stopwatch, Timing};
use crate::tokenize::{episode_tokens, WordVocab};
use crate::vision::{Backbone, BackboneConfig, FeatureMemo};
use crate::vocab::{vocab, Action};

/// A checkpoint's frozen backbone: a frame to the features its E.T. reads.
pub struct EtBackbone(Backbone, Mutex<FeatureMemo>);

impl EtBackbone {
    /// The backbone of a checkpoint folder (or a run folder's latest checkpoint), without the model.
    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        let dir = checkpoint::resolve(path).map_err(err)?;
        let manifest: Manifest = checkpoint::read_json(&dir.join(CONFIG_FILE)).map_err(err)?;
        Self::from_dir(&dir, &manifest.backbone)
    }

    fn from_dir(dir: &Path, cfg: &BackboneConfig) -> Result<Self, PolicyError> {
        let vm = VarMap::new();
        let backbone = Backbone::new(cfg, var_builder(&vm)).map_err(err)?;
        checkpoint::load_vars(&vm, &dir.join(BACKBONE_FILE)).map_err(err)?;
        Ok(Self::new(backbone))
    }

    fn new(backbone: Backbone) -> Self {
        Self(backbone, Mutex::default())
    }

    /// (cells, channels) features of one frame; an RGB frame seen before gives its features again.
    pub fn features(&self, frame: &Frame) -> Result<Tensor, PolicyError> {
        match self.sight() {
            Sight::Rgb => self.1.lock().expect("feature memo poisoned").features(&self.0, frame),
            Sight::Oracle => self.0.features(&[frame]).and_then(|f| f.get(0)),
        }
        .map_err(err)
    }

    /// The frames it reads.
    pub fn sight(&self) -> Sight {
        self.0.config().sight
    }
}

/// A checkpoint's E.T. with its backbone.
pub struct EtAgent {
    name: String,
    model: EpisodicTransformer,
    backbone: EtBackbone,
    words: WordVocab,
    /// Action vocabulary index -> action, for the 13 real actions.
    actions: Vec<(usize, Action)>,
}

fn err(e: impl std::fmt::Display) -> PolicyError {
    PolicyError(e.to_string())
}

impl EtAgent {
    /// Load a checkpoint folder (or a run folder's latest checkpoint).
    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        let ck = checkpoint::load(path).map_err(err)?;
        let backbone = EtBackbone::from_dir(&ck.dir, &ck.manifest.backbone)?;
        let m = &ck.manifest.model;
        let bb = &ck.manifest.backbone;
        if (bb.cells(), bb.feature_channels()) != (m.vis_cells, m.vis_channels) {
            return Err(PolicyError(format!(
                "{}: backbone gives {}x{} features, the model reads {}x{}",
                ck.dir.display(),
                bb.cells(),
                bb.feature_channels(),
                m.vis_cells,
                m.vis_channels
            )));
        }
        Ok(Self::new(path.display().to_string(), ck.model, backbone, ck.words))
    }

    /// An agent from a model and backbone already built.
    pub fn new(name: String, model: EpisodicTransformer, backbone: EtBackbone, words: WordVocab) -> Self {
        let actions = Action::ALL.iter().map(|&a| (a.vocab_index(), a)).collect();
        Self { name, model, backbone, words, actions }
    }

    pub fn name(&self) -> String {
        self.name.clone()
    }

    /// A new episode's cache, from its instruction's tokens ([`episode_tokens`]).
    pub fn start(&self, tokens: &[String]) -> Result<EpisodeCache, PolicyError> {
        self.model.start_episode(&self.words.encode_tokens(tokens)).map_err(err)
    }

    pub fn backbone(&self) -> &EtBackbone {
        &self.backbone
    }

    /// One decision for each episode (its cache, its current frame's [`EtBackbone::features`] and the
    /// action executed last) from one batched model step: each decision is the one the episode would get
    /// alone. An episode the model cannot step gets its own error; the others are decided.
    pub fn act_batch(&self, episodes: &mut [(&mut EpisodeCache, &Tensor, Option<Action>)]) -> Vec<Result<Decision, PolicyError>> {
        let prevs: Vec<Result<Option<u32>, PolicyError>> = episodes
            .iter()
            .map(|(cache, _, last)| {
                let prev = match (cache.steps(), last) {
                    (0, _) => None,
                    (_, Some(a)) => Some(a.vocab_index() as u32),
                    (t, None) => return Err(PolicyError(format!("step {t}: the runner gave no previous action"))),
                };
                self.model.check_step(cache, prev).map_err(err)?;
                Ok(prev)
            })
            .collect();
        let (mut stepping, mut features) = (Vec::new(), Vec::new());
        for ((cache, f, _), prev) in episodes.iter_mut().zip(&prevs) {
            if let Ok(prev) = prev {
                stepping.push((&mut **cache, *prev));
                features.push(*f);
            }
        }
        let outs = if features.is_empty() {
            Ok(Vec::new())
        } else {
            Tensor::stack(&features, 0).and_then(|f| self.model.step_batch(&mut stepping, &f)).map_err(err)
        };
        match outs {
            Ok(outs) => {
                let mut outs = outs.iter();
                prevs.into_iter().map(|p| p.map(|_| self.decide(outs.next().expect("one output per stepped episode")))).collect()
            }
            Err(e) => prevs.into_iter().map(|p| p.and(Err(e.clone()))).collect(),
        }
    }

    /// The argmax real action, with the actions ranked, and for an interaction the argmax class but None.
    fn decide(&self, out: &StepOutput) -> Decision {
        let mut ranked: Vec<(f32, Action)> = self.actions.iter().map(|&(i, a)| (out.action[i], a)).collect();
        ranked.sort_by(|x, y| y.0.total_cmp(&x.0));
        let action = ranked[0].1;
        let target = action.is_interaction().then(|| {
            let best = (1..out.object.len()).max_by(|&i, &j| out.object[i].total_cmp(&out.object[j])).unwrap_or(1);
            Target::Class(vocab().object_classes[best].clone())
        });
        Decision { action, target, top_k: ranked.into_iter().map(|(_, a)| a).collect() }
    }
}

/// One episode at a time: [`EtAgent`] with the current episode's cache.
pub struct EtPolicy {
    agent: EtAgent,
    cache: Option<EpisodeCache>,
    timing: Timing,
}

impl EtPolicy {
    /// Load a checkpoint folder (or a run folder's latest checkpoint).
    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        Ok(Self::from(EtAgent::load(path)?))
    }

    /// A policy from a model and backbone already built (`bench eval` uses an untrained one).
    pub fn new(name: String, model: EpisodicTransformer, backbone: Backbone, words: WordVocab) -> Self {
        Self::from(EtAgent::new(name, model, EtBackbone::new(backbone), words))
    }
}

impl From<EtAgent> for EtPolicy {
    fn from(agent: EtAgent) -> Self {
        Self { agent, cache: None, timing: Timing::default() }
    }
}

impl Policy for EtPolicy {
    fn name(&self) -> String {
        self.agent.name()
    }

    fn reset(&mut self, episode: &Episode) -> Result<(), PolicyError> {
        let cache = self.agent.start(&episode_tokens(episode)).map_err(|e| PolicyError(format!("episode {}: {}", episode.id, e.0)))?;
        self.cache = Some(cache);
        Ok(())
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, PolicyError> {
        let cache = self.cache.as_mut().ok_or_else(|| PolicyError("act before reset".into()))?;
        let frame = obs.frame.ok_or_else(|| PolicyError("E.T. needs the frame".into()))?;
        let start = Stopwatch::start();
        let features = self.agent.backbone().features(frame)?;
        self.timing.backbone += start.elapsed();
        self.agent.act_batch(&mut [(cache, &features, obs.last_action)]).remove(0)
    }

    fn sight(&self) -> Option<Sight> {
        Some(self.agent.backbone().sight())
    }

    fn timing(&self) -> Timing {
        self.timing
    }
}
