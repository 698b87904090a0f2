//! `score` and `batch` give a model that reads `tracks` a real history (#34): the frames of the
//! history's reach before the target are decoded, and the detector (or the detections file) and
//! the tracker run on the frames the rows need, so that `score --frame K` gives what `stream`
//! gives at K (docs/architecture.md, "The tracker"). On the fixture model of
//! scripts/tracks_fixture.py (a slot's score follows from its own rows alone, as in
//! tests/tracks.rs) and on the shipped motion model.

mod util;

use std::path::PathBuf;

use importance_cli::pipeline::{BoxSource, Scorer};
use importance_cli::report::json::Report;
use importance_cli::runtime::session::BackendKind;
use importance_cli::video::Target;
use serde_json::Value;
use util::tracks_tiny::{sigmoid, A, B, C, D, MODEL as TRACKS_TINY, TOL};
use util::{fixture, root, temp_dir, write, Cli};

/// The default road importance model, which reads `tracks`.
const MOTION: &str = "models/road/importance.onnx";
const DETECTOR: &str = "models/road/detector.onnx";
/// 38 frames at 25 fps, 770×432: a lead car in the ego lane throughout.
const LEAD_CAR: &str = "fixtures/real/derived/test_video_right_lane.mp4";
/// 10 frames at 30 fps (0.3 s): shorter than any history here.
const SHORT10: &str = "fixtures/clips/short10.mp4";

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn box_of(object: &Value, key: &str) -> [f64; 4] {
    std::array::from_fn(|k| num(&object[key][k]))
}

/// The fixture model's score of a box that stood still at `box_norm` for `valid` rows.
fn still(box_norm: [f64; 4], valid: usize) -> f64 {
    sigmoid(B * valid as f64 + C * box_norm[0] + D)
}

/// The lead car: the largest box across the frame's horizontal centre.
fn lead_car(record: &Value) -> &Value {
    record["objects"]
        .as_array()
        .expect("objects")
        .iter()
        .filter(|o| {
            let b = box_of(o, "box_norm");
            b[0] < 0.5 && b[2] > 0.5
        })
        .max_by(|a, b| {
            let area = |o: &Value| {
                let b = box_of(o, "box_norm");
                (b[2] - b[0]) * (b[3] - b[1])
            };
            area(a).total_cmp(&area(b))
        })
        .unwrap_or_else(|| panic!("no lead car in {record}"))
}

fn records(stdout: &str) -> Vec<Value> {
    stdout
        .lines()
        .map(|line| serde_json::from_str(line).expect("a JSON line"))
        .collect()
}

#[test]
fn score_gives_the_lead_car_the_history_that_stream_gives_it() {
    let cli = |cmd: &str| {
        Cli::new()
            .args([cmd, fixture(LEAD_CAR)])
            .args(["--importance-model", fixture(TRACKS_TINY)])
            .args(["--detector-model", fixture(DETECTOR)])
    };
    // `stream --stride 1`: its tracker sees every frame.
    let out = cli("stream").args(["--stride", "1"]).run();
    assert_eq!(out.code, Some(0), "{out:?}");
    let streamed = records(&out.stdout);
    assert_eq!(streamed.len(), 38);
    // At 25 fps half the rows fall between two frames; `score` detects both (and the frames at
    // the others), so the lead car's rows, and with them its score, are stream's.
    for k in [3usize, 12, 25, 37] {
        let scored = cli("score")
            .args(["--frame", &k.to_string()])
            .run()
            .success();
        let (mine, theirs) = (lead_car(&scored), lead_car(&streamed[k]));
        let (b, b_stream) = (box_of(mine, "box"), box_of(theirs, "box"));
        assert!(
            b.iter().zip(&b_stream).all(|(x, y)| (x - y).abs() < 1e-3),
            "frame {k}: the same detector on the same frame: {mine} vs {theirs}"
        );
        let (got, want) = (num(&mine["importance"]), num(&theirs["importance"]));
        assert!(
            (got - want).abs() <= TOL,
            "frame {k}: score {got} vs stream {want}"
        );
        // And the history is there: not the masked score (its rows moved the centre).
        let masked = sigmoid(C * box_of(mine, "box_norm")[0] + D);
        assert!(
            (got - masked).abs() > 1e-3,
            "frame {k}: {got} is the masked score"
        );
        // Every object of the record has a track id, one each.
        let mut ids: Vec<u64> = scored["objects"]
            .as_array()
            .expect("objects")
            .iter()
            .map(|o| o["track_id"].as_u64().expect("track_id"))
            .collect();
        let n = ids.len();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), n, "frame {k}: {scored}");
    }
}

