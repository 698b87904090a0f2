//! The command line (clap derive), and its translation into the library's [`Settings`].

use std::path::PathBuf;

use std::io::{self, IsTerminal};

use clap::{Args, CommandFactory, FromArgMatches, Parser, Subcommand, ValueEnum};
use clap_complete::Shell;
use importance_cli::commands::batch::{BatchCommand, Output, Shard};
use importance_cli::commands::bench::BenchOptions;
use importance_cli::commands::console;
use importance_cli::commands::eval::{ClipKey, EvalOptions};
use importance_cli::commands::score::ScoreOptions;
use importance_cli::commands::stream::{Outputs, StreamCommand};
use importance_cli::commands::synth_drive::SynthDriveOptions;
use importance_cli::commands::track::TrackOptions;
use importance_cli::commands::tracks_out::TrackPaths;
use importance_cli::commands::version;
use importance_cli::locate;
use importance_cli::pipeline::sliding::StreamOptions;
use importance_cli::runtime::CacheSetting;
use importance_cli::video::Target;
use importance_cli::{BackendKind, BoxSource, Precision, Settings};

#[derive(Debug, Parser)]
#[command(
    name = "importance-cli",
    version,
    about = "Score which objects in the last frame of a driving clip matter to the driver",
    after_help = "Files not given on the command line (the ONNX Runtime and OpenVINO libraries, \
                  the default models) are looked for in this order: the flag; the variable \
                  (ORT_DYLIB_PATH, OPENVINO_LIB_DIR, IMPORTANCE_CLI_MODELS); the install prefix \
                  of the executable (PREFIX/lib, PREFIX/share/importance-cli/models); the \
                  checkout it was built in. `importance-cli --version` says what it finds.\n\n\
                  Exit codes: 0 success, 1 other failure (batch: some clips failed), 2 usage, 3 \
                  bad input (clip or proposals), 4 model problem (incl. ONNX Runtime or OpenVINO \
                  not found, or not built in), 130 stopped by Ctrl-C, 143 stopped by SIGTERM."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Score one clip and print the result as JSON on stdout.
    Score(ScoreArgs),
    /// Measure predictions (score/batch JSON lines) against ground truth, as the paper does:
    /// 11-point AP (PASCAL VOC 2007) per split and their mean.
    Eval(EvalArgs),
    /// Score many clips (directories, globs, lists) into JSON Lines or one JSON file per clip;
    /// resumable, with one set of sessions and parallel decoding.
    Batch(BatchArgs),
    /// Slide the window along a video and score it once every S frames: one JSON line per
    /// target frame (optionally also PNGs and an annotated H.264 video).
    // --pad-short is one of the shared model options, but stream always refuses it (its first
    // window is the first T frames): not offered in its help or completions.
    #[command(mut_arg("pad_short", |a| a.hide(true)))]
    Stream(StreamArgs),
    /// Run the tracker alone on a MOTChallenge detections file (det.txt) and write its tracks
    /// in MOTChallenge form: no video, no models.
    Track(TrackArgs),
    /// Benchmark helper (scripts/bench.py): time the two ONNX Runtime sessions alone on one
    /// clip's prepared inputs and print the milliseconds as JSON.
    #[command(hide = true)]
    BenchSessions(BenchSessionsArgs),
    /// Test helper (tests/python/test_review_page.py): stream's per-track outputs for a made-up
    /// drive of any length, without video or models.
    #[command(hide = true)]
    SynthDrive(SynthDriveArgs),
    /// Print a shell completion script (e.g. `importance-cli completions bash >
    /// ~/.local/share/bash-completion/completions/importance-cli`).
    Completions(CompletionsArgs),
}

/// `synth-drive`: the per-track outputs of a made-up drive.
#[derive(Debug, Args)]
pub struct SynthDriveArgs {
    /// Length of the drive.
    #[arg(long, default_value_t = 10.0)]
    pub minutes: f64,
    /// Objects over the drive, spread evenly.
    #[arg(long, default_value_t = 400)]
    pub tracks: u64,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Frames between records.
    #[arg(long, default_value_t = 10)]
    pub stride: u64,
    #[command(flatten)]
    pub outputs: TrackOutputArgs,
}

