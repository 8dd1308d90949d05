//! Per-step episode traces: what the agent saw, chose and got back, one JSON line per step.
//!
//! A trace is a folder holding `trace.jsonl` and `frames/`. The first line of `trace.jsonl` is the
//! episode record (which episode, backend, policy, settings, and the episode itself so that `replay`
//! needs nothing else), then one line per step, then an end record with the outcome. Lines are flushed
//! as they are written, so a run that dies mid-episode still leaves every step it took.
//!
//! Frames are PNG files named in the step records: the RGB frame the policy acted on, and for
//! interactions the instance mask of the object the target resolved to (white on black).

use serde::{Deserialize, Serialize};
use std::fs::{self, File};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Version of the trace format written by this build; readers reject other versions.
pub const FORMAT: u32 = 1;
/// The JSON lines file inside a trace folder.
pub const TRACE_FILE: &str = "trace.jsonl";
const FRAMES_DIR: &str = "frames";

#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path} line {line}: {msg}")]
    Parse { path: PathBuf, line: usize, msg: String },
    #[error("{path}: {msg}")]
    Format { path: PathBuf, msg: String },
    #[error("{path}: PNG: {msg}")]
    Png { path: PathBuf, msg: String },
}

type Result<T> = std::result::Result<T, TraceError>;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> TraceError + '_ {
    move |source| TraceError::Io { path: path.to_path_buf(), source }
}

/// One line of `trace.jsonl`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Record {
    Episode(EpisodeRecord),
    Step(StepRecord),
    End(EndRecord),
}

/// Which episode was run, and how: everything `replay` needs to run it again.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EpisodeRecord {
    pub format: u32,
    pub episode_id: String,
    pub task_type: Option<String>,
    /// The annotation's goal sentence.
    pub goal: String,
    /// The annotation's step-by-step instructions, one per subgoal.
    #[serde(default)]
    pub instructions: Vec<String>,
    pub scene: String,
    pub backend: String,
    pub policy: String,
    /// The environment settings the run used (limits, conventions).
    pub settings: serde_json::Value,
    /// The episode itself (trajectory data and annotation index), as the loader's serde types write it.
    pub episode: serde_json::Value,
}

/// How an interaction target was given to the environment.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "camelCase")]
pub enum TargetSource {
    /// A pixel mask, resolved by IoU over the instance segmentation.
    Mask,
    /// An object class, resolved by E.T.'s instance rule.
    Class,
    /// An objectId, used as is.
    ObjectId,
    /// An instance's own pixels (a perfect detector's mask), resolved by IoU; the trace's object_id.
    InstanceMask,
}

impl TargetSource {
    /// The name used in trace files.
    pub fn as_str(self) -> &'static str {
        match self {
            TargetSource::Mask => "mask",
            TargetSource::Class => "class",
            TargetSource::ObjectId => "objectId",
            TargetSource::InstanceMask => "instanceMask",
        }
    }
}

/// One alternative the policy weighed, best first, with its probability when the policy gives one.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Choice {
    pub action: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prob: Option<f32>,
}

/// Goal conditions met so far.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
pub struct Progress {
    pub completed: usize,
    pub total: usize,
}

/// One step: the decision, how its target resolved, and what the simulator answered.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StepRecord {
    /// 0-based step index.
    pub step: usize,
    /// The action executed (after any rewrite, see `rewritten_from`).
    pub action: String,
    /// The action the policy chose when a setting rewrote it (E.T.'s obstruction fix).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rewritten_from: Option<String>,
    /// Whether the decision came from the policy or from a person at the debugger.
    #[serde(default, skip_serializing_if = "is_false")]
    pub manual: bool,
    pub object_class: Option<String>,
    /// The objectId the target resolved to (none for navigation or when resolution failed).
    pub object_id: Option<String>,
    pub target_source: Option<TargetSource>,
    pub success: bool,
    pub error: String,
    pub goals: Progress,
    /// Index of the expert subgoal (`plan.high_pddl`) the agent is in after this step: the number completed,
    /// by ALFRED's dense-reward tests (`score::SubgoalTracker`).
    pub subgoal: usize,
    #[serde(default)]
    pub top_k: Vec<Choice>,
    /// The frame the policy acted on, relative to the trace folder.
    pub frame: Option<String>,
    /// The resolved object's instance mask in that frame, relative to the trace folder.
    pub mask: Option<String>,
    /// The policy's own pixel mask when the target was given as a mask (needed to replay it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_mask: Option<String>,
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// How the episode ended.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EndRecord {
    pub success: bool,
    pub goals: Progress,
    pub steps: usize,
    pub fails: usize,
    /// Why the episode ended: "stop", "max_steps", "max_fails" or an error message.
    pub reason: String,
}

