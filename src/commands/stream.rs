//! `importance-cli stream`: the sliding window of [`crate::pipeline::sliding`] along one video,
//! each record written as soon as it is scored, with its picture and its video frame where
//! asked for.

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

use crate::commands::console::{message, tell};
use crate::commands::tracks_out::{self, CheckError, TrackOutputs, TrackPaths};
use crate::commands::{paths, signals};
use crate::error::{Error, ExitCode, Failure};
use crate::pipeline::sliding::{StreamOptions, StreamScorer};
use crate::pipeline::{Scorer, Settings};
use crate::report::draw::{self, WriteError};
use crate::report::json;
use crate::report::mot::MotTracks;
use crate::report::render::Renderer;

/// What `stream` was asked to do; the binary fills it from its flags.
#[derive(Debug, Clone)]
pub struct StreamCommand {
    pub settings: Settings,
    pub clip: PathBuf,
    pub options: StreamOptions,
    pub outputs: Outputs,
}

/// `stream` from end to end: load the models, then [`run`]. Ctrl-C or SIGTERM stops it after
/// the record in hand: its lines are kept, a video being rendered is removed, exit 130 or 143.
pub fn execute(command: &StreamCommand) -> Result<ExitCode, StreamError> {
    if command.settings.pad_short {
        return Err(Error::Settings(
            "--pad-short does not apply to stream: its first window is the first T frames, and \
             a video shorter than that has no target frame"
                .into(),
        )
        .into());
    }
    check_outputs(command)?;
    let mut scorer = Scorer::new(&command.settings)?;
    tell(&scorer);
    let outputs = Outputs {
        stop: Some(signals::install().unwrap_or_else(|e| {
            message(&format!("note: Ctrl-C will not stop cleanly: {e}"));
            Arc::new(AtomicBool::new(false))
        })),
        ..command.outputs.clone()
    };
    let summary = run(&mut scorer, &command.clip, &command.options, &outputs)?;
    Ok(if summary.stopped {
        signals::stop_exit_code()
    } else {
        ExitCode::Success
    })
}

/// Before any work: no output may be an input, and the picture and video destinations must be
/// writable (they are otherwise first written after the first records).
fn check_outputs(command: &StreamCommand) -> Result<(), StreamError> {
    let inputs = paths::inputs(&command.settings, &command.clip);
    let outputs = &command.outputs;
    for (path, flag) in [
        (&outputs.jsonl, "--out"),
        (&outputs.render, "--render"),
        (&outputs.mot, "--mot-out"),
    ] {
        if let Some(path) = path {
            paths::check_not_an_input(path, &inputs, flag)?;
        }
    }
    if let Some(dir) = &outputs.draw_dir {
        std::fs::create_dir_all(dir)
            .and_then(|()| paths::check_writable_dir(dir))
            .map_err(|e| WriteError::new("draw", dir, e))?;
    }
    if let Some(path) = &outputs.render {
        let parent = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        paths::check_writable_dir(parent).map_err(|e| WriteError::new("render", path, e))?;
    }
    if let Some(path) = &outputs.mot {
        paths::check_output_folder(path, "mot")?;
    }
    outputs.tracks.check(&inputs)?;
    Ok(())
}

/// Where `stream` puts its results.
#[derive(Debug, Clone, Default)]
pub struct Outputs {
    /// JSON lines into this file (created, or truncated); `None`: stdout.
    pub jsonl: Option<PathBuf>,
    /// One annotated PNG per target frame, `DIR/000045.png` (the frame index, six digits).
    pub draw_dir: Option<PathBuf>,
    /// The annotated target frames as an H.264 video at the input rate / stride.
    pub render: Option<PathBuf>,
    /// The tracks in MOTChallenge form ([`crate::report::mot`]), written once the video is done
    /// (whole or not at all).
    pub mot: Option<PathBuf>,
    /// The per-track outputs (`--tracks-out`, `--timeline`, `--report`; [`tracks_out`]),
    /// written once the video is done, whole or not at all; not written when stopped.
    pub tracks: TrackPaths,
    /// A progress bar on stderr (the caller decides; only when stderr is a terminal).
    pub progress: bool,
    /// Once set, stop after the record in hand (see [`Summary::stopped`]).
    pub stop: Option<Arc<AtomicBool>>,
}

