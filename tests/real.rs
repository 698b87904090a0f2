//! The real dashcam clips of fixtures/real/ (MIT, Udacity) with the default road models: the
//! road detector (YOLOX-Nano, wrapped) against the hand-labelled frames of
//! fixtures/real/labels/detections.json, and both clips through score, batch, stream, --draw and
//! --render.

mod util;

use std::path::Path;

use importance_cli::video;
use serde_json::Value;
use util::{fixture, iou, root, temp_dir, Cli, BOXES_TINY};

const CLIPS: [&str; 2] = [
    "fixtures/real/udacity-vehicle-detection/test_video.mp4",
    "fixtures/real/udacity-lanelines/solidWhiteRight.mp4",
];
const ROAD_DETECTOR: &str = "models/road/detector.onnx";
/// Objects (and detections) smaller than this are not counted (the "usable size").
const MIN_HEIGHT_PX: f64 = 24.0;
const IOU: f64 = 0.5;
/// The classes a labelled car or truck may be detected as (a pickup is either).
const VEHICLES: [&str; 3] = ["car", "truck", "bus"];

fn boxed(v: &Value) -> [f64; 4] {
    let get = |i: usize| v[i].as_f64().unwrap_or_else(|| panic!("not a box: {v}"));
    [get(0), get(1), get(2), get(3)]
}

fn tall(b: [f64; 4]) -> bool {
    b[3] - b[1] >= MIN_HEIGHT_PX
}

/// One frame's matching, greedy by detector score (each label matched once, a second detection
/// of the same object is a false positive): (labelled tall objects, of them found, tall vehicle
/// detections, of them true). A tall detection of a small labelled object is true, a small
/// detection of anything is not counted.
fn match_frame(
    labels: &[[f64; 4]],
    detections: &[([f64; 4], f64)],
) -> (usize, usize, usize, usize) {
    let mut order: Vec<usize> = (0..detections.len()).collect();
    order.sort_by(|&a, &b| detections[b].1.total_cmp(&detections[a].1));
    let mut taken = vec![false; labels.len()];
    let (mut detected, mut true_detections) = (0, 0);
    let mut found_tall = 0;
    for i in order {
        let (d, _) = detections[i];
        let best = (0..labels.len())
            .filter(|&j| !taken[j])
            .map(|j| (j, iou(d, labels[j])))
            .filter(|&(_, o)| o >= IOU)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((j, _)) = best {
            taken[j] = true;
            if tall(labels[j]) {
                found_tall += 1;
            }
        }
        if tall(d) {
            detected += 1;
            true_detections += usize::from(best.is_some());
        }
    }
    let labelled_tall = labels.iter().filter(|&&b| tall(b)).count();
    (labelled_tall, found_tall, detected, true_detections)
}

