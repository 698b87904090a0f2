//! `importance-cli stream` (and `score --draw`) as a user meets them: which frames are scored,
//! that each record is what `score --frame K` says, `--start/--end`, short videos, and the
//! pictures and video, checked by decoding them. Runs the real binary with the tiny models on a
//! 60-second 360p clip at 30 fps generated with the ffmpeg CLI (cached under target/tmp).

mod util;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use importance_cli::video::{self, Frame, Target};
use serde_json::Value;
use util::{fixture, score, temp_dir, write, Cli, Outcome, DETECTOR_TINY, IMPORTANCE_TINY};

/// Rows of the legend strip below a drawn 360p frame (`report::draw::legend_height`).
const STRIP_360P: u32 = 26;

/// Scores and boxes of a `stream` record against `score --frame K`.
const TOLERANCE: f64 = 1e-5;

/// Frames per window of the tiny importance model.
const T: u64 = 16;

const TEXTURED: &str = "fixtures/clips/textured.mp4";

/// The generated clip: 60 s, 640×360, 30 fps, 1800 frames (moving test pattern).
fn long_clip() -> &'static Path {
    static CLIP: OnceLock<PathBuf> = OnceLock::new();
    CLIP.get_or_init(|| {
        util::cached_testsrc_clip("stream-60s-360p-30fps.mp4", "640x360", 1800, &["-g", "60"])
    })
}

fn models(cli: Cli) -> Cli {
    cli.args(["--importance-model", fixture(IMPORTANCE_TINY)])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
}

/// `stream CLIP` with the tiny models.
fn stream(clip: impl AsRef<Path>) -> Cli {
    models(Cli::new().arg("stream").arg(clip.as_ref()))
}

/// Exit 0, and these JSON lines (from `text`, each a whole document ending in a newline).
fn lines(out: &Outcome, text: &str) -> Vec<Value> {
    assert!(
        !out.stderr.contains("panicked"),
        "a panic: {}\n{}",
        out.line,
        out.stderr
    );
    assert_eq!(out.code, Some(0), "{}\nstderr: {}", out.line, out.stderr);
    assert!(text.is_empty() || text.ends_with('\n'), "last line cut off");
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect()
}

fn indices(records: &[Value]) -> Vec<u64> {
    records
        .iter()
        .map(|r| r["frame"]["index"].as_u64().expect("frame.index"))
        .collect()
}