/// What a finished `stream` did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Summary {
    /// JSON lines written (= PNGs = video frames, where asked for).
    pub records: u64,
    /// Frames read from the video.
    pub frames_read: u64,
    /// Stopped on request ([`Outputs::stop`]) before the end: the lines written are kept, the
    /// video of `render` is not written.
    pub stopped: bool,
}

/// Why `stream` stopped: scoring (exit code of the [`Error`]), a picture or video that could not
/// be written (1) or the JSON lines' destination (1; a closed stdout is for the caller to
/// treat as a normal end).
#[derive(Debug, thiserror::Error)]
pub enum StreamError {
    #[error(transparent)]
    Score(Error),
    #[error(transparent)]
    Write(WriteError),
    #[error("output: {path}")]
    Output {
        path: String,
        #[source]
        cause: io::Error,
    },
}

impl StreamError {
    pub fn exit_code(&self) -> ExitCode {
        match self {
            StreamError::Score(e) => e.exit_code(),
            StreamError::Write(_) | StreamError::Output { .. } => ExitCode::Failure,
        }
    }
}

impl Failure for StreamError {
    fn exit_code(&self) -> ExitCode {
        StreamError::exit_code(self)
    }
}

impl From<Error> for StreamError {
    fn from(e: Error) -> Self {
        StreamError::Score(e)
    }
}

impl From<CheckError> for StreamError {
    fn from(e: CheckError) -> Self {
        match e {
            CheckError::Input(e) => StreamError::Score(e),
            CheckError::Write(e) => StreamError::Write(e),
        }
    }
}

impl From<WriteError> for StreamError {
    fn from(e: WriteError) -> Self {
        StreamError::Write(e)
    }
}

/// `stream` from end to end: score `clip` window by window and write each record (and its
/// picture, and its video frame) as soon as it is scored.
///
/// Each JSON line is written whole and flushed, so a reader sees whole records while it runs
/// and after a failure. A video that is shorter than one window or has no target frame in the
/// range writes nothing (a `jsonl` file created for it is removed) and fails with exit code 3.
pub fn run(
    scorer: &mut Scorer,
    clip: &Path,
    options: &StreamOptions,
    outputs: &Outputs,
) -> std::result::Result<Summary, StreamError> {
    let mut streamer = StreamScorer::new(scorer, clip, options)?;
    streamer.pictures(
        outputs.draw_dir.is_some() || outputs.render.is_some() || outputs.tracks.report.is_some(),
    );
    if let Some(dir) = &outputs.draw_dir {
        std::fs::create_dir_all(dir).map_err(|e| WriteError::new("draw", dir, e))?;
    }
    let mut lines = Lines::open(outputs.jsonl.as_deref())?;
    let bar = progress_bar(outputs.progress, streamer.frames_expected());
    let mut renderer: Option<Renderer> = None;
    let mut mot = outputs.mot.as_ref().map(|_| MotTracks::new());
    let mut per_track = TrackOutputs::new(&outputs.tracks, 1.0 / streamer.target_fps());
    let mut threshold = None;
    let mut last_target = None;

    // Ok(true): stopped on request.
    let mut body = || -> std::result::Result<bool, StreamError> {
        let stop_asked = || {
            outputs
                .stop
                .as_ref()
                .is_some_and(|f| f.load(Ordering::SeqCst))
        };
        while let Some(scored) = streamer.next_scored()? {
            last_target = Some(scored.report.frame.index);
            bar.set_position(streamer.position());
            bar.set_message(format!("{} scored", streamer.emitted()));
            let json = json::to_json(&scored.report, false)
                .map_err(|e| Error::Internal(format!("output: json: {e}")))?;
            bar.suspend(|| lines.write(&json))?;
            threshold = Some(scored.report.threshold);
            if let Some(summaries) = &mut per_track {
                let report = &scored.report;
                summaries.push(report, &scored.frame, &tracks_out::seen(&report.objects));
            }
            if let Some(tracks) = &mut mot {
                let report = &scored.report;
                tracks.push_frame(
                    report.frame.index,
                    report
                        .objects
                        .iter()
                        .map(|o| (o.track_id, o.box_px, o.detector_score)),
                );
            }
            if outputs.draw_dir.is_some() || outputs.render.is_some() {
                let report = &scored.report;
                let picture = draw::annotate(&scored.frame, &report.objects, report.threshold);
                if let Some(dir) = &outputs.draw_dir {
                    draw::write_png(&picture, &dir.join(format!("{:06}.png", picture.index)))?;
                }
                if let Some(path) = &outputs.render {
                    let video = match &mut renderer {
                        Some(video) => video,
                        slot => slot.insert(Renderer::create(
                            path,
                            picture.width,
                            picture.height,
                            streamer.target_fps(),
                        )?),
                    };
                    video.push(&picture)?;
                }
            }
            if stop_asked() {
                return Ok(true);
            }
        }
        Ok(false)
    };
    let result = body();
    bar.finish_and_clear();
    let records = streamer.emitted();
    let stopped = match result {
        Ok(stopped) => stopped,
        Err(e) => {
            if records == 0 {
                lines.discard();
            }
            return Err(e);
        }
    };
    match renderer {
        // Dropped unfinished, the renderer removes its temporary file.
        Some(video) if !stopped => {
            video.finish()?;
        }
        _ => {}
    }
    if let (Some(path), Some(tracks), false) = (&outputs.mot, &mot, stopped) {
        tracks.write(path).map_err(|cause| StreamError::Output {
            path: path.display().to_string(),
            cause,
        })?;
    }
    if let (Some(summaries), Some(threshold), false) = (per_track, threshold, stopped) {
        summaries.finish(&clip.display().to_string(), threshold)?;
    }
    let frames_read = streamer.position();
    let schedule = streamer.schedule();
    // A clip shorter than one stride past its first window: one record, and the frames after it
    // are never a target. Say so, with what scores them.
    if let (1, false, false, Some(target)) =
        (records, stopped, schedule.end_s.is_finite(), last_target)
    {
        if frames_read > target + 1 {
            message(&format!(
                "note: {}: 1 target frame ({target}) in {frames_read} frames: stream scores \
                 frames {target}, {}, … (T-1 + j·S, --stride {}); a smaller --stride scores more, \
                 `score` scores the last frame ({})",
                clip.display(),
                target + schedule.stride,
                schedule.stride,
                frames_read - 1
            ));
        }
    }
    Ok(Summary {
        records,
        frames_read,
        stopped,
    })
}