#[test]
fn the_road_detector_finds_the_hand_labelled_cars() {
    let text = std::fs::read_to_string(root().join("fixtures/real/labels/detections.json"))
        .expect("the labels are readable");
    let labels: Value = serde_json::from_str(&text).expect("the labels are JSON");
    let frames = labels["frames"].as_array().expect("frames");
    assert!(frames.len() >= 6, "at least 6 labelled frames");
    let (mut labelled, mut found, mut detected, mut true_detections) = (0, 0, 0, 0);
    for frame in frames {
        let clip = format!("fixtures/real/{}", frame["clip"].as_str().unwrap());
        let k = frame["frame"].as_u64().unwrap();
        // No --detector-model: the default set's detector is the road detector.
        let report = Cli::new()
            .args(["score", fixture(&clip), "--frame", &k.to_string()])
            .args(["--importance-model", fixture(BOXES_TINY)])
            .run()
            .success();
        assert_eq!(report["frame"]["index"], k);
        let detector = report["models"]["detector"]["path"].as_str().unwrap();
        assert_eq!(Path::new(detector), root().join(ROAD_DETECTOR));
        let truth: Vec<[f64; 4]> = frame["objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| boxed(&o["box"]))
            .collect();
        let vehicles: Vec<([f64; 4], f64)> = report["objects"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|o| VEHICLES.contains(&o["label"].as_str().unwrap()))
            .map(|o| (boxed(&o["box"]), o["detector_score"].as_f64().unwrap()))
            .collect();
        let (l, f, d, t) = match_frame(&truth, &vehicles);
        eprintln!("{clip} frame {k}: {f} of {l} labelled found, {t} of {d} detections true");
        (labelled, found, detected, true_detections) =
            (labelled + l, found + f, detected + d, true_detections + t);
    }
    let recall = found as f64 / labelled as f64;
    let precision = true_detections as f64 / detected as f64;
    eprintln!("recall {found}/{labelled} = {recall:.3}, precision {true_detections}/{detected} = {precision:.3}");
    assert!(
        labelled >= 15,
        "{labelled} labelled objects at least {MIN_HEIGHT_PX} px tall"
    );
    assert!(recall >= 0.9, "recall {recall:.3} < 0.9");
    // 16/18 = 0.889 (16/19 = 0.842 before the cross-class suppression of #33 item 7 dropped the
    // truck box on solidWhiteRight's white car in frame 100).
    assert!(precision >= 0.85, "precision {precision:.3} < 0.85");
}

#[test]
fn the_frame_matching_counts_misses_duplicates_and_small_objects() {
    let car = [0.0, 0.0, 50.0, 40.0];
    let small = [100.0, 0.0, 120.0, 10.0];
    // Found, and a second detection of the same car is a false positive.
    assert_eq!(
        match_frame(&[car, small], &[(car, 0.9), ([1.0, 0.0, 51.0, 40.0], 0.5)]),
        (1, 1, 2, 1)
    );
    // A miss; a small stray detection is not counted; a tall one is false.
    assert_eq!(
        match_frame(
            &[car],
            &[
                ([200.0, 0.0, 210.0, 5.0], 0.9),
                ([300.0, 0.0, 350.0, 40.0], 0.9)
            ]
        ),
        (1, 0, 1, 0)
    );
    // A tall detection of a small labelled object is true but finds no tall object.
    assert_eq!(
        match_frame(&[small], &[([100.0, 0.0, 120.0, 30.0], 0.9)]).3,
        0
    );
    assert_eq!(
        match_frame(&[small], &[([99.0, 0.0, 120.0, 11.0], 0.9)]),
        (0, 0, 0, 0)
    );
}

/// The default road set (no model options) on a real clip, as the README's first command runs it.
fn road(cmd: &str, clip: &str) -> Cli {
    Cli::new().args([cmd, fixture(clip)])
}

#[test]
fn score_and_draw_on_both_real_clips_with_the_road_models() {
    for clip in CLIPS {
        let dir = temp_dir();
        let png = dir.path().join("last.png");
        let report = road("score", clip).arg("--draw").arg(&png).run().success();
        let model = Path::new(report["models"]["importance"]["path"].as_str().unwrap());
        assert_eq!(model, root().join("models/road/importance.onnx"));
        // The default road model is the motion model (#34): it reads each box's track.
        let meta = importance_cli::model::peek_importance(model).expect("its metadata");
        assert!(
            meta.tracks.is_some(),
            "{clip}: the default reads no `tracks`"
        );
        assert_eq!(
            report["window"]["frames"], 1,
            "the road model reads no clip: {report}"
        );
        let cars = report["objects"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|o| o["label"] == "car")
            .count();
        assert!(cars >= 2, "{clip}: {cars} cars found: {report}");
        let picture = image::open(&png).expect("--draw writes a PNG").to_rgb8();
        let (w, h) = (
            report["frame"]["width"].as_u64().unwrap(),
            report["frame"]["height"].as_u64().unwrap(),
        );
        assert_eq!(u64::from(picture.width()), w);
        assert!(
            u64::from(picture.height()) > h,
            "the picture has its scale strip below the frame"
        );
    }
}

#[test]
fn batch_stream_and_render_on_both_real_clips() {
    let dir = temp_dir();
    let out = dir.path().join("batch.jsonl");
    let run = Cli::new()
        .arg("batch")
        .args(CLIPS.map(fixture))
        .arg("--out")
        .arg(&out)
        .run();
    assert_eq!(run.code, Some(0), "{run:?}");
    let records = util::read_jsonl(&out);
    assert_eq!(records.len(), 2, "{records:?}");
    for record in &records {
        assert!(record.get("error").is_none(), "{record}");
        // The batch record is the score record of the same clip.
        let clip = record["clip"].as_str().unwrap();
        let alone = road("score", clip).run().success();
        assert_eq!(record["objects"], alone["objects"], "{clip}");
    }

    // stream: every 5th frame of the 1.5-s clip, drawn and rendered.
    let clip = CLIPS[0];
    let video_out = dir.path().join("annotated.mp4");
    let run = road("stream", clip)
        .args(["--stride", "5"])
        .arg("--draw-dir")
        .arg(dir.path().join("pngs"))
        .arg("--render")
        .arg(&video_out)
        .run();
    assert_eq!(run.code, Some(0), "{run:?}");
    let indices: Vec<u64> = run
        .stdout
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).unwrap()["frame"]["index"]
                .as_u64()
                .unwrap()
        })
        .collect();
    // A window of one frame: the targets are 0, 5, … up to 35 of the 38 frames.
    assert_eq!(indices, (0..38).step_by(5).collect::<Vec<u64>>());
    let pngs = std::fs::read_dir(dir.path().join("pngs")).unwrap().count();
    assert_eq!(pngs, indices.len());
    let mut rendered = video::open_stream(&video_out).expect("the rendered video decodes");
    let mut count = 0;
    while let Some(frame) = rendered.next_frame().expect("decode") {
        assert_eq!(frame.width, 1280);
        count += 1;
    }
    assert_eq!(count, indices.len());
}

