//! A clip-free importance model (metadata `"inputs":["boxes"]`, the one input `boxes`): the CLI
//! decodes only the target frame for the detector, feeds the model only the boxes, and old
//! models keep their window (docs/architecture.md, "The model contract").

mod util;

use serde_json::Value;
use util::{fixture, temp_dir, write, Cli, BOXES_TINY, DETECTOR_TINY, IMPORTANCE_TINY};

const SHORT10: &str = "fixtures/clips/short10.mp4";
const TEXTURED: &str = "fixtures/clips/textured.mp4";

fn clip_free(cmd: &str, clip: &str) -> Cli {
    Cli::new()
        .args([cmd, fixture(clip)])
        .args(["--importance-model", fixture(BOXES_TINY)])
        .args(["--detector-model", fixture(DETECTOR_TINY)])
}

fn index(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not an index: {v}"))
}

#[test]
fn only_the_target_frame_is_decoded_for_a_clip_free_model() {
    // 10 frames: a 16-frame window cannot be had, one frame can.
    let report = clip_free("score", SHORT10).run().success();
    assert_eq!(report["window"]["frames"], 1, "{report}");
    assert_eq!(index(&report["frame"]["index"]), 9);
    assert_eq!(index(&report["window"]["first_index"]), 9);
    assert_eq!(report["window"]["padded"], false);
    assert!(
        !report["objects"].as_array().unwrap().is_empty(),
        "{report}"
    );
    // The same clip with a model that reads 16 frames is refused without --pad-short.
    Cli::new()
        .args(["score", SHORT10, "--importance-model", IMPORTANCE_TINY])
        .args(["--detector-model", DETECTOR_TINY])
        .run()
        .failure(3, &["only 10 frames, need 16"]);
    // --frame K: the window is frame K alone, even at the start of the clip.
    let report = clip_free("score", SHORT10)
        .args(["--frame", "2"])
        .run()
        .success();
    assert_eq!(
        (
            index(&report["frame"]["index"]),
            index(&report["window"]["first_index"])
        ),
        (2, 2)
    );
    assert_eq!(report["window"]["frames"], 1);
}

#[test]
fn a_clip_free_model_reads_the_boxes_and_not_the_pixels() {
    // The same boxes on two different clips: the same scores, since no pixel reaches the model;
    // the model that reads the clip scores them differently.
    let dir = temp_dir();
    let proposals = write(
        dir.path(),
        "p.json",
        r#"[{"box":[10,20,200,180],"label":"car","score":0.9},
            {"box":[300,150,420,340],"label":"person","score":0.8},
            {"box":[500,100,630,300],"label":"truck","score":0.7}]"#,
    );
    let scores = |model: &str, clip: &str| -> Vec<f64> {
        let report = Cli::new()
            .args(["score", fixture(clip), "--importance-model", model])
            .arg("--proposals")
            .arg(&proposals)
            .args(["--frame", "9", "--pad-short"])
            .run()
            .success();
        let mut objects: Vec<(f64, f64)> = report["objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| {
                (
                    o["box"][0].as_f64().unwrap(),
                    o["importance"].as_f64().unwrap(),
                )
            })
            .collect();
        objects.sort_by(|a, b| a.0.total_cmp(&b.0));
        objects
            .into_iter()
            .map(|(_, importance)| importance)
            .collect()
    };
    let (a, b) = (scores(BOXES_TINY, SHORT10), scores(BOXES_TINY, TEXTURED));
    assert_eq!(a.len(), 3);
    assert_eq!(a, b, "a clip-free model's scores changed with the pixels");
    // Different boxes get different scores (the model is not blind).
    assert!(a.iter().any(|&s| (s - a[0]).abs() > 1e-4), "{a:?}");
    let (a, b) = (
        scores(IMPORTANCE_TINY, SHORT10),
        scores(IMPORTANCE_TINY, TEXTURED),
    );
    assert_ne!(a, b, "the clip model should see the pixels");
}

#[test]
fn stream_scores_every_frame_of_a_short_clip_with_a_clip_free_model() {
    let out = clip_free("stream", SHORT10).args(["--stride", "1"]).run();
    assert_eq!(out.code, Some(0), "{out:?}");
    let frames: Vec<u64> = out
        .stdout
        .lines()
        .map(|line| {
            let record: Value = serde_json::from_str(line).expect("a JSON line");
            assert_eq!(record["window"]["frames"], 1, "{record}");
            index(&record["frame"]["index"])
        })
        .collect();
    assert_eq!(frames, (0..10).collect::<Vec<_>>());
    // Each record is what `score --frame K` gives.
    let at_4 = clip_free("score", SHORT10)
        .args(["--frame", "4"])
        .run()
        .success();
    let line4: Value = serde_json::from_str(out.stdout.lines().nth(4).unwrap()).unwrap();
    // Stream's tracks persist from target to target; `score` tracks its own frame, so the ids may differ.
    assert_eq!(
        without_track_ids(&line4["objects"]),
        without_track_ids(&at_4["objects"])
    );
}

fn without_track_ids(objects: &Value) -> Value {
    let mut objects = objects.clone();
    for object in objects.as_array_mut().into_iter().flatten() {
        if let Some(fields) = object.as_object_mut() {
            fields.remove("track_id");
        }
    }
    objects
}

#[test]
fn batch_scores_clips_shorter_than_any_window_with_a_clip_free_model() {
    let dir = temp_dir();
    let out = dir.path().join("out.jsonl");
    let run = Cli::new()
        .args(["batch", fixture(SHORT10), fixture(TEXTURED)])
        .args([
            "--importance-model",
            BOXES_TINY,
            "--detector-model",
            DETECTOR_TINY,
        ])
        .arg("--out")
        .arg(&out)
        .run();
    assert_eq!(run.code, Some(0), "{run:?}");
    let records = util::read_jsonl(&out);
    assert_eq!(records.len(), 2, "{records:?}");
    for r in &records {
        assert!(r.get("error").is_none(), "{r}");
        assert_eq!(r["window"]["frames"], 1, "{r}");
    }
}
