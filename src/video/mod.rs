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

use std::cmp::Ordering;
use std::collections::{BTreeMap, VecDeque};
use std::ffi::c_int;
use std::path::{Path, PathBuf};
use std::sync::Once;

use video_rs::ffmpeg;

use ffmpeg::codec::threading;
use ffmpeg::software::scaling::{Context as Scaler, Flags as ScalerFlags};
use ffmpeg::util::format::Pixel;
use ffmpeg::util::frame::Video as YuvFrame;

/// Frame rate assumed for frame directories: `timestamp_s = index / FRAME_DIR_FPS`.
pub const FRAME_DIR_FPS: f64 = 30.0;

/// Frame rate assumed for a video whose stream reports none (only used for missing timestamps).
const FALLBACK_FPS: f64 = 30.0;

/// File extensions (lower case) read from a frame directory.
const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// One decoded frame, RGB8, row-major `height × width × 3`.
#[derive(Debug, Clone)]
pub struct Frame {
    /// 0-based index of the frame in display order within the clip.
    pub index: u64,
    /// Presentation time in seconds, relative to the start of the stream. Where a frame has no
    /// usable timestamp it is derived from the frame rate. Frame directories are assumed to be
    /// [`FRAME_DIR_FPS`] (30) frames per second: `index / 30.0`.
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
    TooShort {
        path: PathBuf,
        found: u64,
        needed: usize,
    },
    #[error("{}: --frame {requested} is past the last frame (the clip has {total} frames)", path.display())]
    FrameOutOfRange {
        path: PathBuf,
        requested: u64,
        total: u64,
    },
    /// `stream`: the clip ends before the first full window.
    #[error("{}: only {found} frames, need {needed} for one window", path.display())]
    TooShortForStream {
        path: PathBuf,
        found: u64,
        needed: usize,
    },
    /// `stream`: no target frame (k = T−1 + j·S) has its timestamp in the `--start/--end` range.
    #[error("{}: no target frame {range} (the last frame read, {last_index}, is at {last_s:.3} s)", path.display())]
    NoTargetInRange {
        path: PathBuf,
        /// E.g. `between 5 s and 6 s`.
        range: String,
        last_index: u64,
        last_s: f64,
    },
    /// A caller bug rather than bad input: a window of 0 frames has no target frame.
    #[error("{}: a window of 0 frames was requested", path.display())]
    EmptyWindow { path: PathBuf },
}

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

/// How [`read_window`] got its frames (for tests and benchmarks).
#[doc(hidden)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecodeTrace {
    /// Decoding restarted at a keyframe before the window instead of at the first frame.
    pub seeked: bool,
    /// Pictures that came out of the decoder (frames read from a frame directory).
    pub decoded: u64,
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

/// Reads back the frame index drawn into the `index.*` fixture clips and frame directory by
/// `scripts/make_clips.sh`: 8 bits, LSB first, in 40×40 blocks along the top (white = 1), with
/// the inverted bits in the row of blocks below. `None` when the pattern is not legible.
#[doc(hidden)]
pub fn decode_index_pattern(frame: &Frame) -> Option<u64> {
    const BLOCK: u32 = 40;
    const BITS: u32 = 8;
    if frame.width < BLOCK * BITS
        || frame.height < 2 * BLOCK
        || frame.rgb.len() < frame.width as usize * frame.height as usize * 3
    {
        return None;
    }
    // Mean over the central 20×20 pixels of a block, all channels: robust to compression noise.
    let mean = |bx: u32, by: u32| -> f64 {
        let mut sum = 0u64;
        for y in by * BLOCK + 10..by * BLOCK + 30 {
            let row = (y * frame.width * 3) as usize;
            let from = row + ((bx * BLOCK + 10) * 3) as usize;
            let to = row + ((bx * BLOCK + 30) * 3) as usize;
            sum += frame.rgb[from..to]
                .iter()
                .map(|&v| u64::from(v))
                .sum::<u64>();
        }
        sum as f64 / (20.0 * 20.0 * 3.0)
    };
    let mut index = 0u64;
    for bit in 0..BITS {
        let (value, inverse) = (mean(bit, 0), mean(bit, 1));
        if (value - inverse).abs() < 100.0 {
            return None;
        }
        if value > inverse {
            index |= 1 << bit;
        }
    }
    Some(index)
}

// ---------------------------------------------------------------------------------------------
// Window arithmetic and small pure helpers.

