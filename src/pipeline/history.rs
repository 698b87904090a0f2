//! The motion input `tracks` `[1, N, H, 5]` of an importance model that reads it
//! (docs/architecture.md, "The model contract"): each slot's past boxes, sampled at the model's
//! own time step whatever the video's frame rate.
//!
//! Row h of a slot (h = 0 the oldest) is the object's box at τ = t_target − (H − h) · step_s,
//! then `valid` = 1, or all five values 0 when the box at τ is not known. The box at τ is, in
//! this order:
//! 1. the linear interpolation between the two observations that bracket τ (the latest before
//!    it and the earliest at or after it), when they are at most 2 · step_s apart (an
//!    observation at τ itself is taken as it is);
//! 2. else the observation nearest τ when it is within half a frame interval of τ;
//! 3. else unknown: the row is invalid.
//!
//! Observations are a track's detector-matched boxes (not its filter's predictions), in time
//! order. Those after the target frame are never used, so a history holds no future. At 10 Hz
//! with step 0.1 s a row is the same object's box 1..H frames earlier, which is what training
//! sees; at 25 or 30 fps the same motion gives the same rows up to the interpolation's error.

use ndarray::Array4;

use crate::model::TracksMeta;
use crate::pipeline::proposals;

/// Values per row: x1, y1, x2, y2, valid.
pub const ROW: usize = 5;

/// Slack on comparisons of times, which are sums and products of decimal fractions (an
/// observation 2 · 0.1 s apart must count as 0.2 s apart): far below any frame interval.
const TIME_EPS_S: f64 = 1e-6;

/// One detector-matched box of a track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The frame's presentation time in seconds ([`crate::video::Frame::timestamp_s`]).
    pub timestamp_s: f64,
    /// (x1, y1, x2, y2) normalised by the frame's width and height, as in the `boxes` input.
    pub box_norm: [f32; 4],
}

impl Observation {
    /// The observation of a pixel box in a `width` × `height` frame, clamped to the frame and
    /// normalised as the `boxes` input is ([`proposals::normalise`]).
    pub fn from_px(timestamp_s: f64, box_px: [f32; 4], width: u32, height: u32) -> Observation {
        Observation {
            timestamp_s,
            box_norm: proposals::normalise(box_px, width, height).1,
        }
    }
}

/// The box at time `tau` by the sampling rule of this module, `None` when it is not known.
/// `observations` must be in time order (ties in any order); `frame_interval_s` is the video's
/// (1 / fps; a value that is not a positive number allows only exact hits in step 2).
pub fn box_at(
    observations: &[Observation],
    tau: f64,
    step_s: f64,
    frame_interval_s: f64,
) -> Option<[f32; 4]> {
    // The earliest observation at or after τ, and the latest before it.
    let next = observations.partition_point(|o| o.timestamp_s < tau);
    let after = observations.get(next);
    let before = next.checked_sub(1).and_then(|i| observations.get(i));
    let found = match (before, after) {
        (_, Some(b)) if (b.timestamp_s - tau).abs() <= TIME_EPS_S => Some(b.box_norm),
        (Some(a), _) if (tau - a.timestamp_s).abs() <= TIME_EPS_S => Some(a.box_norm),
        (Some(a), Some(b)) if b.timestamp_s - a.timestamp_s <= 2.0 * step_s + TIME_EPS_S => {
            let w = (tau - a.timestamp_s) / (b.timestamp_s - a.timestamp_s);
            let mut out = [0f32; 4];
            for (k, v) in out.iter_mut().enumerate() {
                let (x, y) = (f64::from(a.box_norm[k]), f64::from(b.box_norm[k]));
                *v = (x + (y - x) * w) as f32;
            }
            Some(out)
        }
        _ => {
            let half = if frame_interval_s.is_finite() && frame_interval_s > 0.0 {
                frame_interval_s / 2.0
            } else {
                0.0
            };
            [before, after]
                .into_iter()
                .flatten()
                .map(|o| ((o.timestamp_s - tau).abs(), o))
                .filter(|(d, _)| *d <= half + TIME_EPS_S)
                .min_by(|x, y| x.0.total_cmp(&y.0))
                .map(|(_, o)| o.box_norm)
        }
    };
    // A NaN timestamp or box must not reach the model as a valid row.
    found.filter(|b| b.iter().all(|v| v.is_finite()))
}

