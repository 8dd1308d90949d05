//! E.T. training tests on a tiny synthetic dataset: overfitting, seeding, resume, checkpoints.

use std::path::Path;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use etclip::nn::{init_seeded, named_vars, var_builder, AdamW, Mode, Rng};
use etclip::policy::checkpoint::{self, CheckpointError};
use etclip::policy::et::{Config, EpisodicTransformer};
use etclip::tokenize::WordVocab;
use etclip::train::data::{collate, FeatureStore, Sample};
use etclip::train::loss::losses;
use etclip::train::trainer::{self, train, Dataset, Run, TrainError, TrainOptions};
use etclip::vision::{Backbone, BackboneConfig};

fn tiny_config(words: usize) -> Config {
    Config { d_model: 32, n_heads: 4, ffn_dim: 32, vis_channels: 8, vis_cells: 4, flat_hidden: [8, 4], ..Config::cpu(words) }
}

fn words() -> WordVocab {
    WordVocab::from((0..20).map(|i| format!("w{i}")).collect::<Vec<_>>())
}

/// `n` random trajectories with targets in range and random features.
fn synthetic(n: usize, seed: u64, cfg: &Config) -> Dataset {
    let mut rng = Rng::new(seed);
    let mut features = FeatureStore::default();
    let samples = (0..n)
        .map(|i| {
            let t = 3 + rng.below(6);
            let key = format!("traj{i}");
            let f: Vec<f32> = (0..t * cfg.vis_cells * cfg.vis_channels).map(|_| rng.uniform()).collect();
            features.insert(&key, &Tensor::from_vec(f, (t, cfg.vis_cells, cfg.vis_channels), &Device::Cpu).unwrap()).unwrap();
            let objects = (0..t).map(|j| (j % 2 == 1).then(|| 1 + rng.below(81) as u32)).collect();
            Sample::expert(
                format!("{key}:0"),
                key,
                (0..4 + rng.below(5)).map(|_| rng.below(cfg.word_vocab) as u32).collect(),
                (0..t).map(|_| 4 + rng.below(13) as u32).collect(),
                objects,
                (1..=t).map(|j| j as f32 / t as f32).collect(),
                (0..t).map(|j| (j / 2) as f32 / 25.0).collect(),
            )
        })
        .collect();
    Dataset { name: "synthetic".into(), samples, features }
}

fn backbone() -> (BackboneConfig, VarMap) {
    let cfg = BackboneConfig::default();
    let vm = VarMap::new();
    Backbone::new(&cfg, var_builder(&vm)).unwrap();
    init_seeded(&vm, 0, |_, d| etclip::nn::Init::Uniform(1.0 / (d[1..].iter().product::<usize>().max(1) as f32).sqrt())).unwrap();
    (cfg, vm)
}

fn options() -> TrainOptions {
    TrainOptions { epochs: 2, epoch_length: 16, batch_size: 4, lr: 1e-3, valid_limit: 0, ..TrainOptions::default() }
}

fn run_in<'a>(dir: &Path, words: &'a WordVocab, bb: &'a (BackboneConfig, VarMap), resume: bool) -> Run<'a> {
    Run {
        model: tiny_config(words.len()),
        options: options(),
        words,
        backbone: (&bb.0, &bb.1),
        out_dir: dir.to_path_buf(),
        resume,
        show_progress: false,
        clip: None,
    }
}

