//! Corrective demonstrations on the stub: perturbed rollouts of the embedded episodes still complete
//! their task through the expert's re-planned routes, perturbed steps are exactly the steps that are
//! not targets, a seed fixes the rollout, and rollouts round trip through their feature files.

use std::path::{Path, PathBuf};

use candle_nn::VarMap;
use etclip::agent::Sight;
use etclip::env::AlfredEnv;
use etclip::episode::Episode;
use etclip::loader::{self, default_alfred_root, Source};
use etclip::nn::{init_seeded, var_builder, Init, Rng};
use etclip::sim::{Backend, PySim, SimConfig};
use etclip::tokenize::WordVocab;
use etclip::train::corrective::rollout::{rollout, ExpertPlan, Noise, Rollout, Trajectory, NAVIGATION};
use etclip::train::corrective::store::{self, Manifest, Perturbation};
use etclip::train::corrective::{fill, FillReport};
use etclip::train::data::{collate, traj_key, FeatureStore, Sample};
use etclip::train::frames::replay_settings;
use etclip::vision::{Backbone, BackboneConfig};
use etclip::vocab::Action;

fn env() -> AlfredEnv<PySim> {
    AlfredEnv::new(PySim::start(&SimConfig::new(Backend::Stub)).unwrap(), replay_settings())
}

/// One annotation per trajectory.
fn load(source: Source, every: usize) -> Vec<Episode> {
    let mut cache = None;
    let refs = loader::list(&source).unwrap();
    refs.iter().filter(|r| r.id.ends_with(":0")).step_by(every).map(|r| r.load(&mut cache).unwrap()).collect()
}

