//! The sliding window of `stream`: the T-frame window slid along a whole video, scored at the
//! frames k = T−1 + j·S (j = 0, 1, 2, …: the first full window, then every S-th frame) whose
//! timestamps lie in `[start, end]`.
//!
//! Every frame is decoded once, in order ([`video::open_stream`]), on a thread of its own a few
//! frames ahead of the models ([`FrameStream::ahead`], [`AHEAD`] frames); only the frames of a
//! window are converted to RGB, and only the last T of them are kept, so memory does not depend
//! on the length of the video. A window is packed with [`Preparer::prepare_window`] and
//! scored with [`Scorer::score_tracked`] with one tracker for the whole video, so each record is
//! what `score --frame K` gives for the same K but for its track ids.
//!
//! When the decode thread makes the detector's input itself (see [`StreamScorer::ahead`]) and
//! the scorer offers a second copy of its detector ([`Scorer::second_detector`]), the decode
//! thread also runs that copy on every second frame it converts: the models of one record and
//! the detector of the next then run side by side. Which frames it takes depends only on their
//! order, never on timing, and the records are those of one detector: the same kept boxes,
//! written in the same order, with the same errors at the same frame.

use crate::error::{Error, Result, VideoError};
use crate::model::WorkingSize;
use crate::pipeline::detect::{self, DetectorInput};
use crate::pipeline::detections::FrameDetections;
use crate::pipeline::scorer::{Detected, Preparer, Scorer, SecondDetector, SecondDetectorPlan};
use crate::pipeline::track::Tracker;
use crate::report::json::Report;
use crate::video::{self, Frame, FrameStream, FramesAhead, RgbView, Window};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Frames decoded ahead of the models: enough to keep the decoder busy while a window is
/// scored, few enough that memory stays that of a few frames.
pub const AHEAD: usize = 2;

/// Timestamps within this many seconds of `--start`/`--end` count as inside the range (a
/// frame's time is `pts × time_base`, which is rarely exact in binary floating point).
pub const TIME_TOLERANCE_S: f64 = 1e-6;

/// What the user asked for.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StreamOptions {
    /// S; `None`: the video's frame rate, rounded (once a second).
    pub stride: Option<u64>,
    /// Earliest target timestamp, seconds.
    pub start_s: Option<f64>,
    /// Latest target timestamp, seconds.
    pub end_s: Option<f64>,
}

/// Which frames are targets, and which frames a window needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// T, frames per window.
    pub frames: u64,
    /// S, frames between targets.
    pub stride: u64,
    pub start_s: f64,
    pub end_s: f64,
}

impl Schedule {
    /// `fps` chooses the default stride. Errors: a zero stride or window, a range that is not
    /// a range (usage errors).
    pub fn new(frames: usize, fps: f64, options: &StreamOptions) -> Result<Schedule> {
        if frames == 0 {
            return Err(Error::Internal("a window of 0 frames".into()));
        }
        let stride = match options.stride {
            Some(0) => return Err(Error::Settings("--stride must be at least 1".into())),
            Some(s) => s,
            None => default_stride(fps),
        };
        let start_s = options.start_s.unwrap_or(f64::NEG_INFINITY);
        let end_s = options.end_s.unwrap_or(f64::INFINITY);
        if start_s.is_nan() || end_s.is_nan() {
            return Err(Error::Settings("--start and --end must be numbers".into()));
        }
        if start_s > end_s {
            return Err(Error::Settings(format!(
                "--start {start_s} is after --end {end_s}"
            )));
        }
        Ok(Schedule {
            frames: frames as u64,
            stride,
            start_s,
            end_s,
        })
    }

    /// k = T−1 + j·S for some j ≥ 0.
    pub fn on_grid(&self, index: u64) -> bool {
        index >= self.frames - 1 && (index - (self.frames - 1)).is_multiple_of(self.stride)
    }

    /// Frame `index` at `timestamp_s` is scored.
    pub fn is_target(&self, index: u64, timestamp_s: f64) -> bool {
        self.on_grid(index)
            && timestamp_s >= self.start_s - TIME_TOLERANCE_S
            && timestamp_s <= self.end_s + TIME_TOLERANCE_S
    }

    /// Frame `index` belongs to the window of some grid frame (k − T + 1 ≤ index ≤ k), so it
    /// must be converted and kept.
    pub fn needs(&self, index: u64) -> bool {
        let first = self.frames - 1;
        let from = index.max(first);
        // The first grid frame at or after `from`.
        let k = first + (from - first).div_ceil(self.stride) * self.stride;
        k - index < self.frames
    }

