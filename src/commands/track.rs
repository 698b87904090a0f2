//! `importance-cli track`: the tracker alone, without video or models: a MOTChallenge
//! detections file in, its tracks out in MOTChallenge form (for measuring the tracker, e.g. on
//! TOI's annotations with py-motmetrics).

use std::path::PathBuf;

use crate::commands::console::{print_stdout, OutputError};
use crate::error::{Error, ExitCode, Failure};
use crate::pipeline::detections::FrameDetections;
use crate::pipeline::track::{Detection, Tracker, TrackerParams};
use crate::report::mot::MotTracks;

/// What `track` was asked to do.
#[derive(Debug, Clone)]
pub struct TrackOptions {
    /// The MOTChallenge `det.txt`.
    pub detections: PathBuf,
    /// Where the tracks go; `None`: stdout.
    pub mot_out: Option<PathBuf>,
    /// The frame rate: frame k (0-based) is at k / fps seconds.
    pub fps: f64,
    /// The frames' width and height in pixels, for the tracker's edge rule (MOTChallenge's
    /// seqinfo.ini `imWidth`, `imHeight`); `None`: no edge rule.
    pub frame_size: Option<(u32, u32)>,
}

/// Why `track` stopped: its input (exit 3) or its output (1).
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    #[error(transparent)]
    Input(#[from] Error),
    #[error("output: {path}")]
    Output {
        path: String,
        #[source]
        cause: std::io::Error,
    },
    #[error(transparent)]
    Stdout(#[from] OutputError),
}

impl Failure for TrackError {
    fn exit_code(&self) -> ExitCode {
        match self {
            TrackError::Input(e) => e.exit_code(),
            TrackError::Output { .. } | TrackError::Stdout(_) => ExitCode::Failure,
        }
    }
}

/// Track every frame from the first to the last one the file names (frames without a line are
/// frames without boxes) at `fps`.
pub fn track(
    detections: &FrameDetections,
    fps: f64,
    frame_size: Option<(u32, u32)>,
    params: TrackerParams,
) -> MotTracks {
    let mut tracker = Tracker::new(params);
    if let Some((width, height)) = frame_size {
        tracker.set_frame(width, height);
    }
    let mut tracks = MotTracks::new();
    let Some(last) = detections.last_frame() else {
        return tracks;
    };
    for index in 0..=last {
        let boxes = detections.frame(index);
        let input: Vec<Detection> = boxes
            .iter()
            .map(|p| Detection {
                box_px: p.box_px,
                score: p.score,
            })
            .collect();
        let ids = tracker.update(index as f64 / fps, &input);
        tracks.push_frame(
            index,
            ids.into_iter()
                .zip(&boxes)
                .map(|(id, p)| (id, p.box_px, p.score)),
        );
    }
    tracks
}

pub fn execute(options: &TrackOptions) -> Result<ExitCode, TrackError> {
    if !(options.fps.is_finite() && options.fps > 0.0) {
        return Err(Error::Settings(format!("--fps must be above 0, got {}", options.fps)).into());
    }
    let detections = FrameDetections::read(&options.detections)?;
    let tracks = track(
        &detections,
        options.fps,
        options.frame_size,
        TrackerParams::default(),
    );
    match &options.mot_out {
        Some(path) => tracks.write(path).map_err(|cause| TrackError::Output {
            path: path.display().to_string(),
            cause,
        })?,
        None => print_stdout(&tracks.to_text())?,
    }
    Ok(ExitCode::Success)
}
