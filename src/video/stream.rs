//! Every frame of a clip once, in order, for `stream`.

use std::path::{Path, PathBuf};

use crate::error::VideoError;
use crate::video::convert::Converter;
use crate::video::decode::VideoDecoder;
use crate::video::frame::{Frame, FRAME_DIR_FPS};
use crate::video::frame_dir::{list_frame_dir, load_image};
use crate::video::window::io_error;

/// The frames of a clip one by one, in display order, each decoded once; nothing is kept
/// behind the caller's back, so memory does not grow with the length of the clip.
///
/// Decoding is the same as [`read_window`](crate::video::read_window)'s (one decode path): the n-th frame here is
/// bit-identical to frame n of a window, index and timestamp included. A frame directory is
/// read one image at a time (all headers are checked when it is opened).
pub struct FrameStream {
    path: PathBuf,
    source: Source,
    converter: Converter,
}

enum Source {
    Video(Box<VideoDecoder>),
    Dir { images: Vec<PathBuf>, next: u64 },
}

/// Where a frame that was skipped (decoded but not converted to RGB) stood.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Position {
    pub index: u64,
    pub timestamp_s: f64,
}

/// Open `path` (a video file or a frame directory, as for [`read_window`](crate::video::read_window)) for streaming.
pub fn open_stream(path: &Path) -> Result<FrameStream, VideoError> {
    let meta = std::fs::metadata(path).map_err(|e| io_error(path, &e))?;
    let source = if meta.is_dir() {
        Source::Dir {
            images: list_frame_dir(path)?,
            next: 0,
        }
    } else {
        Source::Video(Box::new(VideoDecoder::open(path, meta.len())?))
    };
    Ok(FrameStream {
        path: path.to_path_buf(),
        source,
        converter: Converter::default(),
    })
}

impl FrameStream {
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Frames per second: the stream's average (else nominal) rate, 30 where it reports none;
    /// [`FRAME_DIR_FPS`] for a frame directory.
    pub fn fps(&self) -> f64 {
        match &self.source {
            Source::Video(video) => video.fps,
            Source::Dir { .. } => FRAME_DIR_FPS,
        }
    }

    /// How many frames the clip probably has (the container's word; exact for a frame
    /// directory). For progress displays only.
    pub fn frames_hint(&self) -> Option<u64> {
        match &self.source {
            Source::Video(video) => video.frames_hint,
            Source::Dir { images, .. } => Some(images.len() as u64),
        }
    }

    /// Frames handed out (or skipped) so far: the index of the next frame.
    pub fn position(&self) -> u64 {
        match &self.source {
            Source::Video(video) => video.count,
            Source::Dir { next, .. } => *next,
        }
    }

    /// The next frame, RGB; `None` after the last.
    pub fn next_frame(&mut self) -> Result<Option<Frame>, VideoError> {
        match &mut self.source {
            Source::Video(video) => match video.next()? {
                Some(pending) => self.converter.convert(&pending, &self.path).map(Some),
                None => Ok(None),
            },
            Source::Dir { images, next } => {
                let Some(image) = images.get(*next as usize) else {
                    return Ok(None);
                };
                let frame = load_image(image, *next)?;
                *next += 1;
                Ok(Some(frame))
            }
        }
    }

    /// Step over the next frame without converting it to RGB (a video frame is still decoded:
    /// later frames depend on it); `None` after the last.
    pub fn skip_frame(&mut self) -> Result<Option<Position>, VideoError> {
        match &mut self.source {
            Source::Video(video) => Ok(video.next()?.map(|pending| Position {
                index: pending.index,
                timestamp_s: pending.timestamp_s,
            })),
            Source::Dir { images, next } => {
                if *next as usize >= images.len() {
                    return Ok(None);
                }
                let index = *next;
                *next += 1;
                Ok(Some(Position {
                    index,
                    timestamp_s: index as f64 / FRAME_DIR_FPS,
                }))
            }
        }
    }
}
