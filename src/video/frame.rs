//! What decoding hands out: RGB [`Frame`]s, the [`Window`] of the last T of them, which frame
//! it ends at ([`Target`]), and how it was decoded ([`DecodeTrace`]).

/// Frame rate assumed for frame directories: `timestamp_s = index / FRAME_DIR_FPS`.
pub const FRAME_DIR_FPS: f64 = 30.0;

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

impl Frame {
    /// The same frame's index, time and size, without its pixels (`rgb` empty).
    pub fn without_pixels(&self) -> Frame {
        self.view().without_pixels()
    }

    /// The frame's pixels as a borrowed [`RgbView`] (rows `width × 3` bytes apart).
    pub fn view(&self) -> RgbView<'_> {
        RgbView {
            index: self.index,
            timestamp_s: self.timestamp_s,
            width: self.width,
            height: self.height,
            stride: self.width as usize * 3,
            rgb: &self.rgb,
        }
    }
}

/// An RGB8 picture borrowed where it was made (the converter's own buffer, whose rows may be
/// padded), so that work that needs only part of it (the detector's small input) never copies
/// the whole frame. Row `y` is `rgb[y × stride .. y × stride + width × 3]`.
#[derive(Debug, Clone, Copy)]
pub struct RgbView<'a> {
    pub index: u64,
    pub timestamp_s: f64,
    pub width: u32,
    pub height: u32,
    /// Bytes from one row to the next, at least `width × 3`.
    pub stride: usize,
    pub rgb: &'a [u8],
}

impl RgbView<'_> {
    /// Whether `rgb` holds every row the size and stride say (a short buffer is not a picture).
    pub fn is_complete(&self) -> bool {
        let row = self.width as usize * 3;
        self.stride >= row
            && (self.height == 0
                || self.rgb.len() >= self.stride * (self.height as usize - 1) + row)
    }

    /// Row `y`, `width × 3` bytes; call only on a complete view with `y < height`.
    pub fn row(&self, y: usize) -> &[u8] {
        let from = y * self.stride;
        &self.rgb[from..from + self.width as usize * 3]
    }

    /// The frame's index, time and size, without its pixels (`rgb` empty).
    pub fn without_pixels(&self) -> Frame {
        Frame {
            index: self.index,
            timestamp_s: self.timestamp_s,
            width: self.width,
            height: self.height,
            rgb: Vec::new(),
        }
    }

    /// An owned [`Frame`], rows packed.
    pub fn to_frame(&self) -> Frame {
        let mut rgb = Vec::with_capacity(self.width as usize * 3 * self.height as usize);
        for y in 0..self.height as usize {
            rgb.extend_from_slice(self.row(y));
        }
        Frame {
            index: self.index,
            timestamp_s: self.timestamp_s,
            width: self.width,
            height: self.height,
            rgb,
        }
    }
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

/// Which frames before a window's target [`crate::video::read_window_looking_back`] also
/// returns: those within `seconds` of the target (fewer at the start of the clip), each
/// converted to RGB only where `pick` says so.
pub struct Lookback<'a> {
    /// How far back, by the clip's frame rate (the count is rounded up, with a frame to spare).
    pub seconds: f64,
    /// A frame directory's rate (`--fps`); `None`: [`FRAME_DIR_FPS`]. Video files use their own.
    pub frame_dir_fps: Option<f64>,
    /// Given those frames' (index, timestamp in seconds), oldest first, and the target's, which
    /// of them to convert (one flag each); the others come without pixels (`rgb` empty).
    #[allow(clippy::type_complexity)]
    pub pick: &'a dyn Fn(&[(u64, f64)], (u64, f64)) -> Vec<bool>,
}

impl Lookback<'_> {
    /// How many frames before the target `seconds` covers at `fps`.
    pub(crate) fn frames(&self, fps: f64) -> usize {
        let fps = if fps.is_finite() && fps > 0.0 {
            fps
        } else {
            FRAME_DIR_FPS
        };
        (self.seconds.max(0.0) * fps + 0.5).ceil() as usize + 1
    }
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

#[cfg(test)]
mod tests {
    use super::*;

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
    fn a_padded_view_packs_its_rows() {
        // 2 × 2 pixels, rows 8 bytes apart (6 of pixels, 2 of padding), the last row unpadded.
        let rgb = [1, 2, 3, 4, 5, 6, 99, 99, 7, 8, 9, 10, 11, 12];
        let view = RgbView {
            index: 3,
            timestamp_s: 0.1,
            width: 2,
            height: 2,
            stride: 8,
            rgb: &rgb,
        };
        assert!(view.is_complete());
        assert_eq!(view.row(1), &[7, 8, 9, 10, 11, 12]);
        let frame = view.to_frame();
        assert_eq!(frame.rgb, vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
        assert_eq!((frame.index, frame.width, frame.height), (3, 2, 2));
        assert_eq!(frame.view().to_frame().rgb, frame.rgb);
        assert!(view.without_pixels().rgb.is_empty());
        // A buffer one byte short, or rows closer than a row's pixels, is not a picture.
        assert!(!RgbView {
            rgb: &rgb[..13],
            ..view
        }
        .is_complete());
        assert!(!RgbView { stride: 5, ..view }.is_complete());
    }
}
