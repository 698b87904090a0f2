//! `stream --render OUT.mp4`: an H.264 (libx264, yuv420p) video of annotated frames.
//!
//! Written with ffmpeg-next directly (video-rs re-exports it) rather than video-rs' `Encoder`:
//! that one stamps every stream with a nominal 30 fps, drains at most 100 packets when it
//! finishes (x264's delay can come close to that on many cores) and needs its `ndarray` feature
//! for RGB input. The file is written under a temporary name beside the destination and renamed
//! by [`Renderer::finish`]; dropping an unfinished renderer removes it, so a failure leaves
//! nothing partial behind.
//!
//! H.264 in yuv420p needs an even width and height: an odd frame gets its last column or row
//! repeated once (see [`even_size`]). Colours are converted with BT.601 in limited range, and the
//! stream says so, which is what players assume for untagged standard-definition video anyway.

use std::path::{Path, PathBuf};

use video_rs::ffmpeg;

use ffmpeg::software::scaling::{Context as Scaler, Flags as ScalerFlags};
use ffmpeg::util::format::Pixel;
use ffmpeg::util::frame::Video as VideoFrame;

use crate::report::draw::{temp_path, WriteError};
use crate::video::Frame;

/// Time base of the encoder and of the frames' timestamps (the MPEG 90 kHz clock).
const TIME_BASE: i32 = 90_000;

const STAGE: &str = "render";

/// The size a frame is encoded at: rounded up to even numbers.
pub fn even_size(width: u32, height: u32) -> (u32, u32) {
    (width + width % 2, height + height % 2)
}

/// An MP4 (or any container FFmpeg guesses from the file name) being written, one frame at a
/// time.
pub struct Renderer {
    path: PathBuf,
    temp: PathBuf,
    output: ffmpeg::format::context::Output,
    encoder: ffmpeg::encoder::Video,
    scaler: Scaler,
    stream_index: usize,
    /// Size of the frames pushed.
    source: (u32, u32),
    /// Size encoded (even).
    size: (u32, u32),
    fps: f64,
    frames: u64,
    finished: bool,
}

impl Renderer {
    /// Start writing `path`: frames of `width`×`height` at `fps` frames per second.
    pub fn create(path: &Path, width: u32, height: u32, fps: f64) -> Result<Renderer, WriteError> {
        let fail = |reason: String| WriteError::new(STAGE, path, reason);
        if width == 0 || height == 0 {
            return Err(fail(format!("cannot encode {width}x{height} frames")));
        }
        if !(fps.is_finite() && fps > 0.0) {
            return Err(fail(format!("frame rate {fps} is not positive")));
        }
        let temp = temp_path(path);
        // ffmpeg-next panics on paths that are not UTF-8.
        let Some(temp_str) = temp.to_str() else {
            return Err(fail("path is not valid UTF-8".into()));
        };
        crate::video::init_ffmpeg();
        let codec = ffmpeg::encoder::find_by_name("libx264").ok_or_else(|| {
            fail("this FFmpeg has no libx264 encoder (check `ffmpeg -encoders`)".into())
        })?;
        let mut output = ffmpeg::format::output(&temp_str).map_err(|e| {
            fail(format!(
                "cannot create the file (a name ending in .mp4 or .mkv tells the container): {e}"
            ))
        })?;
        // From here on the temporary file exists: remove it on every failure.
        let cleanup = |e: WriteError| {
            let _ = std::fs::remove_file(&temp);
            e
        };
        let global_header = output
            .format()
            .flags()
            .contains(ffmpeg::format::Flags::GLOBAL_HEADER);

        let size = even_size(width, height);
        let encoder = (|| {
            let mut encoder = ffmpeg::codec::context::Context::new_with_codec(codec)
                .encoder()
                .video()?;
            encoder.set_width(size.0);
            encoder.set_height(size.1);
            encoder.set_format(Pixel::YUV420P);
            encoder.set_time_base((1, TIME_BASE));
            encoder.set_frame_rate(Some(ffmpeg::Rational::from(fps)));
            // A keyframe every 2 s of output at most, so the video seeks well at any rate.
            encoder.set_gop((2.0 * fps).ceil().clamp(1.0, 250.0) as u32);
            encoder.set_colorspace(ffmpeg::util::color::Space::BT470BG);
            encoder.set_color_range(ffmpeg::util::color::Range::MPEG);
            if global_header {
                encoder.set_flags(ffmpeg::codec::Flags::GLOBAL_HEADER);
            }
            let mut options = ffmpeg::Dictionary::new();
            options.set("preset", "medium");
            // A little better than x264's default (23): thin lines and small text stay crisp.
            options.set("crf", "20");
            encoder.open_with(options)
        })()
        .map_err(|e| cleanup(fail(format!("cannot open the H.264 encoder: {e}"))))?;

        let stream_index = (|| {
            let mut stream = output.add_stream(codec)?;
            stream.set_parameters(&encoder);
            stream.set_time_base((1, TIME_BASE));
            let index = stream.index();
            output.write_header()?;
            Ok::<_, ffmpeg::Error>(index)
        })()
        .map_err(|e| cleanup(fail(format!("cannot write the header: {e}"))))?;

        let scaler = Scaler::get(
            Pixel::RGB24,
            size.0,
            size.1,
            Pixel::YUV420P,
            size.0,
            size.1,
            ScalerFlags::BILINEAR,
        )
        .map_err(|e| cleanup(fail(format!("cannot set up RGB to YUV conversion: {e}"))))?;

        Ok(Renderer {
            path: path.to_path_buf(),
            temp,
            output,
            encoder,
            scaler,
            stream_index,
            source: (width, height),
            size,
            fps,
            frames: 0,
            finished: false,
        })
    }

