//! A stream's records summarised per track (`stream --tracks-out`, and what `--timeline` and
//! `--report` draw): for every track id, its label, when it was first and last scored, its peak
//! importance and when, how long it was at or above the threshold, and its importance series.
//!
//! [`Tracks`] is fed one scored frame at a time ([`Tracks::push`]), in stream order, with the
//! frame's objects as [`Seen`] (track id, label, importance); it keeps one point per track and
//! frame, so its memory grows with the number of (track, frame) pairs scored, about 24 bytes
//! each (a 10-minute drive at 30 frames/s with 10 objects a frame: 4 MiB).
//!
//! `tracks.json`, schema version [`TRACKS_SCHEMA_VERSION`] (docs/cli.md, "Tracks"):
//! `{"schema_version":1,"clip":…,"threshold":…,"interval_s":…,"frames_scored":…,
//! "first_time_s":…,"last_time_s":…,"tracks":[{"track_id":…,"label":…,"first_frame":…,
//! "first_time_s":…,"last_frame":…,"last_time_s":…,"frames":…,"peak_importance":…,
//! "peak_frame":…,"peak_time_s":…,"important":…,"frames_at_or_above_threshold":…,
//! "time_at_or_above_threshold_s":…,"series":[[frame,time_s,importance],…]}]}`, tracks by id.

use std::collections::BTreeMap;

use serde::Serialize;

/// Version of `tracks.json`; a change of its fields' meaning or a removal bumps it.
pub const TRACKS_SCHEMA_VERSION: u32 = 1;

/// One object of a scored frame, as the summaries see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen<'a> {
    pub track_id: u64,
    pub label: &'a str,
    pub importance: f32,
    /// The box, normalised to the frame (x1, y1, x2, y2), for the page's key frames.
    pub box_norm: [f32; 4],
}

/// One scored frame of a track: `[frame index, time (s), importance]` on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Point(pub u64, pub f64, pub f32);

impl Point {
    pub fn frame(&self) -> u64 {
        self.0
    }
    pub fn time_s(&self) -> f64 {
        self.1
    }
    pub fn importance(&self) -> f32 {
        self.2
    }
}

/// One track of `tracks.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackSummary {
    pub track_id: u64,
    /// The label it had in most of its frames (the first one seen among equals).
    pub label: String,
    pub first_frame: u64,
    pub first_time_s: f64,
    pub last_frame: u64,
    pub last_time_s: f64,
    /// Frames in which it was scored (the length of `series`).
    pub frames: u64,
    pub peak_importance: f32,
    /// The first frame at its peak.
    pub peak_frame: u64,
    pub peak_time_s: f64,
    /// `peak_importance >= threshold`.
    pub important: bool,
    pub frames_at_or_above_threshold: u64,
    /// `frames_at_or_above_threshold × interval_s`: each scored frame stands for the time to the
    /// next target frame.
    pub time_at_or_above_threshold_s: f64,
    /// Every scored frame of the track, in order: `[frame index, time_s, importance]`, the
    /// importance exactly as its record has it.
    pub series: Vec<Point>,
}

/// `tracks.json`.
#[derive(Debug, Clone, Serialize)]
pub struct TracksFile<'a> {
    pub schema_version: u32,
    pub clip: &'a str,
    pub threshold: f64,
    /// Time between target frames (stride / frame rate).
    pub interval_s: f64,
    pub frames_scored: u64,
    /// The first and last target frame's time; `null` when nothing was scored.
    pub first_time_s: Option<f64>,
    pub last_time_s: Option<f64>,
    pub tracks: &'a [TrackSummary],
}

#[derive(Debug, Clone)]
struct TrackState {
    /// (label, frames with it), in the order first seen.
    labels: Vec<(String, u64)>,
    series: Vec<Point>,
    /// Index into `series` of the first point at the peak.
    peak: usize,
    above: u64,
}

/// The per-track summaries of a stream, fed frame by frame.
#[derive(Debug, Clone)]
pub struct Tracks {
    threshold: f64,
    interval_s: f64,
    frames: u64,
    first_time_s: Option<f64>,
    last_time_s: Option<f64>,
    tracks: BTreeMap<u64, TrackState>,
}

