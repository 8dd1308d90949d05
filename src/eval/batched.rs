//! `eval --workers N --batch-policy`: one E.T. ([`EtAgent`]) in the parent serves the episodes of every
//! worker. A worker still runs its simulator and the episode loop, with a [`ServedPolicy`] that featurises
//! each frame with the checkpoint's backbone and sends the features (and each reset) to the parent, then
//! waits for the decision; the parent ([`Server`]) answers a reset at once and decides all the episodes
//! waiting in one batched step (`EpisodicTransformer::step_batch`), whose decisions are bitwise those of
//! unbatched evaluation, whichever episodes share a batch. The parent steps whenever it is free, never
//! waiting for a batch to fill: a batch holds the episodes that asked while the previous step ran, so
//! batches grow exactly when the policy is the bottleneck.
//!
//! The backbone stays in the workers: on CPU it is most of a decision's policy time (6 of 8 ms with the
//! cpu preset), batching it saves nothing (two frames take twice one frame's time), and in the parent it
//! would run one frame after another instead of in parallel. The model step is many small products
//! whose fixed costs a batch shares.
//!
//! Wire, beside the job and result lines of [`super::workers`]: the worker writes [`PREFIX`] and a JSON
//! [`Header`] as one line on its stdout, an `act` header followed by the features as little-endian f32
//! bytes; the parent answers one JSON [`Reply`] line on the worker's stdin.

use std::io::{BufRead, Read, Write};
use std::path::Path;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::agent::{Decision, Observation, Policy, PolicyError, Sight, Target};
use crate::episode::Episode;
use crate::policy::et::EpisodeCache;
use crate::policy::et_policy::{EtAgent, EtBackbone};
use crate::tokenize::episode_tokens;
use crate::vocab::Action;

/// Prefix of a policy request line on a worker's stdout.
pub const PREFIX: &str = "@@etclip-policy ";

#[derive(Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Header {
    /// A new episode (or subgoal trial), by its instruction's tokens.
    Reset { tokens: Vec<String> },
    /// An observation: its frame's (cells, channels) features follow the line, `4 * cells * channels` bytes.
    Act { last_action: Option<String>, cells: usize, channels: usize },
}

/// A decision as it crosses the pipe (E.T.'s targets are always classes).
#[derive(Debug, Serialize, Deserialize)]
pub struct WireDecision {
    action: String,
    class: Option<String>,
    top_k: Vec<String>,
}

/// The answer to a request: a decision for `act`, none for `reset`, or the policy's error.
pub type Reply = Result<Option<WireDecision>, String>;

fn action(name: &str) -> Result<Action, String> {
    Action::from_name(name).ok_or_else(|| format!("unknown action {name:?}"))
}

impl WireDecision {
    fn new(d: &Decision) -> WireDecision {
        let class = match &d.target {
            Some(Target::Class(c)) => Some(c.clone()),
            _ => None,
        };
        WireDecision { action: d.action.name().into(), class, top_k: d.top_k.iter().map(|a| a.name().into()).collect() }
    }

    fn decision(self) -> Result<Decision, String> {
        let top_k = self.top_k.iter().map(|a| action(a)).collect::<Result<_, _>>()?;
        Ok(Decision { action: action(&self.action)?, target: self.class.map(Target::Class), top_k })
    }
}

/// A request as the parent reads it.
pub enum Request {
    Reset(Vec<String>),
    Act { features: Tensor, last_action: Option<Action> },
}

/// Parses the request whose header line (after [`PREFIX`]) is `json`, reading an `act`'s features from `r`.
pub fn read_request(json: &str, r: &mut impl Read) -> Result<Request, String> {
    match serde_json::from_str(json).map_err(|e| format!("unreadable policy request: {e}"))? {
        Header::Reset { tokens } => Ok(Request::Reset(tokens)),
        Header::Act { last_action, cells, channels } => {
            let mut bytes = vec![0u8; 4 * cells * channels];
            r.read_exact(&mut bytes).map_err(|e| format!("policy request: features: {e}"))?;
            let values = bytes.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes"))).collect();
            let features = Tensor::from_vec(values, (cells, channels), &Device::Cpu).map_err(|e| e.to_string())?;
            Ok(Request::Act { features, last_action: last_action.as_deref().map(action).transpose()? })
        }
    }
}

/// The parent's side: the agent and, per worker slot, its episode's cache and the features it waits on.
pub struct Server {
    agent: EtAgent,
    caches: Vec<Option<EpisodeCache>>,
    waiting: Vec<Option<(Tensor, Option<Action>)>>,
}

