//! Frame choice: which frames `video::read_window` returns, proved with clips whose pixels carry
//! their own display index (fixtures made by `scripts/make_clips.sh`), plus the broken inputs and
//! RGB parity with the ffmpeg CLI.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use importance_cli::video::{
    decode_index_pattern, read_window, read_window_traced, DecodeTrace, Frame, Target, VideoError,
    Window,
};

fn clip(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/clips")
        .join(name)
}

fn window(name: &str, frames: usize, target: Target, pad_short: bool) -> Window {
    match read_window(&clip(name), frames, target, pad_short) {
        Ok(w) => w,
        Err(e) => panic!("{name}: {e}"),
    }
}

/// Index read back from the pixels of each frame.
fn pixel_indices(w: &Window) -> Vec<u64> {
    w.frames
        .iter()
        .map(|f| match decode_index_pattern(f) {
            Some(i) => i,
            None => panic!("frame {} has no legible index pattern", f.index),
        })
        .collect()
}

fn indices(w: &Window) -> Vec<u64> {
    w.frames.iter().map(|f| f.index).collect()
}

/// The window must be exactly `expected`, both by `Frame::index` and by the pixels.
fn assert_window(w: &Window, expected: &[u64], what: &str) {
    assert_eq!(indices(w), expected, "{what}: Frame::index");
    assert_eq!(
        pixel_indices(w),
        expected,
        "{what}: index read from the pixels"
    );
}

fn assert_uniform(w: &Window, width: u32, height: u32) {
    for f in &w.frames {
        assert_eq!((f.width, f.height), (width, height), "frame {}", f.index);
        assert_eq!(
            f.rgb.len(),
            (width * height * 3) as usize,
            "frame {}",
            f.index
        );
    }
}

const INDEX_CLIPS: [&str; 2] = ["index.mp4", "index.mkv"];
/// Frames in index.mp4 / index.mkv.
const INDEX_TOTAL: u64 = 40;

#[test]
fn last_window_is_the_last_t_frames_in_order() {
    for name in INDEX_CLIPS {
        for t in [1usize, 4, 16, 40] {
            let w = window(name, t, Target::Last, false);
            let expected: Vec<u64> = (INDEX_TOTAL - t as u64..INDEX_TOTAL).collect();
            assert_window(&w, &expected, &format!("{name} T={t}"));
            assert_eq!(w.first_index, INDEX_TOTAL - t as u64);
            assert!(!w.padded);
            assert_uniform(&w, 320, 180);
        }
    }
}

#[test]
fn window_ends_at_frame_k() {
    for name in INDEX_CLIPS {
        for k in [15u64, 20, 27, 38, 39] {
            let w = window(name, 16, Target::Frame(k), false);
            let expected: Vec<u64> = (k - 15..=k).collect();
            assert_window(&w, &expected, &format!("{name} K={k}"));
            assert_eq!(w.first_index, k - 15);
            assert!(!w.padded);
        }
    }
}

#[test]
fn frame_past_the_end_is_out_of_range() {
    for name in INDEX_CLIPS {
        match read_window(&clip(name), 16, Target::Frame(INDEX_TOTAL), false) {
            Err(VideoError::FrameOutOfRange {
                requested, total, ..
            }) => assert_eq!((requested, total), (INDEX_TOTAL, INDEX_TOTAL), "{name}"),
            other => panic!("{name}: expected FrameOutOfRange, got {other:?}"),
        }
    }
}

#[test]
fn frame_before_a_full_window_is_too_short_or_padded() {
    for name in INDEX_CLIPS {
        match read_window(&clip(name), 16, Target::Frame(5), false) {
            // Named as --frame's doing (issue 30, item 17).
            Err(VideoError::TooShortBeforeFrame {
                frame,
                found,
                needed,
                ..
            }) => assert_eq!((frame, found, needed), (5, 6, 16), "{name}"),
            other => panic!("{name}: expected TooShortBeforeFrame, got {other:?}"),
        }
        let w = window(name, 16, Target::Frame(5), true);
        let mut expected = vec![0u64; 10];
        expected.extend(0..=5);
        assert_window(&w, &expected, &format!("{name} padded K=5"));
        assert!(w.padded);
        assert_eq!(w.first_index, 0);
    }
}

