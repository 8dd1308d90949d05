//! etclip's CLIP against Hugging Face's (the fixtures written by tools/clip_fixture.py,
//! tools/clip_preprocess_fixture.py and tools/clip_tokenizer_fixture.py), its gradients, tokenizers and model folders.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use etclip::clip::{self, ClipConfig, ClipFolder, ClipModel, ClipTokenizer};
use etclip::nn::{named_vars, var_builder, Mode, Rng};
use etclip::sim::Frame;

fn fixture_dir(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn fixture() -> PathBuf {
    fixture_dir("clip_tiny")
}

fn tensors(name: &str) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(fixture().join(name), &Device::Cpu).unwrap()
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap()
}

/// The fixture's weights under `config`, run on its pixels and `ids_file`'s ids, against `outputs_file`.
fn check_parity(config: &str, ids_file: &str, outputs_file: &str) {
    let cfg = ClipConfig::load(&fixture().join(config)).unwrap();
    let vm = VarMap::new();
    let model = ClipModel::new(&cfg, var_builder(&vm)).unwrap();
    clip::load_weights(&vm, &fixture().join(clip::WEIGHTS_FILE)).unwrap();
    let pixels = &tensors("inputs.safetensors")["pixel_values"];
    let ids: Vec<Vec<u32>> = tensors(ids_file)["input_ids"]
        .to_vec2::<i64>()
        .unwrap()
        .into_iter()
        .map(|r| r.into_iter().map(|i| i as u32).collect())
        .collect();
    let want = tensors(outputs_file);
    for mode in [Mode::Eval, Mode::Train(&mut Rng::new(0))] {
        let (logits, image, text) = model.forward(pixels, &ids, &mode).unwrap();
        let got = [
            ("logits_per_image", logits),
            ("image_embeds", image),
            ("text_embeds", text),
            ("image_features", model.image_features(pixels, &mode).unwrap()),
            ("text_features", model.text_features(&ids, &mode).unwrap()),
        ];
        for (name, t) in got {
            let d = max_diff(&t, &want[name]);
            eprintln!("{config} {name} (train mode {}): max diff {d:.1e}", mode.is_train());
            assert!(d < 1e-4, "{config} {name} (train mode {}): max diff {d}", mode.is_train());
        }
    }
}

#[test]
fn hf_fixture_matches_with_legacy_argmax_pooling() {
    check_parity("config.json", "inputs.safetensors", "outputs.safetensors");
}

#[test]
fn hf_fixture_matches_with_eos_token_pooling() {
    check_parity("config_eos.json", "inputs_eos.safetensors", "outputs_eos.safetensors");
}

#[test]
fn hf_config_reads_with_hf_defaults() {
    let cfg = ClipConfig::load(&fixture().join("config.json")).unwrap();
    assert_eq!((cfg.text_config.hidden_size, cfg.vision_config.patch_size, cfg.projection_dim), (32, 6, 24));
    assert_eq!(cfg.text_config.eos_token_id, 2);
    let b32 = ClipConfig::vit_base_patch32();
    assert_eq!((b32.vision_config.hidden_size, b32.text_config.vocab_size, b32.vision_config.num_patches()), (768, 49408, 49));
}

#[test]
fn a_missing_tensor_is_named() {
    let mut cfg = ClipConfig::load(&fixture().join("config.json")).unwrap();
    cfg.text_config.num_hidden_layers = 3;
    let vm = VarMap::new();
    ClipModel::new(&cfg, var_builder(&vm)).unwrap();
    let e = clip::load_weights(&vm, &fixture().join(clip::WEIGHTS_FILE)).unwrap_err().to_string();
    assert!(e.contains("model.safetensors") && e.contains("text_model.encoder.layers.2.") && e.contains("missing"), "{e}");
}

fn tiny() -> (ClipConfig, ClipTokenizer) {
    let words = "a photo of the red apple on blue wooden table none".split(' ');
    let tok = ClipTokenizer::word_level(words, 32).unwrap();
    (ClipConfig::tiny(&tok), tok)
}

