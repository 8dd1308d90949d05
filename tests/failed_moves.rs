//! Failed-move injection: frames marked blocked by dead reckoning really block MoveAhead in the stub,
//! and an injected move repeats the frame, feeds MoveAhead as the next input and is not a target.

use std::path::Path;

use candle_core::{Device, Tensor};
use etclip::agent::{Decision, Policy};
use etclip::env::AlfredEnv;
use etclip::episode::Episode;
use etclip::loader::{self, default_alfred_root, Source};
use etclip::nn::Rng;
use etclip::policy::ExpertPolicy;
use etclip::sim::{Backend, PySim, SimConfig};
use etclip::train::data::{collate, FeatureStore, Sample};
use etclip::train::failed_moves::{inject, mark_blocked};
use etclip::train::frames::replay_settings;
use etclip::vocab::Action;

/// Marks the episodes' blocked frames, then replays each expert and sends MoveAhead at every marked
/// frame: each must fail. Returns (marked, probed); an episode is left at its first refused expert
/// action (the stub refuses a few of ALFRED's).
fn probe_blocked(episodes: &[Episode]) -> (usize, usize) {
    let mut samples: Vec<Sample> = episodes
        .iter()
        .map(|e| Sample::expert(e.id.clone(), e.id.clone(), vec![], vec![], vec![], vec![], vec![]))
        .collect();
    let mut env = AlfredEnv::new(PySim::start(&SimConfig::new(Backend::Stub)).unwrap(), replay_settings());
    let marked = mark_blocked(env.sim(), episodes, &mut samples).unwrap();
    let probe = Decision { action: Action::MoveAhead, target: None, top_k: vec![] };
    let mut probed = 0;
    'episodes: for (ep, s) in episodes.iter().zip(&samples) {
        let mut expert = ExpertPolicy::new();
        expert.reset(ep).unwrap();
        env.reset(ep).unwrap();
        for (t, &blocked) in s.blocked.iter().enumerate() {
            let decision = expert.act(&env.observe(None).unwrap()).unwrap();
            if blocked {
                // A blocked move changes nothing, so the replay goes on from the same pose.
                assert!(!env.step(&probe).unwrap().success, "{} frame {t}: MoveAhead should be blocked", ep.id);
                probed += 1;
            }
            if decision.action == Action::Stop || !env.step(&decision).unwrap().success {
                continue 'episodes;
            }
        }
    }
    (marked, probed)
}

fn load(source: Source, every: usize) -> Vec<Episode> {
    let mut cache = None;
    let refs = loader::list(&source).unwrap();
    refs.iter().filter(|r| r.id.ends_with(":0")).step_by(every).map(|r| r.load(&mut cache).unwrap()).collect()
}

#[test]
fn blocked_frames_block_move_ahead_in_the_stub() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("episodes");
    let (marked, probed) = probe_blocked(&load(Source::Dir { dir, split: None }, 1));
    assert!(marked > 0, "the experts stand in front of something at times");
    assert_eq!(probed, marked);
}

#[test]
fn blocked_frames_block_move_ahead_on_alfred_floor_plans() {
    let Some(root) = default_alfred_root(Path::new(env!("CARGO_MANIFEST_DIR"))) else {
        eprintln!("skipped: no ALFRED data (set ALFRED_ROOT or provide ../shared/alfred)");
        return;
    };
    let episodes = load(Source::AlfredRoot { root, split: "train".into() }, 400);
    let (marked, probed) = probe_blocked(&episodes);
    let frames: usize = episodes.iter().filter_map(|e| e.traj.expert_len()).map(|n| n + 1).sum();
    eprintln!("{marked} of {frames} expert frames blocked ahead in {} episodes; {probed} probed", episodes.len());
    assert!(episodes.len() >= 10 && marked > episodes.len(), "{marked} blocked frames in {} episodes", episodes.len());
    assert!(probed * 10 >= marked * 9, "{probed} of {marked} probed");
}

#[test]
fn an_injected_move_repeats_the_frame_and_is_not_a_target() {
    let (t, cells, channels) = (4, 2, 3);
    let mut s = Sample::expert(
        "traj:0".into(),
        "traj".into(),
        vec![1, 2],
        vec![5, 6, 7, 8],
        vec![None, None, Some(3), None],
        vec![0.25, 0.5, 0.75, 1.0],
        vec![0.0; t],
    );
    let mut rng = Rng::new(0);
    assert_eq!(inject(&s, 1.0, &mut rng), s, "nothing is blocked");
    s.blocked = vec![false, false, true, false];
    assert_eq!(inject(&s, 0.0, &mut rng), s, "rate 0");
    let injected = inject(&s, 1.0, &mut rng);
    let ahead = Action::MoveAhead.vocab_index() as u32;
    assert_eq!(injected.actions, [5, 6, ahead, 7, 8]);
    assert_eq!(injected.frames, [0, 1, 2, 2, 3]);
    assert_eq!(injected.supervised, [true, true, false, true, true]);
    assert_eq!(injected.objects, [None, None, None, Some(3), None]);

    let mut features = FeatureStore::default();
    let rows: Vec<f32> = (0..t * cells * channels).map(|i| (i / (cells * channels)) as f32).collect();
    features.insert("traj", &Tensor::from_vec(rows, (t, cells, channels), &Device::Cpu).unwrap()).unwrap();
    let (batch, targets) = collate(&[&injected, &s], &features).unwrap();
    let frame_of = |b: usize| -> Vec<f32> {
        let f = batch.frames.get(b).and_then(|f| f.narrow(1, 0, 1)?.narrow(2, 0, 1)?.flatten_all()).unwrap();
        f.to_vec1().unwrap()
    };
    assert_eq!(frame_of(0), [0.0, 1.0, 2.0, 2.0, 3.0]);
    assert_eq!(frame_of(1), [0.0, 1.0, 2.0, 3.0, 0.0], "padding");
    assert_eq!(batch.actions.get(0).unwrap().to_vec1::<u32>().unwrap(), [5, 6, ahead, 7, 8]);
    assert_eq!(targets.step_mask.to_vec2::<f32>().unwrap(), [[1.0, 1.0, 0.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0, 0.0]]);
    assert_eq!(targets.object_pos.to_vec1::<u32>().unwrap(), [3, 7]);
}