#[test]
fn timestamps_increase_at_30_fps() {
    for name in INDEX_CLIPS.iter().chain(&["textured.mp4", "textured.mkv"]) {
        let w = window(name, 30, Target::Frame(29), false);
        // The window starts at the first frame of the stream.
        assert_eq!(w.frames[0].index, 0);
        assert!(
            w.frames[0].timestamp_s.abs() < 1e-9,
            "{name}: first frame at 0 s"
        );
        for f in &w.frames {
            // MKV stores milliseconds: allow one.
            let expected = f.index as f64 / 30.0;
            assert!(
                (f.timestamp_s - expected).abs() < 1.5e-3,
                "{name}: frame {} at {} s, expected about {expected}",
                f.index,
                f.timestamp_s
            );
        }
        for pair in w.frames.windows(2) {
            assert!(
                pair[1].timestamp_s > pair[0].timestamp_s,
                "{name}: strictly increasing"
            );
        }
    }
}

#[test]
fn mkv_gives_the_same_pixels_as_mp4() {
    // textured.mkv is textured.mp4 remuxed: same stream, same frames.
    let a = window("textured.mp4", 30, Target::Last, false);
    let b = window("textured.mkv", 30, Target::Last, false);
    assert_uniform(&a, 640, 360);
    assert_eq!(indices(&a), (0..30).collect::<Vec<_>>());
    assert_eq!(indices(&a), indices(&b));
    for (x, y) in a.frames.iter().zip(&b.frames) {
        assert!(
            x.rgb == y.rgb,
            "frame {} differs between mp4 and mkv",
            x.index
        );
    }
    // A 30-frame clip has no frame 30.
    assert!(matches!(
        read_window(&clip("textured.mkv"), 16, Target::Frame(30), false),
        Err(VideoError::FrameOutOfRange { total: 30, .. })
    ));
}

#[test]
fn frame_directory_in_natural_order() {
    // frame_1.png .. frame_20.png hold indices 0..19; frame_10.png sorts after frame_9.png.
    let w = window("frames", 20, Target::Last, false);
    assert_window(&w, &(0..20).collect::<Vec<_>>(), "frames T=20");
    assert_uniform(&w, 320, 180);
    for f in &w.frames {
        assert!((f.timestamp_s - f.index as f64 / 30.0).abs() < 1e-12);
    }
    let w = window("frames", 8, Target::Last, false);
    assert_window(&w, &(12..20).collect::<Vec<_>>(), "frames T=8");
    assert_eq!(w.first_index, 12);
    let w = window("frames", 4, Target::Frame(9), false);
    assert_window(&w, &[6, 7, 8, 9], "frames K=9");
    assert!(matches!(
        read_window(&clip("frames"), 4, Target::Frame(20), false),
        Err(VideoError::FrameOutOfRange {
            requested: 20,
            total: 20,
            ..
        })
    ));
    assert!(matches!(
        read_window(&clip("frames"), 21, Target::Last, false),
        Err(VideoError::TooShort {
            found: 20,
            needed: 21,
            ..
        })
    ));
}

#[test]
fn short_clip_is_too_short_unless_padded() {
    match read_window(&clip("short10.mp4"), 16, Target::Last, false) {
        Err(e @ VideoError::TooShort { .. }) => {
            let VideoError::TooShort { found, needed, .. } = e else {
                unreachable!()
            };
            assert_eq!((found, needed), (10, 16));
            let msg = e.to_string();
            assert!(msg.contains("short10.mp4") && !msg.contains('\n'), "{msg}");
        }
        other => panic!("expected TooShort, got {other:?}"),
    }
    let w = window("short10.mp4", 16, Target::Last, true);
    assert!(w.padded);
    assert_eq!(w.first_index, 0);
    assert_eq!(w.frames.len(), 16);
    let mut expected = vec![0u64; 6];
    expected.extend(0..10);
    assert_eq!(indices(&w), expected);
    for f in &w.frames[..7] {
        assert!(f.rgb == w.frames[0].rgb, "padding repeats the first frame");
    }
    assert!(w.frames[7].rgb != w.frames[0].rgb, "frame 1 is not frame 0");
    assert_uniform(&w, 640, 360);
    // Exactly T frames needs no padding.
    let w = window("short10.mp4", 10, Target::Last, true);
    assert!(!w.padded);
    assert_eq!(indices(&w), (0..10).collect::<Vec<_>>());
}