/// Equal up to `TOLERANCE` on numbers; path says where they differ.
fn assert_close(a: &Value, b: &Value, path: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= TOLERANCE, "{path}: {x} vs {y}");
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}: lengths differ");
            for (i, (x, y)) in x.iter().zip(y).enumerate() {
                assert_close(x, y, &format!("{path}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            let keys = |o: &serde_json::Map<String, Value>| o.keys().cloned().collect::<Vec<_>>();
            assert_eq!(keys(x), keys(y), "{path}: keys differ");
            // Stream's tracks persist across targets; `score` tracks its own window.
            for (k, v) in x.iter().filter(|(k, _)| k.as_str() != "track_id") {
                assert_close(v, &y[k], &format!("{path}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}

/// One full run over the long clip, with every output, shared by the tests that look at it.
struct FullRun {
    dir: PathBuf,
    records: Vec<Value>,
}

impl FullRun {
    fn pngs(&self) -> PathBuf {
        self.dir.join("pngs")
    }
    fn video(&self) -> PathBuf {
        self.dir.join("annotated.mp4")
    }
}

fn full_run() -> &'static FullRun {
    static RUN: OnceLock<FullRun> = OnceLock::new();
    RUN.get_or_init(|| {
        // Kept for the whole test binary (a static is never dropped); target/tmp is scratch.
        let dir = tempfile::Builder::new()
            .prefix("stream-full-")
            .tempdir_in(env!("CARGO_TARGET_TMPDIR"))
            .expect("temporary directory")
            .keep();
        let jsonl = dir.join("frames.jsonl");
        let out = stream(long_clip())
            .args(["--stride", "30", "--out"])
            .arg(&jsonl)
            .arg("--draw-dir")
            .arg(dir.join("pngs"))
            .arg("--render")
            .arg(dir.join("annotated.mp4"))
            .run();
        assert!(out.stdout.is_empty(), "with --out, stdout stays empty");
        // Not a terminal: no progress bar, and nothing else to say.
        assert!(out.stderr.is_empty(), "stderr: {}", out.stderr);
        let text = std::fs::read_to_string(&jsonl).unwrap_or_default();
        let records = lines(&out, &text);
        FullRun { dir, records }
    })
}

fn rgb_at(frame: &Frame, x: u32, y: u32) -> [u8; 3] {
    let i = ((y * frame.width + x) * 3) as usize;
    [frame.rgb[i], frame.rgb[i + 1], frame.rgb[i + 2]]
}

fn read_png(path: &Path) -> Frame {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: not a PNG: {e}", path.display()))
        .to_rgb8();
    Frame {
        index: 0,
        timestamp_s: 0.0,
        width: img.width(),
        height: img.height(),
        rgb: img.into_raw(),
    }
}

/// The frame K of a clip as the decoder gives it.
fn source_frame(clip: &Path, k: u64) -> Frame {
    let mut window = video::read_window(clip, 1, Target::Frame(k), false).expect("decode");
    window.frames.pop().expect("one frame")
}

/// Pixels on the left and right edges of a box's outline (at mid height).
fn outline_pixels(b: [f64; 4]) -> Vec<(u32, u32)> {
    let (x0, y0) = (b[0].floor() as u32, b[1].floor() as u32);
    let (x1, y1) = (b[2].ceil() as u32 - 1, b[3].ceil() as u32 - 1);
    let ym = (y0 + y1) / 2;
    let xm = (x0 + x1) / 2;
    vec![(x0, ym), (x1, ym), (xm, y1)]
}

fn box_of(object: &Value) -> [f64; 4] {
    let b = object["box"].as_array().expect("box");
    std::array::from_fn(|i| b[i].as_f64().expect("number"))
}

// --- which frames ------------------------------------------------------------------------------

#[test]
fn stream_scores_once_a_second_from_the_first_full_window() {
    let run = full_run();
    // k = T−1 + 30·j: 15, 45, …, 1785 — 60 windows in 1800 frames.
    let expected: Vec<u64> = (0..60).map(|j| T - 1 + 30 * j).collect();
    assert_eq!(indices(&run.records), expected);
    for r in &run.records {
        let k = r["frame"]["index"].as_u64().unwrap();
        let t = r["frame"]["timestamp_s"].as_f64().unwrap();
        assert!((t - k as f64 / 30.0).abs() < 1e-6, "frame {k} at {t} s");
        assert_eq!(r["window"]["first_index"], k + 1 - T);
        assert_eq!(r["window"]["frames"], T);
        assert_eq!(r["window"]["padded"], false);
        assert_eq!(
            (r["frame"]["width"].as_u64(), r["frame"]["height"].as_u64()),
            (Some(640), Some(360))
        );
    }
}

#[test]
fn stream_records_equal_score_frame_k() {
    let run = full_run();
    let clip = long_clip().to_string_lossy().into_owned();
    for j in [0usize, 30, 59] {
        let record = &run.records[j];
        let k = record["frame"]["index"].as_u64().unwrap();
        let single = score(&clip)
            .args(["--frame", &k.to_string()])
            .run()
            .success();
        assert!(
            !single["objects"].as_array().unwrap().is_empty(),
            "frame {k}: a test of nothing"
        );
        assert_close(record, &single, &format!("frame {k}"));
    }
}

#[test]
fn start_and_end_select_the_target_timestamps() {
    // Targets at 10.5, 11.5, …, 15.5 s; the JSON lines go to stdout without --out.
    let out = stream(long_clip())
        .args(["--stride", "30", "--start", "10", "--end", "16"])
        .run();
    let records = lines(&out, &out.stdout);
    assert_eq!(indices(&records), vec![315, 345, 375, 405, 435, 465]);

    // Inclusive bounds: exactly one target at 1.5 s.
    let out = stream(long_clip())
        .args(["--stride", "30", "--start", "1.5", "--end", "1.5"])
        .run();
    assert_eq!(indices(&lines(&out, &out.stdout)), vec![45]);

    // A stride other than the frame rate keeps the grid anchored at T−1.
    let out = stream(long_clip())
        .args(["--stride", "7", "--end", "1.2"])
        .run();
    assert_eq!(indices(&lines(&out, &out.stdout)), vec![15, 22, 29, 36]);
}

#[test]
fn a_range_without_targets_exits_3() {
    let clip = long_clip().to_string_lossy().into_owned();
    stream(&clip)
        .args(["--stride", "30", "--start", "1.6", "--end", "2.4"])
        .run()
        .failure(
            3,
            &["decode: ", &clip, "no target frame between 1.6 s and 2.4 s"],
        );
    stream(&clip)
        .args(["--start", "5", "--end", "4"])
        .run()
        .failure(2, &["--start 5 is after --end 4"]);
}

#[test]
fn a_video_shorter_than_the_window_emits_nothing_and_exits_3() {
    let clip = fixture("fixtures/clips/short10.mp4");
    let dir = temp_dir();
    let jsonl = dir.path().join("frames.jsonl");
    stream(clip)
        .arg("--out")
        .arg(&jsonl)
        .arg("--render")
        .arg(dir.path().join("v.mp4"))
        .run()
        .failure(
            3,
            &["decode: ", clip, "only 10 frames, need 16 for one window"],
        );
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert!(left.is_empty(), "files left behind: {left:?}");
    stream(clip).run().failure(3, &["only 10 frames"]);
}

#[test]
fn broken_and_missing_videos_exit_3() {
    stream(fixture("fixtures/clips/truncated.mp4"))
        .run()
        .failure(3, &["decode: ", "truncated.mp4", "truncated"]);
    stream("fixtures/clips/no-such.mp4")
        .run()
        .failure(3, &["no-such.mp4", "no such file"]);
}

#[test]
fn frame_directories_stream_too() {
    let dir = fixture("fixtures/clips/frames");
    let out = stream(dir).args(["--stride", "2"]).run();
    let records = lines(&out, &out.stdout);
    assert_eq!(indices(&records), vec![15, 17, 19]);
    let single = score(dir).args(["--frame", "17"]).run().success();
    assert_close(&records[1], &single, "frame 17");
}

// --- pictures ----------------------------------------------------------------------------------

#[test]
fn score_draw_writes_the_target_frame_with_its_boxes() {
    let dir = temp_dir();
    let proposals = write(
        dir.path(),
        "one-box.json",
        r#"[{"box": [100, 80, 220, 200], "label": "car", "score": 0.9}]"#,
    );
    let png = dir.path().join("drawn.png");
    let out = score(fixture(TEXTURED))
        .arg("--proposals")
        .arg(&proposals)
        .arg("--draw")
        .arg(&png)
        .run()
        .success();
    assert_eq!(
        out["objects"].as_array().unwrap().len(),
        1,
        "JSON on stdout"
    );

    let drawn = read_png(&png);
    let source = source_frame(Path::new(TEXTURED), 29);
    // The frame, and the legend strip below it (26 rows at 360p).
    assert_eq!(
        (drawn.width, drawn.height),
        (source.width, source.height + STRIP_360P)
    );
    for (x, y) in outline_pixels([100.0, 80.0, 220.0, 200.0]) {
        assert_ne!(
            rgb_at(&drawn, x, y),
            rgb_at(&source, x, y),
            "outline at ({x},{y})"
        );
    }
    // Far from the box and its label (which sits above it): untouched.
    for y in 0..source.height {
        for x in 0..source.width {
            let near = (80..=250).contains(&x) && (50..=220).contains(&y);
            if !near {
                assert_eq!(rgb_at(&drawn, x, y), rgb_at(&source, x, y), "({x},{y})");
            }
        }
    }
    // Nothing else was left in the directory (the PNG went through a temporary name).
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
}

#[test]
fn draw_to_an_unwritable_place_fails_with_nothing_on_stdout() {
    score(fixture(TEXTURED))
        .args(["--draw", "/nonexistent-dir/x.png"])
        .run()
        .failure(1, &["draw: /nonexistent-dir/x.png"]);
}

#[test]
fn draw_writes_the_format_its_name_says_and_refuses_other_names() {
    let dir = temp_dir();
    let jpg = dir.path().join("x.jpg");
    score(fixture(TEXTURED))
        .arg("--draw")
        .arg(&jpg)
        .run()
        .success();
    let bytes = std::fs::read(&jpg).unwrap();
    assert_eq!(&bytes[..3], [0xFF, 0xD8, 0xFF], "not a JPEG");
    for bad in ["x.gif", "x"] {
        score(fixture(TEXTURED))
            .arg("--draw")
            .arg(dir.path().join(bad))
            .run()
            .failure(2, &["--draw", ".png, .jpg or .jpeg"]);
    }
}

#[test]
fn outputs_that_are_inputs_are_refused_with_the_input_untouched() {
    let dir = temp_dir();
    let clip = dir.path().join("c.mp4");
    std::fs::copy(fixture(TEXTURED), &clip).unwrap();
    let before = std::fs::read(&clip).unwrap();
    for flag in ["--out", "--render"] {
        stream(&clip)
            .arg(flag)
            .arg(&clip)
            .run()
            .failure(2, &[flag, "that is the input"]);
    }
    stream(&clip)
        .arg("--out")
        .arg(fixture(IMPORTANCE_TINY))
        .run()
        .failure(2, &["--out", "that is the input"]);
    score(clip.to_str().unwrap())
        .arg("--draw")
        .arg(dir.path().join("c.mp4.png"))
        .run()
        .success();
    assert_eq!(std::fs::read(&clip).unwrap(), before);
}

#[test]
fn stream_destinations_are_checked_before_the_first_record() {
    let dir = temp_dir();
    let file = write(dir.path(), "a-file", "x");
    stream(fixture(TEXTURED))
        .arg("--render")
        .arg(dir.path().join("missing/v.mp4"))
        .run()
        .failure(1, &["render: ", "missing/v.mp4"]);
    stream(fixture(TEXTURED))
        .arg("--draw-dir")
        .arg(&file)
        .run()
        .failure(1, &["draw: ", "a-file"]);
}

#[test]
fn stream_draw_dir_has_one_png_per_record_showing_its_boxes() {
    let run = full_run();
    let mut names: Vec<String> = std::fs::read_dir(run.pngs())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let expected: Vec<String> = indices(&run.records)
        .iter()
        .map(|k| format!("{k:06}.png"))
        .collect();
    assert_eq!(names, expected);

    let record = &run.records[30];
    let k = record["frame"]["index"].as_u64().unwrap();
    let drawn = read_png(&run.pngs().join(format!("{k:06}.png")));
    let source = source_frame(long_clip(), k);
    assert_eq!((drawn.width, drawn.height), (640, 360 + STRIP_360P));
    let objects = record["objects"].as_array().unwrap();
    assert!(!objects.is_empty());
    // The most important object's box is drawn last: its outline is what shows.
    for (x, y) in outline_pixels(box_of(&objects[0])) {
        assert_ne!(
            rgb_at(&drawn, x, y),
            rgb_at(&source, x, y),
            "frame {k} ({x},{y})"
        );
    }
    // Far from every box (labels included, with margin): untouched.
    let far = |x: u32, y: u32| {
        objects.iter().all(|o| {
            let b = box_of(o);
            let (x, y) = (f64::from(x), f64::from(y));
            x < b[0].min(640.0 - 130.0) - 10.0
                || x > b[2].max(b[0] + 130.0) + 10.0
                || y < b[1] - 24.0
                || y > b[3] + 24.0
        })
    };
    let mut checked = 0;
    for y in (0..360).step_by(3) {
        for x in (0..640).step_by(3) {
            if far(x, y) {
                assert_eq!(
                    rgb_at(&drawn, x, y),
                    rgb_at(&source, x, y),
                    "frame {k} ({x},{y})"
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 0, "no pixel far from the boxes to check");
}

#[test]
fn render_is_an_h264_video_of_the_records() {
    let run = full_run();
    let mut frames = video::open_stream(&run.video()).expect("the rendered video decodes");
    assert!(
        (frames.fps() - 1.0).abs() < 1e-3,
        "30 fps / stride 30: {}",
        frames.fps()
    );
    let first_png = read_png(&run.pngs().join(format!("{:06}.png", T - 1)));
    let mut count = 0;
    while let Some(frame) = frames.next_frame().expect("decode") {
        assert_eq!((frame.width, frame.height), (640, 360 + STRIP_360P));
        if count == 0 {
            // The annotated picture, through lossy H.264.
            let diff: u64 = frame
                .rgb
                .iter()
                .zip(&first_png.rgb)
                .map(|(a, b)| u64::from(a.abs_diff(*b)))
                .sum();
            let mean = diff as f64 / frame.rgb.len() as f64;
            assert!(
                mean < 8.0,
                "first frame differs from its PNG by {mean} on average"
            );
        }
        count += 1;
    }
    assert_eq!(count, run.records.len());
    let codec = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .args(["stream=codec_name,pix_fmt", "-of", "csv=p=0"])
        .arg(run.video())
        .output()
        .expect("ffprobe");
    assert_eq!(
        String::from_utf8_lossy(&codec.stdout).trim(),
        "h264,yuv420p"
    );
    // No temporary file left beside it.
    let partial = std::fs::read_dir(&run.dir)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .contains("partial")
        })
        .count();
    assert_eq!(partial, 0);
}

#[test]
fn timings_are_in_every_line_with_the_flag() {
    let out = stream(fixture(TEXTURED))
        .args(["--stride", "5", "--timings"])
        .run();
    let records = lines(&out, &out.stdout);
    assert_eq!(indices(&records), [15, 20, 25]);
    for r in &records {
        let t = r["timings_ms"].as_object().expect("timings_ms");
        let mut names: Vec<_> = t.keys().map(String::as_str).collect();
        names.sort_unstable();
        assert_eq!(
            names,
            ["decode", "detect", "importance", "preprocess", "total"]
        );
    }
    let plain = stream(fixture(TEXTURED)).args(["--stride", "5"]).run();
    assert!(!plain.stdout.contains("timings_ms"));
}

#[test]
fn ctrl_c_and_sigterm_keep_the_lines_and_leave_no_partial_video() {
    for (signal, code) in [("INT", 130), ("TERM", 143)] {
        let dir = temp_dir();
        let (lines_path, video) = (dir.path().join("s.jsonl"), dir.path().join("s.mp4"));
        let mut child = stream(long_clip())
            .args(["--stride", "30", "--threads", "1"])
            .arg("--out")
            .arg(&lines_path)
            .arg("--render")
            .arg(&video)
            .command()
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("cannot start importance-cli");
        let start = std::time::Instant::now();
        while !std::fs::read(&lines_path).is_ok_and(|b| b.contains(&b'\n')) {
            assert!(child.try_wait().unwrap().is_none(), "stream ended early");
            assert!(start.elapsed().as_secs() < 120, "no line after 120 s");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let kill = Command::new("kill")
            .args([&format!("-{signal}"), &child.id().to_string()])
            .status()
            .expect("cannot run kill");
        assert!(kill.success());
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(code), "SIG{signal}: {status:?}");
        let text = std::fs::read_to_string(&lines_path).unwrap();
        assert!(text.ends_with('\n'), "a cut-off line");
        let n = text.lines().count();
        assert!((1..60).contains(&n), "{n} of 60 records: not mid-way");
        for line in text.lines() {
            serde_json::from_str::<Value>(line).expect("a malformed line");
        }
        let left: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|name| name != "s.jsonl")
            .collect();
        assert!(left.is_empty(), "SIG{signal} left {left:?}");
    }
}

#[test]
fn pad_short_is_refused_by_stream_which_cannot_use_it() {
    stream(fixture(TEXTURED))
        .arg("--pad-short")
        .run()
        .failure(2, &["--pad-short does not apply to stream"]);
}