fn embedded() -> Vec<Episode> {
    load(Source::Dir { dir: Path::new(env!("CARGO_MANIFEST_DIR")).join("episodes"), split: Some("valid_seen".into()) }, 1)
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("etclip-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The reachable grid of an episode's floor plan, as the stub reports it.
fn cells(env: &mut AlfredEnv<PySim>, ep: &Episode) -> Vec<etclip::gen::scene::Cell> {
    let fp = etclip::gen::FloorPlan { name: ep.traj.scene.floor_plan.clone(), num: ep.traj.scene.scene_num as u32 };
    etclip::gen::layout::Cache::default().get(env.sim(), &fp).unwrap().cells.clone()
}

/// A perturbed rollout of `ep`, or why it failed.
fn roll(env: &mut AlfredEnv<PySim>, ep: &Episode, chance: f32, seed: u64) -> Result<(Trajectory, ExpertPlan), String> {
    let grid = cells(env, ep);
    let plan = ExpertPlan::read(env, ep).unwrap()?;
    match rollout(env, ep, &plan, &grid, &mut Noise { chance }, &mut Rng::new(seed), Sight::Rgb).unwrap() {
        Rollout::Complete(t) => Ok((t, plan)),
        Rollout::Failed(why) => Err(why),
    }
}

#[test]
fn perturbed_rollouts_complete_the_task_and_perturbed_steps_are_no_targets() {
    let mut env = env();
    let words = WordVocab::from(vec!["a".to_string()]);
    let (mut complete, mut perturbed) = (0, 0);
    let episodes = embedded();
    for ep in &episodes {
        let Ok(expert) = etclip::train::data::sample(ep, &words) else { continue };
        let (t, plan) = roll(&mut env, ep, 0.3, 7).unwrap_or_else(|why| panic!("{}: {why}", ep.id));
        complete += 1;
        assert_eq!(t.frames.len(), t.steps.len(), "one frame before each step");
        assert_eq!(t.steps.last().unwrap().action, Action::Stop);
        assert!(t.steps.len() > plan.len(), "{}: a perturbation adds steps", ep.id);
        // the interactions are the plan's, in order, with its object classes
        let interactions = |actions: &[u32], objects: &[Option<u32>]| -> Vec<(u32, Option<u32>)> {
            actions.iter().zip(objects).filter(|(_, o)| o.is_some()).map(|(&a, &o)| (a, o)).collect()
        };
        let s = store::sample(ep, 0, words.encode(ep), &t.steps);
        assert_eq!(interactions(&s.actions, &s.objects), interactions(&expert.actions, &expert.objects));
        // ...from the expert's poses, so CLIP's frames of a rollout are its expert's (train/clip_frames.rs)
        let (expert_frames, _) = etclip::train::frames::replay(&mut env, ep, Sight::Rgb, None).unwrap();
        let before_interactions = |frames: Vec<&etclip::sim::Frame>, objects: &[Option<u32>]| -> Vec<Vec<u8>> {
            frames.into_iter().zip(objects).filter(|(_, o)| o.is_some()).map(|(f, _)| f.rgb.clone()).collect()
        };
        assert!(
            before_interactions(t.frames.iter().collect(), &s.objects) == before_interactions(expert_frames.iter().map(|f| &f.frame).collect(), &expert.objects),
            "{}: a rollout interacts from the expert's poses",
            ep.id
        );
        for (step, &supervised) in t.steps.iter().zip(&s.supervised) {
            assert_eq!(supervised, !step.perturbed, "{}: perturbed steps, and only they, are no targets", ep.id);
            if step.perturbed {
                assert!(NAVIGATION.contains(&step.action) && step.object.is_none());
            }
        }
        perturbed += t.steps.iter().filter(|s| s.perturbed).count();
    }
    assert!(complete >= episodes.len() - 2, "{complete} of {} embedded trajectories", episodes.len());
    assert!(perturbed > complete, "{perturbed} perturbed steps in {complete} rollouts");
}

#[test]
fn a_seed_fixes_the_rollout() {
    let mut env = env();
    let ep = &embedded()[0];
    let (a, _) = roll(&mut env, ep, 0.3, 11).unwrap();
    let (b, _) = roll(&mut env, ep, 0.3, 11).unwrap();
    let (c, _) = roll(&mut env, ep, 0.3, 12).unwrap();
    assert_eq!(a.steps, b.steps);
    assert!(a.frames == b.frames, "the same frames");
    assert_ne!(a.steps, c.steps, "another seed, another rollout");
    let (none, plan) = roll(&mut env, ep, 0.0, 11).unwrap();
    assert_eq!(none.steps.len(), plan.len() + 1, "no noise: the expert's own steps and the stop");
}

fn backbone() -> (BackboneConfig, Backbone) {
    let cfg = BackboneConfig::default();
    let vm = VarMap::new();
    let bb = Backbone::new(&cfg, var_builder(&vm)).unwrap();
    init_seeded(&vm, 0, |_, d| Init::Uniform(1.0 / (d[1..].iter().product::<usize>().max(1) as f32).sqrt())).unwrap();
    (cfg, bb)
}

#[test]
fn rollouts_round_trip_through_their_files_and_a_resumed_fill_adds_nothing() {
    let (cfg, bb) = backbone();
    let mut env = env();
    let episodes: Vec<Episode> = embedded().into_iter().take(3).collect();
    let dir = temp_dir("corrective-fill");
    let manifest = Manifest { split: "valid_seen".into(), perturbation: Perturbation::Noise { chance: 0.2 }, seed: 3, per_trajectory: 2, backbone: "test".into() };
    let run = |env: &mut AlfredEnv<PySim>| -> FillReport {
        fill(env, &bb, &episodes, &dir, &manifest, &mut Noise { chance: 0.2 }, &dir.join("dropped.tsv"), |_, _| {}).unwrap()
    };
    let first = run(&mut env);
    assert_eq!((first.tried, first.complete, first.done_before), (6, 6, 0), "{:?}", first.dropped);
    let again = run(&mut env);
    assert_eq!((again.tried, again.done_before), (0, 3));

    // the file holds what the rollout made
    let key = store::rollout_key(&traj_key(&episodes[0]), 1);
    let (features, steps) = store::load(&dir, &key).unwrap();
    let mut rng = Rng::derived(manifest.seed, &key);
    let grid = cells(&mut env, &episodes[0]);
    let plan = ExpertPlan::read(&mut env, &episodes[0]).unwrap().unwrap();
    let Rollout::Complete(t) = rollout(&mut env, &episodes[0], &plan, &grid, &mut Noise { chance: 0.2 }, &mut rng, Sight::Rgb).unwrap() else { panic!() };
    assert_eq!(steps, t.steps);
    let live = bb.features(&t.frames.iter().collect::<Vec<_>>()).unwrap().to_dtype(candle_core::DType::F16).unwrap();
    assert_eq!(features.dims(), &[t.steps.len(), cfg.cells(), cfg.feature_channels()]);
    let diff = (live.to_dtype(candle_core::DType::F32).unwrap() - features.to_dtype(candle_core::DType::F32).unwrap()).unwrap();
    assert_eq!(diff.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap(), 0.0);

    // training samples: each rollout under each annotation, batched with the expert features' layout
    let annotations: Vec<Episode> = {
        let mut cache = None;
        let refs = loader::list(&Source::Dir { dir: Path::new(env!("CARGO_MANIFEST_DIR")).join("episodes"), split: Some("valid_seen".into()) }).unwrap();
        refs.iter().map(|r| r.load(&mut cache).unwrap()).filter(|e| episodes.iter().any(|x| traj_key(x) == traj_key(e))).collect()
    };
    assert!(annotations.len() > episodes.len(), "several annotations per trajectory");
    let words = WordVocab::build(&annotations);
    let mut store_ = FeatureStore::default();
    let samples = store::samples(&dir, &annotations, &words, &mut store_).unwrap();
    assert_eq!(samples.len(), annotations.len() * 2);
    assert_eq!(store_.len(), 6);
    let refs: Vec<&Sample> = samples.iter().collect();
    let (_, targets) = collate(&refs, &store_).unwrap();
    let mask: Vec<Vec<f32>> = targets.step_mask.to_vec2().unwrap();
    for (s, row) in samples.iter().zip(&mask) {
        let want: Vec<f32> = s.supervised.iter().map(|&on| on as u8 as f32).collect();
        assert_eq!(&row[..s.steps()], &want[..]);
    }

    // a second folder of the same trajectories (another seed, as DAgger's beside DART's) keeps its own features
    let other = temp_dir("corrective-fill-other");
    let manifest = Manifest { seed: 4, ..manifest };
    fill(&mut env, &bb, &episodes, &other, &manifest, &mut Noise { chance: 0.2 }, &other.join("dropped.tsv"), |_, _| {}).unwrap();
    let more = store::samples(&other, &annotations, &words, &mut store_).unwrap();
    assert_eq!(store_.len(), 12);
    for (s, folder) in samples.iter().map(|s| (s, &dir)).chain(more.iter().map(|s| (s, &other))) {
        let k: usize = s.id.rsplit('#').next().unwrap().parse().unwrap();
        let (features, _) = store::load(folder, &store::rollout_key(store::expert_key(&s.traj_key), k)).unwrap();
        let f32_ = |t: &candle_core::Tensor| t.to_dtype(candle_core::DType::F32).unwrap();
        let stored = store_.get(&s.traj_key).unwrap();
        assert_eq!(stored.dims(), features.dims(), "{} reads its own folder's rollout", s.id);
        let diff = (f32_(stored) - f32_(&features)).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(diff, 0.0, "{} reads its own folder's rollout", s.id);
    }
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&other).unwrap();
}

#[test]
fn a_folder_refuses_rollouts_of_other_settings() {
    let dir = temp_dir("corrective-manifest");
    let m = Manifest { split: "train".into(), perturbation: Perturbation::Noise { chance: 0.1 }, seed: 1, per_trajectory: 1, backbone: "b".into() };
    m.open(&dir).unwrap();
    Manifest { per_trajectory: 3, ..m.clone() }.open(&dir).unwrap();
    assert_eq!(Manifest::read(&dir).unwrap().unwrap().per_trajectory, 3, "more rollouts per trajectory may be added");
    let err = Manifest { seed: 2, ..m.clone() }.open(&dir).unwrap_err().to_string();
    assert!(err.contains("corrective.json") && err.contains("seed"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn perturbed_rollouts_of_alfred_train_trajectories_complete_the_task() {
    let Some(root) = default_alfred_root(Path::new(env!("CARGO_MANIFEST_DIR"))).filter(|r| r.exists()) else {
        eprintln!("skipped: no ALFRED data (set ALFRED_ROOT or provide ../shared/alfred)");
        return;
    };
    let mut env = env();
    let episodes = load(Source::AlfredRoot { root, split: "train".into() }, 1000);
    let (mut usable, mut complete) = (0, 0);
    for ep in &episodes {
        let grid = cells(&mut env, ep);
        let Ok(plan) = ExpertPlan::read(&mut env, ep).unwrap() else { continue };
        usable += 1;
        let r = rollout(&mut env, ep, &plan, &grid, &mut Noise { chance: 0.1 }, &mut Rng::new(1), Sight::Rgb).unwrap();
        match r {
            Rollout::Complete(_) => complete += 1,
            Rollout::Failed(why) => eprintln!("{}: {why}", ep.id),
        }
    }
    eprintln!("{complete} of {usable} usable ALFRED train trajectories ({} sampled) completed under noise 0.1", episodes.len());
    assert!(usable >= 3 && complete * 10 >= usable * 8, "{complete} of {usable}");
}

#[test]
fn a_learner_policy_perturbs_navigation_and_the_expert_recovers() {
    use etclip::policy::RandomPolicy;
    use etclip::train::corrective::rollout::Learner;
    let mut env = env();
    let ep = &embedded()[1];
    let grid = cells(&mut env, ep);
    let plan = ExpertPlan::read(&mut env, ep).unwrap().unwrap();
    let mut run = |beta: f32| match rollout(&mut env, ep, &plan, &grid, &mut Learner { policy: Box::new(RandomPolicy::new(5)), beta }, &mut Rng::new(2), Sight::Rgb).unwrap() {
        Rollout::Complete(t) => t,
        Rollout::Failed(why) => panic!("beta {beta}: {why}"),
    };
    let (mixed, again, expert) = (run(0.7), run(0.7), run(0.0));
    assert!(mixed.steps.iter().any(|s| s.perturbed), "the learner's moves are sent");
    assert!(mixed.steps.iter().filter(|s| s.perturbed).all(|s| NAVIGATION.contains(&s.action)));
    assert_eq!(mixed.steps, again.steps, "seeded");
    assert_eq!(expert.steps.len(), plan.len() + 1, "beta 0: the expert alone");
}

#[test]
fn training_refuses_rollouts_featurised_by_another_backbone() {
    use etclip::train::corrective::command::training_samples;
    use etclip::train::trainer::Dataset;
    let vision = temp_dir("corrective-vision");
    let dir = vision.join("features").join("train-corrective");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(vision.join("backbone.safetensors"), b"new weights").unwrap();
    Manifest { split: "train".into(), perturbation: Perturbation::Noise { chance: 0.1 }, seed: 1, per_trajectory: 1, backbone: "0123456789abcdef".into() }.open(&dir).unwrap();
    let mut train = Dataset { name: "train".into(), samples: vec![], features: FeatureStore::default() };
    let err = training_samples(&dir, &vision, &[], &WordVocab::from(vec!["a".to_string()]), &mut train).unwrap_err().to_string();
    assert!(err.contains("corrective.json") && err.contains("backbone"), "{err}");
    std::fs::remove_dir_all(&vision).unwrap();
}
