//! ET-CLIP's objective on a tiny synthetic dataset: α = 0 is E.T.'s loss, where each variant's CLIP
//! gradient goes (src/train/clip_loss.rs's table), and `paper` vs `control` E.T. weights.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use etclip::clip::{captions, ClipConfig, ClipFolder, ClipTokenizer};
use etclip::nn::{init_seeded, named_vars, var_builder, Init, Mode, Rng};
use etclip::policy::et::{Config, EpisodicTransformer};
use etclip::tokenize::WordVocab;
use etclip::train::clip_frames::ClipFrames;
use etclip::train::clip_loss::{reaches_et, EtClip, Settings, Variant, AUX_FILE};
use etclip::train::data::{collate, FeatureStore, Sample};
use etclip::train::loss::losses;
use etclip::train::trainer::{train, Dataset, Run, TrainOptions};
use etclip::vision::{Backbone, BackboneConfig};

const IMAGE: usize = 16;

fn et_config(words: usize) -> Config {
    Config { d_model: 32, n_heads: 4, ffn_dim: 32, vis_channels: 8, vis_cells: 4, flat_hidden: [8, 4], ..Config::cpu(words) }
}

/// A CLIP small enough for a unit test, over the caption words.
fn clip_folder(seed: u64) -> ClipFolder {
    let words = captions::caption_words();
    let tokenizer = ClipTokenizer::word_level(words.iter().map(String::as_str), 16).unwrap();
    let mut config = ClipConfig::tiny(&tokenizer);
    for (h, i) in [(&mut config.text_config.hidden_size, &mut config.text_config.intermediate_size), (&mut config.vision_config.hidden_size, &mut config.vision_config.intermediate_size)] {
        (*h, *i) = (32, 48);
    }
    (config.vision_config.image_size, config.vision_config.patch_size, config.projection_dim) = (IMAGE, 8, 16);
    let vars = VarMap::new();
    let model = etclip::clip::init_seeded(&config, &vars, seed).unwrap();
    ClipFolder { dir: "(test)".into(), config, vars, model, tokenizer }
}

/// Random trajectories with interactions on odd steps, their features and interaction frames.
fn synthetic(n: usize, cfg: &Config) -> (Dataset, ClipFrames) {
    let mut rng = Rng::new(11);
    let mut features = FeatureStore::default();
    let mut frames = ClipFrames::new(IMAGE);
    let samples = (0..n)
        .map(|i| {
            let t = 3 + rng.below(5);
            let key = format!("traj{i}");
            let f: Vec<f32> = (0..t * cfg.vis_cells * cfg.vis_channels).map(|_| rng.uniform()).collect();
            features.insert(&key, &Tensor::from_vec(f, (t, cfg.vis_cells, cfg.vis_channels), &Device::Cpu).unwrap()).unwrap();
            let objects: Vec<Option<u32>> = (0..t).map(|j| (j % 2 == 1).then(|| 1 + rng.below(81) as u32)).collect();
            let rows: Vec<u32> = (0..t as u32).filter(|j| j % 2 == 1).collect();
            frames.insert(&key, &rows, (0..rows.len() * 3 * IMAGE * IMAGE).map(|_| rng.below(256) as u8).collect());
            Sample::expert(
                format!("{key}:0"),
                key,
                (0..5).map(|_| rng.below(cfg.word_vocab) as u32).collect(),
                (0..t).map(|_| 4 + rng.below(13) as u32).collect(),
                objects,
                (1..=t).map(|j| j as f32 / t as f32).collect(),
                (0..t).map(|j| (j / 2) as f32 / 25.0).collect(),
            )
        })
        .collect();
    (Dataset { name: "synthetic".into(), samples, features }, frames)
}

fn objective(variant: Variant, alpha: f64, frames: ClipFrames, d_model: usize) -> EtClip {
    let folder = (variant != Variant::Control).then(|| clip_folder(5));
    let mut o = EtClip::new(Settings { variant, alpha, clip: None }, folder, d_model, 3).unwrap();
    o.set_frames(frames);
    o
}

fn words() -> WordVocab {
    WordVocab::from((0..20).map(|i| format!("w{i}")).collect::<Vec<_>>())
}

/// A seeded E.T. (its variables in the VarMap), a synthetic batch and the variant's objective.
fn setup(cfg: &Config, variant: Variant, alpha: f64) -> (VarMap, Dataset, EtClip) {
    let (data, frames) = synthetic(4, cfg);
    let vm = VarMap::new();
    EpisodicTransformer::new(cfg, var_builder(&vm)).unwrap();
    init_seeded(&vm, 1, Config::init_rule).unwrap();
    (vm, data, objective(variant, alpha, frames, cfg.d_model))
}