    /// Every frame at or after `timestamp_s` is past `--end` (timestamps only increase).
    pub fn past_end(&self, timestamp_s: f64) -> bool {
        timestamp_s > self.end_s + TIME_TOLERANCE_S
    }

    /// The range in words, for messages: `between 5 s and 6 s`, `at or after 5 s`, ….
    pub fn range_text(&self) -> String {
        match (self.start_s.is_finite(), self.end_s.is_finite()) {
            (true, true) => format!("between {} s and {} s", self.start_s, self.end_s),
            (true, false) => format!("at or after {} s", self.start_s),
            (false, true) => format!("at or before {} s", self.end_s),
            (false, false) => "at all".into(),
        }
    }
}

/// Once a second: the frame rate rounded, at least 1.
pub fn default_stride(fps: f64) -> u64 {
    if fps.is_finite() && fps >= 1.0 {
        fps.round() as u64
    } else {
        1
    }
}

/// One scored window: the report and its target frame (full resolution, for drawing; without
/// pixels, `rgb` empty, when [`StreamScorer::pictures`] was turned off).
#[derive(Debug, Clone)]
pub struct Scored {
    pub report: Report,
    pub frame: Frame,
}

/// Scores the windows of one video in order; see the module documentation.
pub struct StreamScorer<'s> {
    scorer: &'s mut Scorer,
    preparer: Preparer,
    clip: PathBuf,
    frames: Frames,
    fps: f64,
    frames_hint: Option<u64>,
    schedule: Schedule,
    /// The target frames are wanted at full resolution with their records.
    pictures: bool,
    /// The last frames converted, contiguous, at most T.
    ring: VecDeque<Frame>,
    /// The detector's input made on the decode thread from the ring's last frame (then
    /// without pixels), the milliseconds it took, and what the second detector found there.
    shrunk: Option<Shrunk>,
    emitted: u64,
    /// Records whose boxes the decode thread's second detector found.
    detected_beside: u64,
    /// The last frame read: index and timestamp.
    last: Option<(u64, f64)>,
    done: bool,
    /// The tracks, persisting across targets: the tracker sees the target frames only.
    tracker: Tracker,
    /// `--fps` of a frame directory: frame k is at k / fps seconds.
    dir_fps: Option<f64>,
    /// `--detections`: the clip's boxes, read once.
    detections: Option<FrameDetections>,
}