/// Which frames make up a window, given how many frames exist up to and including the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct WindowPlan {
    /// Copies of frame 0 put in front (0 unless padded).
    pad: usize,
    /// First real frame index; the window then covers `first..available`.
    first: u64,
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
fn plan_window(available: u64, frames: usize, pad_short: bool) -> Result<WindowPlan, ()> {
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
struct Ring<T> {
    capacity: usize,
    items: VecDeque<T>,
}

impl<T> Ring<T> {
    fn new(capacity: usize) -> Self {
        Ring {
            capacity,
            items: VecDeque::with_capacity(capacity),
        }
    }

    fn push(&mut self, item: T) {
        if self.items.len() == self.capacity {
            self.items.pop_front();
        }
        if self.capacity > 0 {
            self.items.push_back(item);
        }
    }

    fn into_vec(self) -> Vec<T> {
        self.items.into()
    }
}

/// Natural order of file names: runs of digits compare by numeric value (`frame2` < `frame10`),
/// everything else byte-wise; ties (`01` vs `1`) fall back to plain byte order.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (mut x, mut y) = (a.as_bytes(), b.as_bytes());
    loop {
        match (x.first(), y.first()) {
            (None, None) => return a.cmp(b),
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(cx), Some(cy)) if cx.is_ascii_digit() && cy.is_ascii_digit() => {
                let (nx, rx) = split_digits(x);
                let (ny, ry) = split_digits(y);
                // Compare numbers of any length without parsing: strip leading zeros, then the
                // longer number is larger, then digit by digit.
                let (nx, ny) = (trim_zeros(nx), trim_zeros(ny));
                let ord = nx.len().cmp(&ny.len()).then_with(|| nx.cmp(ny));
                if ord != Ordering::Equal {
                    return ord;
                }
                (x, y) = (rx, ry);
            }
            (Some(cx), Some(cy)) => {
                if cx != cy {
                    return cx.cmp(cy);
                }
                (x, y) = (&x[1..], &y[1..]);
            }
        }
    }
}

fn split_digits(s: &[u8]) -> (&[u8], &[u8]) {
    let n = s.iter().take_while(|c| c.is_ascii_digit()).count();
    s.split_at(n)
}

fn trim_zeros(s: &[u8]) -> &[u8] {
    let n = s.iter().take_while(|&&c| c == b'0').count();
    &s[n..]
}

/// Presentation time of a frame: its own timestamp where it is usable (present and after the
/// previous frame's), otherwise one frame period after the previous frame.
fn frame_time(own: Option<f64>, previous: Option<f64>, index: u64, fps: f64) -> f64 {
    match (own, previous) {
        (Some(t), Some(p)) if t.is_finite() && t > p => t,
        (Some(t), None) if t.is_finite() => t,
        (_, Some(p)) => p + 1.0 / fps,
        (_, None) => index as f64 / fps,
    }
}

fn too_short(path: &Path, found: u64, needed: usize) -> VideoError {
    VideoError::TooShort {
        path: path.to_path_buf(),
        found,
        needed,
    }
}

fn io_error(path: &Path, e: &std::io::Error) -> VideoError {
    if e.kind() == std::io::ErrorKind::NotFound {
        VideoError::NotFound(path.to_path_buf())
    } else {
        VideoError::Unreadable {
            path: path.to_path_buf(),
            reason: e.to_string(),
        }
    }
}