#[test]
fn every_clip_variable_gets_a_finite_nonzero_gradient() {
    let (cfg, tok) = tiny();
    let vm = VarMap::new();
    let model = clip::init_seeded(&cfg, &vm, 3).unwrap();
    let s = cfg.vision_config.image_size;
    let mut rng = Rng::new(1);
    let px: Vec<f32> = (0..3 * 3 * s * s).map(|_| rng.uniform() - 0.5).collect();
    let pixels = Tensor::from_vec(px, (3, 3, s, s), &Device::Cpu).unwrap();
    let ids = tok.encode_batch(&["a red apple", "the blue table", "none"]).unwrap();
    let mut dropout = Rng::new(0);
    let (logits, _, _) = model.forward(&pixels, &ids, &Mode::Train(&mut dropout)).unwrap();
    let grads = ClipModel::contrastive_loss(&logits).unwrap().backward().unwrap();
    let vars = named_vars(&vm);
    assert!(vars.len() > 40, "{} variables", vars.len());
    for (name, var) in &vars {
        let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("no gradient for {name}"));
        let values = g.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(values.iter().all(|v| v.is_finite()), "{name}: a gradient that is not finite");
        let norm = values.iter().map(|v| v * v).sum::<f32>().sqrt();
        // A key bias adds q.b to every score of a query's row, which softmax ignores: its gradient is zero for any
        // input, here rounding error (about 1e-9, against at least 7e-3 for every other variable).
        if name.ends_with("k_proj.bias") {
            assert!(norm < 1e-6, "{name}: gradient norm {norm:e}, where softmax makes it zero");
        } else {
            assert!(norm > 1e-6, "{name}: gradient norm {norm:e}");
        }
    }
}

#[test]
fn seeded_init_is_reproducible_and_follows_hf() {
    let (cfg, _) = tiny();
    let weights = |seed| {
        let vm = VarMap::new();
        clip::init_seeded(&cfg, &vm, seed).unwrap();
        named_vars(&vm).into_iter().map(|(n, v)| (n, v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap())).collect::<Vec<_>>()
    };
    let (a, b, c) = (weights(5), weights(5), weights(6));
    assert_eq!(a, b);
    assert_ne!(a, c);
    let get = |n: &str| &a.iter().find(|(k, _)| k == n).unwrap().1;
    assert_eq!(get("logit_scale"), &vec![2.6592f32]);
    assert!(get("vision_model.post_layernorm.weight").iter().all(|&w| w == 1.0));
    assert!(get("text_model.encoder.layers.0.self_attn.q_proj.bias").iter().all(|&w| w == 0.0));
    let std = |xs: &[f32]| (xs.iter().map(|x| x * x).sum::<f32>() / xs.len() as f32).sqrt();
    let emb = std(get("text_model.embeddings.token_embedding.weight"));
    assert!((emb - 0.02).abs() < 0.002, "token embedding std {emb}");
}

#[test]
fn word_level_tokenizer_ends_texts_with_its_largest_id() {
    let (cfg, tok) = tiny();
    let ids = tok.encode_batch(&["A red apple.", "none"]).unwrap();
    let end = cfg.text_config.eos_token_id;
    assert_eq!(ids[0].len(), ids[1].len());
    assert_eq!(ids[0][0], end - 1);
    assert_eq!(cfg.text_config.pool_position(&ids[0]), Some(5), "{:?}", ids[0]);
    assert_eq!(cfg.text_config.pool_position(&ids[1]), Some(2));
    assert!(ids.iter().flatten().all(|&i| i <= end));
    assert_eq!(tok.unknown_words("a green apple"), vec!["green".to_string()]);
    let long = vec!["apple"; 100].join(" ");
    let cut = tok.encode(&long).unwrap();
    assert_eq!((cut.len(), *cut.last().unwrap()), (cfg.text_config.max_position_embeddings, end));
}