impl Server {
    pub fn new(agent: EtAgent, slots: usize) -> Server {
        Server { agent, caches: (0..slots).map(|_| None).collect(), waiting: (0..slots).map(|_| None).collect() }
    }

    /// Takes a worker's request: a reset is answered at once, an observation waits for [`Self::step`].
    pub fn request(&mut self, slot: usize, req: Request) -> Option<Reply> {
        match req {
            Request::Reset(tokens) => {
                let started = self.agent.start(&tokens).map_err(|e| e.0);
                Some(started.map(|cache| self.caches[slot] = Some(cache)).map(|()| None))
            }
            Request::Act { features, last_action } => {
                self.waiting[slot] = Some((features, last_action));
                None
            }
        }
    }

    /// One batched step for every slot waiting on a decision: each one's reply.
    pub fn step(&mut self) -> Vec<(usize, Reply)> {
        if self.waiting.iter().all(Option::is_none) {
            return Vec::new();
        }
        let mut replies = Vec::new();
        let waiting: Vec<_> = self.waiting.iter_mut().map(Option::take).collect();
        let mut items = Vec::new();
        let mut order = Vec::new();
        for (slot, (cache, obs)) in self.caches.iter_mut().zip(&waiting).enumerate() {
            match (cache, obs) {
                (Some(cache), Some((features, last))) => {
                    items.push((cache, features, *last));
                    order.push(slot);
                }
                (None, Some(_)) => replies.push((slot, Err("act before reset".to_string()))),
                _ => {}
            }
        }
        let decided = self.agent.act_batch(&mut items);
        replies.extend(order.into_iter().zip(decided).map(|(slot, d)| (slot, d.map(|d| Some(WireDecision::new(&d))).map_err(|e| e.0))));
        replies
    }

    /// The slot's episode ended, or its worker exited: it waits for nothing.
    pub fn end(&mut self, slot: usize) {
        self.caches[slot] = None;
        self.waiting[slot] = None;
    }
}

/// The worker's side: a [`Policy`] that featurises frames here and gets its decisions from the parent.
pub struct ServedPolicy {
    name: String,
    backbone: EtBackbone,
}

impl ServedPolicy {
    /// For the E.T. checkpoint at `path`, which the parent serves.
    pub fn load(path: &Path, name: String) -> Result<ServedPolicy, PolicyError> {
        Ok(ServedPolicy { name, backbone: EtBackbone::load(path)? })
    }

    fn call(&self, header: &Header, payload: &[u8]) -> Result<Option<WireDecision>, PolicyError> {
        let io = |e: std::io::Error| PolicyError(format!("the parent's policy: {e}"));
        {
            let mut out = std::io::stdout().lock();
            let line = serde_json::to_string(header).map_err(|e| PolicyError(e.to_string()))?;
            writeln!(out, "{PREFIX}{line}").map_err(io)?;
            out.write_all(payload).map_err(io)?;
            out.flush().map_err(io)?;
        }
        let mut line = String::new();
        if std::io::stdin().lock().read_line(&mut line).map_err(io)? == 0 {
            return Err(PolicyError("the parent's policy: no reply (stdin closed)".into()));
        }
        let reply: Reply = serde_json::from_str(&line).map_err(|e| PolicyError(format!("the parent's policy: unreadable reply: {e}")))?;
        reply.map_err(PolicyError)
    }
}

impl Policy for ServedPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn reset(&mut self, episode: &Episode) -> Result<(), PolicyError> {
        self.call(&Header::Reset { tokens: episode_tokens(episode) }, &[])
            .map(drop)
            .map_err(|e| PolicyError(format!("episode {}: {}", episode.id, e.0)))
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, PolicyError> {
        let frame = obs.frame.ok_or_else(|| PolicyError("E.T. needs the frame".into()))?;
        let features = self.backbone.features(frame)?;
        let (cells, channels) = features.dims2().map_err(|e| PolicyError(e.to_string()))?;
        let values = features.flatten_all().and_then(|f| f.to_vec1::<f32>()).map_err(|e| PolicyError(e.to_string()))?;
        let payload: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let header = Header::Act { last_action: obs.last_action.map(|a| a.name().into()), cells, channels };
        let reply = self.call(&header, &payload)?.ok_or_else(|| PolicyError("the parent's policy sent no decision".into()))?;
        reply.decision().map_err(PolicyError)
    }

    fn sight(&self) -> Option<Sight> {
        Some(self.backbone.sight())
    }
}
