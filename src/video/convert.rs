//! Decoded pictures to RGB24 with libswscale, set up as the ffmpeg CLI sets up its scale filter
//! (see "RGB parity with the ffmpeg CLI" in [`crate::video`]).

use std::ffi::c_int;
use std::path::Path;

use video_rs::ffmpeg;

use ffmpeg::software::scaling::{Context as Scaler, Flags as ScalerFlags};
use ffmpeg::util::format::Pixel;
use ffmpeg::util::frame::Video as YuvFrame;

use crate::error::VideoError;
use crate::video::frame::{Frame, RgbView};
use crate::video::window::{corrupt, not_a_video};

/// A decoded frame, still in the decoder's pixel format (what `read_window`'s ring keeps).
pub(super) struct Pending {
    pub(super) index: u64,
    pub(super) timestamp_s: f64,
    pub(super) yuv: YuvFrame,
}

/// YUV (or whatever the decoder gives) to RGB24, with a scaler reused while the input stays
/// the same.
#[derive(Default)]
pub(super) struct Converter {
    scaler: Option<(ScalerKey, Scaler)>,
    /// The scaler's output, reused from frame to frame: a fresh 4K picture each time would
    /// cost 25 MB of page faults per frame.
    rgb: Option<YuvFrame>,
    /// The size of the first frame converted: every later one must have it too.
    pub(super) size: Option<(u32, u32)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct ScalerKey {
    format: Pixel,
    width: u32,
    height: u32,
    space: ffmpeg::util::color::Space,
    range: ffmpeg::util::color::Range,
}

impl Converter {
    /// A converter that expects frames of `size` (that of an earlier converter's frames).
    pub(super) fn expecting(size: Option<(u32, u32)>) -> Converter {
        Converter {
            size,
            ..Converter::default()
        }
    }

    pub(super) fn convert(&mut self, pending: &Pending, path: &Path) -> Result<Frame, VideoError> {
        self.convert_view(pending, path).map(|view| view.to_frame())
    }

    /// The frame converted to RGB in the converter's own buffer, valid until the next call.
    pub(super) fn convert_view(
        &mut self,
        pending: &Pending,
        path: &Path,
    ) -> Result<RgbView<'_>, VideoError> {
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
        // The scaler allocates the output once (while it is empty) and then writes into it.
        let rgb = self.rgb.get_or_insert_with(YuvFrame::empty);
        scaler.run(yuv, rgb).map_err(|e| {
            corrupt(
                path,
                format!("cannot convert frame {} to RGB: {e}", pending.index),
            )
        })?;
        let view = RgbView {
            index: pending.index,
            timestamp_s: pending.timestamp_s,
            width: key.width,
            height: key.height,
            stride: rgb.stride(0),
            rgb: rgb.data(0),
        };
        if !view.is_complete() {
            return Err(corrupt(
                path,
                format!("frame {}: RGB conversion gave a short image", pending.index),
            ));
        }
        Ok(view)
    }
}

/// A same-size scaler to RGB24 set up as the ffmpeg CLI's scale filter sets up its own, so that
/// `-sws_flags area` reproduces our pixels: `SWS_AREA`, the frame's colour matrix (BT.601 when
/// unspecified) and the frame's range where it says one.
pub(super) fn new_scaler(key: ScalerKey, path: &Path) -> Result<Scaler, VideoError> {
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