fn tempdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("etclip-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn tiny_model_overfits_one_batch() {
    let cfg = Config { dropout_vis: 0.0, dropout_encoder: 0.0, ..tiny_config(20) };
    let data = synthetic(4, 1, &cfg);
    let vm = VarMap::new();
    let model = EpisodicTransformer::new(&cfg, var_builder(&vm)).unwrap();
    init_seeded(&vm, 1, Config::init_rule).unwrap();
    let mut opt = AdamW::new(named_vars(&vm), 3e-3, 0.0).unwrap();
    let refs: Vec<&Sample> = data.samples.iter().collect();
    let (batch, targets) = collate(&refs, &data.features).unwrap();
    let mut rng = Rng::new(0);
    let mut first = None;
    let mut last = 0.0;
    for _ in 0..150 {
        let l = losses(&model.forward(&batch, &mut Mode::Train(&mut rng)).unwrap(), &targets).unwrap();
        last = l.action + l.object;
        first.get_or_insert(last);
        opt.step(&l.total.backward().unwrap()).unwrap();
    }
    let first = first.unwrap();
    assert!(last < 0.05 * first, "action+object loss {first} -> {last}");
}

fn weights(dir: &Path) -> Vec<u8> {
    std::fs::read(checkpoint::resolve(dir).unwrap().join(checkpoint::MODEL_FILE)).unwrap()
}

#[test]
fn same_seed_gives_identical_weights_and_resume_is_exact() {
    let w = words();
    let bb = backbone();
    let cfg = tiny_config(w.len());
    let (data, valid) = (synthetic(10, 2, &cfg), synthetic(3, 3, &cfg));
    let (a, b, c) = (tempdir("seed-a"), tempdir("seed-b"), tempdir("seed-c"));
    let reports = train(&run_in(&a, &w, &bb, false), &data, std::slice::from_ref(&valid)).unwrap();
    assert_eq!(reports.len(), 2);
    let v = &reports[1].valid[0];
    assert!(v.loss.is_finite() && (0.0..=1.0).contains(&v.action_accuracy), "{v:?}");
    assert_eq!(reports[1].lr, 1e-4, "x0.1 decay at half the epochs");
    train(&run_in(&b, &w, &bb, false), &data, &[]).unwrap();
    assert_eq!(weights(&a), weights(&b), "same seed, same weights");

    // Interrupted after epoch 1, then resumed: the same final weights.
    train(&run_in(&c, &w, &bb, false), &data, &[]).unwrap();
    std::fs::remove_dir_all(c.join("epoch_02")).unwrap();
    checkpoint::mark_latest(&c, "epoch_01").unwrap();
    let resumed = train(&run_in(&c, &w, &bb, true), &data, &[]).unwrap();
    assert_eq!(resumed.len(), 1);
    assert_eq!(weights(&a), weights(&c), "resume continues exactly");
    let log: Vec<serde_json::Value> = serde_json::from_str(&std::fs::read_to_string(c.join(trainer::LOG_FILE)).unwrap()).unwrap();
    let epochs: Vec<u64> = log.iter().map(|r| r["epoch"].as_u64().unwrap()).collect();
    assert_eq!(epochs, [1, 2], "the resumed run's log keeps the epoch before the interruption");

    let mut other = run_in(&b, &w, &bb, false);
    other.options.seed = 99;
    let d = tempdir("seed-d");
    other.out_dir = d.clone();
    train(&other, &data, &[]).unwrap();
    assert_ne!(weights(&a), weights(&d));
}