fn expect_err(path: &Path, what: &str, check: impl Fn(&VideoError) -> bool) -> VideoError {
    match read_window(path, 16, Target::Last, false) {
        Ok(w) => panic!("{what}: expected an error, got {} frames", w.frames.len()),
        Err(e) => {
            assert!(check(&e), "{what}: unexpected error {e:?}");
            let msg = e.to_string();
            assert!(!msg.contains('\n'), "{what}: message is one line: {msg}");
            e
        }
    }
}

#[test]
fn broken_files_are_errors_not_panics() {
    let e = expect_err(&clip("empty.mp4"), "empty.mp4", |e| {
        matches!(e, VideoError::NotAVideo { .. })
    });
    assert!(e.to_string().contains("empty.mp4"));
    let e = expect_err(&clip("text.mp4"), "text.mp4", |e| {
        matches!(e, VideoError::NotAVideo { .. })
    });
    assert!(e.to_string().contains("text.mp4"));
    let e = expect_err(&clip("truncated.mp4"), "truncated.mp4", |e| {
        matches!(e, VideoError::Corrupt { .. })
    });
    assert!(e.to_string().contains("truncated.mp4"));
    // Even a window that would fit in the intact prefix: the file is still truncated.
    assert!(matches!(
        read_window(&clip("truncated.mp4"), 1, Target::Last, false),
        Err(VideoError::Corrupt { .. })
    ));
    expect_err(&clip("missing.mp4"), "missing.mp4", |e| {
        matches!(e, VideoError::NotFound(_))
    });
}

#[cfg(unix)]
#[test]
fn non_utf8_path_is_an_error_not_a_panic() {
    use std::os::unix::ffi::OsStrExt;
    let dir = tempfile::tempdir().unwrap();
    let path = dir
        .path()
        .join(std::ffi::OsStr::from_bytes(b"clip\xff.mp4"));
    std::fs::copy(clip("index.mp4"), &path).unwrap();
    expect_err(&path, "non-UTF-8 name", |e| {
        matches!(e, VideoError::Unreadable { .. })
    });
}

#[test]
fn bad_frame_directories_are_not_videos() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    expect_err(&empty, "empty dir", |e| {
        matches!(e, VideoError::NotAVideo { .. })
    });

    let text = dir.path().join("text");
    std::fs::create_dir(&text).unwrap();
    std::fs::write(text.join("a.txt"), "no images here").unwrap();
    expect_err(&text, "dir of text", |e| {
        matches!(e, VideoError::NotAVideo { .. })
    });

    let mixed = dir.path().join("mixed");
    std::fs::create_dir(&mixed).unwrap();
    image::RgbImage::new(32, 24)
        .save(mixed.join("f1.png"))
        .unwrap();
    image::RgbImage::new(32, 24)
        .save(mixed.join("f2.png"))
        .unwrap();
    image::RgbImage::new(30, 24)
        .save(mixed.join("f3.png"))
        .unwrap();
    let e = expect_err(&mixed, "mixed sizes", |e| {
        matches!(e, VideoError::NotAVideo { .. })
    });
    assert!(e.to_string().contains("f3.png"), "{e}");

    let bad = dir.path().join("bad");
    std::fs::create_dir(&bad).unwrap();
    image::RgbImage::new(32, 24)
        .save(bad.join("f1.png"))
        .unwrap();
    std::fs::write(bad.join("f2.png"), "not a png").unwrap();
    let e = expect_err(&bad, "undecodable image", |e| {
        matches!(e, VideoError::Corrupt { .. })
    });
    assert!(e.to_string().contains("f2.png"), "{e}");
}

