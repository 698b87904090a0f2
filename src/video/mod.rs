//! Decoding: the last T frames of a clip (video file or frame directory), in display order
//! ([`read_window`]), or every frame one by one ([`open_stream`], for `stream`).
//!
//! INTERFACE (owned by the video helper; keep these signatures stable).
//!
//! # RGB parity with the ffmpeg CLI
//!
//! Video frames are converted to RGB24 by libswscale with `SWS_AREA` (the flag video-rs uses),
//! no resizing, and the input colour matrix and range taken from each decoded frame, as the
//! ffmpeg CLI's scale filter does. The frames returned here are bit-identical to
//!
//! ```text
//! ffmpeg -v error -i CLIP -f rawvideo -pix_fmt rgb24 -sws_flags area -fps_mode passthrough -
//! ```
//!
//! (checked by `tests/frames.rs` on the fixture clips, H.264 yuv420p, and on BT.709 and
//! full-range clips made on the fly). `-fps_mode passthrough` keeps the CLI from dropping or
//! duplicating frames to a constant rate, so its n-th output frame is display index n here.
//!
//! video-rs' own `Decoder` is not used, only its re-export of ffmpeg-next: its packet reader
//! skips demuxer errors (a truncated file would read as a shorter clip), its converter ignores
//! the frame's colour matrix (BT.709 clips would differ from the CLI), and its flush timestamps
//! are garbage.
//!
//! # Frame selection
//!
//! Frames are counted in display order (the decoder's output order, including the frames that
//! come out of its final flush); only a ring of the last T decoded frames is kept, still in YUV,
//! and only those are converted to RGB. By default the clip is decoded from its first frame and
//! the frame count the container reports is never trusted (MKV has none, others can be wrong).
//!
//! Seeking, so that the last window of a long video costs about what a short clip does: when the
//! demuxer's index lists every frame of the stream (as many entries as the container's frame
//! count: MP4/MOV), their timestamps advance by one constant step (constant frame rate) and a
//! keyframe other than the first lies at or before the window, the input is seeked to that
//! keyframe (`avformat_seek_file` on the input itself; video-rs' `seek` only allows ±1 s and its
//! `seek_to_frame` is broken), the decoder is flushed, and decoding goes on from there. A frame's
//! index is then its presentation time on the grid `t0 + index × step` (t0: frame 0's, decoded
//! first). That is trusted only while everything agrees: the first packet is the keyframe's, the
//! keyframe comes out first with an index equal to its position in decode order (a closed GOP),
//! every later frame is the next grid point, and with `Target::Last` the stream ends at the
//! index's count. Anything else (variable frame rate, an open GOP's leading pictures, missing
//! timestamps, a decoding error) falls back to decoding from the start, so indices, times and
//! pixels are always those of a full decode (`tests/frames.rs` holds the two together). Damage
//! before the keyframe then goes unnoticed, as damage after frame K does with `Target::Frame(K)`.
//!
//! [`FrameStream`] runs the same decode loop over the whole clip and hands out each frame once,
//! converted to RGB only when asked ([`FrameStream::next_frame`] vs
//! [`FrameStream::skip_frame`]); its n-th frame is bit-identical to frame n of a window.
//!
//! Decoding is strict: any demuxer or decoder error (a truncated file's incomplete packet or
//! "partial file", an invalid NAL unit) is [`VideoError::Corrupt`], never a silently shorter
//! clip. With `Target::Frame(K)` decoding stops once frame K is out, so damage after that point
//! goes unnoticed, and after a seek so does damage before the keyframe (the frames returned are
//! still the real ones).

mod convert;
mod decode;
mod frame;
mod frame_dir;
mod stream;
mod window;

use std::path::Path;

pub use crate::error::VideoError;
pub(crate) use crate::video::decode::init_ffmpeg;
pub use crate::video::frame::{
    decode_index_pattern, DecodeTrace, Frame, Lookback, RgbView, Target, Window, FRAME_DIR_FPS,
};
pub use crate::video::frame_dir::{count_videos, natural_cmp, VIDEO_EXTENSIONS};
pub use crate::video::stream::{open_stream, Decoded, FrameStream, FramesAhead, Position};

use crate::video::decode::{read_video_file, read_video_file_looking_back};
use crate::video::frame_dir::{read_frame_dir, read_frame_dir_looking_back};
use crate::video::window::io_error;

/// Decode the `frames` frames ending at `target`. Never holds more than `frames` decoded frames.
///
/// `path` is a video file in any container FFmpeg reads, or a directory of PNG/JPEG frames taken
/// in natural file-name order (`frame2.png` before `frame10.png`; other files and dot-files are
/// ignored).
pub fn read_window(
    path: &Path,
    frames: usize,
    target: Target,
    pad_short: bool,
) -> Result<Window, VideoError> {
    read_window_traced(path, frames, target, pad_short).map(|(window, _)| window)
}

/// [`read_window`], and the frames before the target that `lookback` asks for (oldest first; for
/// the history of a model that reads `tracks`): decoded in the same pass, and converted to RGB
/// only where [`Lookback::pick`] says so. A clip with fewer frames before the target gives
/// fewer, not an error; the window's own rules (too short, `pad_short`) are [`read_window`]'s.
pub fn read_window_looking_back(
    path: &Path,
    frames: usize,
    target: Target,
    pad_short: bool,
    lookback: &Lookback<'_>,
) -> Result<(Window, Vec<Frame>), VideoError> {
    if frames == 0 {
        return Err(VideoError::EmptyWindow {
            path: path.to_path_buf(),
        });
    }
    let meta = std::fs::metadata(path).map_err(|e| io_error(path, &e))?;
    if meta.is_dir() {
        read_frame_dir_looking_back(path, frames, target, pad_short, Some(lookback))
    } else if meta.is_file() {
        read_video_file_looking_back(path, meta.len(), frames, target, pad_short, Some(lookback))
            .map(|(window, back, _)| (window, back))
    } else {
        // Refused as `read_window` refuses it.
        read_window(path, frames, target, pad_short).map(|window| (window, Vec::new()))
    }
}

/// [`read_window`], also saying how the frames were decoded.
#[doc(hidden)]
pub fn read_window_traced(
    path: &Path,
    frames: usize,
    target: Target,
    pad_short: bool,
) -> Result<(Window, DecodeTrace), VideoError> {
    if frames == 0 {
        return Err(VideoError::EmptyWindow {
            path: path.to_path_buf(),
        });
    }
    let meta = std::fs::metadata(path).map_err(|e| io_error(path, &e))?;
    if !meta.is_dir() && !meta.is_file() {
        // A FIFO or device reads as size 0 ("empty file") or blocks: say what it is.
        return Err(VideoError::NotAVideo {
            path: path.to_path_buf(),
            reason: "a device, FIFO or socket, not a file".into(),
        });
    }
    if meta.is_dir() {
        let window = read_frame_dir(path, frames, target, pad_short)?;
        let decoded = window.frames.len() as u64;
        let trace = DecodeTrace {
            seeked: false,
            decoded,
        };
        Ok((window, trace))
    } else {
        read_video_file(path, meta.len(), frames, target, pad_short)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_frames_is_refused() {
        assert!(matches!(
            read_window(Path::new("/nonexistent"), 0, Target::Last, false),
            Err(VideoError::EmptyWindow { .. })
        ));
    }

    #[test]
    fn missing_path_is_not_found() {
        assert!(matches!(
            read_window(Path::new("/nonexistent/clip.mp4"), 4, Target::Last, false),
            Err(VideoError::NotFound(_))
        ));
    }
}