#[test]
fn alpha_zero_gives_exactly_ets_loss() {
    let cfg = et_config(words().len());
    for variant in Variant::ALL {
        let (vm, data, o) = setup(&cfg, variant, 0.0);
        let refs: Vec<&Sample> = data.samples.iter().collect();
        let (batch, tg) = collate(&refs, &data.features).unwrap();
        let out = EpisodicTransformer::new(&cfg, var_builder(&vm)).unwrap().forward(&batch, &mut Mode::Train(&mut Rng::new(2))).unwrap();
        let l = losses(&out, &tg).unwrap();
        let (total, aux) = o.total(&out, &tg, &l, &refs, &mut Rng::new(3)).unwrap();
        let (a, b) = (total.to_scalar::<f32>().unwrap(), l.total.to_scalar::<f32>().unwrap());
        assert_eq!(a.to_bits(), b.to_bits(), "{}: {a} vs E.T.'s {b}", variant.name());
        assert_eq!(aux == 0.0, variant == Variant::Control, "{}: L_CLIP {aux}", variant.name());
    }
}

#[test]
fn clip_gradient_reaches_the_documented_weights() {
    let cfg = et_config(words().len());
    for variant in Variant::ALL {
        let (vm, data, o) = setup(&cfg, variant, 0.5);
        let refs: Vec<&Sample> = data.samples.iter().collect();
        let (batch, tg) = collate(&refs, &data.features).unwrap();
        let out = EpisodicTransformer::new(&cfg, var_builder(&vm)).unwrap().forward(&batch, &mut Mode::Train(&mut Rng::new(2))).unwrap();
        let grads = (o.aux_loss(&out, &tg, &refs, &mut Rng::new(3)).unwrap() * 0.5).unwrap().backward().unwrap();
        let et: Vec<(String, bool)> = named_vars(&vm).into_iter().map(|(n, v)| (n, grads.get(v.as_tensor()).is_some())).collect();
        let wrong: Vec<&(String, bool)> = et.iter().filter(|(n, got)| *got != reaches_et(variant, n)).collect();
        assert!(wrong.is_empty(), "{}: E.T. variables where (got a gradient) differs from the table: {wrong:?}", variant.name());
        assert_eq!(et.iter().any(|(_, g)| *g), matches!(variant, Variant::Shared | Variant::Distill), "{}", variant.name());
        let aux = o.vars();
        assert_eq!(aux.is_empty(), variant == Variant::Control, "{}", variant.name());
        for (name, var) in aux {
            assert!(grads.get(var.as_tensor()).is_some(), "{}: {name} gets no gradient", variant.name());
        }
    }
}

fn backbone() -> (BackboneConfig, VarMap) {
    let cfg = BackboneConfig::default();
    let vm = VarMap::new();
    Backbone::new(&cfg, var_builder(&vm)).unwrap();
    init_seeded(&vm, 0, |_, d| Init::Uniform(1.0 / (d[1..].iter().product::<usize>().max(1) as f32).sqrt())).unwrap();
    (cfg, vm)
}

fn trained(variant: Variant, dir: &Path) -> HashMap<String, Tensor> {
    let w = words();
    let cfg = et_config(w.len());
    let (data, frames) = synthetic(6, &cfg);
    let o = objective(variant, 0.5, frames, cfg.d_model);
    let bb = backbone();
    let run = Run {
        model: cfg,
        options: TrainOptions { epochs: 2, epoch_length: 12, batch_size: 4, lr: 1e-3, valid_limit: 0, ..TrainOptions::default() },
        words: &w,
        backbone: (&bb.0, &bb.1),
        out_dir: dir.to_path_buf(),
        resume: false,
        show_progress: false,
        clip: Some(&o),
    };
    train(&run, &data, &[]).unwrap();
    let ck = dir.join("epoch_02");
    assert_eq!(ck.join(AUX_FILE).exists(), variant != Variant::Control);
    candle_core::safetensors::load(ck.join(etclip::policy::checkpoint::MODEL_FILE), &Device::Cpu).unwrap()
}

#[test]
fn paper_and_control_give_bit_identical_et_weights() {
    let tmp = std::env::temp_dir().join(format!("etclip-et-clip-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let paper = trained(Variant::Paper, &tmp.join("paper"));
    let control = trained(Variant::Control, &tmp.join("control"));
    let shared = trained(Variant::Shared, &tmp.join("shared"));
    let mut names: Vec<&String> = paper.keys().collect();
    names.sort();
    assert_eq!(names, { let mut c: Vec<&String> = control.keys().collect(); c.sort(); c }, "the model file holds E.T.'s weights only");
    let bits = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap().into_iter().map(f32::to_bits).collect::<Vec<_>>();
    for n in &names {
        assert_eq!(bits(&paper[*n]), bits(&control[*n]), "{n}: paper and control differ");
    }
    assert!(names.iter().any(|n| bits(&paper[*n]) != bits(&shared[*n])), "shared's CLIP loss changes E.T.'s weights");
    assert!(!names.iter().any(|n| n.starts_with("clip.") || n.starts_with("proj.") || n.contains("text_model")));
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn a_clip_model_folder_needs_no_frames_for_shared() {
    // `shared` reads E.T.'s embedding: no frame cache, and CLIP's own weights stay frozen.
    let cfg = et_config(words().len());
    let o = EtClip::new(Settings { variant: Variant::Shared, alpha: 0.5, clip: None }, Some(clip_folder(1)), cfg.d_model, 0).unwrap();
    assert!(o.vars().iter().all(|(n, _)| n.starts_with("proj.")));
    assert!(!Variant::Shared.needs_frames() && Variant::Paper.needs_frames());
}
