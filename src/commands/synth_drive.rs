//! `importance-cli synth-drive` (hidden): the per-track outputs of `stream` (`--tracks-out`,
//! `--timeline`, `--report`) for a made-up drive of any length, with no video and no model, so
//! that the browser test can hold a 10-minute, several-hundred-track review page to its size and
//! time it loading without decoding and scoring 10 minutes of video (tests/python/test_review_page.py).
//!
//! The drive: `tracks` objects spread evenly over `minutes`, each seen for 4 to 40 s, its box
//! crossing a 640×360 picture, its importance a bump over its life peaking anywhere from 0.05 to
//! 0.99 (a fixed linear-congruential sequence, the same every run); records every `stride`
//! frames at `fps`, threshold 0.5. The frames are flat road and sky with each object a filled
//! rectangle, so the key frames are as small as a real drive's at most.

use crate::commands::stream::StreamError;
use crate::commands::tracks_out::{CheckError, TrackOutputs, TrackPaths};
use crate::error::{Error, ExitCode};
use crate::report::json::{
    DetectorInfo, FrameInfo, ImportanceInfo, ModelsInfo, Object, Report, WindowInfo, SCHEMA_VERSION,
};
use crate::report::tracks::Seen;
use crate::runtime::session::{BackendKind, Precision};
use crate::video::Frame;

const WIDTH: u32 = 640;
const HEIGHT: u32 = 360;
const LABELS: [&str; 4] = ["car", "truck", "person", "bicycle"];

/// What `synth-drive` makes.
#[derive(Debug, Clone)]
pub struct SynthDriveOptions {
    pub minutes: f64,
    pub tracks: u64,
    pub fps: f64,
    pub stride: u64,
    pub outputs: TrackPaths,
}

struct SynthTrack {
    id: u64,
    start: f64,
    end: f64,
    peak: f32,
    label: usize,
    lane: f32,
}

/// A fixed pseudo-random sequence in [0, 1).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn tracks(o: &SynthDriveOptions) -> Vec<SynthTrack> {
    let length = o.minutes * 60.0;
    let mut r = Lcg(35);
    (0..o.tracks)
        .map(|i| {
            let life = 4.0 + 36.0 * r.next();
            let start = (i as f64 / o.tracks.max(1) as f64) * (length - 4.0).max(0.0);
            SynthTrack {
                id: i + 1,
                start,
                end: (start + life).min(length),
                peak: (0.05 + 0.94 * r.next()) as f32,
                label: (r.next() * LABELS.len() as f64) as usize % LABELS.len(),
                lane: r.next() as f32,
            }
        })
        .collect()
}

/// The drive's outputs; exit 0, or 1 when one cannot be written (checked before any work).
pub fn execute(o: &SynthDriveOptions) -> Result<ExitCode, StreamError> {
    let bad = |m: &str| StreamError::Score(Error::Settings(format!("synth-drive: {m}")));
    if !(o.minutes.is_finite() && o.minutes > 0.0 && o.fps.is_finite() && o.fps > 0.0) {
        return Err(bad("--minutes and --fps must be above 0"));
    }
    if o.stride == 0 {
        return Err(bad("--stride must be at least 1"));
    }
    o.outputs.check(&[]).map_err(|e| match e {
        CheckError::Input(e) => StreamError::Score(e),
        CheckError::Write(e) => StreamError::Write(e),
    })?;
    let interval = o.stride as f64 / o.fps;
    let Some(mut outputs) = TrackOutputs::new(&o.outputs, interval) else {
        return Err(bad("ask for --tracks-out, --timeline or --report"));
    };
    let all = tracks(o);
    let frames = (o.minutes * 60.0 * o.fps).floor() as u64;
    let mut index = 0;
    while index < frames {
        let t = index as f64 / o.fps;
        let live: Vec<&SynthTrack> = all.iter().filter(|k| k.start <= t && t <= k.end).collect();
        let objects: Vec<Object> = live.iter().map(|k| object(k, t)).collect();
        let frame = picture(index, t, &objects);
        let report = record(index, t, objects);
        let seen: Vec<Seen<'_>> = live
            .iter()
            .zip(&report.objects)
            .map(|(k, o)| Seen {
                track_id: k.id,
                label: &o.label,
                importance: o.importance,
                box_norm: o.box_norm,
            })
            .collect();
        outputs.push(&report, &frame, &seen);
        index += o.stride;
    }
    outputs.finish("synthetic-drive", 0.5)?;
    Ok(ExitCode::Success)
}

fn object(k: &SynthTrack, t: f64) -> Object {
    let u = ((t - k.start) / (k.end - k.start).max(1e-6)) as f32;
    // A bump over its life, highest in the middle.
    let importance = k.peak * (1.0 - (2.0 * u - 1.0).powi(2)).max(0.05);
    let (w, h) = (40.0 + 80.0 * k.lane, 30.0 + 50.0 * k.lane);
    let x = 10.0 + u * (WIDTH as f32 - w - 20.0);
    let y = 150.0 + k.lane * (HEIGHT as f32 - h - 160.0);
    let b = [x, y, x + w, y + h];
    Object {
        box_px: b,
        box_norm: [
            b[0] / WIDTH as f32,
            b[1] / HEIGHT as f32,
            b[2] / WIDTH as f32,
            b[3] / HEIGHT as f32,
        ],
        label: LABELS[k.label].to_string(),
        label_id: k.label as i64,
        detector_score: 0.9,
        importance,
        important: importance >= 0.5,
        track_id: k.id,
    }
}

fn picture(index: u64, t: f64, objects: &[Object]) -> Frame {
    let mut rgb = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
    for (y, row) in rgb.chunks_exact_mut(WIDTH as usize * 3).enumerate() {
        let c: [u8; 3] = if y < 150 {
            [150, 180, 210]
        } else {
            [95, 95, 100]
        };
        for px in row.chunks_exact_mut(3) {
            px.copy_from_slice(&c);
        }
    }
    for (n, o) in objects.iter().enumerate() {
        let colour = [(60 + 40 * n % 190) as u8, 70, (200 - 30 * n % 150) as u8];
        let [x0, y0, x1, y1] = o.box_px.map(|v| v.max(0.0) as usize);
        for y in y0..y1.min(HEIGHT as usize) {
            for x in x0..x1.min(WIDTH as usize) {
                let i = (y * WIDTH as usize + x) * 3;
                rgb[i..i + 3].copy_from_slice(&colour);
            }
        }
    }
    Frame {
        index,
        timestamp_s: t,
        width: WIDTH,
        height: HEIGHT,
        rgb,
    }
}

fn record(index: u64, t: f64, objects: Vec<Object>) -> Report {
    Report {
        schema_version: SCHEMA_VERSION,
        clip: "synthetic-drive".into(),
        frame: FrameInfo {
            index,
            timestamp_s: t,
            width: WIDTH,
            height: HEIGHT,
        },
        window: WindowInfo {
            first_index: index,
            frames: 1,
            padded: false,
        },
        models: ModelsInfo {
            importance: ImportanceInfo {
                path: String::new(),
                sha256: String::new(),
                trained: None,
                backend: BackendKind::Ort,
                precision: Precision::Fp32,
            },
            detector: DetectorInfo::Proposals {
                proposals: String::new(),
            },
        },
        threshold: 0.5,
        objects,
        timings_ms: None,
    }
}
