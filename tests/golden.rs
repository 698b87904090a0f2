//! Golden regression: every good fixture clip scored with the tiny fixture models must match the
//! committed JSON in `fixtures/expected/`, within the tolerances below.
//!
//! The goldens are regenerated only by `scripts/update_goldens.sh` (release binary); this test
//! never writes them.

mod util;

use std::collections::BTreeSet;

use serde_json::Value;
use util::{fixture, root, score};

/// Tolerances, in one place.
mod tolerance {
    /// `importance` and `detector_score`.
    pub const SCORE: f64 = 1e-4;
    /// `box`, in pixels.
    pub const BOX_PX: f64 = 0.01;
    /// `box_norm`: 0.01 px on a frame of 1000 px or less.
    pub const BOX_NORM: f64 = 1e-5;
}

/// Fields not compared: where the models were loaded from depends on the checkout, and
/// `timings_ms` (present with `--timings`) on the machine and its load.
const IGNORED: [&str; 3] = [
    "models.importance.path",
    "models.detector.path",
    "timings_ms",
];

/// (golden name, clip, extra arguments). `scripts/update_goldens.sh` has the same list; the
/// `every_golden_has_a_case` test keeps the two in step.
const CASES: [(&str, &str, &[&str]); 6] = [
    ("textured.mp4", "fixtures/clips/textured.mp4", &[]),
    ("textured.mkv", "fixtures/clips/textured.mkv", &[]),
    ("index.mp4", "fixtures/clips/index.mp4", &[]),
    ("index.mkv", "fixtures/clips/index.mkv", &[]),
    ("frames", "fixtures/clips/frames", &[]),
    (
        "short10.mp4",
        "fixtures/clips/short10.mp4",
        &["--pad-short"],
    ),
];

fn golden_path(name: &str) -> String {
    format!("fixtures/expected/{name}.json")
}

fn check(name: &str) {
    check_with(name, &[]);
}

fn check_with(name: &str, more: &[&str]) {
    let (_, clip, extra) = CASES
        .iter()
        .find(|c| c.0 == name)
        .unwrap_or_else(|| panic!("no case {name}"));
    let golden = golden_path(name);
    let text = std::fs::read_to_string(root().join(fixture(&golden)))
        .unwrap_or_else(|e| panic!("{golden}: {e}"));
    let expected: Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{golden}: not JSON: {e}"));
    let actual = score(fixture(clip))
        .args(extra.iter().chain(more))
        .run()
        .success();

    let mut diffs = Vec::new();
    compare("", &expected, &actual, &mut diffs);
    assert!(
        diffs.is_empty(),
        "{clip} differs from {golden} (if the change is intended, run scripts/update_goldens.sh):\n  {}",
        diffs.join("\n  ")
    );
}

/// Record every difference as `path: expected X, got Y`, with objects named by index and label.
fn compare(path: &str, expected: &Value, actual: &Value, diffs: &mut Vec<String>) {
    if IGNORED.contains(&path) {
        return;
    }
    let tol = match path.rsplit('.').next().unwrap_or("") {
        "importance" | "detector_score" => Some(tolerance::SCORE),
        f if f.starts_with("box[") => Some(tolerance::BOX_PX),
        f if f.starts_with("box_norm[") => Some(tolerance::BOX_NORM),
        _ => None,
    };
    match (expected, actual) {
        (Value::Object(e), Value::Object(a)) => {
            let compared = |k: &&String| !IGNORED.contains(&join(path, k).as_str());
            let ek: Vec<_> = e.keys().filter(compared).collect();
            let ak: Vec<_> = a.keys().filter(compared).collect();
            if ek != ak {
                diffs.push(format!("{path}: keys {ek:?}, got {ak:?}"));
            }
            for (k, ev) in e {
                if let Some(av) = a.get(k) {
                    compare(&join(path, k), ev, av, diffs);
                }
            }
        }
        (Value::Array(e), Value::Array(a)) => {
            if e.len() != a.len() {
                diffs.push(format!("{path}: {} entries, got {}", e.len(), a.len()));
            }
            for (i, (ev, av)) in e.iter().zip(a).enumerate() {
                let label = ev.get("label").and_then(Value::as_str);
                let at = match label {
                    Some(l) => format!("{path}[{i}] ({l})"),
                    None => format!("{path}[{i}]"),
                };
                compare(&at, ev, av, diffs);
            }
        }
        (Value::Number(e), Value::Number(a)) if tol.is_some() => {
            let (e, a) = (
                e.as_f64().unwrap_or(f64::NAN),
                a.as_f64().unwrap_or(f64::NAN),
            );
            let tol = tol.unwrap_or(0.0);
            // Written so that NaN counts as a difference.
            let within = (e - a).abs() <= tol;
            if !within {
                diffs.push(format!("{path}: expected {e}, got {a} (tolerance {tol})"));
            }
        }
        (e, a) => {
            if e != a {
                diffs.push(format!("{path}: expected {e}, got {a}"));
            }
        }
    }
}

fn join(path: &str, key: &str) -> String {
    // Object labels in the path ("objects[2] (car)") are for people; tolerance lookup uses the
    // field name after the last dot.
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

#[test]
fn textured_mp4() {
    check("textured.mp4");
}

#[test]
fn textured_mkv() {
    check("textured.mkv");
}

#[test]
fn index_mp4() {
    check("index.mp4");
}

#[test]
fn index_mkv() {
    check("index.mkv");
}

#[test]
fn frame_directory() {
    check("frames");
}

#[test]
fn short_clip_padded() {
    check("short10.mp4");
}

#[test]
fn timings_change_nothing_else() {
    check_with("textured.mp4", &["--timings"]);
    check_with("frames", &["--timings"]);
}

#[test]
fn every_golden_has_a_case() {
    let dir = root().join("fixtures/expected");
    let on_disk: BTreeSet<String> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().into_string().ok())
        .filter_map(|n| n.strip_suffix(".json").map(str::to_string))
        .collect();
    let cases: BTreeSet<String> = CASES.iter().map(|c| c.0.to_string()).collect();
    assert_eq!(on_disk, cases, "fixtures/expected/*.json and CASES differ");

    let script = std::fs::read_to_string(root().join("scripts/update_goldens.sh"))
        .expect("scripts/update_goldens.sh");
    for (name, clip, extra) in CASES {
        let line = format!("{name} {clip} {}", extra.join(" "));
        assert!(
            script.lines().any(|l| l.trim() == line.trim()),
            "scripts/update_goldens.sh lacks the case line `{}`",
            line.trim()
        );
    }
}

#[test]
fn comparison_names_the_field_that_differs() {
    let expected: Value = serde_json::json!({"objects": [{"label": "car", "importance": 0.5, "box": [1.0, 2.0, 3.0, 4.0]}], "models": {"importance": {"path": "a"}}});
    let actual: Value = serde_json::json!({"objects": [{"label": "car", "importance": 0.50005, "box": [1.0, 2.5, 3.0, 4.0]}], "models": {"importance": {"path": "b"}}});
    let mut diffs = Vec::new();
    compare("", &expected, &actual, &mut diffs);
    assert_eq!(diffs.len(), 1, "{diffs:?}");
    assert!(
        diffs[0].starts_with("objects[0] (car).box[1]: expected 2, got 2.5"),
        "{diffs:?}"
    );
}