/// One record's objects as (box, importance, important).
fn objects(record: &Value) -> Vec<([f64; 4], f64, bool)> {
    record["objects"]
        .as_array()
        .expect("objects")
        .iter()
        .map(|o| {
            let importance = o["importance"].as_f64().expect("importance");
            (boxed(&o["box"]), importance, o["important"] == true)
        })
        .collect()
}

fn stream_records(clip: &str) -> Vec<Value> {
    let run = road("stream", clip).args(["--stride", "1"]).run();
    assert_eq!(run.code, Some(0), "{run:?}");
    run.stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

/// fixtures/real/derived/test_video_right_lane.mp4: test_video.mp4 cut so that the camera's
/// centre line is in the black car's lane (fixtures/real/README.md). The black car, ahead in that
/// lane, in the cut's pixels (its hand label at frame 37, less the cut's origin 510, 200).
const RIGHT_LANE: &str = "fixtures/real/derived/test_video_right_lane.mp4";
const CAR_AHEAD: [f64; 4] = [304.0, 210.0, 432.0, 292.0];
/// The same car in test_video.mp4 itself, where it is in the lane to the right.
const CAR_RIGHT_LANE: [f64; 4] = [814.0, 410.0, 942.0, 492.0];

#[test]
fn a_car_ahead_in_the_ego_lane_is_the_most_important_and_side_cars_are_not_marked() {
    // Every window of the cut: the car ahead in the lane is first, and the only one marked.
    let records = stream_records(RIGHT_LANE);
    assert_eq!(records.len(), 38);
    let mut marked_ahead = 0;
    for record in &records {
        let objects = objects(record);
        let (top, _, top_marked) = objects[0];
        assert!(
            iou(top, CAR_AHEAD) >= IOU,
            "not the car ahead first: {record}"
        );
        marked_ahead += usize::from(top_marked);
        assert!(
            objects[1..].iter().all(|o| !o.2),
            "a car beside the lane is marked: {record}"
        );
    }
    // Its importance crosses the model's threshold in most windows (the motion model, the default
    // since #34: 22 of 38 when written; the static model: 30).
    assert!(
        marked_ahead * 2 > records.len(),
        "marked in {marked_ahead} of 38"
    );

    // The uncut clip: the same car, now in the lane to the right, is still the nearest and first,
    // and the white car two lanes to the right is never marked.
    for record in stream_records(CLIPS[0]) {
        let objects = objects(&record);
        assert!(iou(objects[0].0, CAR_RIGHT_LANE) >= IOU, "{record}");
        assert!(objects[1..].iter().all(|o| !o.2), "{record}");
    }

    // The hand-labelled frames of solidWhiteRight.mp4, chosen before any road model ran on them:
    // every car there is in the lanes to the left, and none is marked.
    for k in [0, 100, 160, 220] {
        let record = road("score", CLIPS[1])
            .args(["--frame", &k.to_string()])
            .run()
            .success();
        let objects = objects(&record);
        assert!(objects.len() >= 3, "{record}");
        assert!(
            objects.iter().all(|o| !o.2),
            "a car to the side is marked: {record}"
        );
    }
}
