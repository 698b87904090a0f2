//! Decoding: the last T frames of a clip (video file or frame directory), in display order.
//!
//! INTERFACE (owned by the video helper; keep these signatures stable).

use std::path::{Path, PathBuf};

/// One decoded frame, RGB8, row-major `height × width × 3`.
#[derive(Debug, Clone)]
pub struct Frame {
    /// 0-based index of the frame in display order within the clip.
    pub index: u64,
    /// Presentation time in seconds (for frame directories: index / 30.0? see docs).
    pub timestamp_s: f64,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// Which frame the window ends at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// The last frame of the clip (the paper's online setting).
    Last,
    /// Frame K (0-based, display order).
    Frame(u64),
}

/// The frames fed to the importance model; the last one is the target frame.
#[derive(Debug, Clone)]
pub struct Window {
    /// Exactly `frames` entries after padding; `frames.last()` is the target frame.
    pub frames: Vec<Frame>,
    /// Index of the first real (decoded) frame in the window.
    pub first_index: u64,
    /// True when the clip was shorter than T and the first frame was repeated.
    pub padded: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("{}: no such file or directory", .0.display())]
    NotFound(PathBuf),
    #[error("{}: {reason}", path.display())]
    Unreadable { path: PathBuf, reason: String },
    #[error("{}: not a video or frame directory ({reason})", path.display())]
    NotAVideo { path: PathBuf, reason: String },
    #[error("{}: corrupt or truncated video ({reason})", path.display())]
    Corrupt { path: PathBuf, reason: String },
    #[error("{}: only {found} frames, need {needed} (use --pad-short to repeat the first frame)", path.display())]
    TooShort { path: PathBuf, found: u64, needed: usize },
    #[error("{}: --frame {requested} is past the last frame (the clip has {total} frames)", path.display())]
    FrameOutOfRange { path: PathBuf, requested: u64, total: u64 },
}

/// Decode the `frames` frames ending at `target`. Never holds more than `frames` decoded frames.
pub fn read_window(
    path: &Path,
    frames: usize,
    target: Target,
    pad_short: bool,
) -> Result<Window, VideoError> {
    let _ = (frames, target, pad_short);
    Err(VideoError::NotAVideo {
        path: path.to_path_buf(),
        reason: "decoder not implemented yet".into(),
    })
}