impl<'s> StreamScorer<'s> {
    /// Open `clip` for scoring. Nothing is decoded yet beyond the container's header.
    pub fn new(
        scorer: &'s mut Scorer,
        clip: &Path,
        options: &StreamOptions,
    ) -> Result<StreamScorer<'s>> {
        let preparer = scorer.preparer();
        let stream = video::open_stream(clip)?;
        let dir_fps = preparer.frame_dir_fps().filter(|_| clip.is_dir());
        let (fps, frames_hint) = (dir_fps.unwrap_or(stream.fps()), stream.frames_hint());
        let schedule = Schedule::new(preparer.frames(), fps, options)?;
        let detections = if scorer.reads_detections() {
            let file = scorer.detections_for(clip)?.into_owned();
            // Before any record where the container says how long it is; else at the end.
            if let Some(frames) = frames_hint {
                file.check_length(frames, clip)?;
            }
            Some(file)
        } else {
            None
        };
        let tracker = scorer.tracker();
        Ok(StreamScorer {
            scorer,
            preparer,
            clip: clip.to_path_buf(),
            frames: Frames::Opened(stream),
            fps,
            frames_hint,
            schedule,
            pictures: true,
            ring: VecDeque::with_capacity(preparer.frames()),
            shrunk: None,
            emitted: 0,
            detected_beside: 0,
            last: None,
            done: false,
            tracker,
            dir_fps,
            detections,
        })
    }

    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// Whether each [`Scored`] carries its target frame's pixels (the default), for pictures;
    /// without, they are not copied.
    pub fn pictures(&mut self, keep: bool) {
        self.pictures = keep;
    }

    /// The input's frame rate.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// The rate of the scored frames: input rate / stride (what `--render` plays them at).
    pub fn target_fps(&self) -> f64 {
        self.fps / self.schedule.stride as f64
    }

    /// Frames read so far.
    pub fn position(&self) -> u64 {
        match &self.frames {
            Frames::Opened(stream) => stream.position(),
            Frames::Started => 0,
            Frames::Ahead(ahead) => ahead.position(),
        }
    }

    /// About how many frames will be read (the container's count, cut at `--end`), for a
    /// progress display; `None` if the container does not say.
    pub fn frames_expected(&self) -> Option<u64> {
        let hint = self.frames_hint?;
        if self.schedule.end_s.is_finite() {
            let until = (self.schedule.end_s.max(0.0) * self.fps).floor() as u64 + 2;
            Some(hint.min(until))
        } else {
            Some(hint)
        }
    }

    /// Records emitted so far.
    pub fn emitted(&self) -> u64 {
        self.emitted
    }

    /// Records so far whose boxes the decode thread's second detector found (see the module
    /// documentation); 0 when it does not run.
    pub fn detected_beside(&self) -> u64 {
        self.detected_beside
    }

    /// The next scored window; `None` at the end. A video shorter than one window, or one
    /// with no target frame in the range, is an error (exit 3) once the end is reached.
    pub fn next_scored(&mut self) -> Result<Option<Scored>> {
        if self.done {
            return Ok(None);
        }
        // Decoding every frame until the window is complete (done on the decode thread, beside
        // the models) is its `timings_ms.decode`.
        let mut decode_ms = 0.0;
        loop {
            let Some(decoded) = self.ahead()?.next_decoded()? else {
                return self.end();
            };
            decode_ms += decoded.work_ms;
            let index = decoded.position.index;
            let timestamp_s = self
                .dir_fps
                .map_or(decoded.position.timestamp_s, |fps| index as f64 / fps);
            self.last = Some((index, timestamp_s));
            if self.schedule.past_end(timestamp_s) {
                return self.end();
            }
            let Some(item) = decoded.frame else {
                self.ring.clear();
                self.shrunk = None;
                continue;
            };
            let mut frame = match item {
                Item::Frame(frame) => {
                    self.shrunk = None;
                    frame
                }
                Item::Shrunk { frame, shrunk } => {
                    // The decode thread's time includes the resize, which is preprocessing, and
                    // the second detector's run, which is detection.
                    let detect_ms = shrunk
                        .detected
                        .as_ref()
                        .and_then(|d| d.as_ref().ok())
                        .map_or(0.0, |found| found.detect_ms);
                    decode_ms = (decode_ms - shrunk.ms - detect_ms).max(0.0);
                    self.shrunk = Some(shrunk);
                    frame
                }
            };
            frame.timestamp_s = timestamp_s;
            let target = self.schedule.is_target(index, timestamp_s);
            if self.ring.len() as u64 == self.schedule.frames {
                self.ring.pop_front();
            }
            self.ring.push_back(frame);
            if target {
                return self.score_ring(decode_ms).map(Some);
            }
        }
    }

    /// The decode thread, started at the first frame: it converts the frames of the windows.
    /// When nothing needs a frame's pixels but the detector (a model that reads no clip, no
    /// pictures wanted, a detector with a working size smaller than the frame), the thread
    /// makes the detector's input itself and queues only that: at 4K a queued frame would be
    /// 25 MB.
    fn ahead(&mut self) -> Result<&mut FramesAhead<Item>> {
        if let Frames::Opened(_) = self.frames {
            let schedule = self.schedule;
            let clip_free = self.preparer.frames() == 1 && !self.preparer.reads_clip();
            let shrink = if clip_free && !self.pictures {
                self.scorer.shrinks_for_detector()
            } else {
                None
            };
            let mut beside = Beside {
                plan: shrink.and_then(|_| self.scorer.second_detector()),
                detector: None,
                converted: 0,
            };
            let opened = std::mem::replace(&mut self.frames, Frames::Started);
            if let Frames::Opened(stream) = opened {
                let needs = move |index| schedule.needs(index);
                let take = move |view: RgbView<'_>| Item::new(view, shrink, &mut beside);
                self.frames = Frames::Ahead(stream.ahead_with(AHEAD, needs, take));
            }
        }
        match &mut self.frames {
            Frames::Ahead(ahead) => Ok(ahead),
            Frames::Opened(_) | Frames::Started => {
                Err(Error::Internal("the decode thread did not start".into()))
            }
        }
    }

    fn score_ring(&mut self, decode_ms: f64) -> Result<Scored> {
        let first_index = self.ring.front().map_or(0, |f| f.index);
        let last_index = self.ring.back().map_or(0, |f| f.index);
        if self.ring.len() as u64 != self.schedule.frames
            || last_index - first_index + 1 != self.schedule.frames
        {
            return Err(Error::Internal(format!(
                "stream window of frames {first_index}..={last_index} ({} kept), expected {}",
                self.ring.len(),
                self.schedule.frames
            )));
        }
        // Frames that a later window needs too are copied; the others are handed over.
        let frames = if self.schedule.stride < self.schedule.frames {
            self.ring.iter().cloned().collect()
        } else {
            self.ring.drain(..).collect()
        };
        let window = Window {
            frames,
            first_index,
            padded: false,
        };
        let mut prepared = self
            .preparer
            .prepare_decoded(&self.clip, window, decode_ms)?;
        if let Some(shrunk) = self.shrunk.take() {
            prepared.detector_input = Some(shrunk.input?);
            prepared.timings.preprocess += shrunk.ms;
            prepared.timings.total += shrunk.ms;
            // The scorer's own detector would have failed here, on this frame, the same way.
            prepared.detected = shrunk.detected.transpose()?;
        }
        let beside = prepared.detected.is_some();
        let frame = if self.pictures {
            prepared.target.clone()
        } else {
            prepared.target.without_pixels()
        };
        let interval = 1.0 / self.fps;
        let report = self.scorer.score_tracked(
            prepared,
            &mut self.tracker,
            self.detections.as_ref(),
            interval,
        )?;
        self.emitted += 1;
        self.detected_beside += u64::from(beside);
        Ok(Scored { report, frame })
    }

    fn end(&mut self) -> Result<Option<Scored>> {
        self.done = true;
        self.ring.clear();
        self.shrunk = None;
        // Nothing more is read: the decode thread stops.
        if let Frames::Ahead(ahead) = &mut self.frames {
            ahead.stop();
        }
        // The whole video was read (not stopped at --end): its detections must fit it.
        let read_all = !self.last.is_some_and(|(_, t)| self.schedule.past_end(t));
        if let (Some(file), true) = (&self.detections, read_all) {
            file.check_length(self.position(), &self.clip)?;
        }
        if self.emitted > 0 {
            return Ok(None);
        }
        let (last_index, last_s) = self.last.unwrap_or((0, 0.0));
        let read = self.position();
        let past_end = self.schedule.past_end(last_s);
        if read < self.schedule.frames && !past_end {
            return Err(VideoError::TooShortForStream {
                path: self.clip.clone(),
                found: read,
                needed: self.schedule.frames as usize,
            }
            .into());
        }
        Err(VideoError::NoTargetInRange {
            path: self.clip.clone(),
            range: self.schedule.range_text(),
            last_index,
            last_s,
        }
        .into())
    }
}