#[test]
fn other_containers_give_the_last_t_frames() {
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let index = clip("index.mp4");
    let copy = &["-c", "copy"][..];
    let mpeg4 = &["-c:v", "mpeg4", "-bf", "2", "-q:v", "2"][..];
    let vp9 = &[
        "-c:v",
        "libvpx-vp9",
        "-crf",
        "20",
        "-b:v",
        "0",
        "-deadline",
        "realtime",
    ][..];
    for (name, args) in [
        ("copy.mov", copy),
        ("copy.avi", copy),
        ("mpeg4.avi", mpeg4),
        ("vp9.webm", vp9),
    ] {
        let path = dir.path().join(name);
        let status = Command::new("ffmpeg")
            .args(["-nostdin", "-v", "error", "-i"])
            .arg(&index)
            .args(args)
            .arg(&path)
            .status()
            .unwrap();
        assert!(status.success(), "making {name}");
        let w = match read_window(&path, 16, Target::Last, false) {
            Ok(w) => w,
            Err(e) => panic!("{e}"),
        };
        assert_window(&w, &(24..40).collect::<Vec<_>>(), name);
        for pair in w.frames.windows(2) {
            assert!(
                pair[1].timestamp_s > pair[0].timestamp_s,
                "{name}: strictly increasing"
            );
        }
    }
    // Audio packets are skipped: the video stream alone decides the frames.
    let path = dir.path().join("with_audio.mp4");
    let status = Command::new("ffmpeg")
        .args(["-nostdin", "-v", "error", "-i"])
        .arg(&index)
        .args([
            "-f",
            "lavfi",
            "-i",
            "sine=duration=2",
            "-c:v",
            "copy",
            "-shortest",
        ])
        .arg(&path)
        .status()
        .unwrap();
    assert!(status.success(), "making with_audio.mp4");
    let w = match read_window(&path, 8, Target::Frame(20), false) {
        Ok(w) => w,
        Err(e) => panic!("{e}"),
    };
    assert_window(&w, &(13..=20).collect::<Vec<_>>(), "with_audio.mp4");
}

// ---------------------------------------------------------------------------------------------
// RGB parity with the ffmpeg CLI (the Python reference decodes with it).