/// The `H` rows of one slot: (x1, y1, x2, y2, 1) where the box at
/// t_target − (H − h) · step_s is known, (0, 0, 0, 0, 0) where it is not. Observations after
/// `t_target` are not used.
pub fn sample(
    observations: &[Observation],
    t_target: f64,
    meta: &TracksMeta,
    frame_interval_s: f64,
) -> Vec<[f32; ROW]> {
    let past =
        &observations[..observations.partition_point(|o| o.timestamp_s <= t_target + TIME_EPS_S)];
    (0..meta.steps)
        .map(|h| {
            let tau = t_target - (meta.steps - h) as f64 * meta.step_s;
            match box_at(past, tau, meta.step_s, frame_interval_s) {
                Some([x1, y1, x2, y2]) => [x1, y1, x2, y2, 1.0],
                None => [0.0; ROW],
            }
        })
        .collect()
}

/// Which of the frames before a target at `t_target` a tracker must see for its rows to be
/// what they are when it sees every frame, where only some frames are looked at (`score` and
/// `batch` run the detector on these alone): for each row's τ, the frame at τ where there is
/// one, else the two frames that bracket τ (rule 1 interpolates between them, rule 2 takes the
/// nearer); at the clip's start, the first frame where it is within half a frame interval of τ
/// (rule 2). A τ before that picks none, and its row stays masked. `times` are the earlier
/// frames' timestamps, in order; one flag each.
pub fn frames_for_rows(
    times: &[f64],
    t_target: f64,
    meta: &TracksMeta,
    frame_interval_s: f64,
) -> Vec<bool> {
    let all = times.len();
    let times = &times[..times.partition_point(|t| *t < t_target - TIME_EPS_S)];
    let mut picked = vec![false; times.len()];
    let half = if frame_interval_s.is_finite() && frame_interval_s > 0.0 {
        frame_interval_s / 2.0
    } else {
        0.0
    };
    for h in 0..meta.steps {
        let tau = t_target - (meta.steps - h) as f64 * meta.step_s;
        // The earliest frame at or after τ, and the latest before it.
        let next = times.partition_point(|t| *t < tau - TIME_EPS_S);
        match (next.checked_sub(1), times.get(next)) {
            (_, Some(t)) if (t - tau).abs() <= TIME_EPS_S => picked[next] = true,
            (Some(prev), Some(_)) => {
                picked[prev] = true;
                picked[next] = true;
            }
            (Some(prev), None) if tau - times[prev] <= half + TIME_EPS_S => picked[prev] = true,
            (None, Some(t)) if t - tau <= half + TIME_EPS_S => picked[next] = true,
            _ => {}
        }
    }
    picked.resize(all, false);
    picked
}

/// The `tracks` input `[1, n, H, 5]`: slot i from `histories[i]` (the candidates' order, as
/// they fill the slots), every slot past them (the hood-box padding) all invalid.
pub fn pack(
    histories: &[&[Observation]],
    n: usize,
    t_target: f64,
    meta: &TracksMeta,
    frame_interval_s: f64,
) -> Array4<f32> {
    let mut tracks = masked(n, meta);
    for (slot, observations) in histories.iter().take(n).enumerate() {
        let rows = sample(observations, t_target, meta, frame_interval_s);
        for (h, row) in rows.iter().enumerate() {
            for (k, v) in row.iter().enumerate() {
                tracks[[0, slot, h, k]] = *v;
            }
        }
    }
    tracks
}

/// The `tracks` input with no history at all: every row of every slot invalid (all zeros), as at
/// the first frame of a stream, or where no tracker runs.
pub fn masked(n: usize, meta: &TracksMeta) -> Array4<f32> {
    Array4::zeros((1, n, meta.steps, ROW))
}

#[cfg(test)]
mod tests {
    use super::*;

    const META: TracksMeta = TracksMeta {
        steps: 6,
        step_s: 0.1,
    };

    fn obs(timestamp_s: f64, box_norm: [f32; 4]) -> Observation {
        Observation {
            timestamp_s,
            box_norm,
        }
    }

    /// A smooth motion: a box that drifts right, moves down and grows, with a slow wobble, so
    /// that linear interpolation is not exact.
    fn smooth(t: f64) -> [f32; 4] {
        let x = 0.2 + 0.08 * t + 0.03 * (1.3 * t).sin();
        let y = 0.4 + 0.02 * t * t;
        let w = 0.1 + 0.01 * t;
        let h = 0.08 + 0.005 * (0.7 * t).cos();
        [x, y, x + w, y + h].map(|v| v as f32)
    }

    /// The same motion seen at `fps` for `seconds`, frame i at i / fps.
    fn observed(fps: f64, seconds: f64) -> Vec<Observation> {
        let frames = (seconds * fps).round() as usize;
        (0..=frames)
            .map(|i| {
                let t = i as f64 / fps;
                obs(t, smooth(t))
            })
            .collect()
    }