/// The clip's frames: opened, then read by the decode thread from the first frame on.
enum Frames {
    Opened(FrameStream),
    /// Only while the thread is being started.
    Started,
    Ahead(FramesAhead<Item>),
}

/// A window's frame as the decode thread hands it over.
enum Item {
    /// The whole frame, RGB.
    Frame(Frame),
    /// The frame without its pixels, and what the decode thread made of them.
    Shrunk { frame: Frame, shrunk: Shrunk },
}

/// The detector's input made from a frame on the decode thread (or why it could not be made),
/// in `ms` milliseconds, and the second detector's findings on it when it ran there.
struct Shrunk {
    input: Result<DetectorInput>,
    ms: f64,
    detected: Option<Result<Detected>>,
}

/// The decode thread's second detector ([`Scorer::second_detector`]): loaded there at the first
/// frame it takes, then run on every second converted frame (the 2nd, 4th, …), the scorer's
/// own detector taking the others.
struct Beside {
    plan: Option<SecondDetectorPlan>,
    detector: Option<SecondDetector>,
    converted: u64,
}

impl Beside {
    /// The second detector on this converted frame's input, when the frame is one of its
    /// share; `None` leaves the frame to the scorer's detector. A copy that cannot be loaded
    /// leaves every frame to it: it is only a speed-up.
    fn detect(&mut self, input: &Result<DetectorInput>) -> Option<Result<Detected>> {
        self.converted += 1;
        let Ok(input) = input else {
            return None;
        };
        if self.converted % 2 == 1 {
            return None;
        }
        if let Some(plan) = self.plan.take() {
            self.detector = plan.load().ok();
        }
        Some(self.detector.as_mut()?.detect(input))
    }
}