impl SynthDriveArgs {
    pub fn options(&self) -> SynthDriveOptions {
        SynthDriveOptions {
            minutes: self.minutes,
            tracks: self.tracks,
            fps: self.fps,
            stride: self.stride,
            outputs: self.outputs.paths(),
        }
    }
}

/// `--tracks-out`, `--timeline`, `--report` (stream and synth-drive).
#[derive(Debug, Args)]
pub struct TrackOutputArgs {
    /// Also write one entry per track (id, label, first and last frame, peak and when, time at
    /// or above the threshold, the importance series) as JSON, once the video is done.
    #[arg(long, value_name = "FILE")]
    pub tracks_out: Option<PathBuf>,

    /// Also draw the tracks' importance over time, one row per track ordered by peak, the
    /// threshold marked, as a PNG, once the video is done.
    #[arg(long, value_name = "OUT.png")]
    pub timeline: Option<PathBuf>,

    /// Also write a self-contained HTML review page (the timeline, a table of the tracks, the
    /// key frames of the tracks of highest peak), once the video is done.
    #[arg(long, value_name = "OUT.html")]
    pub report: Option<PathBuf>,
}

impl TrackOutputArgs {
    pub fn paths(&self) -> TrackPaths {
        TrackPaths {
            tracks_out: self.tracks_out.clone(),
            timeline: self.timeline.clone(),
            report: self.report.clone(),
        }
    }
}

/// `track`: the tracker on a detections file.
#[derive(Debug, Args)]
pub struct TrackArgs {
    /// MOTChallenge det.txt: frame,id,left,top,width,height,conf[,x,y,z], frames 1-based; the
    /// id is ignored.
    pub detections: PathBuf,

    /// Write the tracks here (frame,id,left,top,width,height,conf,-1,-1,-1), whole or not at
    /// all [default: stdout].
    #[arg(long, value_name = "FILE")]
    pub mot_out: Option<PathBuf>,

    /// Frames per second of the detections' frames.
    #[arg(long, value_name = "F", default_value_t = 30.0, value_parser = frame_rate)]
    pub fps: f64,

    /// The frames' size in pixels (MOTChallenge's seqinfo.ini imWidth x imHeight), so that a
    /// track that left at the left or right edge ends there [default: no edge rule].
    #[arg(long, value_name = "WxH", value_parser = frame_size)]
    pub frame_size: Option<(u32, u32)>,
}

impl TrackArgs {
    pub fn options(&self) -> TrackOptions {
        TrackOptions {
            detections: self.detections.clone(),
            mot_out: self.mot_out.clone(),
            fps: self.fps,
            frame_size: self.frame_size,
        }
    }
}

/// `WxH`, two whole numbers above 0.
fn frame_size(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("`{s}` is not a frame size WxH (e.g. 1242x375)");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok((w, h))
}

/// A frame rate: a finite number above 0.
fn frame_rate(s: &str) -> Result<f64, String> {
    let f: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if f.is_finite() && f > 0.0 {
        Ok(f)
    } else {
        Err(format!("{s} is not a frame rate (a number above 0)"))
    }
}

#[derive(Debug, Args)]
pub struct CompletionsArgs {
    /// The shell: bash, zsh or fish (also elvish, powershell).
    #[arg(value_enum)]
    pub shell: Shell,
}

/// Parse the command line. `--version` (not `-V`) also says which ONNX Runtime it finds,
/// whether OpenVINO is built in and where the default models are: that text is made only
/// when asked for, since finding the library costs a `dlopen`.
pub fn parse() -> Cli {
    let mut command = Cli::command();
    if std::env::args_os().nth(1).is_some_and(|a| a == "--version") {
        command = command.long_version(version::report());
    }
    command
        .try_get_matches()
        .and_then(|matches| Cli::from_arg_matches(&matches))
        .unwrap_or_else(|e| exit_on(e))
}