fn lead_importance(report: &Report) -> f32 {
    report
        .objects
        .iter()
        .filter(|o| o.box_norm[0] < 0.5 && o.box_norm[2] > 0.5)
        .max_by(|a, b| {
            let area = |b: [f32; 4]| (b[2] - b[0]) * (b[3] - b[1]);
            area(a.box_norm).total_cmp(&area(b.box_norm))
        })
        .map(|o| o.importance)
        .expect("a lead car")
}

#[test]
fn the_motion_model_sees_a_history_in_score() {
    let detector = BoxSource::Detector(root().join(fixture(DETECTOR)));
    let mut scorer = Scorer::new(&util::settings(
        &root().join(fixture(MOTION)),
        detector,
        BackendKind::Ort,
    ))
    .expect("the scorer");
    let prepared = scorer
        .preparer()
        .prepare(&root().join(LEAD_CAR), Target::Frame(37))
        .expect("prepared");
    // H = 10 rows 0.1 s apart before t = 1.48 s at 25 fps: τ = 0.48, 0.68, … are frames 12,
    // 17, …; τ = 0.58, 0.78, … lie half-way between frames 14 and 15, 19 and 20, ….
    let picked: Vec<u64> = prepared.history.iter().map(|f| f.index).collect();
    assert_eq!(
        picked,
        [12, 14, 15, 17, 19, 20, 22, 24, 25, 27, 29, 30, 32, 34, 35]
    );
    assert!(prepared.history.iter().all(|f| !f.rgb.is_empty()));
    let with_history = scorer.score_prepared(prepared.clone()).expect("scored");
    // The same prepared clip, its history masked (every row invalid).
    let masked = scorer
        .score_prepared_with(prepared, None)
        .expect("scored masked");
    let (seen, unseen) = (lead_importance(&with_history), lead_importance(&masked));
    assert!(
        (seen - unseen).abs() > 0.01,
        "the lead car scores {seen} with its history and {unseen} without"
    );
    // Tracked over the history: the target's ids are not simply 1, 2, … in slot order.
    let mut ids: Vec<u64> = with_history.objects.iter().map(|o| o.track_id).collect();
    ids.sort_unstable();
    assert_ne!(ids, (1..=ids.len() as u64).collect::<Vec<_>>(), "{ids:?}");
}

#[test]
fn a_clip_shorter_than_the_history_scores_with_the_rest_masked() {
    // Two boxes standing still in every frame of the 10-frame clip.
    let dir = temp_dir();
    let lines: String = (1..=10)
        .map(|f| format!("{f},-1,64,72,128,90,0.9,-1,-1,-1\n{f},-1,320,144,96,144,0.8,-1,-1,-1\n"))
        .collect();
    let detections = write(dir.path(), "det.txt", &lines);
    let cli = |frame: u64| {
        Cli::new()
            .args(["score", fixture(SHORT10)])
            .args(["--importance-model", fixture(TRACKS_TINY)])
            .arg("--detections")
            .arg(&detections)
            .args(["--frame", &frame.to_string()])
    };
    // Frame k at k/30 s: rows at τ = t − 0.4, …, t − 0.1 exist where τ ≥ 0 (frame 0 at 0 s).
    for (frame, valid) in [(0u64, 0usize), (3, 1), (6, 2), (9, 3)] {
        let record = cli(frame).run().success();
        let objects = record["objects"].as_array().expect("objects");
        assert_eq!(objects.len(), 2, "{record}");
        for o in objects {
            let (got, want) = (num(&o["importance"]), still(box_of(o, "box_norm"), valid));
            assert!(
                (got - want).abs() <= TOL,
                "frame {frame}: {got} vs {want} ({valid} valid rows): {o}"
            );
        }
    }
    // With a detector too: no error, one frame's window.
    let record = Cli::new()
        .args(["score", fixture(SHORT10)])
        .args(["--importance-model", fixture(TRACKS_TINY)])
        .args(["--detector-model", fixture(util::DETECTOR_TINY)])
        .args(["--frame", "4"])
        .run()
        .success();
    assert_eq!(record["window"]["frames"], 1, "{record}");
}