/// The command line documented in src/video.rs.
fn ffmpeg_rgb(path: &Path) -> Option<Vec<u8>> {
    let out = Command::new("ffmpeg")
        .args(["-nostdin", "-v", "error", "-i"])
        .arg(path)
        .args([
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-sws_flags",
            "area",
            "-fps_mode",
            "passthrough",
            "-",
        ])
        .output()
        .expect("the ffmpeg CLI runs (scripts/setup.sh installs it)");
    assert!(
        out.status.success(),
        "ffmpeg failed on {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    Some(out.stdout)
}

/// The ffmpeg CLI is part of the set-up (scripts/setup.sh); a missing one fails, never skips.
fn have_ffmpeg() -> bool {
    let ok = Command::new("ffmpeg").arg("-version").output().is_ok();
    assert!(ok, "ffmpeg CLI not found: run scripts/setup.sh");
    ok
}

/// Every frame of the clip equals the CLI's frame at the same index, bit for bit.
fn assert_cli_parity(path: &Path, total: usize) {
    let Some(cli) = ffmpeg_rgb(path) else { return };
    let w = match read_window(path, total, Target::Last, false) {
        Ok(w) => w,
        Err(e) => panic!("{e}"),
    };
    let size = w.frames[0].rgb.len();
    assert_eq!(
        cli.len(),
        size * total,
        "{}: CLI frame count",
        path.display()
    );
    for f in &w.frames {
        let theirs = &cli[f.index as usize * size..(f.index as usize + 1) * size];
        let max_diff = max_abs_diff(&f.rgb, theirs);
        assert_eq!(max_diff, 0, "{}: frame {} differs", path.display(), f.index);
    }
}

fn max_abs_diff(a: &[u8], b: &[u8]) -> u8 {
    a.iter()
        .zip(b)
        .map(|(x, y)| x.abs_diff(*y))
        .max()
        .unwrap_or(0)
}

#[test]
fn rgb_matches_the_ffmpeg_cli_on_fixtures() {
    if !have_ffmpeg() {
        return;
    }
    for (name, total) in [
        ("textured.mp4", 30),
        ("textured.mkv", 30),
        ("index.mp4", 40),
        ("index.mkv", 40),
        ("short10.mp4", 10),
    ] {
        assert_cli_parity(&clip(name), total);
    }
}

#[test]
fn rgb_matches_the_ffmpeg_cli_on_tagged_colour() {
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // BT.709 matrix, full range, and an odd size (no special-cased converter).
    for (name, size, extra) in [
        ("bt709.mp4", "160x90", &["-colorspace", "bt709"][..]),
        ("full.mp4", "160x90", &["-color_range", "pc"][..]),
        ("odd.mkv", "161x91", &["-pix_fmt", "yuv444p"][..]),
    ] {
        let path = dir.path().join(name);
        let status = Command::new("ffmpeg")
            .args(["-nostdin", "-v", "error", "-f", "lavfi", "-i"])
            .arg(format!("testsrc2=s={size}:rate=30"))
            .args(["-frames:v", "8", "-c:v", "libx264", "-threads", "1"])
            .args(extra)
            .arg(&path)
            .status()
            .unwrap();
        assert!(status.success(), "making {name}");
        assert_cli_parity(&path, 8);
    }
}

// ---------------------------------------------------------------------------------------------
// Seeking: a window far into a clip is decoded from a keyframe before it, and must be exactly
// what decoding from the first frame gives.

/// The fixtures' index pattern (scripts/make_clips.sh) on 320x180 testsrc2: each frame shows
/// its display index modulo 256.
const INDEX_GRAPH: &str = "geq=lum='if(lt(Y,40),16+219*mod(floor(N/pow(2,floor(X/40))),2),\
    if(lt(Y,80),235-219*mod(floor(N/pow(2,floor(X/40))),2),lum(X,Y)))':\
    cb='if(lt(Y,40),128,cb(X,Y))':cr='if(lt(Y,40),128,cr(X,Y))'";

/// Frames in the long clips made below (20 s at 30 fps).
const LONG_TOTAL: u64 = 600;

/// An index-encoded H.264 clip of `LONG_TOTAL` frames with B-frames and a keyframe every
/// 2 s; `filter` follows the index pattern in the filter graph, `extra` adds output options.
fn long_index_clip(
    dir: &Path,
    name: &str,
    x264_params: &str,
    filter: &str,
    extra: &[&str],
) -> PathBuf {
    let path = dir.join(name);
    let status = Command::new("ffmpeg")
        .args(["-nostdin", "-v", "error", "-f", "lavfi", "-i"])
        .arg("testsrc2=s=320x180:rate=30,format=yuv420p")
        .args(["-vf", &format!("{INDEX_GRAPH}{filter}")])
        .args(["-frames:v", &LONG_TOTAL.to_string()])
        .args([
            "-c:v", "libx264", "-preset", "veryfast", "-g", "60", "-bf", "3",
        ])
        .args(["-pix_fmt", "yuv420p", "-x264-params", x264_params])
        .args(extra)
        .arg(&path)
        .status()
        .expect("the ffmpeg CLI runs (scripts/setup.sh installs it)");
    assert!(status.success(), "making {name}");
    path
}

/// Every frame of `path` by a full decode (the streaming decoder never seeks), keeping only the
/// frames at `wanted` indices.
fn full_decode(path: &Path, wanted: &BTreeSet<u64>) -> (BTreeMap<u64, Frame>, u64) {
    let mut stream = importance_cli::video::open_stream(path).unwrap();
    let mut kept = BTreeMap::new();
    let mut total = 0;
    while let Some(frame) = stream.next_frame().unwrap() {
        total += 1;
        if wanted.contains(&frame.index) {
            kept.insert(frame.index, frame);
        }
    }
    (kept, total)
}

/// Windows (T, target) asked of every long clip: near the start (no keyframe to seek to),
/// across and just after GOP boundaries, in the middle and at the end.
fn long_cases() -> Vec<(usize, Target)> {
    let mut cases = vec![(16, Target::Last), (1, Target::Last), (61, Target::Last)];
    for k in [15, 59, 60, 74, 75, 76, 119, 120, 121, 300, 437, 598, 599] {
        cases.push((16, Target::Frame(k)));
    }
    cases.push((1, Target::Frame(120)));
    cases.push((1, Target::Frame(121)));
    cases
}

/// Each case's window equals the full decode's frames (index, time and pixels), and the pixels
/// show the right indices. Returns the traces.
fn check_long_clip(path: &Path) -> Vec<((usize, Target), DecodeTrace)> {
    let cases = long_cases();
    let last_of = |target: Target| match target {
        Target::Last => LONG_TOTAL - 1,
        Target::Frame(k) => k,
    };
    let mut wanted = BTreeSet::new();
    for &(t, target) in &cases {
        let last = last_of(target);
        wanted.extend(last + 1 - t as u64..=last);
    }
    let (reference, total) = full_decode(path, &wanted);
    assert_eq!(total, LONG_TOTAL, "{}: frames", path.display());
    let mut traces = Vec::new();
    for (t, target) in cases {
        let what = format!("{} T={t} {target:?}", path.display());
        let (w, trace) = match read_window_traced(path, t, target, false) {
            Ok(found) => found,
            Err(e) => panic!("{what}: {e}"),
        };
        let last = last_of(target);
        let expected: Vec<u64> = (last + 1 - t as u64..=last).collect();
        assert_eq!(indices(&w), expected, "{what}: Frame::index");
        assert_eq!(w.first_index, expected[0], "{what}");
        let pixels: Vec<u64> = expected.iter().map(|i| i % 256).collect();
        assert_eq!(
            pixel_indices(&w),
            pixels,
            "{what}: index read from the pixels"
        );
        for f in &w.frames {
            let r = &reference[&f.index];
            assert_eq!(
                f.timestamp_s, r.timestamp_s,
                "{what}: frame {} time",
                f.index
            );
            assert!(f.rgb == r.rgb, "{what}: frame {} pixels", f.index);
        }
        traces.push(((t, target), trace));
    }
    traces
}

#[test]
fn seeking_gives_exactly_the_frames_of_a_full_decode() {
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = long_index_clip(dir.path(), "long.mp4", "scenecut=0:open-gop=0", "", &[]);
    for ((t, target), trace) in check_long_clip(&path) {
        let first = match target {
            Target::Last => LONG_TOTAL - t as u64,
            Target::Frame(k) => k + 1 - t as u64,
        };
        // A keyframe every 60 frames: one at or before the window other than frame 0 means a
        // seek, which decodes frame 0 plus at most one GOP before the window.
        let want_seek = first >= 60;
        assert_eq!(trace.seeked, want_seek, "T={t} {target:?}: {trace:?}");
        if want_seek {
            assert!(
                trace.decoded <= 1 + 60 + t as u64 + 3,
                "T={t} {target:?}: {trace:?}"
            );
        }
    }
}

#[test]
fn clips_that_cannot_be_seeked_exactly_are_decoded_from_the_start() {
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mp4 = long_index_clip(dir.path(), "long.mp4", "scenecut=0:open-gop=0", "", &[]);
    // Matroska has no frame count and indexes keyframes only.
    let mkv = dir.path().join("long.mkv");
    let status = Command::new("ffmpeg")
        .args(["-nostdin", "-v", "error", "-i"])
        .arg(&mp4)
        .args(["-c", "copy"])
        .arg(&mkv)
        .status()
        .unwrap();
    assert!(status.success(), "making long.mkv");
    // Variable frame rate: after every 7th frame one period is left out, so times are not one
    // constant step apart.
    let vfr = long_index_clip(
        dir.path(),
        "vfr.mp4",
        "scenecut=0:open-gop=0",
        ",setpts='(N+floor(N/7))/30/TB'",
        &["-fps_mode", "passthrough"],
    );
    for path in [&mkv, &vfr] {
        for ((t, target), trace) in check_long_clip(path) {
            assert!(!trace.seeked, "{} T={t} {target:?}", path.display());
        }
    }
    // An open GOP: leading pictures after a keyframe refer to the GOP before it. Seeking may be
    // refused; either way the frames must be the full decode's (checked inside).
    let open = long_index_clip(dir.path(), "open.mp4", "scenecut=0:open-gop=1", "", &[]);
    check_long_clip(&open);
}