    fn close(a: &[f32], b: &[f32], tol: f32) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    #[test]
    fn rows_are_at_t_minus_h_steps_oldest_first() {
        // A box whose x1 is its own timestamp: each row's x1 says which time it was taken at.
        let track: Vec<_> = (0..=30)
            .map(|i| {
                let t = f64::from(i) / 10.0;
                obs(t, [t as f32, 0.5, 0.9, 0.9])
            })
            .collect();
        let rows = sample(&track, 2.0, &META, 0.1);
        assert_eq!(rows.len(), 6);
        for (h, row) in rows.iter().enumerate() {
            let tau = 2.0 - (6 - h) as f32 * 0.1;
            assert!(
                close(row, &[tau, 0.5, 0.9, 0.9, 1.0], 1e-6),
                "row {h}: {row:?}"
            );
        }
    }

    #[test]
    fn interpolation_is_linear_between_the_bracketing_observations() {
        let track = [
            obs(1.0, [0.1, 0.2, 0.3, 0.4]),
            obs(1.2, [0.3, 0.2, 0.5, 0.8]),
        ];
        // A quarter of the way: 1.05.
        let b = box_at(&track, 1.05, 0.1, 1.0 / 30.0).unwrap();
        assert!(close(&b, &[0.15, 0.2, 0.35, 0.5], 1e-6), "{b:?}");
        // 0.2 s apart is 2 steps of 0.1 s: still bracketing (the sum 0.1 + 0.1 is not exact).
        let track = [obs(0.1 + 0.1, [0.0; 4]), obs(0.4, [0.2; 4])];
        let b = box_at(&track, 0.3, 0.1, 1.0 / 30.0).unwrap();
        assert!(close(&b, &[0.1; 4], 1e-6), "{b:?}");
        // An observation at τ itself is taken as it is, with or without a neighbour.
        let track = [obs(1.0, [0.1; 4]), obs(1.1, [0.7; 4])];
        assert_eq!(box_at(&track, 1.1, 0.1, 0.1), Some([0.7; 4]));
        assert_eq!(box_at(&track[..1], 1.0, 0.1, 0.0), Some([0.1; 4]));
    }

    #[test]
    fn the_same_motion_at_10_25_and_30_fps_gives_the_same_rows() {
        // t_target = 3 s is a frame at all three rates. The rows at 10 fps are the motion's own
        // boxes; at 25 and 30 fps interpolated between frames 1/25 or 1/30 s apart, whose error
        // is at most dt² / 8 · max|x''| (here < 1e-5). Tolerance 1e-4, far below the ≈ 0.01 a
        // row moves per step.
        let rows: Vec<_> = [10.0, 25.0, 30.0]
            .iter()
            .map(|&fps| sample(&observed(fps, 3.0), 3.0, &META, 1.0 / fps))
            .collect();
        for (h, row) in rows[0].iter().enumerate() {
            let tau = 3.0 - (6 - h) as f64 * 0.1;
            let mut want = smooth(tau).to_vec();
            want.push(1.0);
            assert!(
                close(row, &want, 1e-6),
                "10 fps row {h}: {row:?} vs {want:?}"
            );
        }
        for (fps, other) in [(25, &rows[1]), (30, &rows[2])] {
            for (h, (a, b)) in rows[0].iter().zip(other.iter()).enumerate() {
                assert!(
                    close(a, b, 1e-4),
                    "{fps} fps row {h}: {b:?} vs 10 fps {a:?}"
                );
            }
        }
        // The rows do move (the tolerance is not hiding the motion): y1 by 0.05 over them.
        assert!(
            (rows[0][0][1] - rows[0][5][1]).abs() > 0.03,
            "{:?}",
            rows[0]
        );
    }