/// Help and version as clap prints them; a usage error as one line on stderr, exit 2.
fn exit_on(e: clap::Error) -> ! {
    use clap::error::ErrorKind;
    match e.kind() {
        ErrorKind::DisplayHelp
        | ErrorKind::DisplayVersion
        | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => e.exit(),
        _ => {
            let rendered = e.render().to_string();
            // Some errors (an invalid value) come without the usage: the subcommand's own.
            let usage = (!rendered.contains("Usage: ")).then(|| {
                let mut command = Cli::command();
                command.build();
                let sub = std::env::args().nth(1).unwrap_or_default();
                match command.find_subcommand_mut(&sub) {
                    Some(sub) => sub.render_usage().to_string(),
                    None => command.render_usage().to_string(),
                }
            });
            let rendered = match usage {
                Some(usage) => format!("{rendered}\n\n{usage}"),
                None => rendered,
            };
            console::message(&one_line_usage(&rendered));
            std::process::exit(2)
        }
    }
}

/// clap's multi-line usage error as one line: the error, its tips and the usage.
/// `error: unexpected argument '--foo' found\n\n  tip: …\n\nUsage: importance-cli score …`
/// becomes `usage: unexpected argument '--foo' found; tip: … (importance-cli score …; see --help)`.
fn one_line_usage(rendered: &str) -> String {
    let mut message = String::new();
    let mut tips = Vec::new();
    let mut usage = None;
    for paragraph in rendered.split("\n\n") {
        let text = paragraph
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect::<Vec<_>>()
            .join(" ");
        if let Some(rest) = text.strip_prefix("error: ") {
            message = rest.to_string();
        } else if text.starts_with("tip: ") {
            tips.push(text);
        } else if let Some(rest) = text.strip_prefix("Usage: ") {
            usage = Some(rest.to_string());
        }
    }
    let mut line = format!("usage: {message}");
    for tip in tips {
        line.push_str("; ");
        line.push_str(&tip);
    }
    if let Some(usage) = usage {
        line.push_str(&format!(" ({usage}; see --help)"));
    }
    line
}

/// The completion script for `shell`, without the hidden subcommands (clap_complete would
/// offer them).
pub fn completions(shell: Shell) -> Vec<u8> {
    let full = Cli::command();
    let mut shown =
        clap::Command::new(full.get_name().to_string()).version(env!("CARGO_PKG_VERSION"));
    if let Some(about) = full.get_about() {
        shown = shown.about(about.clone());
    }
    for sub in full.get_subcommands().filter(|s| !s.is_hide_set()) {
        shown = shown.subcommand(sub.clone());
    }
    let mut script = Vec::new();
    clap_complete::generate(shell, &mut shown, "importance-cli", &mut script);
    script
}

#[derive(Debug, Args)]
pub struct BenchSessionsArgs {
    /// Video file or frame directory whose window is prepared once.
    pub clip: PathBuf,

    #[command(flatten)]
    pub model: ModelArgs,

    #[command(flatten)]
    pub window: WindowArgs,

    /// Timed runs of each session (after one untimed warm-up run).
    #[arg(long, value_name = "N", default_value_t = 5)]
    pub repeat: usize,
}

#[derive(Debug, Args)]
pub struct ScoreArgs {
    /// Video file (any container FFmpeg reads) or a directory of frame images.
    pub clip: PathBuf,

    #[command(flatten)]
    pub model: ModelArgs,

    #[command(flatten)]
    pub window: WindowArgs,

    /// Indent the JSON.
    #[arg(long)]
    pub pretty: bool,

    /// Also draw the target frame with every object's box and score into this picture: PNG, or
    /// JPEG for a name ending in .jpg or .jpeg.
    #[arg(long, value_name = "OUT.png")]
    pub draw: Option<PathBuf>,
}

/// `stream`: the window slid along one video.
#[derive(Debug, Args)]
pub struct StreamArgs {
    /// Video file (any container FFmpeg reads) or a directory of frame images.
    pub clip: PathBuf,

    #[command(flatten)]
    pub model: ModelArgs,

    /// Score the windows ending at frames T-1 + j*S [default: the frame rate, rounded: once a
    /// second].
    #[arg(long, value_name = "S", value_parser = clap::value_parser!(u64).range(1..))]
    pub stride: Option<u64>,

    /// Only target frames at or after T0 seconds.
    #[arg(long, value_name = "T0", value_parser = seconds)]
    pub start: Option<f64>,

    /// Only target frames at or before T1 seconds.
    #[arg(long, value_name = "T1", value_parser = seconds)]
    pub end: Option<f64>,