impl Tracks {
    /// `threshold`: the records' (at or above it an object is important); `interval_s`: the
    /// time between target frames.
    pub fn new(threshold: f64, interval_s: f64) -> Tracks {
        Tracks {
            threshold,
            interval_s: if interval_s.is_finite() && interval_s > 0.0 {
                interval_s
            } else {
                0.0
            },
            frames: 0,
            first_time_s: None,
            last_time_s: None,
            tracks: BTreeMap::new(),
        }
    }

    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    pub fn interval_s(&self) -> f64 {
        self.interval_s
    }

    pub fn frames_scored(&self) -> u64 {
        self.frames
    }

    /// The first and last scored frame's time.
    pub fn time_range(&self) -> Option<(f64, f64)> {
        self.first_time_s.zip(self.last_time_s)
    }

    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// The next scored frame and its objects. A track seen twice in one frame keeps its higher
    /// importance there.
    pub fn push<'a>(
        &mut self,
        frame_index: u64,
        time_s: f64,
        objects: impl IntoIterator<Item = Seen<'a>>,
    ) {
        self.frames += 1;
        self.first_time_s.get_or_insert(time_s);
        self.last_time_s = Some(time_s);
        for seen in objects {
            let state = self
                .tracks
                .entry(seen.track_id)
                .or_insert_with(|| TrackState {
                    labels: Vec::new(),
                    series: Vec::new(),
                    peak: 0,
                    above: 0,
                });
            let point = Point(frame_index, time_s, seen.importance);
            let above = f64::from(seen.importance) >= self.threshold;
            match state.series.last_mut() {
                Some(last) if last.frame() == frame_index => {
                    if seen.importance > last.importance() {
                        let was_above = f64::from(last.importance()) >= self.threshold;
                        state.above += u64::from(above && !was_above);
                        *last = point;
                    }
                }
                _ => {
                    state.series.push(point);
                    state.above += u64::from(above);
                    match state.labels.iter_mut().find(|(l, _)| l == seen.label) {
                        Some((_, n)) => *n += 1,
                        None => state.labels.push((seen.label.to_string(), 1)),
                    }
                }
            }
            let last = state.series.len() - 1;
            if state.series[last].importance() > state.series[state.peak].importance() {
                state.peak = last;
            }
        }
    }

    /// Every track's summary, by id.
    pub fn summaries(&self) -> Vec<TrackSummary> {
        self.tracks
            .iter()
            .filter_map(|(&id, state)| {
                let first = state.series.first()?;
                let last = state.series.last()?;
                let peak = state.series.get(state.peak)?;
                let mut label: Option<&(String, u64)> = None;
                for entry in &state.labels {
                    if label.is_none_or(|best| entry.1 > best.1) {
                        label = Some(entry);
                    }
                }
                Some(TrackSummary {
                    track_id: id,
                    label: label.map(|l| l.0.clone()).unwrap_or_default(),
                    first_frame: first.frame(),
                    first_time_s: first.time_s(),
                    last_frame: last.frame(),
                    last_time_s: last.time_s(),
                    frames: state.series.len() as u64,
                    peak_importance: peak.importance(),
                    peak_frame: peak.frame(),
                    peak_time_s: peak.time_s(),
                    important: f64::from(peak.importance()) >= self.threshold,
                    frames_at_or_above_threshold: state.above,
                    time_at_or_above_threshold_s: state.above as f64 * self.interval_s,
                    series: state.series.clone(),
                })
            })
            .collect()
    }

    /// `tracks.json` for these summaries (from [`Tracks::summaries`]), with a trailing newline.
    pub fn to_json(&self, clip: &str, summaries: &[TrackSummary]) -> serde_json::Result<String> {
        let mut text = serde_json::to_string(&TracksFile {
            schema_version: TRACKS_SCHEMA_VERSION,
            clip,
            threshold: self.threshold,
            interval_s: self.interval_s,
            frames_scored: self.frames,
            first_time_s: self.first_time_s,
            last_time_s: self.last_time_s,
            tracks: summaries,
        })?;
        text.push('\n');
        Ok(text)
    }
}

