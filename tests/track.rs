//! Tracks (issue 34): `track_id` in the records of `score`, `stream` and `batch`, `--detections`
//! (MOTChallenge det.txt) in place of the detector, `stream --mot-out` and `track`, and every
//! bad detections file of a table refused with its file and line, exit 3 and nothing written.
//! Runs the real binary with the tiny fixture models, and the synthetic demo models where real
//! objects are needed.

mod util;

use std::path::{Path, PathBuf};

use serde_json::Value;
use util::{fixture, read_jsonl, score, temp_dir, write, Cli, IMPORTANCE_TINY};

/// 30 frames, 640×360, 30 fps.
const TEXTURED: &str = "fixtures/clips/textured.mp4";
/// 30 frames of the synthetic world: a car ahead, pedestrians crossing.
const CROSSING: &str = "fixtures/synth/crossing/clip_00001.mp4";

/// The tiny importance model alone, for runs with `--detections`.
fn tiny_importance(cli: Cli) -> Cli {
    cli.args(["--importance-model", fixture(IMPORTANCE_TINY)])
}

fn synth(cli: Cli) -> Cli {
    cli.args(["--models", "synth"])
}

/// MOT rows `(frame, id, [left, top, width, height], conf)`.
fn mot_rows(text: &str) -> Vec<(u64, u64, [f64; 4], f64)> {
    text.lines()
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
            assert_eq!(f.len(), 10, "{l}");
            assert_eq!(&f[7..], &[-1.0, -1.0, -1.0], "{l}");
            (f[0] as u64, f[1] as u64, [f[2], f[3], f[4], f[5]], f[6])
        })
        .collect()
}

/// Two boxes that pass each other (overlapping for several frames, at IoU up to 0.6), as a
/// det.txt without ids: one at y = 100 moving right, one at y = 110 moving left.
fn crossing_det() -> String {
    let mut text = String::new();
    for k in 0..40u32 {
        let a = format!("{},-1,{},100,60,40,0.9,-1,-1,-1\n", k + 1, 100 + 10 * k);
        let b = format!("{},-1,{},110,60,40,0.9,-1,-1,-1\n", k + 1, 500 - 10 * k);
        // The detector's order changes halfway: ids must follow the boxes, not the order.
        if k < 20 {
            text.push_str(&(a + &b));
        } else {
            text.push_str(&(b + &a));
        }
    }
    text
}

#[test]
fn track_keeps_ids_through_a_crossing() {
    let dir = temp_dir();
    let det = write(dir.path(), "det.txt", &crossing_det());
    let out = dir.path().join("out.txt");
    let run = Cli::new()
        .arg("track")
        .arg(&det)
        .arg("--mot-out")
        .arg(&out)
        .run();
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let rows = mot_rows(&std::fs::read_to_string(&out).unwrap());
    assert_eq!(rows.len(), 80);
    // The object that starts on the left (y = 100) keeps one id, the other another.
    for (frame, id, b, _) in &rows {
        let expected = if b[1] == 100.0 { 1 } else { 2 };
        assert_eq!(*id, expected, "frame {frame}: {b:?}");
    }
    // stdout when no --mot-out is given: the same text.
    let run = Cli::new().arg("track").arg(&det).run();
    assert_eq!(run.stdout, std::fs::read_to_string(&out).unwrap());
}