    /// Write the JSON lines to FILE instead of stdout (each line whole, flushed as it is done).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,

    /// Also write one annotated PNG per target frame into DIR, named by frame index
    /// (000045.png); DIR is created if needed.
    #[arg(long, value_name = "DIR")]
    pub draw_dir: Option<PathBuf>,

    /// Also write the annotated target frames as an H.264 video, at the input frame rate / S.
    #[arg(long, value_name = "OUT.mp4")]
    pub render: Option<PathBuf>,

    #[command(flatten)]
    pub tracks: TrackOutputArgs,

    /// Also write the tracks in MOTChallenge form (frame,id,left,top,width,height,conf,-1,-1,-1;
    /// the target frames only, as the tracker sees them), once the video is done, whole or not at
    /// all.
    #[arg(long, value_name = "FILE")]
    pub mot_out: Option<PathBuf>,
}

impl StreamArgs {
    pub fn options(&self) -> StreamOptions {
        StreamOptions {
            stride: self.stride,
            start_s: self.start,
            end_s: self.end,
        }
    }

    pub fn command(&self) -> StreamCommand {
        StreamCommand {
            settings: self.model.settings(),
            clip: self.clip.clone(),
            options: self.options(),
            outputs: Outputs {
                jsonl: self.out.clone(),
                draw_dir: self.draw_dir.clone(),
                render: self.render.clone(),
                tracks: self.tracks.paths(),
                mot: self.mot_out.clone(),
                progress: io::stderr().is_terminal(),
                stop: None,
            },
        }
    }
}

impl BenchSessionsArgs {
    pub fn options(&self) -> BenchOptions {
        BenchOptions {
            settings: self.model.settings(),
            clip: self.clip.clone(),
            target: self.window.target(),
            repeat: self.repeat,
        }
    }
}

/// A time in seconds: a finite number, not negative.
fn seconds(s: &str) -> Result<f64, String> {
    let t: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if t.is_finite() && t >= 0.0 {
        Ok(t)
    } else {
        Err(format!(
            "{s} is not a time in seconds (a number, 0 or more)"
        ))
    }
}

/// The options that make a [`Settings`] (models, thresholds, runtime), shared by every
/// subcommand that scores clips so that they are defined once.
#[derive(Debug, Args)]
pub struct ModelArgs {
    /// The set of default models: road (YOLOX-Nano, a real COCO detector, and an importance
    /// model trained on real driving labels: for real dashcam video) or synth (the demo models
    /// of the synthetic clips of scripts/synth.py); --importance-model and --detector-model
    /// replace one model of the set.
    #[arg(long, value_name = "SET", value_enum, default_value_t = ModelSetArg::Road)]
    pub models: ModelSetArg,

    /// Importance model (ONNX, contract v1) [default: importance.onnx of the --models set, in
    /// $IMPORTANCE_CLI_MODELS/SET, else in PREFIX/share/importance-cli/models/SET of an
    /// installed binary, else in models/SET of the checkout this binary was built in; see
    /// --version].
    #[arg(long, value_name = "FILE")]
    pub importance_model: Option<PathBuf>,

    /// Detector model (ONNX, contract v1); not needed with --proposals [default: detector.onnx
    /// of the --models set, beside its importance.onnx].
    #[arg(long, value_name = "FILE")]
    pub detector_model: Option<PathBuf>,

    /// Use the boxes in this JSON file instead of running the detector: an array of
    /// {"box": [x1,y1,x2,y2] in pixels, "label": name or id, "score": number};
    /// an output's `objects` can be fed back (their `detector_score` is read as `score`).
    #[arg(long, value_name = "FILE")]
    pub proposals: Option<PathBuf>,

    /// Use each frame's boxes from this MOTChallenge det.txt instead of running the detector:
    /// frame,id,left,top,width,height,conf[,x,y,z], frames 1-based (frame.index = frame - 1),
    /// the id ignored, conf read as detector_score, every line an object labelled `object`; for
    /// batch, a folder of <clip stem>.txt files.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["proposals", "detector_model"])]
    pub detections: Option<PathBuf>,

