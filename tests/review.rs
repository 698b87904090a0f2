//! `stream --tracks-out`, `--timeline` and `--report` as a user meets them: `tracks.json`
//! against the records it summarises, the timeline picture against `tracks.json`, the refusals
//! made before any work, and Ctrl-C (none of the three is written, like `--render`'s video).
//! The review page in a browser is tests/python/test_review_page.py; the drawing's own pixels
//! are the unit tests of `report::timeline`.

mod util;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use serde_json::Value;
use util::{fixture, read_jsonl, temp_dir, write, Cli, DETECTOR_TINY, IMPORTANCE_TINY};

const TEXTURED: &str = "fixtures/clips/textured.mp4";

/// `report::timeline`'s layout: axis above the rows, margin below, rows of 20 pixels up to 60
/// tracks; the threshold's colour.
const AXIS: u32 = 26;
const BOTTOM: u32 = 6;
const ROW: u32 = 20;
const THRESHOLD_COLOUR: [u8; 3] = [200, 0, 200];

fn stream(clip: impl AsRef<Path>) -> Cli {
    Cli::new()
        .arg("stream")
        .arg(clip.as_ref())
        .args(["--importance-model", fixture(IMPORTANCE_TINY)])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
}

/// A 20 s 360p clip at 30 fps (cached under target/tmp), long enough to stop mid-way.
fn long_clip() -> &'static Path {
    static CLIP: OnceLock<PathBuf> = OnceLock::new();
    CLIP.get_or_init(|| util::cached_testsrc_clip("review-20s-360p-30fps.mp4", "640x360", 600, &[]))
}

/// Files in `dir` but `keep`.
fn others(dir: &Path, keep: &[&str]) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !keep.contains(&n.as_str()))
        .collect();
    names.sort();
    names
}

#[test]
fn tracks_json_is_the_records_summarised() {
    let dir = temp_dir();
    let (out, tracks, timeline, report) = (
        dir.path().join("r.jsonl"),
        dir.path().join("tracks.json"),
        dir.path().join("timeline.png"),
        dir.path().join("report.html"),
    );
    let run = stream(fixture(TEXTURED))
        .args(["--stride", "1", "--threshold", "0.5"])
        .arg("--out")
        .arg(&out)
        .arg("--tracks-out")
        .arg(&tracks)
        .arg("--timeline")
        .arg(&timeline)
        .arg("--report")
        .arg(&report)
        .run();
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let records = read_jsonl(&out);
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(&tracks).unwrap()).unwrap();
    assert_eq!(summary["schema_version"], 1);
    assert_eq!(summary["frames_scored"], records.len() as u64);
    assert_eq!(summary["threshold"], 0.5);

    // (track, frame) -> the record's importance; the same object at most once per frame.
    let mut objects: HashMap<(u64, u64), f64> = HashMap::new();
    for r in &records {
        let frame = r["frame"]["index"].as_u64().unwrap();
        for o in r["objects"].as_array().unwrap() {
            let id = o["track_id"].as_u64().expect("every object has a track_id");
            let imp = o["importance"].as_f64().unwrap();
            let kept = objects.entry((id, frame)).or_insert(imp);
            *kept = kept.max(imp);
        }
    }
    let entries = summary["tracks"].as_array().unwrap();
    assert!(!entries.is_empty(), "the clip has objects");
    let mut points = 0;
    for t in entries {
        let id = t["track_id"].as_u64().unwrap();
        let series = t["series"].as_array().unwrap();
        assert_eq!(t["frames"], series.len() as u64);
        let mut peak = (f64::NEG_INFINITY, 0);
        let mut above = 0;
        for p in series {
            let (frame, time, imp) = (
                p[0].as_u64().unwrap(),
                p[1].as_f64().unwrap(),
                p[2].as_f64().unwrap(),
            );
            // Every value is its record's, exactly (both are the same f32 printed).
            assert_eq!(
                objects.get(&(id, frame)),
                Some(&imp),
                "track {id} frame {frame}"
            );
            let record = records
                .iter()
                .find(|r| r["frame"]["index"] == frame)
                .unwrap();
            assert_eq!(record["frame"]["timestamp_s"].as_f64(), Some(time));
            if imp > peak.0 {
                peak = (imp, frame);
            }
            above += u64::from(imp >= 0.5);
        }
        points += series.len();
        assert_eq!(t["peak_importance"].as_f64(), Some(peak.0), "track {id}");
        assert_eq!(t["peak_frame"], peak.1);
        assert_eq!(t["first_frame"], series[0][0]);
        assert_eq!(t["last_frame"], series[series.len() - 1][0]);
        assert_eq!(t["frames_at_or_above_threshold"], above);
        let interval = summary["interval_s"].as_f64().unwrap();
        let time_above = t["time_at_or_above_threshold_s"].as_f64().unwrap();
        assert!((time_above - above as f64 * interval).abs() < 1e-9);
    }
    assert_eq!(points, objects.len(), "every (track, frame) of the records");

    // The timeline: one row per track, the threshold across each.
    let png = image::open(&timeline).unwrap().to_rgb8();
    let n = entries.len() as u32;
    assert_eq!(png.height(), AXIS + n * ROW + BOTTOM, "one row per track");
    for row in 0..n {
        let (top, floor) = (AXIS + row * ROW + 2, AXIS + row * ROW + ROW - 3);
        let y = floor - ((floor - top) as f64 * 0.5).round() as u32;
        assert_eq!(
            png.get_pixel(png.width() - 13, y).0,
            THRESHOLD_COLOUR,
            "row {row}"
        );
    }
    let page = std::fs::read_to_string(&report).unwrap();
    assert!(page.contains("<img id=\"timeline\""));
    for t in entries {
        assert!(page.contains(&format!("data-track=\"{}\"", t["track_id"])));
    }
    assert_eq!(others(dir.path(), &[]).len(), 4, "no temporary file left");
}