/// The objects of a record in slot order (by detector score, as the pipeline ranks them), as
/// MOT lines of its frame.
fn det_lines(record: &Value) -> String {
    let frame = record["frame"]["index"].as_u64().unwrap() + 1;
    let mut objects: Vec<&Value> = record["objects"].as_array().unwrap().iter().collect();
    objects.sort_by(|a, b| {
        let (a, b) = (a["detector_score"].as_f64(), b["detector_score"].as_f64());
        b.partial_cmp(&a).unwrap()
    });
    objects
        .iter()
        .map(|o| {
            let b: Vec<f64> = o["box"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            // The record's numbers are f32s written in full: left + width gives x2 back.
            format!(
                "{frame},-1,{},{},{},{},{},-1,-1,-1\n",
                b[0] as f32,
                b[1] as f32,
                b[2] as f32 - b[0] as f32,
                b[3] as f32 - b[1] as f32,
                o["detector_score"]
            )
        })
        .collect()
}

/// What must agree between two records of the same frame.
fn objects(record: &Value) -> Vec<(u64, Vec<f64>, f64, f64)> {
    record["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            let b = o["box"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            (
                o["track_id"].as_u64().unwrap(),
                b,
                o["detector_score"].as_f64().unwrap(),
                o["importance"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn a_detections_file_of_the_detectors_boxes_gives_the_detector_path() {
    let dir = temp_dir();
    let out = dir.path().join("detector.jsonl");
    let run = synth(Cli::new().args(["stream", fixture(CROSSING), "--stride", "1"]))
        .arg("--out")
        .arg(&out)
        .run();
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let by_detector = read_jsonl(&out);
    assert_eq!(by_detector.len(), 15);
    assert!(
        by_detector
            .iter()
            .any(|r| r["objects"].as_array().unwrap().len() >= 2),
        "the demo detector finds objects in {CROSSING}"
    );
    let det: String = by_detector.iter().map(det_lines).collect();
    let det = write(dir.path(), "det.txt", &det);
    let from_file = dir.path().join("file.jsonl");
    let run = synth(Cli::new().args(["stream", fixture(CROSSING), "--stride", "1"]))
        .arg("--detections")
        .arg(&det)
        .arg("--out")
        .arg(&from_file)
        .run();
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let by_file = read_jsonl(&from_file);
    assert_eq!(by_file.len(), by_detector.len());
    for (a, b) in by_detector.iter().zip(&by_file) {
        assert_eq!(a["frame"], b["frame"]);
        assert_eq!(objects(a), objects(b), "frame {}", a["frame"]["index"]);
        assert_eq!(
            b["models"]["detector"]["detections"].as_str(),
            Some(det.to_str().unwrap())
        );
    }
    // `score` of the last frame, tracked over its window: the same boxes and scores; the ids
    // of a window's own tracks.
    let last = by_detector.last().unwrap();
    let scored = synth(Cli::new().args(["score", fixture(CROSSING)]))
        .arg("--detections")
        .arg(&det)
        .run()
        .success();
    let strip = |v: Vec<(u64, Vec<f64>, f64, f64)>| {
        v.into_iter()
            .map(|(_, b, s, i)| (b, s, i))
            .collect::<Vec<_>>()
    };
    assert_eq!(strip(objects(&scored)), strip(objects(last)));
}

#[test]
fn every_object_has_a_track_id_and_stream_ids_persist() {
    let record = score(fixture(TEXTURED)).run().success();
    assert_eq!(record["schema_version"], 2);
    let ids: Vec<u64> = record["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["track_id"].as_u64().expect("track_id"))
        .collect();
    assert!(!ids.is_empty(), "the tiny detector finds objects");
    // One frame tracked: ids 1..=K, one per object.
    let mut sorted = ids.clone();
    sorted.sort();
    assert_eq!(sorted, (1..=ids.len() as u64).collect::<Vec<_>>());

    let dir = temp_dir();
    let out = dir.path().join("s.jsonl");
    let mot = dir.path().join("mot.txt");
    let run = synth(Cli::new().args(["stream", fixture(CROSSING), "--stride", "1"]))
        .arg("--out")
        .arg(&out)
        .arg("--mot-out")
        .arg(&mot)
        .run();
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let records = read_jsonl(&out);
    let rows = mot_rows(&std::fs::read_to_string(&mot).unwrap());
    // Every object of every record is a MOT row of its frame with its id and box.
    let mut seen = 0;
    for r in &records {
        let frame = r["frame"]["index"].as_u64().unwrap() + 1;
        for (id, b, s, _) in objects(r) {
            seen += 1;
            assert!(
                rows.iter().any(|(f, i, m, c)| *f == frame
                    && *i == id
                    && (m[0] - b[0]).abs() < 1e-3
                    && (m[2] - (b[2] - b[0])).abs() < 1e-3
                    && (c - s).abs() < 1e-6),
                "frame {frame} track {id} missing from the MOT file"
            );
        }
    }
    assert!(rows.len() >= seen);
    // The three pedestrians of the clip are in every frame: each keeps its id, which follows
    // its box (no jump between consecutive frames).
    let by_id = |r: &Value| -> std::collections::BTreeMap<u64, f64> {
        objects(r)
            .into_iter()
            .map(|(id, b, _, _)| (id, b[0]))
            .collect()
    };
    let first = by_id(&records[0]);
    assert_eq!(first.len(), 3, "three pedestrians in {CROSSING}");
    let mut previous = first.clone();
    for r in &records[1..] {
        let now = by_id(r);
        assert_eq!(
            now.keys().collect::<Vec<_>>(),
            first.keys().collect::<Vec<_>>(),
            "frame {}: ids changed",
            r["frame"]["index"]
        );
        for (id, x) in &now {
            assert!((x - previous[id]).abs() < 10.0, "track {id} jumped");
        }
        previous = now;
    }
}

/// A bad detections file: the lines, and what the one-line error must say.
struct Bad {
    name: &'static str,
    text: String,
    needles: Vec<String>,
}

fn bad_files() -> Vec<Bad> {
    let ok = "1,-1,10,10,50,40,0.9,-1,-1,-1\n";
    let mut table = vec![
        (
            "too few fields",
            format!("{ok}2,-1,10,10,50,40\n"),
            ":2:",
            "6 fields",
        ),
        (
            "too many fields",
            "1,-1,10,10,50,40,0.9,-1,-1,-1,7\n".into(),
            ":1:",
            "11 fields",
        ),
        (
            "not a number",
            "1,-1,ten,10,50,40,0.9\n".into(),
            ":1:",
            "left `ten`",
        ),
        (
            "negative width",
            format!("{ok}{ok}3,-1,10,10,-5,40,0.9\n"),
            ":3:",
            "negative size",
        ),
        (
            "negative height",
            "1,-1,10,10,5,-0.5,0.9\n".into(),
            ":1:",
            "negative size",
        ),
        (
            "frame 0",
            "0,-1,10,10,50,40,0.9\n".into(),
            ":1:",
            "frames start at 1",
        ),
        (
            "fractional frame",
            "1.5,-1,10,10,50,40,0.9\n".into(),
            ":1:",
            "frame `1.5`",
        ),
        (
            "conf not finite",
            "1,-1,10,10,50,40,nan\n".into(),
            ":1:",
            "conf `nan`",
        ),
        (
            "infinite as f32",
            "1,-1,1e300,10,50,40,0.9\n".into(),
            ":1:",
            "left `1e300`",
        ),
        (
            "a frame past the end",
            format!("{ok}31,-1,10,10,50,40,0.9\n"),
            ":2:",
            "frame 31 is past the end",
        ),
    ];
    // A file made for a 60-frame clip, given with the 30-frame one.
    let longer: String = (1..=60)
        .map(|f| format!("{f},-1,10,10,50,40,0.9,-1,-1,-1\n"))
        .collect();
    table.push((
        "a file for a longer clip",
        longer,
        ":60:",
        "frame 60 is past the end",
    ));
    table
        .into_iter()
        .map(|(name, text, line, cause)| Bad {
            name,
            text,
            needles: vec![line.to_string(), cause.to_string()],
        })
        .collect()
}

fn check_refused(out: &util::Outcome, file: &Path, bad: &Bad) {
    let mut needles: Vec<String> = vec![format!("detections: {}", file.display())];
    needles.extend(bad.needles.iter().cloned());
    let needles: Vec<&str> = needles.iter().map(String::as_str).collect();
    out.failure(3, &needles);
}

#[test]
fn bad_detections_files_are_refused_with_file_and_line_and_nothing_written() {
    let dir = temp_dir();
    for bad in bad_files() {
        let file = write(dir.path(), "det.txt", &bad.text);
        let scored = tiny_importance(Cli::new().args(["score", fixture(TEXTURED)]))
            .arg("--detections")
            .arg(&file)
            .run();
        check_refused(&scored, &file, &bad);

        let out = dir.path().join("s.jsonl");
        let mot = dir.path().join("mot.txt");
        let streamed =
            tiny_importance(Cli::new().args(["stream", fixture(TEXTURED), "--stride", "1"]))
                .arg("--detections")
                .arg(&file)
                .arg("--out")
                .arg(&out)
                .arg("--mot-out")
                .arg(&mot)
                .run();
        check_refused(&streamed, &file, &bad);
        assert!(
            !out.exists(),
            "{}: stream wrote {}",
            bad.name,
            out.display()
        );
        assert!(
            !mot.exists(),
            "{}: stream wrote {}",
            bad.name,
            mot.display()
        );
        let leftovers: Vec<PathBuf> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p != &file)
            .collect();
        assert!(leftovers.is_empty(), "{}: {leftovers:?}", bad.name);

        // `track` knows no clip: only the file's own faults.
        if !bad.name.contains("past the end") && !bad.name.contains("longer") {
            let tracked = Cli::new()
                .arg("track")
                .arg(&file)
                .arg("--mot-out")
                .arg(&mot)
                .run();
            check_refused(&tracked, &file, &bad);
            assert!(!mot.exists(), "{}: track wrote {}", bad.name, mot.display());
        }
    }
}

#[test]
fn batch_reads_one_detections_file_per_clip_stem() {
    let dir = temp_dir();
    let dets = dir.path().join("dets");
    std::fs::create_dir(&dets).unwrap();
    write(
        &dets,
        "textured.txt",
        "30,-1,10,10,50,40,0.9\n30,-1,300,100,80,60,0.7\n",
    );
    let out = dir.path().join("b.jsonl");
    let run = tiny_importance(Cli::new().args([
        "batch",
        fixture(TEXTURED),
        fixture("fixtures/clips/short10.mp4"),
    ]))
    .args(["--pad-short", "--detections"])
    .arg(&dets)
    .arg("--out")
    .arg(&out)
    .arg("-q")
    .run();
    // short10 has no file: its record is an error of stage `detections`; the batch exits 1.
    assert_eq!(run.code, Some(1), "{}", run.stderr);
    let records = read_jsonl(&out);
    assert_eq!(records.len(), 2);
    let scored = &records[1];
    assert_eq!(scored["clip"], fixture(TEXTURED));
    let boxes: Vec<(u64, f64)> = scored["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            (
                o["track_id"].as_u64().unwrap(),
                o["box"][0].as_f64().unwrap(),
            )
        })
        .collect();
    let mut boxes = boxes;
    boxes.sort_by_key(|a| a.0);
    assert_eq!(boxes, vec![(1, 10.0), (2, 300.0)]);
    assert_eq!(records[0]["error"]["stage"], "detections", "{}", records[0]);
    // A file instead of a folder: a usage error before any clip.
    let file = write(dir.path(), "one.txt", "1,-1,1,1,1,1,1\n");
    let run = tiny_importance(Cli::new().args(["batch", fixture(TEXTURED)]))
        .arg("--detections")
        .arg(&file)
        .arg("--out")
        .arg(dir.path().join("c.jsonl"))
        .run();
    assert_eq!(run.code, Some(2), "{}", run.stderr);
    assert!(!dir.path().join("c.jsonl").exists());
}