    /// The frame rate of a frame directory (frame k is at k / F seconds) [default: 30]; a video
    /// file's own rate is always used.
    #[arg(long, value_name = "F", value_parser = frame_rate)]
    pub fps: Option<f64>,

    /// Importance at or above which an object is `important` [default: the importance model's
    /// metadata `importance_threshold`, else 0.5].
    #[arg(long, value_name = "P", value_parser = probability)]
    pub threshold: Option<f64>,

    /// Detector score threshold [default: the detector's metadata, else 0.5].
    #[arg(long, value_name = "P", value_parser = probability)]
    pub detector_threshold: Option<f64>,

    /// Repeat the first frame of a clip shorter than the model's window (output says so).
    #[arg(long)]
    pub pad_short: bool,

    /// Threads per session (ONNX Runtime's intra-op threads, OpenVINO's inference threads), at
    /// most the number of CPUs (more is capped, with a note) [default: the runtime's choice].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    pub threads: Option<u16>,

    /// The runtime that runs both models: ONNX Runtime, or OpenVINO on the CPU (a build with the
    /// cargo feature `openvino`).
    #[arg(long, value_name = "NAME", value_enum, default_value_t = BackendArg::Ort)]
    pub backend: BackendArg,

    /// Compute precision inside the runtime; bf16 and int8 need --backend openvino (inputs and
    /// outputs stay float32; results differ slightly from fp32); int8 runs an int8 importance
    /// model made by scripts/export.py quantize.
    #[arg(long, value_name = "P", value_enum, default_value_t = PrecisionArg::Fp32)]
    pub precision: PrecisionArg,

    /// ONNX Runtime shared library [default: $ORT_DYLIB_PATH, then PREFIX/lib of an installed
    /// binary, then beside the executable, then .ort/lib of the checkout it was built in].
    #[arg(long, value_name = "PATH")]
    pub ort_lib: Option<PathBuf>,

    /// The folder of the OpenVINO libraries (libopenvino_c.so and its plugins), or that file
    /// [default: $OPENVINO_LIB_DIR, then PREFIX/lib of an installed binary, then beside the
    /// executable, then .openvino/lib of the checkout it was built in].
    #[arg(long, value_name = "PATH")]
    pub openvino_lib: Option<PathBuf>,

    /// Where the runtime keeps what it builds from a model (ONNX Runtime's optimized graph,
    /// OpenVINO's compiled model), so that later processes skip building it [default:
    /// $XDG_CACHE_HOME/importance-cli, else ~/.cache/importance-cli].
    #[arg(long, value_name = "DIR", conflicts_with = "no_cache")]
    pub cache_dir: Option<PathBuf>,

    /// Build the models afresh in every process, and write no cache.
    #[arg(long)]
    pub no_cache: bool,

    /// Add `timings_ms` to each record: wall-clock milliseconds for decode, detect,
    /// preprocess, importance and the clip's total.
    #[arg(long)]
    pub timings: bool,
}

/// `--models` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModelSetArg {
    /// YOLOX-Nano (COCO) and an importance model trained on real labels: real dashcam video.
    Road,
    /// The demo models trained on scripts/synth.py's synthetic clips.
    Synth,
}

impl ModelSetArg {
    fn set(self) -> locate::ModelSet {
        match self {
            ModelSetArg::Road => locate::ModelSet::Road,
            ModelSetArg::Synth => locate::ModelSet::Synth,
        }
    }
}

/// `--backend` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    Ort,
    Openvino,
}

/// `--precision` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PrecisionArg {
    Fp32,
    Bf16,
    /// An int8 importance model (scripts/export.py quantize); the detector in fp32.
    Int8,
}

/// Which window of a clip is scored.
#[derive(Debug, Args)]
pub struct WindowArgs {
    /// Score the window ending at frame K (0-based) instead of the last frame.
    #[arg(long, value_name = "K")]
    pub frame: Option<u64>,
}

impl WindowArgs {
    pub fn target(&self) -> Target {
        self.frame.map_or(Target::Last, Target::Frame)
    }
}

/// A number in [0,1].
fn probability(s: &str) -> Result<f64, String> {
    let p: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if (0.0..=1.0).contains(&p) {
        Ok(p)
    } else {
        Err(format!("{p} is not in [0,1]"))
    }
}