/// The summaries ordered by peak importance, highest first; equal peaks by id.
pub fn by_peak(summaries: &[TrackSummary]) -> Vec<&TrackSummary> {
    let mut order: Vec<&TrackSummary> = summaries.iter().collect();
    order.sort_by(|a, b| {
        b.peak_importance
            .total_cmp(&a.peak_importance)
            .then(a.track_id.cmp(&b.track_id))
    });
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen(track_id: u64, label: &str, importance: f32) -> Seen<'_> {
        Seen {
            track_id,
            label,
            importance,
            box_norm: [0.1, 0.1, 0.2, 0.2],
        }
    }

    #[test]
    fn summarises_each_track() {
        let mut tracks = Tracks::new(0.5, 0.5);
        tracks.push(10, 1.0, [seen(2, "car", 0.3), seen(1, "person", 0.6)]);
        tracks.push(25, 1.5, [seen(2, "car", 0.9), seen(1, "person", 0.4)]);
        tracks.push(40, 2.0, [seen(2, "truck", 0.9)]);
        tracks.push(55, 2.5, [seen(2, "car", 0.1)]);
        tracks.push(70, 3.0, []);
        let s = tracks.summaries();
        assert_eq!(s.len(), 2);
        let (one, two) = (&s[0], &s[1]);
        assert_eq!(one.track_id, 1);
        assert_eq!((one.first_frame, one.last_frame, one.frames), (10, 25, 2));
        assert_eq!((one.peak_importance, one.peak_frame), (0.6, 10));
        assert!(one.important);
        assert_eq!(one.frames_at_or_above_threshold, 1);
        assert_eq!(one.time_at_or_above_threshold_s, 0.5);
        assert_eq!(two.label, "car");
        assert_eq!((two.first_time_s, two.last_time_s), (1.0, 2.5));
        // The first frame at the peak.
        assert_eq!((two.peak_frame, two.peak_time_s), (25, 1.5));
        assert_eq!(two.frames_at_or_above_threshold, 2);
        assert_eq!(two.time_at_or_above_threshold_s, 1.0);
        assert_eq!(
            two.series,
            [
                Point(10, 1.0, 0.3),
                Point(25, 1.5, 0.9),
                Point(40, 2.0, 0.9),
                Point(55, 2.5, 0.1)
            ]
        );
        assert_eq!(tracks.frames_scored(), 5);
        assert_eq!(tracks.time_range(), Some((1.0, 3.0)));
        let order: Vec<u64> = by_peak(&s).iter().map(|t| t.track_id).collect();
        assert_eq!(order, [2, 1]);
    }

    #[test]
    fn a_track_twice_in_a_frame_keeps_its_higher_importance() {
        let mut tracks = Tracks::new(0.5, 1.0);
        tracks.push(0, 0.0, [seen(1, "car", 0.2), seen(1, "car", 0.7)]);
        tracks.push(1, 1.0, [seen(1, "car", 0.6), seen(1, "car", 0.1)]);
        let s = tracks.summaries();
        assert_eq!(s[0].series, [Point(0, 0.0, 0.7), Point(1, 1.0, 0.6)]);
        assert_eq!(s[0].frames_at_or_above_threshold, 2);
        assert_eq!(s[0].frames, 2);
    }

    #[test]
    fn json_shape() {
        let mut tracks = Tracks::new(0.5, 0.25);
        tracks.push(3, 0.75, [seen(4, "car", 0.81)]);
        let s = tracks.summaries();
        let json = tracks.to_json("c.mp4", &s).unwrap();
        assert_eq!(
            json,
            concat!(
                r#"{"schema_version":1,"clip":"c.mp4","threshold":0.5,"interval_s":0.25,"#,
                r#""frames_scored":1,"first_time_s":0.75,"last_time_s":0.75,"tracks":[{"#,
                r#""track_id":4,"label":"car","first_frame":3,"first_time_s":0.75,"#,
                r#""last_frame":3,"last_time_s":0.75,"frames":1,"peak_importance":0.81,"#,
                r#""peak_frame":3,"peak_time_s":0.75,"important":true,"#,
                r#""frames_at_or_above_threshold":1,"time_at_or_above_threshold_s":0.25,"#,
                r#""series":[[3,0.75,0.81]]}]}"#,
                "\n"
            )
        );
        let empty = Tracks::new(0.5, 1.0);
        let json = empty.to_json("c.mp4", &[]).unwrap();
        assert!(json.contains(r#""first_time_s":null"#), "{json}");
    }
}