/// A trace read back from disk.
#[derive(Debug, Clone)]
pub struct Trace {
    pub dir: PathBuf,
    pub episode: EpisodeRecord,
    pub steps: Vec<StepRecord>,
    /// None when the run stopped before the episode ended.
    pub end: Option<EndRecord>,
}

impl Trace {
    /// Reads a trace from its folder or from its `trace.jsonl`.
    pub fn load(path: &Path) -> Result<Trace> {
        let file = if path.is_dir() { path.join(TRACE_FILE) } else { path.to_path_buf() };
        let dir = file.parent().map(Path::to_path_buf).unwrap_or_default();
        let reader = BufReader::new(File::open(&file).map_err(io_err(&file))?);
        let (mut episode, mut steps, mut end) = (None, Vec::new(), None);
        for (i, line) in reader.lines().enumerate() {
            let line = line.map_err(io_err(&file))?;
            if line.trim().is_empty() {
                continue;
            }
            let parse_err = |msg: String| TraceError::Parse { path: file.clone(), line: i + 1, msg };
            let record: Record = serde_json::from_str(&line).map_err(|e| parse_err(e.to_string()))?;
            match record {
                Record::Episode(e) if episode.is_none() && i == 0 => episode = Some(e),
                Record::Step(s) if episode.is_some() && end.is_none() => {
                    if s.step != steps.len() {
                        return Err(parse_err(format!("step {} where step {} was expected", s.step, steps.len())));
                    }
                    steps.push(s)
                }
                Record::End(e) if episode.is_some() && end.is_none() => end = Some(e),
                _ => return Err(parse_err("record out of order (episode, steps, end)".into())),
            }
        }
        let episode = episode.ok_or_else(|| TraceError::Format { path: file.clone(), msg: "no episode record".into() })?;
        if episode.format != FORMAT {
            let msg = format!("trace format {} (this build reads {FORMAT})", episode.format);
            return Err(TraceError::Format { path: file, msg });
        }
        Ok(Trace { dir, episode, steps, end })
    }

    /// The path of a frame file named in a step record.
    pub fn frame_path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
}

/// An 8-bit image, row-major, `channels` bytes per pixel (3 = RGB, 1 = gray).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub channels: u8,
    pub data: Vec<u8>,
}

impl Image {
    pub fn rgb(width: u32, height: u32, data: Vec<u8>) -> Image {
        assert_eq!(data.len(), (width * height * 3) as usize, "RGB buffer size");
        Image { width, height, channels: 3, data }
    }

    /// A white-on-black gray image from a boolean mask.
    pub fn from_mask(width: u32, height: u32, mask: &[bool]) -> Image {
        assert_eq!(mask.len(), (width * height) as usize, "mask size");
        let data = mask.iter().map(|&m| if m { 255 } else { 0 }).collect();
        Image { width, height, channels: 1, data }
    }

    /// Encodes as PNG.
    pub fn to_png(&self) -> Vec<u8> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, self.width, self.height);
        enc.set_color(if self.channels == 1 { png::ColorType::Grayscale } else { png::ColorType::Rgb });
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc.write_header().expect("PNG header into memory");
        w.write_image_data(&self.data).expect("PNG data into memory");
        w.finish().expect("PNG end into memory");
        out
    }

    pub fn save_png(&self, path: &Path) -> Result<()> {
        fs::write(path, self.to_png()).map_err(io_err(path))
    }

    /// Reads an 8-bit gray or RGB PNG (alpha is dropped).
    pub fn load_png(path: &Path) -> Result<Image> {
        let png_err = |msg: String| TraceError::Png { path: path.to_path_buf(), msg };
        let file = BufReader::new(File::open(path).map_err(io_err(path))?);
        let mut decoder = png::Decoder::new(file);
        decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
        let mut reader = decoder.read_info().map_err(|e| png_err(e.to_string()))?;
        let mut buf = vec![0; reader.output_buffer_size().ok_or_else(|| png_err("image too large".into()))?];
        let info = reader.next_frame(&mut buf).map_err(|e| png_err(e.to_string()))?;
        buf.truncate(info.buffer_size());
        let keep = |n: usize, of: usize| buf.chunks(of).flat_map(|px| px[..n].to_vec()).collect::<Vec<u8>>();
        let (channels, data) = match info.color_type {
            png::ColorType::Grayscale => (1, buf),
            png::ColorType::GrayscaleAlpha => (1, keep(1, 2)),
            png::ColorType::Rgb => (3, buf),
            png::ColorType::Rgba => (3, keep(3, 4)),
            other => return Err(png_err(format!("unsupported colour type {other:?}"))),
        };
        Ok(Image { width: info.width, height: info.height, channels, data })
    }
}