impl ScoreArgs {
    pub fn settings(&self) -> Settings {
        self.model.settings()
    }

    pub fn target(&self) -> Target {
        self.window.target()
    }

    pub fn options(&self) -> ScoreOptions {
        ScoreOptions {
            settings: self.settings(),
            clip: self.clip.clone(),
            target: self.target(),
            pretty: self.pretty,
            draw: self.draw.clone(),
        }
    }
}

impl ModelArgs {
    pub fn settings(&self) -> Settings {
        let defaults = locate::default_models();
        let set = self.models.set();
        Settings {
            importance_model: self
                .importance_model
                .clone()
                .unwrap_or_else(|| defaults.importance(set)),
            boxes: match (&self.proposals, &self.detections) {
                (_, Some(path)) => BoxSource::Detections(path.clone()),
                (Some(path), None) => BoxSource::Proposals(path.clone()),
                (None, None) => BoxSource::Detector(
                    self.detector_model
                        .clone()
                        .unwrap_or_else(|| defaults.detector(set)),
                ),
            },
            threshold: self.threshold,
            detector_threshold: self.detector_threshold.map(|p| p as f32),
            pad_short: self.pad_short,
            threads: self.threads.map(|n| {
                let capped = importance_cli::runtime::capped_threads(usize::from(n));
                if capped < usize::from(n) {
                    console::message(&format!(
                        "note: --threads {n} capped to {capped}, the number of CPUs available"
                    ));
                }
                capped
            }),
            backend: match self.backend {
                BackendArg::Ort => BackendKind::Ort,
                BackendArg::Openvino => BackendKind::OpenVino,
            },
            precision: match self.precision {
                PrecisionArg::Fp32 => Precision::Fp32,
                PrecisionArg::Bf16 => Precision::Bf16,
                PrecisionArg::Int8 => Precision::Int8,
            },
            ort_lib: self.ort_lib.clone(),
            openvino_lib: self.openvino_lib.clone(),
            cache: match (&self.cache_dir, self.no_cache) {
                (_, true) => CacheSetting::Off,
                (Some(dir), false) => CacheSetting::Dir(dir.clone()),
                (None, false) => CacheSetting::Default,
            },
            timings: self.timings,
            fps: self.fps,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<ScoreArgs, clap::Error> {
        let argv = ["importance-cli", "score"].iter().chain(args);
        Cli::try_parse_from(argv).map(|cli| match cli.command {
            Command::Score(a) => a,
            _ => unreachable!("parsed as score"),
        })
    }

    fn parse_stream(args: &[&str]) -> Result<StreamArgs, clap::Error> {
        let argv = ["importance-cli", "stream"].iter().chain(args);
        Cli::try_parse_from(argv).map(|cli| match cli.command {
            Command::Stream(a) => a,
            _ => unreachable!("parsed as stream"),
        })
    }

    #[test]
    fn stream_shares_the_model_options() {
        let a = parse_stream(&[
            "v.mp4",
            "--stride",
            "15",
            "--start",
            "2.5",
            "--end",
            "10",
            "--threshold",
            "0.7",
            "--proposals",
            "p.json",
        ])
        .unwrap();
        let o = a.options();
        assert_eq!(
            (o.stride, o.start_s, o.end_s),
            (Some(15), Some(2.5), Some(10.0))
        );
        assert_eq!(a.model.settings().threshold, Some(0.7));
        assert_eq!(
            a.model.settings().boxes,
            BoxSource::Proposals("p.json".into())
        );
        let d = parse_stream(&["v.mp4"]).unwrap().options();
        assert_eq!((d.stride, d.start_s, d.end_s), (None, None, None));
        for bad in [
            &["v.mp4", "--stride", "0"][..],
            &["v.mp4", "--start", "-1"],
            &["v.mp4", "--end", "inf"],
            &["v.mp4", "--frame", "3"],
            &[],
        ] {
            assert_eq!(parse_stream(bad).unwrap_err().exit_code(), 2, "{bad:?}");
        }
    }

    #[test]
    fn defaults() {
        let a = parse(&["clip.mp4"]).unwrap();
        let s = a.settings();
        let models = locate::default_models();
        let road = locate::ModelSet::Road;
        assert_eq!(s.importance_model, models.importance(road));
        assert_eq!(s.boxes, BoxSource::Detector(models.detector(road)));
        let synth = parse(&["clip.mp4", "--models", "synth"])
            .unwrap()
            .settings();
        assert_eq!(
            synth.importance_model,
            models.importance(locate::ModelSet::Synth)
        );
        assert_eq!(
            synth.boxes,
            BoxSource::Detector(models.detector(locate::ModelSet::Synth))
        );
        assert_ne!(synth.importance_model, s.importance_model);
        assert_eq!(
            parse(&["clip.mp4", "--models", "kitti"])
                .unwrap_err()
                .exit_code(),
            2
        );
        // No threshold here: the importance model's metadata or 0.5 decides (pipeline).
        assert_eq!((s.threshold, s.detector_threshold), (None, None));
        assert_eq!(a.target(), Target::Last);
        assert!(!a.pretty && !s.pad_short);
        assert_eq!(
            (s.backend, s.precision),
            (BackendKind::Ort, Precision::Fp32)
        );
        assert_eq!(s.openvino_lib, None);
    }

    #[test]
    fn backend_and_precision() {
        let s = parse(&[
            "c.mp4",
            "--backend",
            "openvino",
            "--precision",
            "bf16",
            "--openvino-lib",
            "/opt/ov",
        ])
        .unwrap()
        .settings();
        assert_eq!(
            (s.backend, s.precision),
            (BackendKind::OpenVino, Precision::Bf16)
        );
        assert_eq!(s.openvino_lib, Some(PathBuf::from("/opt/ov")));
        let s = parse_stream(&["v.mp4", "--backend", "openvino"])
            .unwrap()
            .model
            .settings();
        assert_eq!(s.backend, BackendKind::OpenVino);
        for bad in [
            &["c.mp4", "--backend", "tensorrt"][..],
            &["c.mp4", "--precision", "fp16"],
        ] {
            assert_eq!(parse(bad).unwrap_err().exit_code(), 2, "{bad:?}");
        }
    }

    #[test]
    fn proposals_replace_the_detector() {
        let a = parse(&[
            "c.mp4",
            "--proposals",
            "p.json",
            "--frame",
            "7",
            "--threads",
            "1",
        ])
        .unwrap();
        assert_eq!(a.settings().boxes, BoxSource::Proposals("p.json".into()));
        assert_eq!(a.target(), Target::Frame(7));
        assert_eq!(a.settings().threads, Some(1));
    }

    #[test]
    fn usage_errors_are_one_line() {
        let rendered = "error: the following required arguments were not provided:\n  <CLIP>\n\n\
                        Usage: importance-cli score <CLIP>\n\nFor more information, try '--help'.\n";
        assert_eq!(
            one_line_usage(rendered),
            "usage: the following required arguments were not provided: <CLIP> \
             (importance-cli score <CLIP>; see --help)"
        );
        let err = parse(&["c.mp4", "--thread", "2"]).unwrap_err();
        let line = one_line_usage(&err.render().to_string());
        assert!(!line.contains('\n'), "{line}");
        assert!(
            line.contains("tip: a similar argument exists: '--threads'"),
            "{line}"
        );
    }

    #[test]
    fn ranges_are_usage_errors() {
        for bad in [
            &["c.mp4", "--threshold", "1.5"][..],
            &["c.mp4", "--threshold", "-0.1"],
            &["c.mp4", "--threshold", "nan"],
            &["c.mp4", "--detector-threshold", "2"],
            &["c.mp4", "--threads", "0"],
            &["c.mp4", "--frame", "-1"],
            &[],
        ] {
            let err = parse(bad).unwrap_err();
            assert_eq!(err.exit_code(), 2, "{bad:?}");
        }
        assert_eq!(
            parse(&["c.mp4", "--threshold", "1"])
                .unwrap()
                .model
                .threshold,
            Some(1.0)
        );
    }
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Predictions: `score`/`batch` JSON lines.
    #[arg(long, value_name = "FILE")]
    pub pred: PathBuf,

    /// Ground truth: JSON lines {"clip": "...", "important": [[x1,y1,x2,y2], ...]} (pixels),
    /// optionally with "unimportant": [[x1,y1,x2,y2], ...] (then accuracy is reported too).
    #[arg(long, value_name = "FILE")]
    pub gt: PathBuf,

    /// A file listing the clips of one split, one per line (repeatable; AP per split, and their
    /// mean over the splits that have a ground-truth box).
    #[arg(long, value_name = "FILE")]
    pub split: Vec<PathBuf>,

    /// A prediction matches a ground-truth box when their IoU is strictly above this.
    #[arg(long, value_name = "IOU", default_value_t = 0.5)]
    pub iou: f64,

    /// How clips of predictions, ground truth and splits are matched: their path or file stem.
    #[arg(long, value_name = "path|stem", default_value = "path")]
    pub key: ClipKey,

    /// Importance at or above which a prediction counts for precision, recall and F1 [default:
    /// each record's own `threshold`, the one its `important` flags were set with; 0.5 for a
    /// record without one].
    #[arg(long, value_name = "P", value_parser = probability)]
    pub threshold: Option<f64>,

    /// Draw the precision-recall curves (one line per split) to this SVG file.
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,

    /// Also print on stderr a table in TOI's layout: AP (all-point), F1 and accuracy in percent,
    /// beside TOI's published rows (for reference, not measured here). The JSON is unchanged.
    #[arg(long)]
    pub toi_table: bool,
}

impl EvalArgs {
    pub fn options(&self) -> EvalOptions {
        EvalOptions {
            pred: self.pred.clone(),
            gt: self.gt.clone(),
            splits: self.split.clone(),
            iou: self.iou,
            key: self.key,
            threshold: self.threshold,
            toi_table: self.toi_table,
        }
    }
}

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("output").required(true).args(["out", "out_dir"])))]
pub struct BatchArgs {
    /// Clips, directories (walked recursively for .mp4 .mkv .mov .avi .webm files and
    /// directories of frame images), globs, or lists of clips (.txt/.lst/.list, one path per
    /// line; `-` reads one from stdin).
    #[arg(required = true, value_name = "INPUT")]
    pub inputs: Vec<PathBuf>,