fn not_a_video(path: &Path, reason: impl Into<String>) -> VideoError {
    VideoError::NotAVideo {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn corrupt(path: &Path, reason: impl Into<String>) -> VideoError {
    VideoError::Corrupt {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

// ---------------------------------------------------------------------------------------------
// Frame directories.

fn read_frame_dir(
    dir: &Path,
    frames: usize,
    target: Target,
    pad_short: bool,
) -> Result<Window, VideoError> {
    let images = list_frame_dir(dir)?;
    let total = images.len() as u64;

    let available = match target {
        Target::Last => total,
        Target::Frame(k) if k < total => k + 1,
        Target::Frame(k) => {
            return Err(VideoError::FrameOutOfRange {
                path: dir.to_path_buf(),
                requested: k,
                total,
            })
        }
    };
    let plan = plan_window(available, frames, pad_short)
        .map_err(|()| too_short(dir, available, frames))?;

    let mut out = Vec::with_capacity(frames);
    for index in plan.first..available {
        out.push(load_image(&images[index as usize], index)?);
    }
    pad_front(&mut out, plan.pad);
    Ok(Window {
        frames: out,
        first_index: plan.first,
        padded: plan.pad > 0,
    })
}

/// The images of a frame directory in natural file-name order, every one's header read and all
/// of one size (every frame of a clip must have one size, not just those in a window).
fn list_frame_dir(dir: &Path) -> Result<Vec<PathBuf>, VideoError> {
    let entries = std::fs::read_dir(dir).map_err(|e| io_error(dir, &e))?;
    let mut images: Vec<(String, PathBuf)> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| io_error(dir, &e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let path = entry.path();
        let is_image = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()));
        // Dot-files (e.g. macOS `._frame1.png`) are metadata, not frames.
        if is_image && !name.starts_with('.') && path.is_file() {
            images.push((name, path));
        }
    }
    if images.is_empty() {
        return Err(not_a_video(dir, "no png/jpg images in the directory"));
    }
    images.sort_by(|a, b| natural_cmp(&a.0, &b.0));

    // Headers only.
    let mut size = None;
    for (_, path) in &images {
        let dims = image::ImageReader::open(path)
            .map_err(|e| io_error(path, &e))?
            .with_guessed_format()
            .map_err(|e| io_error(path, &e))?
            .into_dimensions()
            .map_err(|e| corrupt(path, format!("cannot read image header: {e}")))?;
        match size {
            None => size = Some(dims),
            Some(first) if first != dims => {
                return Err(not_a_video(
                    path,
                    format!(
                        "frame is {}x{}, earlier frames are {}x{}",
                        dims.0, dims.1, first.0, first.1
                    ),
                ));
            }
            Some(_) => {}
        }
    }
    Ok(images.into_iter().map(|(_, path)| path).collect())
}

fn load_image(path: &Path, index: u64) -> Result<Frame, VideoError> {
    let img = image::ImageReader::open(path)
        .map_err(|e| io_error(path, &e))?
        .with_guessed_format()
        .map_err(|e| io_error(path, &e))?
        .decode()
        .map_err(|e| corrupt(path, format!("cannot decode image: {e}")))?
        .to_rgb8();
    Ok(Frame {
        index,
        timestamp_s: index as f64 / FRAME_DIR_FPS,
        width: img.width(),
        height: img.height(),
        rgb: img.into_raw(),
    })
}

/// Repeat the first frame `pad` times at the front (the copies keep its index and timestamp).
fn pad_front(frames: &mut Vec<Frame>, pad: usize) {
    if let Some(first) = frames.first().cloned() {
        frames.splice(0..0, std::iter::repeat_n(first, pad));
    }
}

// ---------------------------------------------------------------------------------------------
// Video files.

/// FFmpeg's one-time set-up, quiet logging included (also for `render`).
pub(crate) fn init_ffmpeg() {
    static INIT: Once = Once::new();
    INIT.call_once(|| {
        // Nothing in ffmpeg-next's init can fail on FFmpeg 5+; an error would surface again when
        // the file is opened.
        let _ = ffmpeg::init();
        // The CLI prints one-line errors of its own; FFmpeg's log lines would only be noise.
        ffmpeg::util::log::set_level(ffmpeg::util::log::Level::Quiet);
    });
}

/// A decoded frame, still in the decoder's pixel format (what `read_window`'s ring keeps).
struct Pending {
    index: u64,
    timestamp_s: f64,
    yuv: YuvFrame,
}

fn read_video_file(
    path: &Path,
    size: u64,
    frames: usize,
    target: Target,
    pad_short: bool,
) -> Result<(Window, DecodeTrace), VideoError> {
    let mut decoder = VideoDecoder::open(path, size)?;
    let mut wasted = 0;
    let mut found = None;
    if let Some(plan) = decoder.seek_plan(frames, target) {
        found = decoder.decode_seeked(plan, frames, target);
        if found.is_none() {
            // Something did not add up: start over and count every frame.
            wasted = decoder.pictures;
            decoder = VideoDecoder::open(path, size)?;
        }
    }
    let seeked = found.is_some();
    let (ring, count) = match found {
        Some(found) => found,
        None => decode_from_start(&mut decoder, path, frames, target)?,
    };
    let trace = DecodeTrace {
        seeked,
        decoded: wasted + decoder.pictures,
    };
    // `count` frames end at the target (decoding stopped right after frame K).
    let plan =
        plan_window(count, frames, pad_short).map_err(|()| too_short(path, count, frames))?;

    let mut converter = Converter::default();
    let mut out: Vec<Frame> = Vec::with_capacity(frames);
    for pending in ring.into_vec() {
        out.push(converter.convert(&pending, path)?);
    }
    debug_assert_eq!(out.first().map(|f| f.index), Some(plan.first));
    pad_front(&mut out, plan.pad);
    let window = Window {
        frames: out,
        first_index: plan.first,
        padded: plan.pad > 0,
    };
    Ok((window, trace))
}

/// Decode from the first frame, keeping the last `frames` frames up to the target; also the
/// number of frames up to and including the target.
fn decode_from_start(
    decoder: &mut VideoDecoder,
    path: &Path,
    frames: usize,
    target: Target,
) -> Result<(Ring<Pending>, u64), VideoError> {
    let stop_at = match target {
        Target::Last => None,
        Target::Frame(k) => Some(k),
    };
    let mut ring = Ring::new(frames);
    while let Some(pending) = decoder.next()? {
        let index = pending.index;
        ring.push(pending);
        if stop_at == Some(index) {
            break;
        }
    }
    let count = decoder.count;
    if let Some(k) = stop_at {
        if count <= k {
            return Err(VideoError::FrameOutOfRange {
                path: path.to_path_buf(),
                requested: k,
                total: count,
            });
        }
    }
    Ok((ring, count))
}

/// Where [`VideoDecoder::decode_seeked`] restarts, read from the demuxer's index.
#[derive(Debug, Clone, PartialEq, Eq)]
struct SeekPlan {
    /// The last keyframe at or before the window's first frame: its position in decode order,
    /// with a closed GOP also its display index.
    keyframe: u64,
    /// Every keyframe up to it: decode timestamp in the index (stream time base) and position.
    keyframes: BTreeMap<i64, u64>,
    /// The one timestamp step between consecutive frames, stream time base.
    step: i64,
    /// Frames in the stream, by the index.
    total: u64,
}

/// The seek plan for a window ending at `target`, from the index entries' `(timestamp, flags)`
/// in decode order, and the container's frame count. `None` (decode from the start) unless
/// the index lists every frame (as many entries as the container counts), none is to be
/// discarded, the timestamps advance by one constant step (constant frame rate), and a
/// keyframe other than the first lies at or before the window's first frame.
fn plan_seek(
    entries: &[(i64, c_int)],
    container_frames: i64,
    frames: usize,
    target: Target,
) -> Option<SeekPlan> {
    let total = u64::try_from(container_frames).ok().filter(|&n| n > 0)?;
    if entries.len() as u64 != total {
        return None;
    }
    let last = match target {
        Target::Last => total - 1,
        Target::Frame(k) if k < total => k,
        // Past the end by the index: let the full decode say how many frames there are.
        Target::Frame(_) => return None,
    };
    let start = (last + 1).checked_sub(frames as u64)?;
    let mut step = None;
    let mut keyframes = BTreeMap::new();
    for (i, pair) in entries.iter().enumerate() {
        let (ts, flags) = *pair;
        if flags & ffmpeg::ffi::AVINDEX_DISCARD_FRAME != 0 {
            return None;
        }
        if i > 0 {
            let d = ts.checked_sub(entries[i - 1].0)?;
            if d <= 0 || *step.get_or_insert(d) != d {
                return None;
            }
        }
        if flags & ffmpeg::ffi::AVINDEX_KEYFRAME != 0 && i as u64 <= start {
            keyframes.insert(ts, i as u64);
        }
    }
    let keyframe = keyframes.values().copied().max().filter(|&k| k > 0)?;
    Some(SeekPlan {
        keyframe,
        keyframes,
        step: step?,
        total,
    })
}

/// The one decode loop, shared by [`read_window`] and [`FrameStream`]: demuxes the best video
/// stream, decodes strictly and hands out the frames one by one in display order (the decoder's
/// output order, the frames of its final flush included), each with its index and time.
struct VideoDecoder {
    path: PathBuf,
    input: ffmpeg::format::context::Input,
    stream_index: usize,
    decoder: ffmpeg::decoder::Video,
    /// Frames handed out so far; the next frame's display index.
    count: u64,
    /// Timestamps are relative to this (the stream's start time, else the first frame's).
    first_pts: Option<i64>,
    previous_s: Option<f64>,
    time_base: f64,
    fps: f64,
    /// The container's idea of the frame count (progress display only; never trusted).
    frames_hint: Option<u64>,
    /// The demuxer is at its end and the decoder has been told.
    eof_sent: bool,
    /// The decoder is drained: no frame will come any more.
    finished: bool,
    /// Pictures received from the decoder, over seeks.
    pictures: u64,
    /// After a seek: the decode timestamp of the first video packet sent (`Some(None)`: it had
    /// none); `None` until one is sent.
    dts_after_seek: Option<Option<i64>>,
    seeking: bool,
}

impl VideoDecoder {
    fn open(path: &Path, size: u64) -> Result<VideoDecoder, VideoError> {
        if size == 0 {
            return Err(not_a_video(path, "empty file"));
        }
        // ffmpeg-next panics on paths that are not UTF-8.
        let Some(path_str) = path.to_str() else {
            return Err(VideoError::Unreadable {
                path: path.to_path_buf(),
                reason: "path is not valid UTF-8".into(),
            });
        };
        // Open it ourselves first so that permission problems read as such, not as "not a video".
        std::fs::File::open(path).map_err(|e| io_error(path, &e))?;
        init_ffmpeg();

        let input =
            ffmpeg::format::input(&path_str).map_err(|e| not_a_video(path, e.to_string()))?;
        let stream = input
            .streams()
            .best(ffmpeg::media::Type::Video)
            .ok_or_else(|| not_a_video(path, "no video stream"))?;
        let stream_index = stream.index();
        let time_base = f64::from(stream.time_base());
        let start = match stream.start_time() {
            ffmpeg::ffi::AV_NOPTS_VALUE => None,
            t => Some(t),
        };
        let fps = [stream.avg_frame_rate(), stream.rate()]
            .into_iter()
            .map(f64::from)
            .find(|r| r.is_finite() && *r > 0.0)
            .unwrap_or(FALLBACK_FPS);
        let frames_hint = frames_hint(
            stream.frames(),
            stream.duration() as f64 * time_base,
            input.duration() as f64 / f64::from(ffmpeg::ffi::AV_TIME_BASE),
            fps,
        );
        let mut context = ffmpeg::codec::Context::from_parameters(stream.parameters())
            .map_err(|e| not_a_video(path, format!("cannot set up the decoder: {e}")))?;
        context.set_threading(threading::Config {
            kind: threading::Type::Frame,
            count: 0,
            ..Default::default()
        });
        let decoder = context.decoder().video().map_err(|e| {
            not_a_video(
                path,
                format!("cannot open a decoder for the video stream: {e}"),
            )
        })?;
        Ok(VideoDecoder {
            path: path.to_path_buf(),
            input,
            stream_index,
            decoder,
            count: 0,
            first_pts: start,
            previous_s: None,
            time_base,
            fps,
            frames_hint,
            eof_sent: false,
            finished: false,
            pictures: 0,
            dts_after_seek: None,
            seeking: false,
        })
    }

    /// Where to seek for the window ending at `target` ([`plan_seek`] on this stream's index).
    fn seek_plan(&self, frames: usize, target: Target) -> Option<SeekPlan> {
        let stream = self.input.stream(self.stream_index)?;
        let container_frames = stream.frames();
        if container_frames <= 0 {
            return None;
        }
        // SAFETY: the stream belongs to `self.input`, alive for this call; the index functions
        // only read the demuxer's index (the pointer is `*mut` in the C signature only).
        let st = unsafe { stream.as_ptr() }.cast_mut();
        let count = unsafe { ffmpeg::ffi::avformat_index_get_entries_count(st) };
        let mut entries = Vec::with_capacity(usize::try_from(count).ok()?);
        for i in 0..count {
            // SAFETY: `i` is below the entry count; the entry is copied out at once.
            let entry = unsafe { ffmpeg::ffi::avformat_index_get_entry(st, i).as_ref() }?;
            entries.push((entry.timestamp, entry.flags()));
        }
        plan_seek(&entries, container_frames, frames, target)
    }

    /// Decode the window ending at `target` from the plan's keyframe on: the ring of its last
    /// `frames` frames and the frame count up to the target, exactly as [`decode_from_start`]
    /// would give them. `None` when anything does not add up, so the caller decodes from the
    /// start instead: the seek must land on one of the plan's keyframes (by the first packet's
    /// decode timestamp), frame 0 and every frame after the seek must carry a presentation time
    /// on the grid `t0 + index × step`, the first frame out must be that keyframe with its index
    /// (by its time) equal to its position in decode order (a closed GOP), the indices must run
    /// on from it without a gap, and for `Target::Last` the stream must end at the index's
    /// frame count. Decoding errors also mean `None`; the full decode then reports them as
    /// usual.
    fn decode_seeked(
        &mut self,
        plan: SeekPlan,
        frames: usize,
        target: Target,
    ) -> Option<(Ring<Pending>, u64)> {
        // Frame 0's time anchors the grid; stamping it also fixes the time base as a full decode
        // does.
        let first = self.next_picture().ok()??;
        let t0 = first.pts()?;
        if first.timestamp() != Some(t0) {
            return None;
        }
        self.stamp(first);

        // The keyframe's presentation time if the GOP is closed (mov's seek takes a
        // presentation time; where it lands is checked below either way).
        let ts = i64::try_from(plan.keyframe)
            .ok()?
            .checked_mul(plan.step)?
            .checked_add(t0)?;
        // SAFETY: a valid, open input context; the stream index is its video stream's.
        let ret = unsafe {
            ffmpeg::ffi::avformat_seek_file(
                self.input.as_mut_ptr(),
                c_int::try_from(self.stream_index).ok()?,
                i64::MIN,
                ts,
                ts,
                0,
            )
        };
        if ret < 0 {
            return None;
        }
        self.decoder.flush();
        self.eof_sent = false;
        self.finished = false;
        self.previous_s = None;
        self.dts_after_seek = None;
        self.seeking = true;

        let stop_at = match target {
            Target::Last => None,
            Target::Frame(k) => Some(k),
        };
        let mut ring = Ring::new(frames);
        let mut expected = None;
        while let Some(yuv) = self.next_picture().ok()? {
            let pts = yuv.pts()?;
            if yuv.timestamp() != Some(pts) {
                return None;
            }
            let offset = pts.checked_sub(t0)?;
            if offset % plan.step != 0 {
                return None;
            }
            let index = u64::try_from(offset / plan.step).ok()?;
            let landed = match expected {
                Some(e) if e == index => false,
                Some(_) => return None,
                None => true,
            };
            if landed {
                let at = plan.keyframes.get(&(*self.dts_after_seek.as_ref()?)?)?;
                if !yuv.is_key() || *at != index {
                    return None;
                }
            }
            self.count = index;
            let expected = expected.insert(index + 1);
            ring.push(self.stamp(yuv));
            if stop_at == Some(index) {
                return Some((ring, *expected));
            }
        }
        (stop_at.is_none() && expected == Some(plan.total)).then_some((ring, plan.total))
    }

    /// The next frame in display order; `None` after the last. A clip of which no frame can be
    /// decoded is [`VideoError::Corrupt`].
    fn next(&mut self) -> Result<Option<Pending>, VideoError> {
        Ok(self.next_picture()?.map(|yuv| self.stamp(yuv)))
    }

    /// The decoder's next picture, not yet given an index.
    fn next_picture(&mut self) -> Result<Option<YuvFrame>, VideoError> {
        loop {
            if self.finished {
                return Ok(None);
            }
            let mut yuv = YuvFrame::empty();
            match self.decoder.receive_frame(&mut yuv) {
                Ok(()) => {
                    self.pictures += 1;
                    return Ok(Some(yuv));
                }
                Err(ffmpeg::Error::Eof) => return self.finish(),
                Err(ffmpeg::Error::Other { errno }) if errno == ffmpeg::util::error::EAGAIN => {}
                Err(e) => {
                    return Err(corrupt(
                        &self.path,
                        format!("decoding failed after {} frames: {e}", self.count),
                    ))
                }
            }
            if self.eof_sent {
                // A drained decoder answers Eof; never wait on one that says "again" after EOF.
                return self.finish();
            }
            self.feed()?;
        }
    }

    fn finish<T>(&mut self) -> Result<Option<T>, VideoError> {
        self.finished = true;
        if self.count == 0 {
            return Err(corrupt(&self.path, "no frame could be decoded"));
        }
        Ok(None)
    }

    /// Send the decoder the next packet of the video stream, or EOF (flush) at the end.
    fn feed(&mut self) -> Result<(), VideoError> {
        loop {
            let mut packet = ffmpeg::Packet::empty();
            match packet.read(&mut self.input) {
                Ok(()) => {}
                Err(ffmpeg::Error::Eof) => {
                    // Flush: with B-frames the last frames in display order only come out now.
                    self.decoder.send_eof().map_err(|e| {
                        corrupt(&self.path, format!("flushing the decoder failed: {e}"))
                    })?;
                    self.eof_sent = true;
                    return Ok(());
                }
                Err(e) => {
                    return Err(corrupt(
                        &self.path,
                        format!("demuxing failed after {} frames: {e}", self.count),
                    ))
                }
            }
            if packet.stream() != self.stream_index {
                continue;
            }
            if self.seeking && self.dts_after_seek.is_none() {
                self.dts_after_seek = Some(packet.dts());
            }
            if packet.is_corrupt() {
                // What the mov demuxer gives for a sample cut off by the end of the file.
                return Err(corrupt(
                    &self.path,
                    format!("incomplete packet after {} frames", self.count),
                ));
            }
            return self.decoder.send_packet(&packet).map_err(|e| {
                corrupt(
                    &self.path,
                    format!("decoding failed after {} frames: {e}", self.count),
                )
            });
        }
    }

    /// Give a decoded frame its display index and presentation time.
    fn stamp(&mut self, yuv: YuvFrame) -> Pending {
        let index = self.count;
        self.count += 1;
        // best_effort_timestamp: the pts, or FFmpeg's guess where the pts is missing.
        // A garbage timestamp far from the base must not overflow.
        let own = yuv.timestamp().and_then(|ts| {
            let base = *self.first_pts.get_or_insert(ts);
            ts.checked_sub(base).map(|d| d as f64 * self.time_base)
        });
        let timestamp_s = frame_time(own, self.previous_s, index, self.fps);
        self.previous_s = Some(timestamp_s);
        Pending {
            index,
            timestamp_s,
            yuv,
        }
    }
}

/// A frame count for a progress display: the container's count, else its duration times the
/// frame rate. `None` when neither says anything plausible.
fn frames_hint(frames: i64, stream_s: f64, container_s: f64, fps: f64) -> Option<u64> {
    if frames > 0 {
        return Some(frames as u64);
    }
    [stream_s, container_s]
        .into_iter()
        .find(|s| s.is_finite() && *s > 0.0)
        .map(|s| (s * fps).round() as u64)
        .filter(|&n| n > 0)
}

// ---------------------------------------------------------------------------------------------
// Streaming: every frame once, in order.

/// The frames of a clip one by one, in display order, each decoded once; nothing is kept
/// behind the caller's back, so memory does not grow with the length of the clip.
///
/// Decoding is the same as [`read_window`]'s (one decode path): the n-th frame here is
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

/// Open `path` (a video file or a frame directory, as for [`read_window`]) for streaming.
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

/// YUV (or whatever the decoder gives) to RGB24, with a scaler reused while the input stays
/// the same.
#[derive(Default)]
struct Converter {
    scaler: Option<(ScalerKey, Scaler)>,
    /// The size of the first frame converted: every later one must have it too.
    size: Option<(u32, u32)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ScalerKey {
    format: Pixel,
    width: u32,
    height: u32,
    space: ffmpeg::util::color::Space,
    range: ffmpeg::util::color::Range,
}

impl Converter {
    fn convert(&mut self, pending: &Pending, path: &Path) -> Result<Frame, VideoError> {
        let yuv = &pending.yuv;
        let key = ScalerKey {
            format: yuv.format(),
            width: yuv.width(),
            height: yuv.height(),
            space: yuv.color_space(),
            range: yuv.color_range(),
        };
        if key.format == Pixel::None || key.width == 0 || key.height == 0 {
            return Err(corrupt(
                path,
                format!("frame {} has no picture", pending.index),
            ));
        }
        match self.size {
            None => self.size = Some((key.width, key.height)),
            Some((w, h)) if (w, h) != (key.width, key.height) => {
                return Err(corrupt(
                    path,
                    format!(
                        "frame size changes from {w}x{h} to {}x{} at frame {}",
                        key.width, key.height, pending.index
                    ),
                ));
            }
            Some(_) => {}
        }
        let scaler = match &mut self.scaler {
            Some((k, scaler)) if *k == key => scaler,
            slot => &mut slot.insert((key, new_scaler(key, path)?)).1,
        };
        let mut rgb = YuvFrame::empty();
        scaler.run(yuv, &mut rgb).map_err(|e| {
            corrupt(
                path,
                format!("cannot convert frame {} to RGB: {e}", pending.index),
            )
        })?;
        let (width, height) = (key.width as usize, key.height as usize);
        let stride = rgb.stride(0);
        let data = rgb.data(0);
        let row = width * 3;
        if stride < row || data.len() < stride * (height - 1) + row {
            return Err(corrupt(
                path,
                format!("frame {}: RGB conversion gave a short image", pending.index),
            ));
        }
        let mut out = Vec::with_capacity(row * height);
        for y in 0..height {
            out.extend_from_slice(&data[y * stride..y * stride + row]);
        }
        Ok(Frame {
            index: pending.index,
            timestamp_s: pending.timestamp_s,
            width: key.width,
            height: key.height,
            rgb: out,
        })
    }
}

/// A same-size scaler to RGB24 set up as the ffmpeg CLI's scale filter sets up its own, so that
/// `-sws_flags area` reproduces our pixels: `SWS_AREA`, the frame's colour matrix (BT.601 when
/// unspecified) and the frame's range where it says one.
fn new_scaler(key: ScalerKey, path: &Path) -> Result<Scaler, VideoError> {
    let mut scaler = Scaler::get(
        key.format,
        key.width,
        key.height,
        Pixel::RGB24,
        key.width,
        key.height,
        ScalerFlags::AREA,
    )
    .map_err(|e| {
        not_a_video(
            path,
            format!("cannot convert pixel format {:?} to RGB: {e}", key.format),
        )
    })?;

    let space: ffmpeg::ffi::AVColorSpace = key.space.into();
    let mut space = space as c_int;
    // As vf_scale's parse_yuv_type: unspecified or unknown matrices fall back to BT.601.
    if !(1..=10).contains(&space) || space == 8 {
        space = ffmpeg::ffi::AVColorSpace::AVCOL_SPC_BT470BG as c_int;
    }
    // SAFETY: the scaler pointer is valid for the scaler's lifetime; the out-pointers point to
    // locals; sws_getCoefficients returns a pointer to a static table.
    unsafe {
        let ctx = scaler.as_mut_ptr();
        let mut inv_table: *mut c_int = std::ptr::null_mut();
        let mut table: *mut c_int = std::ptr::null_mut();
        let (mut src_range, mut dst_range) = (0, 0);
        let (mut brightness, mut contrast, mut saturation) = (0, 0, 0);
        let got = ffmpeg::ffi::sws_getColorspaceDetails(
            ctx,
            &mut inv_table,
            &mut src_range,
            &mut table,
            &mut dst_range,
            &mut brightness,
            &mut contrast,
            &mut saturation,
        );
        if got >= 0 {
            let coefficients = ffmpeg::ffi::sws_getCoefficients(space);
            match key.range {
                ffmpeg::util::color::Range::JPEG => src_range = 1,
                ffmpeg::util::color::Range::MPEG => src_range = 0,
                _ => {}
            }
            ffmpeg::ffi::sws_setColorspaceDetails(
                ctx,
                coefficients,
                src_range,
                coefficients,
                dst_range,
                brightness,
                contrast,
                saturation,
            );
        }
    }
    Ok(scaler)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_sort_orders_numbers_by_value() {
        let mut names = vec![
            "frame_10.png",
            "frame_2.png",
            "frame_1.png",
            "frame_100.png",
            "frame_20.png",
            "frame_02.png",
            "a.png",
        ];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            vec![
                "a.png",
                "frame_1.png",
                "frame_02.png",
                "frame_2.png",
                "frame_10.png",
                "frame_20.png",
                "frame_100.png",
            ]
        );
    }

    #[test]
    fn natural_sort_handles_huge_numbers_and_prefixes() {
        assert_eq!(
            natural_cmp("x99999999999999999999999", "x100000000000000000000000"),
            Ordering::Less
        );
        assert_eq!(natural_cmp("img", "img1"), Ordering::Less);
        assert_eq!(natural_cmp("2b", "10a"), Ordering::Less);
        assert_eq!(natural_cmp("a2", "a2"), Ordering::Equal);
        assert_eq!(natural_cmp("", ""), Ordering::Equal);
    }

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
    }

    #[test]
    fn index_pattern_round_trips() {
        let (w, h) = (320u32, 180u32);
        for index in [0u64, 1, 37, 200, 255] {
            let mut rgb = vec![90u8; (w * h * 3) as usize];
            for bit in 0..8u32 {
                let on = (index >> bit) & 1 == 1;
                for y in 0..80u32 {
                    let white = (y < 40) == on;
                    for x in bit * 40..bit * 40 + 40 {
                        let i = ((y * w + x) * 3) as usize;
                        rgb[i..i + 3].fill(if white { 235 } else { 16 });
                    }
                }
            }
            let frame = Frame {
                index,
                timestamp_s: 0.0,
                width: w,
                height: h,
                rgb,
            };
            assert_eq!(decode_index_pattern(&frame), Some(index));
        }
        let flat = Frame {
            index: 0,
            timestamp_s: 0.0,
            width: w,
            height: h,
            rgb: vec![128; (w * h * 3) as usize],
        };
        assert_eq!(decode_index_pattern(&flat), None);
    }

    #[test]
    fn frame_count_hint_prefers_the_container_count() {
        assert_eq!(frames_hint(300, 5.0, 5.0, 30.0), Some(300));
        assert_eq!(frames_hint(0, 10.0, 99.0, 30.0), Some(300));
        // The stream's duration is AV_NOPTS_VALUE times the time base: negative, unusable.
        assert_eq!(frames_hint(0, -1e12, 2.0, 25.0), Some(50));
        assert_eq!(frames_hint(0, f64::NAN, 0.0, 30.0), None);
    }

    /// Index entries of a constant-rate stream: `n` frames 512 ticks apart, starting at dts
    /// -1024 (B-frames), a keyframe every `gop`.
    fn entries(n: i64, gop: i64) -> Vec<(i64, c_int)> {
        (0..n)
            .map(|i| {
                let key = if i % gop == 0 {
                    ffmpeg::ffi::AVINDEX_KEYFRAME
                } else {
                    0
                };
                (-1024 + 512 * i, key)
            })
            .collect()
    }

    #[test]
    fn seek_plan_takes_the_last_keyframe_before_the_window() {
        let e = entries(600, 60);
        let plan = plan_seek(&e, 600, 16, Target::Last).unwrap();
        // The window is 584..=599: the keyframe at 540.
        assert_eq!((plan.keyframe, plan.step, plan.total), (540, 512, 600));
        assert_eq!(plan.keyframes.len(), 10);
        assert_eq!(plan.keyframes.get(&(-1024 + 512 * 540)), Some(&540));
        // A window starting exactly at a keyframe seeks to it; one frame earlier, to the one before.
        assert_eq!(
            plan_seek(&e, 600, 16, Target::Frame(135)).unwrap().keyframe,
            120
        );
        assert_eq!(
            plan_seek(&e, 600, 16, Target::Frame(134)).unwrap().keyframe,
            60
        );
    }

    #[test]
    fn seek_plan_declines_what_it_cannot_count() {
        let e = entries(600, 60);
        // Nothing to skip: the window starts before the second keyframe.
        assert_eq!(plan_seek(&e, 600, 16, Target::Frame(74)), None);
        assert_eq!(plan_seek(&entries(30, 250), 30, 16, Target::Last), None);
        // Past the end by the index, or a window longer than the clip.
        assert_eq!(plan_seek(&e, 600, 16, Target::Frame(600)), None);
        assert_eq!(plan_seek(&e, 600, 601, Target::Last), None);
        // The container counts other frames than the index lists (MKV: 0; or a mismatch).
        assert_eq!(plan_seek(&e, 0, 16, Target::Last), None);
        assert_eq!(plan_seek(&e, 601, 16, Target::Last), None);
        // Variable frame rate: one step differs.
        let mut vfr = e.clone();
        for entry in &mut vfr[300..] {
            entry.0 += 512;
        }
        assert_eq!(plan_seek(&vfr, 600, 16, Target::Last), None);
        // A frame the demuxer marks for discarding (edit lists).
        let mut discard = e.clone();
        discard[3].1 |= ffmpeg::ffi::AVINDEX_DISCARD_FRAME;
        assert_eq!(plan_seek(&discard, 600, 16, Target::Last), None);
    }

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