#[test]
fn a_frame_folder_looks_back_by_its_own_rate() {
    // A box 128 px wide moving 8 px right per frame (the folder's frames are 320 px wide).
    let dir = temp_dir();
    let lines: String = (1..=20)
        .map(|f| format!("{f},-1,{},72,128,90,0.9,-1,-1,-1\n", 8 * f))
        .collect();
    let detections = write(dir.path(), "det.txt", &lines);
    let frames = fixture("fixtures/clips/frames");
    let cli = |frame: &str, fps: &str| {
        Cli::new()
            .args(["score", frames])
            .args(["--importance-model", fixture(TRACKS_TINY)])
            .arg("--detections")
            .arg(&detections)
            .args(["--frame", frame, "--fps", fps])
    };
    // Frame 12 at 10 fps is at 1.2 s: the rows are frames 8 to 11, 4 to 1 frames back, their
    // centres 32, 24, 16 and 8 px to the left. Frame 2 at 30 fps (0.067 s): every τ is before
    // frame 0 by more than half a frame.
    let moved = (32.0 + 24.0 + 16.0 + 8.0) / 320.0;
    for (frame, fps, valid, d) in [("12", "10", 4usize, moved), ("2", "30", 0, 0.0)] {
        let record = cli(frame, fps).run().success();
        let o = &record["objects"][0];
        let want = sigmoid(A * d + B * valid as f64 + C * box_of(o, "box_norm")[0] + D);
        let got = num(&o["importance"]);
        assert!((got - want).abs() <= TOL, "--fps {fps}: {got} vs {want}");
    }
    // The detector on the folder's picked frames: no error.
    Cli::new()
        .args(["score", frames])
        .args(["--importance-model", fixture(TRACKS_TINY)])
        .args(["--detector-model", fixture(util::DETECTOR_TINY)])
        .args(["--frame", "12", "--fps", "10"])
        .run()
        .success();
}

#[test]
fn batch_gives_each_clip_its_history() {
    let dir = temp_dir();
    let clips = dir.path().join("clips");
    std::fs::create_dir(&clips).expect("mkdir");
    std::fs::copy(root().join(LEAD_CAR), clips.join("lead.mp4")).expect("copy");
    let base = |cmd: &str, clip: PathBuf| {
        Cli::new()
            .arg(cmd)
            .arg(clip)
            .args(["--importance-model", fixture(TRACKS_TINY)])
            .args(["--detector-model", fixture(DETECTOR)])
    };
    let out_file = dir.path().join("out.jsonl");
    let out = base("batch", clips.clone())
        .arg("--out")
        .arg(&out_file)
        .run();
    assert_eq!(out.code, Some(0), "{out:?}");
    let batched = util::read_jsonl(&out_file);
    assert_eq!(batched.len(), 1, "{batched:?}");
    let scored = base("score", clips.join("lead.mp4")).run().success();
    let (from_batch, from_score) = (lead_car(&batched[0]), lead_car(&scored));
    let lead = num(&from_score["importance"]);
    assert!(
        (num(&from_batch["importance"]) - lead).abs() <= TOL,
        "batch {from_batch} vs score {from_score}"
    );
    let masked = sigmoid(C * box_of(from_score, "box_norm")[0] + D);
    assert!((lead - masked).abs() > 1e-3, "{lead} is the masked score");
}
