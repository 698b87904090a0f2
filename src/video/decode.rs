//! Video files: the decode loop over FFmpeg (through video-rs' re-export of ffmpeg-next), strict
//! about errors, and the keyframe seek for the last window (the module documentation of
//! [`crate::video`] says when it is trusted).

use std::collections::BTreeMap;
use std::ffi::c_int;
use std::path::{Path, PathBuf};
use std::sync::Once;

use video_rs::ffmpeg;

use ffmpeg::codec::threading;
use ffmpeg::util::frame::Video as YuvFrame;

use crate::error::VideoError;
use crate::video::convert::{Converter, Pending};
use crate::video::frame::{DecodeTrace, Frame, Lookback, Target, Window};
use crate::video::window::{
    corrupt, frame_time, io_error, not_a_video, pad_front, plan_window, too_short, Ring,
};

/// Frame rate assumed for a video whose stream reports none (only used for missing timestamps).
const FALLBACK_FPS: f64 = 30.0;

/// FFmpeg's one-time set-up, quiet logging included (also for `render`).
pub(crate) fn init_ffmpeg() {
    static INIT: Once = Once::new();
    INIT.call_once(|| {
        // What ffmpeg-next's `init()` does on FFmpeg 5+, less registering libavdevice's capture
        // devices: the CLI reads files, and calling it would link libavdevice, which pulls in
        // ~200 more shared libraries (SDL, PulseAudio, X11, …) whose symbol binding costs every
        // start of the program about 0.1 s.
        ffmpeg::util::error::register_all();
        // The CLI prints one-line errors of its own; FFmpeg's log lines would only be noise.
        ffmpeg::util::log::set_level(ffmpeg::util::log::Level::Quiet);
    });
}

pub(super) fn read_video_file(
    path: &Path,
    size: u64,
    frames: usize,
    target: Target,
    pad_short: bool,
) -> Result<(Window, DecodeTrace), VideoError> {
    read_video_file_looking_back(path, size, frames, target, pad_short, None)
        .map(|(window, _, trace)| (window, trace))
}

/// [`read_video_file`], also returning the frames of `lookback` before the target.
pub(super) fn read_video_file_looking_back(
    path: &Path,
    size: u64,
    frames: usize,
    target: Target,
    pad_short: bool,
    lookback: Option<&Lookback<'_>>,
) -> Result<(Window, Vec<Frame>, DecodeTrace), VideoError> {
    // The ring holds the window and the frames looked back at (with the target).
    let mut decoder = VideoDecoder::open(path, size)?;
    let back_frames = lookback.map_or(0, |l| l.frames(decoder.fps));
    let keep = frames.max(back_frames + 1);
    let mut wasted = 0;
    let mut found = None;
    if let Some(plan) = decoder.seek_plan(keep, target) {
        found = decoder.decode_seeked(plan, keep, target);
        if found.is_none() {
            // Something did not add up: start over and count every frame.
            wasted = decoder.pictures;
            decoder = VideoDecoder::open(path, size)?;
        }
    }
    let seeked = found.is_some();
    let (ring, count) = match found {
        Some(found) => found,
        None => decode_from_start(&mut decoder, path, keep, target)?,
    };
    let trace = DecodeTrace {
        seeked,
        decoded: wasted + decoder.pictures,
    };
    // `count` frames end at the target (decoding stopped right after frame K).
    let plan = plan_window(count, frames, pad_short)
        .map_err(|()| too_short(path, count, frames, target))?;

    let pending = ring.into_vec();
    let n = pending.len();
    let in_window = n.saturating_sub(frames);
    let (back_from, picked) = match lookback {
        Some(l) => {
            let from = n.saturating_sub(back_frames + 1);
            let times: Vec<(u64, f64)> = pending[from..n.saturating_sub(1)]
                .iter()
                .map(|p| (p.index, p.timestamp_s))
                .collect();
            let target = pending
                .last()
                .map_or((0, 0.0), |p| (p.index, p.timestamp_s));
            (from, (l.pick)(&times, target))
        }
        None => (n, Vec::new()),
    };
    let mut converter = Converter::default();
    let mut out: Vec<Frame> = Vec::with_capacity(frames);
    let mut back: Vec<Frame> = Vec::with_capacity(n - back_from);
    for (i, pending) in pending.iter().enumerate() {
        let wanted = i >= back_from && picked.get(i - back_from).copied().unwrap_or(false);
        let frame = if i >= in_window || wanted {
            converter.convert(pending, path)?
        } else {
            Frame {
                index: pending.index,
                timestamp_s: pending.timestamp_s,
                width: pending.yuv.width(),
                height: pending.yuv.height(),
                rgb: Vec::new(),
            }
        };
        if i >= back_from && i + 1 < n {
            back.push(if wanted {
                frame.clone()
            } else {
                frame.without_pixels()
            });
        }
        if i >= in_window {
            out.push(frame);
        }
    }
    debug_assert_eq!(out.first().map(|f| f.index), Some(plan.first));
    pad_front(&mut out, plan.pad);
    let window = Window {
        frames: out,
        first_index: plan.first,
        padded: plan.pad > 0,
    };
    Ok((window, back, trace))
}