    #[test]
    fn gaps_give_invalid_rows() {
        // 30 fps, but the object is unseen between 2.25 s and 2.75 s: τ = 2.3 .. 2.7 fall in a gap
        // 0.5 s wide (more than 2 steps) and more than half a frame from any observation.
        let track: Vec<_> = observed(30.0, 3.0)
            .into_iter()
            .filter(|o| !(2.25..=2.75).contains(&o.timestamp_s))
            .collect();
        let meta = TracksMeta {
            steps: 10,
            step_s: 0.1,
        };
        let rows = sample(&track, 3.0, &meta, 1.0 / 30.0);
        let valid: Vec<f32> = rows.iter().map(|r| r[4]).collect();
        // τ = 2.0, 2.1, 2.2 | 2.3 .. 2.7 | 2.8, 2.9
        assert_eq!(valid, [1., 1., 1., 0., 0., 0., 0., 0., 1., 1.]);
        for row in &rows[3..8] {
            assert_eq!(row, &[0.0; ROW], "an invalid row is all zeros");
        }
        // One missed frame at 10 Hz (observations 0.2 s apart) is bridged by interpolation; two
        // are not (0.3 s), and at 10 Hz no observation is within half a frame of the τ between.
        let at_10 = |missing: &[i32]| -> Vec<f32> {
            let track: Vec<_> = (0..=30)
                .filter(|i| !missing.contains(i))
                .map(|i| obs(f64::from(i) / 10.0, smooth(f64::from(i) / 10.0)))
                .collect();
            sample(&track, 3.0, &META, 0.1)
                .iter()
                .map(|r| r[4])
                .collect()
        };
        assert_eq!(at_10(&[27]), [1., 1., 1., 1., 1., 1.]);
        assert_eq!(at_10(&[26, 27]), [1., 1., 0., 0., 1., 1.]);
        // Nothing before: a track seen for the first time one step ago has one valid row.
        assert_eq!(
            at_10(&(0..29).collect::<Vec<_>>()),
            [0., 0., 0., 0., 0., 1.]
        );
    }

    #[test]
    fn a_lone_observation_counts_within_half_a_frame_only() {
        // No bracket (nothing after τ): the nearest observation, if within half a frame.
        let track = [obs(0.99, [0.4; 4])];
        assert_eq!(box_at(&track, 1.0, 0.1, 1.0 / 30.0), Some([0.4; 4]));
        assert_eq!(box_at(&track, 1.0, 0.1, 1.0 / 60.0), None);
        // Bracketing observations too far apart: the nearer one, if within half a frame.
        let track = [obs(0.5, [0.1; 4]), obs(1.01, [0.9; 4])];
        assert_eq!(box_at(&track, 1.0, 0.1, 1.0 / 30.0), Some([0.9; 4]));
        assert_eq!(box_at(&track, 0.8, 0.1, 1.0 / 30.0), None);
        // A frame interval that is not a positive number allows only exact hits.
        assert_eq!(box_at(&track, 1.0, 0.1, f64::NAN), None);
        assert_eq!(box_at(&track, 1.01, 0.1, -1.0), Some([0.9; 4]));
    }

    #[test]
    fn the_first_frame_of_a_stream_has_an_all_invalid_history() {
        // The track's only observation is the target frame's own box: nothing is known before.
        let now = obs(0.0, [0.2, 0.3, 0.4, 0.5]);
        let rows = sample(&[now], 0.0, &META, 1.0 / 30.0);
        assert_eq!(rows, vec![[0.0; ROW]; 6]);
        let packed = pack(&[&[now], &[]], 4, 0.0, &META, 1.0 / 30.0);
        assert_eq!(packed.shape(), &[1, 4, 6, ROW]);
        assert!(packed.iter().all(|&v| v == 0.0));
        assert_eq!(packed, masked(4, &META));
    }

    #[test]
    fn observations_after_the_target_are_not_used() {
        // τ = 0.9 for the last row lies between 0.88 and 1.04, 0.16 s apart, which would be
        // interpolated; but 1.04 is after the target (1.0), so the row is the observation at
        // 0.88, within half a frame (0.05 s) of τ.
        let track = [obs(0.88, [0.1; 4]), obs(1.04, [0.9; 4])];
        let interpolated = box_at(&track, 0.9, 0.1, 0.1).unwrap();
        assert!(close(&interpolated, &[0.2; 4], 1e-6), "{interpolated:?}");
        let rows = sample(&track, 1.0, &META, 0.1);
        assert_eq!(rows[5], [0.1, 0.1, 0.1, 0.1, 1.0], "{rows:?}");
        assert_eq!(rows[4], [0.0; ROW], "{rows:?}");
    }

    #[test]
    fn a_pixel_box_is_observed_as_boxes_normalises_it() {
        let o = Observation::from_px(0.5, [-10.0, 36.0, 320.0, 400.0], 640, 360);
        assert_eq!(o.timestamp_s, 0.5);
        assert!(close(&o.box_norm, &[0.0, 0.1, 0.5, 1.0], 1e-6), "{o:?}");
    }