    /// Write one JSON line per clip to FILE; an existing FILE is resumed.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,

    /// Write one JSON file per clip, DIR/<path below its INPUT directory>.json; resumed too.
    #[arg(long, value_name = "DIR")]
    pub out_dir: Option<PathBuf>,

    /// Decode workers preparing clips ahead of inference, at most the CPUs [default: CPUs, at
    /// most 4].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    pub jobs: Option<u16>,

    /// Take only shard K of N (0-based), chosen by a stable hash of each clip's path.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,

    /// Stop at the first clip that fails (exit 1).
    #[arg(long)]
    pub fail_fast: bool,

    /// No progress bar, no per-clip failure lines, no summary.
    #[arg(long, short)]
    pub quiet: bool,

    #[command(flatten)]
    pub model: ModelArgs,

    #[command(flatten)]
    pub window: WindowArgs,
}

impl BatchArgs {
    pub fn output(&self) -> Output {
        match (&self.out, &self.out_dir) {
            (Some(file), _) => Output::lines(file.clone()),
            // clap's group guarantees one of the two.
            (None, Some(dir)) => Output::Dir(dir.clone()),
            (None, None) => Output::Lines(PathBuf::from("results.jsonl")),
        }
    }

    pub fn command(&self) -> BatchCommand {
        BatchCommand {
            inputs: self.inputs.clone(),
            shard: self.shard,
            settings: self.model.settings(),
            output: self.output(),
            jobs: self.jobs(),
            target: self.window.target(),
            fail_fast: self.fail_fast,
            quiet: self.quiet,
        }
    }

    /// `--jobs`, at most the CPUs (more decode workers than cores only hold frames in memory).
    pub fn jobs(&self) -> usize {
        self.jobs.map_or_else(
            || std::thread::available_parallelism().map_or(2, |n| n.get().min(4)),
            |n| {
                let capped = importance_cli::runtime::capped_threads(usize::from(n));
                if capped < usize::from(n) {
                    console::message(&format!(
                        "note: --jobs {n} capped to {capped}, the number of CPUs available"
                    ));
                }
                capped
            },
        )
    }
}