impl Item {
    /// `view` as the scorer needs it: shrunk to the detector's input where `shrink` makes it
    /// smaller (then run through the second detector, if it is this frame's turn), else whole.
    fn new(view: RgbView<'_>, shrink: Option<WorkingSize>, beside: &mut Beside) -> Item {
        let started = Instant::now();
        match detect::shrunk_input(view, shrink) {
            Some(input) => {
                let ms = started.elapsed().as_secs_f64() * 1e3;
                let detected = beside.detect(&input);
                Item::Shrunk {
                    frame: view.without_pixels(),
                    shrunk: Shrunk {
                        input,
                        ms,
                        detected,
                    },
                }
            }
            None => Item::Frame(view.to_frame()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn schedule(stride: u64, start: Option<f64>, end: Option<f64>) -> Schedule {
        Schedule::new(
            16,
            30.0,
            &StreamOptions {
                stride: Some(stride),
                start_s: start,
                end_s: end,
            },
        )
        .unwrap()
    }

    /// Targets among `n` frames at 30 fps.
    fn targets(s: &Schedule, n: u64) -> Vec<u64> {
        (0..n)
            .filter(|&k| s.is_target(k, k as f64 / 30.0))
            .collect()
    }

    #[test]
    fn targets_are_the_first_full_window_then_every_stride() {
        let s = schedule(30, None, None);
        assert_eq!(targets(&s, 100), vec![15, 45, 75]);
        assert_eq!(targets(&s, 15), Vec::<u64>::new());
        assert_eq!(targets(&s, 16), vec![15]);
        let every = schedule(1, None, None);
        assert_eq!(targets(&every, 20), vec![15, 16, 17, 18, 19]);
        // 60 s at 30 fps, once a second: 15, 45, …, 1785.
        let all = targets(&s, 1800);
        assert_eq!(all.len(), 60);
        assert_eq!(all.last(), Some(&1785));
    }

    #[test]
    fn start_and_end_restrict_the_target_timestamps() {
        // 10 s = frame 300; targets 315 (10.5 s) … 465 (15.5 s); 15.5 ≤ 16.
        let s = schedule(30, Some(10.0), Some(16.0));
        assert_eq!(targets(&s, 1800), vec![315, 345, 375, 405, 435, 465]);
        // Bounds are inclusive: 45 is at 1.5 s.
        assert_eq!(targets(&schedule(30, Some(1.5), Some(1.5)), 1800), vec![45]);
        // Just inside, despite rounding in the timestamp.
        assert!(s.is_target(465, 15.5 - 1e-9));
        assert!(schedule(30, Some(1.5), None).is_target(45, 1.5 - 1e-9));
        assert!(s.past_end(16.1) && !s.past_end(16.0));
        // No target in a gap between grid frames.
        assert!(targets(&schedule(30, Some(1.6), Some(2.4)), 1800).is_empty());
    }

    #[test]
    fn windows_need_exactly_their_frames() {
        let s = schedule(30, None, None);
        let needed: Vec<u64> = (0..80).filter(|&i| s.needs(i)).collect();
        let expected: Vec<u64> = (0..=15).chain(30..=45).chain(60..=75).collect();
        assert_eq!(needed, expected);
        // Overlapping windows (S < T): every frame is needed.
        let dense = schedule(4, None, None);
        assert!((0..100).all(|i| dense.needs(i)));
    }

    #[test]
    fn stride_defaults_to_the_frame_rate() {
        assert_eq!(default_stride(30.0), 30);
        assert_eq!(default_stride(29.97), 30);
        assert_eq!(default_stride(24.0), 24);
        assert_eq!(default_stride(0.5), 1);
        assert_eq!(default_stride(f64::NAN), 1);
        let s = Schedule::new(16, 25.0, &StreamOptions::default()).unwrap();
        assert_eq!(s.stride, 25);
    }

    #[test]
    fn bad_ranges_are_usage_errors() {
        let bad = StreamOptions {
            start_s: Some(5.0),
            end_s: Some(4.0),
            ..Default::default()
        };
        let e = Schedule::new(16, 30.0, &bad).unwrap_err();
        assert_eq!(e.exit_code().code(), 2, "{e}");
        let zero = StreamOptions {
            stride: Some(0),
            ..Default::default()
        };
        assert!(Schedule::new(16, 30.0, &zero).is_err());
        assert_eq!(
            schedule(30, Some(5.0), Some(6.0)).range_text(),
            "between 5 s and 6 s"
        );
    }
}