    #[test]
    fn the_reach_covers_every_observation_a_row_can_use() {
        // The oldest row's τ is H steps back; its bracket may start 2 steps before that.
        assert!((META.reach_s() - 0.8).abs() < 1e-9);
        // τ = -0.6 between -0.79 (within the reach of 0.8 s) and -0.59, 0.2 s apart.
        let track = [obs(-0.79, [0.1; 4]), obs(-0.59, [0.3; 4])];
        let rows = sample(&track, 0.0, &META, 0.1);
        assert!(
            close(&rows[0], &[0.29, 0.29, 0.29, 0.29, 1.0], 1e-6),
            "{rows:?}"
        );
    }

    #[test]
    fn packing_fills_the_slots_in_order_and_leaves_the_padding_invalid() {
        let a = observed(10.0, 1.0);
        let b: Vec<_> = a
            .iter()
            .map(|o| obs(o.timestamp_s, o.box_norm.map(|v| v * 0.5)))
            .collect();
        let packed = pack(&[&a, &[], &b], 5, 1.0, &META, 0.1);
        assert_eq!(packed.shape(), &[1, 5, 6, ROW]);
        for (slot, track) in [(0, &a[..]), (2, &b[..])] {
            let rows = sample(track, 1.0, &META, 0.1);
            for (h, row) in rows.iter().enumerate() {
                let got: Vec<f32> = (0..ROW).map(|k| packed[[0, slot, h, k]]).collect();
                assert_eq!(got, row.to_vec(), "slot {slot} row {h}");
                assert_eq!(row[4], 1.0);
            }
        }
        for slot in [1, 3, 4] {
            assert!(
                (0..6).all(|h| (0..ROW).all(|k| packed[[0, slot, h, k]] == 0.0)),
                "slot {slot} is not all invalid"
            );
        }
        // More histories than slots: the extra are dropped, not a panic.
        assert_eq!(pack(&[&a, &a], 1, 1.0, &META, 0.1).shape(), &[1, 1, 6, ROW]);
    }

    #[test]
    fn the_frames_at_or_around_each_row_are_picked() {
        let meta = TracksMeta {
            steps: 3,
            step_s: 0.1,
        };
        let at = |times: &[f64], interval: f64| -> Vec<usize> {
            let picked = frames_for_rows(times, 1.0, &meta, interval);
            assert_eq!(picked.len(), times.len());
            (0..times.len()).filter(|&i| picked[i]).collect()
        };
        // 30 fps, target at 1.0 s: τ = 0.7, 0.8, 0.9 are frames 21, 24 and 27 exactly.
        let times: Vec<f64> = (0..30).map(|i| f64::from(i) / 30.0).collect();
        assert_eq!(at(&times, 1.0 / 30.0), [21, 24, 27]);
        // 25 fps: τ = 0.8 is frame 20; 0.7 and 0.9 lie half-way between frames 17 and 18, 22
        // and 23.
        let times: Vec<f64> = (0..25).map(|i| f64::from(i) / 25.0).collect();
        assert_eq!(at(&times, 1.0 / 25.0), [17, 18, 20, 22, 23]);
        // Whatever is picked gives the rows that every frame gives.
        let track: Vec<Observation> = times.iter().map(|&t| obs(t, smooth(t))).collect();
        let picked = frames_for_rows(&times, 1.0, &meta, 1.0 / 25.0);
        let seen: Vec<Observation> = track
            .iter()
            .zip(&picked)
            .filter(|(_, p)| **p)
            .map(|(o, _)| *o)
            .collect();
        assert_eq!(
            sample(&seen, 1.0, &meta, 1.0 / 25.0),
            sample(&track, 1.0, &meta, 1.0 / 25.0)
        );
        // A clip that starts 0.12 s before the target: τ = 0.7 and 0.8 have no frame near them;
        // 0.9 is between 0.88 and 0.92.
        assert_eq!(at(&[0.88, 0.92, 0.96], 0.04), [0, 1]);
        // One that starts 0.01 s after τ = 0.8: within half a frame, that frame is taken.
        assert_eq!(at(&[0.81, 0.86, 0.91, 0.96], 0.05), [0, 1, 2]);
        // The target's own time and later are never picked.
        assert_eq!(at(&[0.95, 1.0, 1.05], 0.1), [0]);
    }

    #[test]
    fn a_nan_never_makes_a_valid_row() {
        let track = [obs(0.8, [f32::NAN, 0.1, 0.2, 0.3]), obs(0.9, [0.1; 4])];
        assert_eq!(box_at(&track, 0.8, 0.1, 0.1), None);
        assert_eq!(box_at(&track, 0.85, 0.1, 0.1), None);
        let track = [obs(f64::NAN, [0.1; 4])];
        assert_eq!(box_at(&track, 0.8, 0.1, 0.1), None);
    }
}