#[test]
fn bad_destinations_are_refused_before_any_work() {
    let dir = temp_dir();
    let clip = dir.path().join("c.mp4");
    std::fs::copy(fixture(TEXTURED), &clip).unwrap();
    let file = write(dir.path(), "a-file", "x");
    for (flag, stage) in [
        ("--tracks-out", "tracks: "),
        ("--timeline", "timeline: "),
        ("--report", "report: "),
    ] {
        let out = dir.path().join("r.jsonl");
        // A missing folder, a file for a folder, a folder for a file: exit 1 as for --render,
        // and no record written.
        for bad in [
            dir.path().join("missing/x.out"),
            file.join("x.out"),
            dir.path().to_path_buf(),
        ] {
            stream(&clip)
                .arg("--out")
                .arg(&out)
                .arg(flag)
                .arg(&bad)
                .run()
                .failure(1, &[stage]);
            assert!(!out.exists(), "{flag} {bad:?}: no line written");
        }
        // The clip itself: exit 2, the clip untouched.
        stream(&clip)
            .arg(flag)
            .arg(&clip)
            .run()
            .failure(2, &[flag, "that is the input"]);
    }
    assert_eq!(
        std::fs::read(&clip).unwrap(),
        std::fs::read(fixture(TEXTURED)).unwrap()
    );
    assert_eq!(others(dir.path(), &[]), ["a-file", "c.mp4"]);
}

#[test]
fn ctrl_c_keeps_the_lines_and_writes_no_track_output() {
    let dir = temp_dir();
    let out = dir.path().join("r.jsonl");
    let mut child = stream(long_clip())
        .args(["--stride", "1"])
        .arg("--out")
        .arg(&out)
        .arg("--tracks-out")
        .arg(dir.path().join("tracks.json"))
        .arg("--timeline")
        .arg(dir.path().join("timeline.png"))
        .arg("--report")
        .arg(dir.path().join("report.html"))
        .command()
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while std::fs::read_to_string(&out).map_or(true, |s| s.lines().count() < 2) {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no record written"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // SAFETY: kill with the child's own pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let lines = read_jsonl(&out).len();
    assert!(
        (2..585).contains(&lines),
        "stopped mid-way: {lines} records"
    );
    assert_eq!(others(dir.path(), &[]), ["r.jsonl"], "nothing else written");
}
