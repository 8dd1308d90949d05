//! `etclip bench policy`: E.T.'s per-step inference cost with the key/value cache and with the released
//! E.T.'s full re-encoding of the episode, and training throughput. `etclip bench eval`: where a
//! closed-loop decision's time goes. Figures are printed, never asserted.

use std::time::Instant;

use anyhow::Context;
use candle_core::{Device, Result, Tensor};
use candle_nn::VarMap;
use clap::{Args, Subcommand};

use crate::agent::Policy;
use crate::args::{EnvArgs, SourceArgs};
use crate::env::AlfredEnv;
use crate::episode::Episode;
use crate::eval::{run_eval, InProcess};
use crate::loader::{self, EpisodeRef};
use crate::nn::{init_seeded, named_vars, var_builder, AdamW, Mode, Rng};
use crate::policy::et::{Batch, Config, EpisodicTransformer};
use crate::policy::et_policy::EtPolicy;
use crate::policy::{self, PolicySpec};
use crate::sim::{PySim, SimConfig};
use crate::timing::process_cpu;
use crate::tokenize::WordVocab;
use crate::train::data::{collate, FeatureStore, Sample};
use crate::train::loss::losses;
use crate::vision::{Backbone, BackboneConfig};

#[derive(Debug, Clone, Subcommand)]
pub enum BenchCommand {
    /// E.T. per-step latency with the key/value cache and with full re-encoding, and training samples/s.
    Policy(BenchPolicyArgs),
    /// ET-CLIP: each variant's training step time over E.T.'s, on one batch.
    Clip(crate::train::clip_bench::BenchClipArgs),
    /// Closed-loop episodes: per decision, the time in the simulator, the Python bridge, the backbone,
    /// the policy and the rest (scoring, bookkeeping), and decisions/s.
    Eval(BenchEvalArgs),
    /// `eval --workers N` throughput with an E.T. checkpoint, one policy per worker and batched in the parent.
    Workers(crate::eval::throughput::BenchWorkersArgs),
}

#[derive(Debug, Clone, Args)]
pub struct BenchEvalArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    #[command(flatten)]
    pub env: EnvArgs,
    /// The policy, as eval's --policy (an E.T. checkpoint folder gives backbone and policy figures).
    /// Default: an untrained CPU-preset E.T. with seeded random weights, so the bench needs no files; it
    /// computes what a trained one computes, but its decisions (and so the episodes' lengths) differ.
    #[arg(long)]
    pub policy: Option<String>,
    /// Run at most N episodes (default: all listed).
    #[arg(long)]
    pub limit: Option<usize>,
}

#[derive(Debug, Clone, Args)]
pub struct BenchPolicyArgs {
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    /// Instruction length in tokens.
    #[arg(long, default_value_t = 60)]
    pub lang_len: usize,
    /// Timed repetitions per figure (median printed).
    #[arg(long, default_value_t = 7)]
    pub reps: usize,
    /// Episode steps at which the inference figures are taken (none: training only).
    #[arg(long, num_args = 0.., default_values_t = [10, 100, 400])]
    pub steps: Vec<usize>,
}

pub fn bench(cmd: &BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Policy(a) => {
            let model = Config::preset(&a.preset, 2000).map_err(anyhow::Error::msg)?;
            let b = PolicyBench { model, lang_len: a.lang_len, reps: a.reps, steps: a.steps.clone(), ..Default::default() };
            run(&b)?;
            Ok(())
        }
        BenchCommand::Workers(a) => crate::eval::throughput::run(a),
        BenchCommand::Clip(a) => {
            let model = Config::preset(&a.preset, 2000).map_err(anyhow::Error::msg)?;
            Ok(crate::train::clip_bench::run(&a.bench(model))?)
        }
        BenchCommand::Eval(a) => bench_eval(a),
    }
}