    fn fail(&self, reason: impl ToString) -> WriteError {
        WriteError::new(STAGE, &self.path, reason)
    }

    /// Encode the next frame (shown `1 / fps` seconds after the previous one).
    pub fn push(&mut self, frame: &Frame) -> Result<(), WriteError> {
        let (w, h) = self.source;
        if (frame.width, frame.height) != (w, h) || frame.rgb.len() < w as usize * h as usize * 3 {
            return Err(self.fail(format!(
                "frame {} is {}x{}, the video is {w}x{h}",
                frame.index, frame.width, frame.height
            )));
        }
        let (ew, eh) = self.size;
        let mut rgb = VideoFrame::new(Pixel::RGB24, ew, eh);
        let stride = rgb.stride(0);
        let row = w as usize * 3;
        let data = rgb.data_mut(0);
        for y in 0..eh as usize {
            // Odd sizes: the last row (and below, the last column) repeated.
            let src_y = y.min(h as usize - 1);
            let src = &frame.rgb[src_y * row..src_y * row + row];
            let dst = &mut data[y * stride..y * stride + ew as usize * 3];
            dst[..row].copy_from_slice(src);
            if ew > w {
                dst[row..row + 3].copy_from_slice(&src[row - 3..row]);
            }
        }
        let mut yuv = VideoFrame::empty();
        self.scaler
            .run(&rgb, &mut yuv)
            .map_err(|e| self.fail(format!("cannot convert frame {} to YUV: {e}", frame.index)))?;
        let pts = (self.frames as f64 * f64::from(TIME_BASE) / self.fps).round() as i64;
        yuv.set_pts(Some(pts));
        self.encoder
            .send_frame(&yuv)
            .map_err(|e| self.fail(format!("encoding frame {} failed: {e}", frame.index)))?;
        self.frames += 1;
        self.write_packets()
    }

    /// Move every packet the encoder has ready into the file.
    fn write_packets(&mut self) -> Result<(), WriteError> {
        let stream_tb = self
            .output
            .stream(self.stream_index)
            .map(|s| s.time_base())
            .ok_or_else(|| self.fail("the output lost its video stream"))?;
        loop {
            let mut packet = ffmpeg::Packet::empty();
            match self.encoder.receive_packet(&mut packet) {
                Ok(()) => {}
                Err(ffmpeg::Error::Eof) => return Ok(()),
                Err(ffmpeg::Error::Other { errno }) if errno == ffmpeg::util::error::EAGAIN => {
                    return Ok(())
                }
                Err(e) => return Err(self.fail(format!("encoding failed: {e}"))),
            }
            packet.set_stream(self.stream_index);
            packet.set_position(-1);
            // Without a duration the MP4 muxer gives the last frame none, and its edit list
            // then ends before that frame: players would drop it.
            packet.set_duration((f64::from(TIME_BASE) / self.fps).round() as i64);
            packet.rescale_ts((1, TIME_BASE), stream_tb);
            packet
                .write_interleaved(&mut self.output)
                .map_err(|e| self.fail(format!("writing failed: {e}")))?;
        }
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Drain the encoder, write the trailer and move the file to its name. Returns the number of
    /// frames written.
    pub fn finish(mut self) -> Result<u64, WriteError> {
        self.encoder
            .send_eof()
            .map_err(|e| self.fail(format!("flushing the encoder failed: {e}")))?;
        self.write_packets()?;
        self.output
            .write_trailer()
            .map_err(|e| self.fail(format!("cannot finish the file: {e}")))?;
        std::fs::rename(&self.temp, &self.path).map_err(|e| self.fail(e))?;
        self.finished = true;
        Ok(self.frames)
    }
}

impl Drop for Renderer {
    fn drop(&mut self) {
        if !self.finished {
            let _ = std::fs::remove_file(&self.temp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_rounded_up_to_even() {
        assert_eq!(even_size(640, 360), (640, 360));
        assert_eq!(even_size(641, 361), (642, 362));
        assert_eq!(even_size(1, 2), (2, 2));
    }
}