/// Writes a trace as the episode runs.
pub struct TraceWriter {
    dir: PathBuf,
    file: PathBuf,
    episode: EpisodeRecord,
    out: BufWriter<File>,
}

impl TraceWriter {
    /// Creates (or empties) the trace folder `dir` and writes the episode record.
    pub fn create(dir: &Path, episode: &EpisodeRecord) -> Result<TraceWriter> {
        let frames = dir.join(FRAMES_DIR);
        if frames.exists() {
            fs::remove_dir_all(&frames).map_err(io_err(&frames))?;
        }
        fs::create_dir_all(&frames).map_err(io_err(&frames))?;
        let file = dir.join(TRACE_FILE);
        let out = BufWriter::new(File::create(&file).map_err(io_err(&file))?);
        let mut writer = TraceWriter { dir: dir.to_path_buf(), file, episode: episode.clone(), out };
        writer.write(&Record::Episode(episode.clone()))?;
        Ok(writer)
    }

    /// Starts `trace.jsonl` over with these steps (already written, their frames kept; the frames of later
    /// steps removed): the debugger's `back`.
    pub fn rewind(&mut self, steps: &[StepRecord]) -> Result<()> {
        let frames = self.dir.join(FRAMES_DIR);
        for entry in fs::read_dir(&frames).map_err(io_err(&frames))? {
            let path = entry.map_err(io_err(&frames))?.path();
            let step = path.file_name().and_then(|n| n.to_str()).and_then(|n| n.get(..6)).and_then(|n| n.parse::<usize>().ok());
            if step.is_some_and(|k| k >= steps.len()) {
                fs::remove_file(&path).map_err(io_err(&path))?;
            }
        }
        self.out = BufWriter::new(File::create(&self.file).map_err(io_err(&self.file))?);
        self.write(&Record::Episode(self.episode.clone()))?;
        steps.iter().try_for_each(|s| self.write(&Record::Step(s.clone())))
    }

    /// Saves the step's images under `frames/`, sets their names in the record, writes it and returns it.
    pub fn step(&mut self, mut record: StepRecord, frame: Option<&Image>, mask: Option<&Image>, target_mask: Option<&Image>) -> Result<StepRecord> {
        let step = record.step;
        let save = |img: Option<&Image>, suffix: &str| -> Result<Option<String>> {
            let Some(img) = img else { return Ok(None) };
            let name = format!("{FRAMES_DIR}/{step:06}{suffix}.png");
            img.save_png(&self.dir.join(&name))?;
            Ok(Some(name))
        };
        record.frame = save(frame, "")?;
        record.mask = save(mask, "_mask")?;
        record.target_mask = save(target_mask, "_target")?;
        self.write(&Record::Step(record.clone()))?;
        Ok(record)
    }

    pub fn end(&mut self, end: EndRecord) -> Result<()> {
        self.write(&Record::End(end))
    }

    fn write(&mut self, record: &Record) -> Result<()> {
        let line = serde_json::to_string(record).expect("trace records serialise");
        writeln!(self.out, "{line}").and_then(|_| self.out.flush()).map_err(io_err(&self.file))
    }
}

/// The trace folder name for an episode id ("task_path:repeat_idx"), safe on any file system.
pub fn folder_name(episode_id: &str) -> String {
    episode_id.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip() {
        let dir = std::env::temp_dir().join(format!("etclip-trace-png-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let rgb = Image::rgb(3, 2, (0..18).collect());
        rgb.save_png(&dir.join("a.png")).unwrap();
        assert_eq!(Image::load_png(&dir.join("a.png")).unwrap(), rgb);
        let mask = Image::from_mask(2, 2, &[true, false, false, true]);
        mask.save_png(&dir.join("m.png")).unwrap();
        assert_eq!(Image::load_png(&dir.join("m.png")).unwrap(), mask);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn folder_names_are_flat() {
        assert_eq!(folder_name("valid_seen/pick_x-Apple/trial_T1:2"), "valid_seen_pick_x-Apple_trial_T1_2");
    }
}
