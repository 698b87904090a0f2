//! `stream --tracks-out`, `--timeline` and `--report`: the per-track outputs, fed every record
//! as it is written and written once the video is done ([`TrackOutputs::finish`]), each whole
//! (under a temporary name, renamed when complete) or not at all. Stopped by Ctrl-C or SIGTERM,
//! `stream` writes none of them, as it writes no `--render` video: they describe a whole drive.

use std::path::{Path, PathBuf};

use crate::commands::paths;
use crate::error::Error;
use crate::report::draw::{self, WriteError};
use crate::report::json::{Object, Report};
use crate::report::review::{self, KeyFrames, Page};
use crate::report::timeline;
use crate::report::tracks::{Seen, Tracks};
use crate::video::Frame;

/// Where the per-track outputs go; each `None` unless asked for.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TrackPaths {
    /// `tracks.json` ([`crate::report::tracks`]).
    pub tracks_out: Option<PathBuf>,
    /// The timeline PNG ([`crate::report::timeline`]).
    pub timeline: Option<PathBuf>,
    /// The review page ([`crate::report::review`]).
    pub report: Option<PathBuf>,
}

impl TrackPaths {
    pub fn any(&self) -> bool {
        self.tracks_out.is_some() || self.timeline.is_some() || self.report.is_some()
    }

    fn each(&self) -> [(Option<&Path>, &'static str, &'static str); 3] {
        [
            (self.tracks_out.as_deref(), "--tracks-out", "tracks"),
            (self.timeline.as_deref(), "--timeline", "timeline"),
            (self.report.as_deref(), "--report", "report"),
        ]
    }

    /// Before any work: none is an input (exit 2) and each one's folder can take files (exit 1,
    /// as for `--render`).
    pub fn check(&self, inputs: &[&Path]) -> Result<(), CheckError> {
        for (path, flag, _) in self.each() {
            if let Some(path) = path {
                paths::check_not_an_input(path, inputs, flag).map_err(CheckError::Input)?;
            }
        }
        for (path, _, stage) in self.each() {
            if let Some(path) = path {
                if path.is_dir() {
                    return Err(CheckError::Write(WriteError::new(
                        stage,
                        path,
                        "that is a folder; name a file",
                    )));
                }
                paths::check_output_folder(path, stage).map_err(CheckError::Write)?;
            }
        }
        Ok(())
    }
}

/// A record's objects as the summaries see them.
pub fn seen(objects: &[Object]) -> Vec<Seen<'_>> {
    objects
        .iter()
        .map(|o| Seen {
            track_id: o.track_id,
            label: &o.label,
            importance: o.importance,
            box_norm: o.box_norm,
        })
        .collect()
}

/// Why [`TrackPaths::check`] refused.
#[derive(Debug)]
pub enum CheckError {
    Input(Error),
    Write(WriteError),
}

/// The summaries (and, for `--report`, the key frames) of a stream being scored.
pub struct TrackOutputs {
    paths: TrackPaths,
    interval_s: f64,
    tracks: Option<Tracks>,
    keys: Option<KeyFrames>,
}

impl TrackOutputs {
    /// `None` when no per-track output is asked for; `interval_s`: the time between target
    /// frames.
    pub fn new(paths: &TrackPaths, interval_s: f64) -> Option<TrackOutputs> {
        paths.any().then(|| TrackOutputs {
            paths: paths.clone(),
            interval_s,
            tracks: None,
            keys: None,
        })
    }

    /// Whether [`TrackOutputs::push`] needs the frame (for the page's key frames).
    pub fn wants_frames(&self) -> bool {
        self.paths.report.is_some()
    }

    /// The next record, its target frame (not drawn on; only read for `--report`) and its
    /// objects as the summaries see them.
    pub fn push(&mut self, report: &Report, frame: &Frame, seen: &[Seen<'_>]) {
        let interval = self.interval_s;
        let threshold = report.threshold;
        self.tracks
            .get_or_insert_with(|| Tracks::new(threshold, interval))
            .push(
                report.frame.index,
                report.frame.timestamp_s,
                seen.iter().copied(),
            );
        if self.paths.report.is_some() {
            self.keys
                .get_or_insert_with(|| KeyFrames::new(interval))
                .push(frame, &report.objects, seen);
        }
    }

    /// Write what was asked for.
    pub fn finish(self, clip: &str, threshold: f64) -> Result<(), WriteError> {
        let tracks = self
            .tracks
            .unwrap_or_else(|| Tracks::new(threshold, self.interval_s));
        let summaries = tracks.summaries();
        if let Some(path) = &self.paths.tracks_out {
            let json = tracks
                .to_json(clip, &summaries)
                .map_err(|e| WriteError::new("tracks", path, e))?;
            draw::write_whole("tracks", path, json.as_bytes())?;
        }
        if self.paths.timeline.is_none() && self.paths.report.is_none() {
            return Ok(());
        }
        let (t0, t1) = tracks
            .time_range()
            .map_or((0.0, 1.0), |(a, b)| (a, b + tracks.interval_s()));
        let (image, layout) =
            timeline::draw(&summaries, tracks.threshold(), t0, t1, tracks.interval_s());
        let png_path = self
            .paths
            .timeline
            .as_deref()
            .or(self.paths.report.as_deref());
        let png = timeline::png(&image).map_err(|e| {
            WriteError::new("timeline", png_path.unwrap_or(Path::new("timeline.png")), e)
        })?;
        if let Some(path) = &self.paths.timeline {
            draw::write_whole("timeline", path, &png)?;
        }
        if let Some(path) = &self.paths.report {
            let shots = match &self.keys {
                Some(keys) => keys
                    .finish(tracks.threshold())
                    .map_err(|e| WriteError::new("report", path, e))?,
                None => review::Shots::default(),
            };
            let page = review::html(&Page {
                clip,
                threshold: tracks.threshold(),
                frames_scored: tracks.frames_scored(),
                time_range: tracks.time_range(),
                summaries: &summaries,
                timeline_png: &png,
                layout: &layout,
                shots: &shots,
            })
            .map_err(|e| WriteError::new("report", path, e))?;
            draw::write_whole("report", path, page.as_bytes())?;
        }
        Ok(())
    }
}