/// Runs the episodes in this process and prints the per-decision table.
fn bench_eval(a: &BenchEvalArgs) -> anyhow::Result<()> {
    let (source, name) = a.source.source().map_err(anyhow::Error::msg)?;
    let refs: Vec<EpisodeRef> =
        loader::list(&source).with_context(|| format!("listing episodes of {name}"))?.into_iter().take(a.limit.unwrap_or(usize::MAX)).collect();
    if refs.is_empty() {
        anyhow::bail!("no episodes in {name}");
    }
    let (policy, label): (Box<dyn Policy>, String) = match &a.policy {
        Some(p) => (policy::build(&PolicySpec::parse(p, 0))?, p.clone()),
        None => (Box::new(untrained_et(&refs)?), "untrained cpu-preset E.T. (seeded random weights)".into()),
    };
    let cfg = SimConfig::new(a.env.backend.into()).with_alfred_root(source.alfred_root());
    let sim = PySim::start(&cfg).context("starting the simulator")?;
    let mut runner = InProcess::new(AlfredEnv::new(sim, a.env.settings()), policy);
    let tally = run_eval(&refs, &mut runner, &mut (), &[])?;
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "bench eval: {} episodes of {name} ({} errored), {} backend {}x{}, policy {label}, {} compute threads; {} decisions timed ({:.1} per episode); load average {}",
        tally.episodes,
        tally.errors.len(),
        cfg.backend.name(),
        cfg.width,
        cfg.height,
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into()),
        tally.timing.decisions,
        tally.timing.decisions as f64 / tally.episodes as f64,
        load.split(' ').take(3).collect::<Vec<_>>().join(" ")
    );
    print!("{}", tally.timing.report().table());
    if let Some((id, why)) = tally.errors.first() {
        println!("first error: {id}: {}", why.lines().last().unwrap_or_default());
    }
    Ok(())
}

/// The CPU-preset E.T. and the default backbone with seeded random weights, over the episodes' own words.
fn untrained_et(refs: &[EpisodeRef]) -> Result<EtPolicy> {
    let episodes: Vec<Episode> = refs.iter().filter_map(|r| r.load(&mut None).ok()).collect();
    let words = WordVocab::build(&episodes);
    let (vm, bb_vm) = (VarMap::new(), VarMap::new());
    let model = EpisodicTransformer::new(&Config::cpu(words.len()), var_builder(&vm))?;
    init_seeded(&vm, 0, Config::init_rule)?;
    let backbone = Backbone::new(&BackboneConfig::default(), var_builder(&bb_vm))?;
    init_seeded(&bb_vm, 1, crate::vision::init_rule)?;
    Ok(EtPolicy::new("untrained-et".into(), model, backbone, words))
}

/// What the bench measures (defaults: the CPU preset, an ALFRED-length instruction).
#[derive(Debug, Clone)]
pub struct PolicyBench {
    pub model: Config,
    /// Instruction length in tokens (ALFRED goal + step instructions are typically 40-80).
    pub lang_len: usize,
    pub steps: Vec<usize>,
    /// Timed repetitions per figure (the median is printed).
    pub reps: usize,
    /// Trajectory length for the training-throughput figure.
    pub train_steps: usize,
    pub batch_size: usize,
}

impl Default for PolicyBench {
    fn default() -> Self {
        Self { model: Config::cpu(2000), lang_len: 60, steps: vec![10, 100, 400], reps: 5, train_steps: 60, batch_size: 8 }
    }
}

fn median_ms(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(|a, b| a.total_cmp(b));
    xs[xs.len() / 2] * 1e3
}

/// Wall-clock and CPU seconds of each repetition of a measurement.
#[derive(Default)]
struct Times {
    wall: Vec<f64>,
    cpu: Vec<f64>,
}

impl Times {
    fn time<R>(&mut self, f: impl FnOnce() -> Result<R>) -> Result<R> {
        let (start, cpu) = (Instant::now(), process_cpu());
        let r = f()?;
        self.wall.push(start.elapsed().as_secs_f64());
        self.cpu.push((process_cpu() - cpu).as_secs_f64());
        Ok(r)
    }

    /// Medians in ms: (wall, CPU).
    fn medians(self) -> (f64, f64) {
        (median_ms(self.wall), median_ms(self.cpu))
    }
}

fn random_features(rng: &mut Rng, n: usize, cfg: &Config) -> Result<Tensor> {
    let v: Vec<f32> = (0..n * cfg.vis_cells * cfg.vis_channels).map(|_| rng.uniform()).collect();
    Tensor::from_vec(v, (n, cfg.vis_cells, cfg.vis_channels), &Device::Cpu)
}