#[test]
fn checkpoint_round_trip_is_bit_exact_and_mismatches_are_named() {
    let w = words();
    let bb = backbone();
    let cfg = tiny_config(w.len());
    let dir = tempdir("ckpt");
    let mut opts = options();
    opts.epochs = 1;
    let mut run = run_in(&dir, &w, &bb, false);
    run.options = opts;
    train(&run, &synthetic(4, 5, &cfg), &[]).unwrap();

    let ck = checkpoint::load(&dir).unwrap();
    assert_eq!(ck.manifest.model, cfg);
    assert_eq!(ck.words, w);
    let file = candle_core::safetensors::load(ck.dir.join(checkpoint::MODEL_FILE), &Device::Cpu).unwrap();
    for (name, var) in named_vars(&ck.varmap) {
        let a = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = file[&name].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "{name}");
    }

    // Resuming with another config names the field.
    let mut bigger = run_in(&dir, &w, &bb, true);
    bigger.model.d_model = 64;
    match train(&bigger, &synthetic(4, 5, &cfg), &[]) {
        Err(TrainError::Checkpoint(CheckpointError::Config { field, .. })) => assert_eq!(field, "d_model"),
        other => panic!("expected a config mismatch, got {:?}", other.err()),
    }
    // ... and with another seed, too: it would go on from this seed's weights.
    let mut reseeded = run_in(&dir, &w, &bb, true);
    reseeded.options.seed = 7;
    match train(&reseeded, &synthetic(4, 5, &cfg), &[]) {
        Err(TrainError::Checkpoint(CheckpointError::Config { field, found, expected, .. })) => {
            assert_eq!((field.as_str(), found.as_str(), expected.as_str()), ("seed", "1", "7"))
        }
        other => panic!("expected a seed mismatch, got {:?}", other.err()),
    }

    // A checkpoint built for another action vocabulary is refused with the field named.
    let cfg_path = ck.dir.join(checkpoint::CONFIG_FILE);
    let text = std::fs::read_to_string(&cfg_path).unwrap();
    std::fs::write(&cfg_path, text.replace("\"RotateLeft_90\"", "\"TurnLeft\"")).unwrap();
    let err = checkpoint::load(&dir).err().expect("vocabulary mismatch");
    let msg = err.to_string();
    assert!(matches!(err, CheckpointError::Vocab { field: "action_vocab", .. }), "{msg}");
    assert!(msg.contains("config.json") && msg.contains("TurnLeft"), "{msg}");
    std::fs::write(&cfg_path, &text).unwrap();

    // A word list that does not fit the embedding.
    let words_path = ck.dir.join(checkpoint::WORDS_FILE);
    std::fs::write(&words_path, "[\"<<pad>>\"]").unwrap();
    let msg = checkpoint::load(&dir).err().expect("words mismatch").to_string();
    assert!(msg.contains("words.json") && msg.contains("word_vocab"), "{msg}");
}

#[test]
fn alfred_targets_follow_et() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let Some(root) = etclip::loader::default_alfred_root(repo) else {
        eprintln!("skipped: no ALFRED data (set ALFRED_ROOT)");
        return;
    };
    let source = etclip::loader::Source::Dir { dir: root.join("full_samples"), split: None };
    let refs = etclip::loader::list(&source).unwrap();
    let episodes: Vec<_> = refs.iter().map(|r| r.load(&mut None).unwrap()).collect();
    let words = WordVocab::build(&episodes);
    assert_eq!(&words.words()[..6], etclip::tokenize::SPECIALS);
    let vocab = etclip::vocab::vocab();
    for ep in &episodes {
        let s = etclip::train::data::sample(ep, &words).unwrap();
        let plan = ep.traj.plan.as_ref().unwrap();
        assert_eq!(s.steps(), plan.low_actions.len() + 1, "{}", ep.id);
        assert_eq!(vocab.action_vocab[*s.actions.last().unwrap() as usize], "<<stop>>");
        assert_eq!(*s.progress.last().unwrap(), 1.0);
        assert!(s.lang.iter().all(|&w| w != 0), "train words are all known");
        for (low, obj) in plan.low_actions.iter().zip(&s.objects) {
            let interact = vocab.interact_actions.contains(&low.discrete_action.action);
            assert_eq!(interact, obj.is_some(), "{}", ep.id);
            if let Some(c) = obj {
                let id = if low.discrete_action.action == "PutObject" {
                    low.api_action.receptacle_object_id().unwrap()
                } else {
                    low.api_action.object_id().unwrap()
                };
                assert!(id.to_lowercase().starts_with(&vocab.object_classes[*c as usize].to_lowercase()), "{id}");
            }
        }
        assert!(s.subgoal.windows(2).all(|w| w[0] <= w[1]), "subgoal index never decreases");
    }
}