#[test]
fn a_model_folder_round_trips() {
    let (cfg, tok) = tiny();
    let vm = VarMap::new();
    let model = clip::init_seeded(&cfg, &vm, 9).unwrap();
    let dir = std::env::temp_dir().join(format!("etclip-clip-folder-{}", std::process::id()));
    ClipFolder::save(&dir, &cfg, &vm, &tok).unwrap();
    let back = ClipFolder::load(&dir).unwrap();
    assert_eq!(back.config, cfg);
    let ids = back.tokenizer.encode_batch(&["the red apple", "none"]).unwrap();
    assert_eq!(ids, tok.encode_batch(&["the red apple", "none"]).unwrap());
    let a = model.text_features(&ids, &Mode::Eval).unwrap();
    let b = back.model.text_features(&ids, &Mode::Eval).unwrap();
    assert_eq!(max_diff(&a, &b), 0.0);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn png_frame(path: &Path) -> Frame {
    let img = etclip::trace::Image::load_png(path).unwrap();
    assert_eq!(img.channels, 3, "{}", path.display());
    Frame { width: img.width as usize, height: img.height as usize, rgb: img.data }
}

/// tools/clip_preprocess_fixture.py's frames against transformers' CLIP image processor: the resized and cropped
/// u8 image bit for bit, and the floats within 1e-5 both of HF's own (sampled) values and of all its values,
/// which are (u8 / 255 - mean) / std exactly (the generator checks that).
#[test]
fn preprocessing_matches_hf_clip_image_processor() {
    let dir = fixture_dir("clip_preprocess");
    let meta = json(&dir.join("hf.json"));
    let cases = meta["cases"].as_object().unwrap();
    let sizes: Vec<(usize, usize)> = cases.values().map(|c| (c["width"].as_u64().unwrap() as usize, c["height"].as_u64().unwrap() as usize)).collect();
    assert!(sizes.contains(&(300, 300)) && sizes.iter().any(|(w, h)| w != h), "{sizes:?}");
    let s = 224;
    for (name, case) in cases {
        let frame = png_frame(&dir.join(format!("{name}.png")));
        let hf = png_frame(&dir.join(format!("{name}_hf.png")));
        let want_u8: Vec<u8> = (0..3).flat_map(|c| hf.rgb.iter().skip(c).step_by(3).copied()).collect();
        let got_u8 = clip::image::resize_crop(&frame, s);
        let differ = got_u8.iter().zip(&want_u8).filter(|(a, b)| a != b).count();
        assert_eq!((got_u8.len(), differ), (want_u8.len(), 0), "{name}: {differ} of HF's resized values differ");

        let got = clip::pixels(&[&frame], s).unwrap();
        assert_eq!(got.dims(), [1, 3, s, s]);
        let got = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let want: Vec<f32> = want_u8.iter().enumerate().map(|(i, &v)| (v as f32 / 255.0 - clip::PIXEL_MEAN[i / (s * s)]) / clip::PIXEL_STD[i / (s * s)]).collect();
        let all = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        let (idx, values) = (case["indices"].as_array().unwrap(), case["values"].as_array().unwrap());
        let sampled = idx.iter().zip(values).map(|(i, v)| (got[i.as_u64().unwrap() as usize] - v.as_f64().unwrap() as f32).abs()).fold(0f32, f32::max);
        eprintln!("{name}: max |etclip - HF| {all:.1e} over all {} values, {sampled:.1e} over HF's {} sampled", got.len(), idx.len());
        assert!(all < 1e-5 && sampled < 1e-5, "{name}: max diff {all} (all), {sampled} (sampled)");
    }
}

/// tools/clip_tokenizer_fixture.py's texts through `tokenizer`: HF's input_ids (padding="max_length", 77): an
/// over-long text makes `encode_batch`'s rows 77 long, each `encode` is its row without the padding.
fn check_tokenizer_ids(tokenizer: &Path) {
    let meta = json(&fixture_dir("clip_tokenizer").join("ids.json"));
    let texts: Vec<&str> = meta["texts"].as_array().unwrap().iter().map(|t| t.as_str().unwrap()).collect();
    let want: Vec<Vec<u32>> = serde_json::from_value(meta["input_ids"].clone()).unwrap();
    let lengths: Vec<usize> = serde_json::from_value(meta["lengths"].clone()).unwrap();
    let tok = ClipTokenizer::load(tokenizer, &ClipConfig::vit_base_patch32().text_config).unwrap();
    assert_eq!(tok.max_len(), 77);
    for (i, text) in texts.iter().enumerate() {
        assert_eq!(tok.encode(text).unwrap(), want[i][..lengths[i]], "{text:?}");
    }
    assert_eq!(tok.encode_batch(&texts).unwrap(), want);
    eprintln!("{}: {} texts give HF's ids", tokenizer.display(), texts.len());
}

#[test]
fn hf_tokenizer_json_subset_gives_hf_ids() {
    check_tokenizer_ids(&fixture_dir("clip_tokenizer").join("tokenizer_subset.json"));
}

/// The whole openai/clip-vit-base-patch32 tokenizer.json (2 MB, not in the repo): $CLIP_TOKENIZER_JSON, else where
/// tools/clip_tokenizer_fixture.py saves it.
#[test]
fn openai_clip_tokenizer_json_gives_hf_ids() {
    let cache = std::env::var_os("XDG_CACHE_HOME").map(PathBuf::from).or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")));
    let path = std::env::var_os("CLIP_TOKENIZER_JSON").map(PathBuf::from).or_else(|| cache.map(|c| c.join("etclip/clip-vit-base-patch32/tokenizer.json")));
    match path.filter(|p| p.exists()) {
        Some(p) => check_tokenizer_ids(&p),
        None => eprintln!("skipped: no CLIP tokenizer.json (set CLIP_TOKENIZER_JSON or run tools/clip_tokenizer_fixture.py)"),
    }
}
