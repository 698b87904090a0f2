//! Window arithmetic and small pure helpers shared by both sources (video files and frame
//! directories): which frames make a window, a ring of the last T, frame times, and the
//! [`VideoError`]s they report.

use std::collections::VecDeque;
use std::path::Path;

use crate::error::VideoError;
use crate::video::frame::{Frame, Target};

/// Which frames make up a window, given how many frames exist up to and including the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct WindowPlan {
    /// Copies of frame 0 put in front (0 unless padded).
    pub(super) pad: usize,
    /// First real frame index; the window then covers `first..available`.
    pub(super) first: u64,
}

impl WindowPlan {
    /// Display indices of the window's frames, in order (padding shows as repeated 0s).
    #[cfg(test)]
    fn indices(&self, available: u64) -> Vec<u64> {
        std::iter::repeat_n(0, self.pad)
            .chain(self.first..available)
            .collect()
    }
}

/// `available` frames end at the target (the target is index `available - 1`). `Err(())` means
/// too short without padding.
pub(super) fn plan_window(
    available: u64,
    frames: usize,
    pad_short: bool,
) -> Result<WindowPlan, ()> {
    let t = frames as u64;
    if available >= t {
        Ok(WindowPlan {
            pad: 0,
            first: available - t,
        })
    } else if pad_short && available > 0 {
        Ok(WindowPlan {
            pad: (t - available) as usize,
            first: 0,
        })
    } else {
        Err(())
    }
}

/// A fixed-capacity FIFO: pushing onto a full ring drops the oldest item.
#[derive(Debug)]
pub(super) struct Ring<T> {
    capacity: usize,
    items: VecDeque<T>,
}

impl<T> Ring<T> {
    pub(super) fn new(capacity: usize) -> Self {
        Ring {
            capacity,
            items: VecDeque::with_capacity(capacity),
        }
    }

    pub(super) fn push(&mut self, item: T) {
        if self.items.len() == self.capacity {
            self.items.pop_front();
        }
        if self.capacity > 0 {
            self.items.push_back(item);
        }
    }

    pub(super) fn into_vec(self) -> Vec<T> {
        self.items.into()
    }
}

/// Presentation time of a frame: its own timestamp where it is usable (present and after the
/// previous frame's), otherwise one frame period after the previous frame.
pub(super) fn frame_time(own: Option<f64>, previous: Option<f64>, index: u64, fps: f64) -> f64 {
    match (own, previous) {
        (Some(t), Some(p)) if t.is_finite() && t > p => t,
        (Some(t), None) if t.is_finite() => t,
        (_, Some(p)) => p + 1.0 / fps,
        (_, None) => index as f64 / fps,
    }
}

/// A window of `needed` frames that has only `found`; with `--frame K`, K names the cause.
pub(super) fn too_short(path: &Path, found: u64, needed: usize, target: Target) -> VideoError {
    match target {
        Target::Frame(frame) => VideoError::TooShortBeforeFrame {
            path: path.to_path_buf(),
            frame,
            found,
            needed,
        },
        Target::Last => VideoError::TooShort {
            path: path.to_path_buf(),
            found,
            needed,
        },
    }
}

pub(super) fn io_error(path: &Path, e: &std::io::Error) -> VideoError {
    if e.kind() == std::io::ErrorKind::NotFound {
        VideoError::NotFound(path.to_path_buf())
    } else {
        VideoError::Unreadable {
            path: path.to_path_buf(),
            reason: e.to_string(),
        }
    }
}

pub(super) fn not_a_video(path: &Path, reason: impl Into<String>) -> VideoError {
    VideoError::NotAVideo {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

pub(super) fn corrupt(path: &Path, reason: impl Into<String>) -> VideoError {
    VideoError::Corrupt {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Repeat the first frame `pad` times at the front (the copies keep its index and timestamp).
pub(super) fn pad_front(frames: &mut Vec<Frame>, pad: usize) {
    if let Some(first) = frames.first().cloned() {
        frames.splice(0..0, std::iter::repeat_n(first, pad));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_covers_the_last_t_frames() {
        // Target::Last on 30 frames with T = 16: frames 14..=29.
        let plan = plan_window(30, 16, false).unwrap();
        assert_eq!(plan, WindowPlan { pad: 0, first: 14 });
        assert_eq!(plan.indices(30), (14..30).collect::<Vec<_>>());
        // Exactly T frames.
        assert_eq!(
            plan_window(16, 16, false).unwrap().indices(16),
            (0..16).collect::<Vec<_>>()
        );
    }

    #[test]
    fn window_ending_at_frame_k() {
        // Target::Frame(20): 21 frames are available up to the target.
        let plan = plan_window(21, 16, false).unwrap();
        assert_eq!(plan.indices(21), (5..=20).collect::<Vec<_>>());
        // Target::Frame(15) with T = 16 is the first full window.
        assert_eq!(plan_window(16, 16, false).unwrap().first, 0);
    }

    #[test]
    fn short_clips_are_refused_or_padded_with_the_first_frame() {
        assert_eq!(plan_window(10, 16, false), Err(()));
        let plan = plan_window(10, 16, true).unwrap();
        assert_eq!(plan, WindowPlan { pad: 6, first: 0 });
        let mut expected = vec![0; 6];
        expected.extend(0..10);
        assert_eq!(plan.indices(10), expected);
        // Nothing to pad with.
        assert_eq!(plan_window(0, 16, true), Err(()));
        // A one-frame clip padded to T.
        assert_eq!(
            plan_window(1, 4, true).unwrap().indices(1),
            vec![0, 0, 0, 0]
        );
    }

    #[test]
    fn ring_keeps_the_last_items_in_order() {
        let mut ring = Ring::new(3);
        for i in 0..10 {
            ring.push(i);
        }
        assert_eq!(ring.into_vec(), vec![7, 8, 9]);
        let mut ring = Ring::new(5);
        ring.push(1);
        ring.push(2);
        assert_eq!(ring.into_vec(), vec![1, 2]);
        let mut ring = Ring::new(0);
        ring.push(1);
        assert!(ring.into_vec().is_empty());
    }

    #[test]
    fn timestamps_fall_back_to_the_frame_rate() {
        assert_eq!(frame_time(Some(0.5), Some(0.4), 15, 30.0), 0.5);
        assert_eq!(frame_time(Some(0.0), None, 0, 30.0), 0.0);
        // Missing, or not after the previous frame (garbage from a flush): one period later.
        assert!((frame_time(None, Some(1.0), 31, 30.0) - (1.0 + 1.0 / 30.0)).abs() < 1e-12);
        assert!((frame_time(Some(0.2), Some(1.0), 31, 30.0) - (1.0 + 1.0 / 30.0)).abs() < 1e-12);
        assert!((frame_time(None, None, 3, 30.0) - 0.1).abs() < 1e-12);
        assert!((frame_time(Some(f64::NAN), None, 3, 30.0) - 0.1).abs() < 1e-12);
        // The first frame's own time is kept, whatever its index says.
        assert_eq!(frame_time(Some(0.7), None, 3, 30.0), 0.7);
        // A timestamp equal to the previous one is not "after" it: one period on.
        assert!((frame_time(Some(1.0), Some(1.0), 31, 30.0) - (1.0 + 1.0 / 30.0)).abs() < 1e-12);
    }
}