/// The JSON lines' destination.
struct Lines {
    /// `None`: stdout.
    file: Option<(PathBuf, File)>,
}

impl Lines {
    fn open(path: Option<&Path>) -> std::result::Result<Lines, StreamError> {
        let file = match path {
            Some(path) => Some((
                path.to_path_buf(),
                File::create(path).map_err(|cause| StreamError::Output {
                    path: path.display().to_string(),
                    cause,
                })?,
            )),
            None => None,
        };
        Ok(Lines { file })
    }

    fn write(&mut self, line: &str) -> std::result::Result<(), StreamError> {
        let (name, written) = match &mut self.file {
            Some((path, file)) => (
                path.display().to_string(),
                file.write_all(line.as_bytes()).and_then(|()| file.flush()),
            ),
            None => {
                let mut out = io::stdout().lock();
                (
                    "<stdout>".to_string(),
                    out.write_all(line.as_bytes()).and_then(|()| out.flush()),
                )
            }
        };
        written.map_err(|cause| StreamError::Output { path: name, cause })
    }

    /// Remove a file that got no line.
    fn discard(self) {
        if let Some((path, file)) = self.file {
            drop(file);
            let _ = std::fs::remove_file(path);
        }
    }
}

/// Frames read, of about how many, frames/s and ETA; hidden unless `show`.
fn progress_bar(show: bool, frames: Option<u64>) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let (bar, template) = match frames {
        Some(n) => (
            ProgressBar::new(n),
            "{elapsed_precise} [{wide_bar}] {pos}/{len} frames, {fps} frames/s, ETA {eta} ({msg})",
        ),
        None => (
            ProgressBar::no_length(),
            "{elapsed_precise} {spinner} {pos} frames, {fps} frames/s ({msg})",
        ),
    };
    bar.set_draw_target(ProgressDrawTarget::stderr());
    if let Ok(style) = ProgressStyle::with_template(template) {
        let fps = |state: &ProgressState, w: &mut dyn std::fmt::Write| {
            let _ = write!(w, "{:.0}", state.per_sec());
        };
        bar.set_style(style.progress_chars("=> ").with_key("fps", fps));
    }
    bar
}