/// Decode from the first frame, keeping the last `frames` frames up to the target; also the
/// number of frames up to and including the target.
pub(super) fn decode_from_start(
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
pub(super) struct SeekPlan {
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
pub(super) fn plan_seek(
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
pub(super) struct VideoDecoder {
    pub(super) path: PathBuf,
    pub(super) input: ffmpeg::format::context::Input,
    pub(super) stream_index: usize,
    pub(super) decoder: ffmpeg::decoder::Video,
    /// Frames handed out so far; the next frame's display index.
    pub(super) count: u64,
    /// Timestamps are relative to this (the stream's start time, else the first frame's).
    pub(super) first_pts: Option<i64>,
    pub(super) previous_s: Option<f64>,
    pub(super) time_base: f64,
    pub(super) fps: f64,
    /// The container's idea of the frame count (progress display only; never trusted).
    pub(super) frames_hint: Option<u64>,
    /// The demuxer is at its end and the decoder has been told.
    pub(super) eof_sent: bool,
    /// The decoder is drained: no frame will come any more.
    pub(super) finished: bool,
    /// Pictures received from the decoder, over seeks.
    pub(super) pictures: u64,
    /// After a seek: the decode timestamp of the first video packet sent (`Some(None)`: it had
    /// none); `None` until one is sent.
    pub(super) dts_after_seek: Option<Option<i64>>,
    pub(super) seeking: bool,
}

/// Bytes read from the start of a file to find a Matroska segment's size.
const MATROSKA_HEAD: usize = 4096;

/// A Matroska (MKV, WebM) file shorter than its segment says, from the first bytes of the file
/// and its length: `Some(why)` when truncated. FFmpeg's demuxer only logs "File ended
/// prematurely" and ends the stream, so a cut-off MKV would read as a shorter clip (an MP4 cut
/// off fails to decode instead). A segment of unknown size (live streaming) is not judged.
pub(crate) fn matroska_truncation(head: &[u8], file_len: u64) -> Option<String> {
    const EBML: u64 = 0x1A45_DFA3;
    const SEGMENT: u64 = 0x1853_8067;
    let mut at = 0;
    let (id, len) = ebml_vint(head.get(at..)?, true)?;
    if id != EBML {
        return None;
    }
    at += len;
    let (header_size, len) = ebml_vint(head.get(at..)?, false)?;
    at = at
        .checked_add(len)?
        .checked_add(usize::try_from(header_size).ok()?)?;
    let (id, len) = ebml_vint(head.get(at..)?, true)?;
    if id != SEGMENT {
        return None;
    }
    at += len;
    let rest = head.get(at..)?;
    let (size, len) = ebml_vint(rest, false)?;
    if size == (1u64 << (7 * len)) - 1 {
        return None; // all ones: unknown size
    }
    let end = (at + len) as u64 + size;
    (end > file_len).then(|| {
        format!("the file has {file_len} bytes, but its Matroska segment ends at byte {end}")
    })
}

/// An EBML variable-length integer at the start of `bytes`: (value, length). An element ID keeps
/// its length marker (`keep_marker`), a size does not.
fn ebml_vint(bytes: &[u8], keep_marker: bool) -> Option<(u64, usize)> {
    let first = *bytes.first()?;
    let len = first.leading_zeros() as usize + 1;
    if len > 8 || bytes.len() < len {
        return None;
    }
    let mut value = if keep_marker {
        u64::from(first)
    } else {
        u64::from(first) & ((1u64 << (8 - len)) - 1)
    };
    for &b in &bytes[1..len] {
        value = (value << 8) | u64::from(b);
    }
    Some((value, len))
}

impl VideoDecoder {
    pub(super) fn open(path: &Path, size: u64) -> Result<VideoDecoder, VideoError> {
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
        let mut file = std::fs::File::open(path).map_err(|e| io_error(path, &e))?;
        let mut head = Vec::with_capacity(MATROSKA_HEAD);
        std::io::Read::read_to_end(
            &mut std::io::Read::take(&mut file, MATROSKA_HEAD as u64),
            &mut head,
        )
        .map_err(|e| io_error(path, &e))?;
        if let Some(reason) = matroska_truncation(&head, size) {
            return Err(VideoError::Corrupt {
                path: path.to_path_buf(),
                reason,
            });
        }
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
    pub(super) fn seek_plan(&self, frames: usize, target: Target) -> Option<SeekPlan> {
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
    pub(super) fn decode_seeked(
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
    pub(super) fn next(&mut self) -> Result<Option<Pending>, VideoError> {
        Ok(self.next_picture()?.map(|yuv| self.stamp(yuv)))
    }

    /// The decoder's next picture, not yet given an index.
    pub(super) fn next_picture(&mut self) -> Result<Option<YuvFrame>, VideoError> {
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

    pub(super) fn finish<T>(&mut self) -> Result<Option<T>, VideoError> {
        self.finished = true;
        if self.count == 0 {
            return Err(corrupt(&self.path, "no frame could be decoded"));
        }
        Ok(None)
    }

    /// Send the decoder the next packet of the video stream, or EOF (flush) at the end.
    pub(super) fn feed(&mut self) -> Result<(), VideoError> {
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
    pub(super) fn stamp(&mut self, yuv: YuvFrame) -> Pending {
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
pub(super) fn frames_hint(frames: i64, stream_s: f64, container_s: f64, fps: f64) -> Option<u64> {
    if frames > 0 {
        return Some(frames as u64);
    }
    [stream_s, container_s]
        .into_iter()
        .find(|s| s.is_finite() && *s > 0.0)
        .map(|s| (s * fps).round() as u64)
        .filter(|&n| n > 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// EBML header (empty body) and a Segment whose size is `size` (8-byte vint).
    fn matroska_head(size: u64) -> Vec<u8> {
        let mut head = vec![0x1A, 0x45, 0xDF, 0xA3, 0x80]; // EBML, size 0
        head.extend([0x18, 0x53, 0x80, 0x67, 0x01]); // Segment, 8-byte size
        head.extend(&size.to_be_bytes()[1..]);
        head
    }

    #[test]
    fn a_matroska_file_shorter_than_its_segment_is_truncated() {
        let head = matroska_head(100); // the segment's data starts at byte 17: it ends at 117
        assert_eq!(matroska_truncation(&head, 117), None);
        let why = matroska_truncation(&head, 116).unwrap();
        assert!(why.contains("ends at byte 117"), "{why}");
        // Unknown size (all ones), another file type, too few bytes: not judged.
        assert_eq!(matroska_truncation(&matroska_head((1 << 56) - 1), 20), None);
        assert_eq!(matroska_truncation(b"\x00\x00\x00\x18ftypisom", 12), None);
        assert_eq!(matroska_truncation(&head[..9], 9), None);
        assert_eq!(ebml_vint(&[0x81], false), Some((1, 1)));
        assert_eq!(ebml_vint(&[0x40, 0x02], false), Some((2, 2)));
        assert_eq!(
            ebml_vint(&[0x1A, 0x45, 0xDF, 0xA3], true),
            Some((0x1A45_DFA3, 4))
        );
        assert_eq!(ebml_vint(&[0x00], false), None);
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
}