/// Run the bench, printing one line per figure as it is measured; returns the lines.
pub fn run(b: &PolicyBench) -> Result<Vec<String>> {
    let cfg = &b.model;
    let vm = VarMap::new();
    let model = EpisodicTransformer::new(cfg, var_builder(&vm))?;
    init_seeded(&vm, 0, Config::init_rule)?;
    let mut rng = Rng::new(1);
    let max_t = b.steps.iter().copied().max().unwrap_or(1).max(b.train_steps);
    let lang: Vec<u32> = (0..b.lang_len).map(|_| rng.below(cfg.word_vocab) as u32).collect();
    let frames = random_features(&mut rng, max_t, cfg)?;
    let actions: Vec<u32> = (0..max_t).map(|_| 4 + rng.below(13) as u32).collect();
    let mut lines = Vec::new();
    let mut emit = |line: String| {
        println!("{line}");
        lines.push(line);
    };
    emit(format!(
        "E.T. d_model {} heads {} layers {}+{}, {} words, {} threads",
        cfg.d_model,
        cfg.n_heads,
        cfg.lang_layers,
        cfg.vl_layers,
        b.lang_len,
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into())
    ));

    let mut cache = model.start_episode(&lang)?;
    for &step in &b.steps {
        // "step n" is the n-th frame of the episode (t = n - 1).
        let t = step - 1;
        while cache.steps() < t {
            let s = cache.steps();
            model.step(&mut cache, &frames.get(s)?, (s > 0).then(|| actions[s - 1]))?;
        }
        let prev = (t > 0).then(|| actions[t - 1]);
        let frame = frames.get(t)?;
        let (mut cached, mut full) = (Times::default(), Times::default());
        for _ in 0..b.reps {
            let mut c = cache.clone();
            cached.time(|| model.step(&mut c, &frame, prev))?;
        }
        for _ in 0..b.reps {
            full.time(|| model.step_full(&lang, &frames, &actions[..t]))?;
        }
        let ((c, c_cpu), (f, f_cpu)) = (cached.medians(), full.medians());
        emit(format!(
            "step {step}: cached {c:.1} ms, full {f:.1} ms, speed-up {:.1}x (CPU time: cached {c_cpu:.1} ms, full {f_cpu:.1} ms)",
            f / c
        ));
    }

    // Training throughput: fwd + bwd + AdamW on batches of ALFRED-length samples.
    let mut features = FeatureStore::default();
    let samples: Vec<Sample> = (0..b.batch_size)
        .map(|i| {
            let t = b.train_steps;
            let key = format!("bench{i}");
            features.insert(&key, &random_features(&mut rng, t, cfg)?)?;
            Ok(Sample::expert(
                key.clone(),
                key,
                lang.clone(),
                actions[..t].to_vec(),
                (0..t).map(|j| (j % 8 == 7).then_some(5)).collect(),
                (1..=t).map(|j| j as f32 / t as f32).collect(),
                vec![0.04; t],
            ))
        })
        .collect::<Result<_>>()?;
    let refs: Vec<&Sample> = samples.iter().collect();
    let (batch, targets): (Batch, _) = collate(&refs, &features).map_err(candle_core::Error::wrap)?;
    let mut opt = AdamW::new(named_vars(&vm), 1e-4, 0.33)?;
    let mut times = Times::default();
    for i in 0..b.reps.max(2) {
        times.time(|| {
            let mut drop = Rng::new(i as u64);
            let l = losses(&model.forward(&batch, &mut Mode::Train(&mut drop))?, &targets)?;
            opt.step(&l.total.backward()?)
        })?;
    }
    let (step_ms, step_cpu) = times.medians();
    emit(format!(
        "training: {:.1} samples/s (batch {}, {} words + {} steps per sample, {step_ms:.0} ms per step, CPU time {step_cpu:.0} ms)",
        b.batch_size as f64 / (step_ms / 1e3),
        b.batch_size,
        b.lang_len,
        b.train_steps
    ));
    if let Some(kb) = peak_rss_kb() {
        emit(format!("peak RSS of this process: {:.0} MB", kb as f64 / 1024.0));
    }
    Ok(lines)
}

/// The process's peak resident set (VmHWM), where /proc has it.
fn peak_rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}
