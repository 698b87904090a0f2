//! `stream --mot-out` is read back by py-motmetrics, the field's tool (issue 34's acceptance):
//! `motmetrics.io.loadtxt(FILE, fmt="mot15-2D")` in the repository's `.venv` loads every row,
//! each record's object is there under its frame and track id with its box and score, a track's
//! gap is filled at the frames between, and the tracks scored against themselves get IDF1 1.
//!
//! Needs `.venv/bin/python` with motmetrics (scripts/setup.sh installs both): without them the
//! test fails, saying so, rather than passing untested.

mod util;

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use serde_json::Value;
use util::{fixture, read_jsonl, root, temp_dir, write, Cli, IMPORTANCE_TINY};

/// 30 frames of the synthetic world: a car ahead, pedestrians crossing.
const CROSSING: &str = "fixtures/synth/crossing/clip_00001.mp4";
/// 30 frames, 640×360, 30 fps.
const TEXTURED: &str = "fixtures/clips/textured.mp4";

/// Reads a MOT file with motmetrics and prints its rows and the tracks' IDF1 against themselves.
/// motmetrics 1.4.0 (the latest) still calls numpy's `asfarray`, which numpy 2 removed.
const READ_BACK: &str = r#"
import json, sys
import numpy as np
if not hasattr(np, "asfarray"):
    np.asfarray = lambda a, dtype=np.float64: np.asarray(a, dtype=dtype)
import motmetrics as mm
table = mm.io.loadtxt(sys.argv[1], fmt="mot15-2D")
acc = mm.utils.compare_to_groundtruth(table, table, "iou", distth=0.5)
idf1 = mm.metrics.create().compute(acc, metrics=["idf1"]).iloc[0, 0]
rows = [[int(f), int(i), float(r["X"]), float(r["Y"]), float(r["Width"]), float(r["Height"]),
         float(r["Confidence"])] for (f, i), r in table.iterrows()]
print(json.dumps({"rows": rows, "idf1": float(idf1)}))
"#;

/// A row as motmetrics gives it: (frame, id, [X, Y, width, height], confidence).
type Row = (u64, u64, [f64; 4], f64);

/// The rows py-motmetrics reads from `mot`, and the IDF1 of the tracks against themselves.
fn read_back(mot: &Path) -> (Vec<Row>, f64) {
    let python = root().join(".venv/bin/python");
    assert!(
        python.exists(),
        "{} is missing: run scripts/setup.sh (py-motmetrics reads the MOT output back)",
        python.display()
    );
    let out = std::process::Command::new(&python)
        .arg("-c")
        .arg(READ_BACK)
        .arg(mot)
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", python.display()));
    assert!(
        out.status.success(),
        "py-motmetrics could not read {} back (is motmetrics installed in .venv? scripts/setup.sh \
         installs it):\n{}",
        mot.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("the read-back's JSON");
    let rows = v["rows"]
        .as_array()
        .expect("rows")
        .iter()
        .map(|r| {
            let n = |k: usize| r[k].as_f64().expect("a number");
            (n(0) as u64, n(1) as u64, [n(2), n(3), n(4), n(5)], n(6))
        })
        .collect();
    (rows, v["idf1"].as_f64().expect("idf1"))
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Every object of every record is a row at (frame.index + 1, track_id) with its box (motmetrics
/// moves X and Y by -1, MOTChallenge's 1-based pixels) and its detector score.
fn assert_records_in(records: &[Value], rows: &[Row]) -> usize {
    let mut objects = 0;
    for record in records {
        let frame = record["frame"]["index"].as_u64().expect("frame.index") + 1;
        for o in record["objects"].as_array().expect("objects") {
            let id = o["track_id"].as_u64().expect("track_id");
            let b: Vec<f64> = (0..4).map(|k| num(&o["box"][k])).collect();
            let row = rows
                .iter()
                .find(|r| r.0 == frame && r.1 == id)
                .unwrap_or_else(|| panic!("frame {frame}: no row for track {id}"));
            let want = [b[0] - 1.0, b[1] - 1.0, b[2] - b[0], b[3] - b[1]];
            for (got, want) in row.2.iter().zip(want) {
                assert!(
                    (got - want).abs() < 1e-3,
                    "frame {frame} id {id}: {row:?}, {b:?}"
                );
            }
            assert!((row.3 - num(&o["detector_score"])).abs() < 1e-5, "{row:?}");
            objects += 1;
        }
    }
    objects
}

/// `stream CLIP --stride 1 ARGS --out --mot-out` in `dir`: its records and its MOT file.
fn stream(dir: &Path, clip: &str, args: &[OsString]) -> (Vec<Value>, PathBuf) {
    let (mot, lines) = (dir.join("mot.txt"), dir.join("s.jsonl"));
    let run = Cli::new()
        .args(["stream", fixture(clip), "--stride", "1"])
        .args(args)
        .arg("--out")
        .arg(&lines)
        .arg("--mot-out")
        .arg(&mot)
        .run();
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    (read_jsonl(&lines), mot)
}

#[test]
fn stream_mot_out_is_read_back_by_motmetrics() {
    let dir = temp_dir();
    let (records, mot) = stream(dir.path(), CROSSING, &["--models".into(), "synth".into()]);
    let (rows, idf1) = read_back(&mot);
    let objects = assert_records_in(&records, &rows);
    assert!(
        objects >= records.len(),
        "{objects} objects in {} records",
        records.len()
    );
    // The records' objects and nothing else: no gap in these tracks to fill.
    assert_eq!(rows.len(), objects);
    assert_eq!(idf1, 1.0);
}

/// A detections file with one object missing from frame 18 (1-based; the tiny model's first
/// target is frame 16): its track is found again at frame 19, and the MOT output fills frame 18
/// with the box halfway, which motmetrics reads too.
#[test]
fn a_filled_gap_is_read_back_too() {
    let dir = temp_dir();
    let mut det = String::new();
    for f in 16..=22u32 {
        let x = 100 + 10 * f;
        det.push_str(&format!("{f},-1,{x},50,80,60,0.9,-1,-1,-1\n"));
        if f != 18 {
            det.push_str(&format!("{f},-1,{},200,60,90,0.8,-1,-1,-1\n", 400 - 10 * f));
        }
    }
    let det = write(dir.path(), "det.txt", &det);
    let mut args: Vec<OsString> = [
        "--end",
        "0.71",
        "--importance-model",
        fixture(IMPORTANCE_TINY),
    ]
    .map(OsString::from)
    .into();
    args.extend(["--detections".into(), det.into()]);
    let (records, mot) = stream(dir.path(), TEXTURED, &args);
    assert_eq!(records.len(), 7);
    let (rows, idf1) = read_back(&mot);
    assert_eq!(assert_records_in(&records, &rows), 13);
    assert_eq!(rows.len(), 14, "{rows:?}");
    // The filled row: the second object's track at frame 18, halfway between frames 17 and 19.
    let id = records[1]["objects"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| num(&o["box"][1]) == 200.0)
        .and_then(|o| o["track_id"].as_u64())
        .expect("the second object");
    let filled = rows
        .iter()
        .find(|r| r.0 == 18 && r.1 == id)
        .unwrap_or_else(|| panic!("no filled row at frame 18: {rows:?}"));
    assert_eq!(filled.2, [220.0 - 1.0, 200.0 - 1.0, 60.0, 90.0]);
    assert_eq!(idf1, 1.0);
}
