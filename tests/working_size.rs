//! A detector's `working_size` (docs/architecture.md, the detector contract): the road detector
//! fed the frame at its working size (416 px on the longest side) finds the same boxes as the
//! same detector fed the whole frame, within 1 px, on every frame of the real clips (the
//! hand-labelled frames among them) and of a 1080p copy, in ONNX Runtime and, with `--features
//! openvino`, in OpenVINO.
//!
//! The two detectors are the same graph: `models/road/detector.onnx` with its metadata rewritten,
//! once with `working_size` and once without, so the test holds whichever the shipped file has.

mod util;

use std::path::{Path, PathBuf};
use std::process::Command;

use importance_cli::model::{onnx_metadata, METADATA_KEY};
use importance_cli::pipeline::sliding::{StreamOptions, StreamScorer};
use importance_cli::pipeline::{BoxSource, Scorer};
use importance_cli::runtime::session::BackendKind;
use serde_json::Value;
use util::{fixture, read_jsonl, root, temp_dir, Cli, BOXES_TINY};

const ROAD_DETECTOR: &str = "models/road/detector.onnx";
const CLIPS: [&str; 3] = [
    "fixtures/real/udacity-vehicle-detection/test_video.mp4",
    "fixtures/real/udacity-lanelines/solidWhiteRight.mp4",
    "fixtures/real/derived/test_video_right_lane.mp4",
];
/// Boxes of the two paths, in the frame's pixels.
const BOX_TOL_PX: f64 = 1.0;
/// Detector scores of the two paths.
const SCORE_TOL: f64 = 1e-3;

/// An ONNX `StringStringEntryProto` for `metadata_props` (`ModelProto` field 14), encoded.
fn metadata_entry(key: &str, value: &str) -> Vec<u8> {
    fn varint(mut n: usize, out: &mut Vec<u8>) {
        while n >= 0x80 {
            out.push((n as u8 & 0x7f) | 0x80);
            n >>= 7;
        }
        out.push(n as u8);
    }
    fn field(number: u8, bytes: &[u8], out: &mut Vec<u8>) {
        out.push(number << 3 | 2);
        varint(bytes.len(), out);
        out.extend_from_slice(bytes);
    }
    let mut entry = Vec::new();
    field(1, key.as_bytes(), &mut entry);
    field(2, value.as_bytes(), &mut entry);
    let mut out = Vec::new();
    field(14, &entry, &mut out);
    out
}

/// The road detector with its `working_size` set to `size` (`None`: removed), in `dir`. A
/// `metadata_props` entry appended to the file wins over the earlier one of the same key (the
/// last entry is the one read, by the CLI as by ONNX Runtime).
fn road_detector(dir: &Path, name: &str, size: Option<Value>) -> PathBuf {
    let mut bytes = std::fs::read(root().join(fixture(ROAD_DETECTOR))).expect("the road detector");
    let json = onnx_metadata(&bytes, METADATA_KEY)
        .expect("an ONNX model")
        .expect("with metadata");
    let mut meta: Value = serde_json::from_str(&json).expect("JSON metadata");
    let obj = meta.as_object_mut().expect("a JSON object");
    match size {
        Some(size) => obj.insert("working_size".into(), size),
        None => obj.remove("working_size"),
    };
    bytes.extend(metadata_entry(METADATA_KEY, &meta.to_string()));
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("writable temp dir");
    path
}

/// `clip` scaled to `w`×`h` with the ffmpeg CLI, in `dir`.
fn scaled_copy(clip: &str, dir: &Path, w: u32, h: u32) -> PathBuf {
    let out = dir.join(format!("copy-{w}x{h}.mp4"));
    let status = Command::new("ffmpeg")
        .args(["-nostdin", "-v", "error", "-y", "-i"])
        .arg(root().join(clip))
        .args([
            "-vf",
            &format!("scale={w}:{h}"),
            "-c:v",
            "libx264",
            "-crf",
            "18",
        ])
        .args(["-preset", "ultrafast", "-pix_fmt", "yuv420p"])
        .arg(&out)
        .status()
        .expect("the ffmpeg CLI is needed to make the 1080p copy (apt-get install ffmpeg)");
    assert!(status.success(), "ffmpeg failed to scale {clip}");
    out
}

/// Every frame's record of `stream --stride 1` with `detector` and the clip-free tiny model.
fn every_frame(clip: &Path, detector: &Path, extra: &[&str], out: &Path) -> Vec<Value> {
    let run = Cli::new()
        .arg("stream")
        .arg(clip)
        .args(["--stride", "1", "--importance-model", fixture(BOXES_TINY)])
        .arg("--detector-model")
        .arg(detector)
        .args(extra)
        .arg("--out")
        .arg(out)
        .run();
    assert_eq!(run.code, Some(0), "{run:?}");
    read_jsonl(out)
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The largest box and score differences between two runs' records, frame by frame, each
/// object matched to the nearest unmatched object of the same label; panics when a frame's
/// objects differ in number or label.
fn compare(clip: &str, whole: &[Value], fitted: &[Value]) -> (f64, f64, usize) {
    assert_eq!(whole.len(), fitted.len(), "{clip}: records");
    let (mut max_px, mut max_score, mut objects) = (0.0f64, 0.0f64, 0);
    for (a, b) in whole.iter().zip(fitted) {
        let k = &a["frame"]["index"];
        assert_eq!(k, &b["frame"]["index"], "{clip}");
        let (oa, ob) = (
            a["objects"].as_array().unwrap(),
            b["objects"].as_array().unwrap(),
        );
        assert_eq!(oa.len(), ob.len(), "{clip} frame {k}: {a}\n{b}");
        let mut taken = vec![false; ob.len()];
        for x in oa {
            let apart = |y: &Value| {
                (0..4)
                    .map(|i| (num(&x["box"][i]) - num(&y["box"][i])).abs())
                    .fold(0.0, f64::max)
            };
            let (j, px) = (0..ob.len())
                .filter(|&j| !taken[j] && ob[j]["label"] == x["label"])
                .map(|j| (j, apart(&ob[j])))
                .min_by(|p, q| p.1.total_cmp(&q.1))
                .unwrap_or_else(|| panic!("{clip} frame {k}: no match for {x} in {b}"));
            taken[j] = true;
            max_px = max_px.max(px);
            max_score =
                max_score.max((num(&x["detector_score"]) - num(&ob[j]["detector_score"])).abs());
            objects += 1;
        }
    }
    (max_px, max_score, objects)
}

/// The road detector with the working size of YOLOX's letterbox, in `dir`.
fn fitted_detector(dir: &Path) -> PathBuf {
    road_detector(
        dir,
        "fitted.onnx",
        Some(serde_json::json!({"longest": 416})),
    )
}

fn same_boxes_at_the_working_size(extra: &[&str]) {
    let dir = temp_dir();
    let whole = road_detector(dir.path(), "whole.onnx", None);
    let fitted = fitted_detector(dir.path());
    let hd = scaled_copy(CLIPS[0], dir.path(), 1920, 1080);
    let clips: Vec<(String, PathBuf)> = CLIPS
        .iter()
        .map(|c| (c.to_string(), root().join(fixture(c))))
        .chain([("1080p copy".to_string(), hd)])
        .collect();
    let mut total = 0;
    for (name, clip) in &clips {
        let a = every_frame(clip, &whole, extra, &dir.path().join("whole.jsonl"));
        let b = every_frame(clip, &fitted, extra, &dir.path().join("fitted.jsonl"));
        let (px, score, objects) = compare(name, &a, &b);
        eprintln!(
            "{name}: {} frames, {objects} objects, boxes within {px:.4} px, scores within {score:.2e}",
            a.len()
        );
        assert!(px <= BOX_TOL_PX, "{name}: boxes {px} px apart");
        assert!(score <= SCORE_TOL, "{name}: scores {score} apart");
        assert!(
            objects > a.len(),
            "{name}: hardly any detections ({objects})"
        );
        total += objects;
    }
    assert!(total > 500, "{total} objects compared");
}

#[test]
fn the_working_size_gives_the_whole_frames_boxes_in_onnx_runtime() {
    same_boxes_at_the_working_size(&[]);
}

#[cfg(feature = "openvino")]
#[test]
fn the_working_size_gives_the_whole_frames_boxes_in_openvino() {
    same_boxes_at_the_working_size(&[
        "--backend",
        "openvino",
        "--openvino-lib",
        fixture(".openvino/lib"),
        "--no-cache",
    ]);
}

#[test]
fn a_bad_working_size_is_refused_as_a_model_error() {
    let dir = temp_dir();
    let bad = road_detector(
        dir.path(),
        "bad.onnx",
        Some(serde_json::json!({"longest": 0})),
    );
    Cli::new()
        .args(["score", fixture(CLIPS[0])])
        .args(["--importance-model", fixture(BOXES_TINY)])
        .arg("--detector-model")
        .arg(&bad)
        .run()
        .failure(4, &["working_size", "bad.onnx"]);
}

/// The records without their timings.
fn untimed(mut records: Vec<Value>) -> Vec<Value> {
    for r in &mut records {
        if let Some(r) = r.as_object_mut() {
            r.remove("timings_ms");
        }
    }
    records
}

/// `stream` without pictures makes the detector's input on its decode thread and queues only
/// that (docs/architecture.md, "Speed"); with `--draw-dir` the whole frame is queued and the
/// input made beside the model. The two give the same records, exactly (same arithmetic, same
/// machine), on a clip larger than the working size.
#[test]
fn the_decode_threads_detector_input_gives_the_same_records() {
    let dir = temp_dir();
    let fitted = fitted_detector(dir.path());
    let clip = root().join(fixture(CLIPS[0]));
    // With a thread count given, no second detector runs beside (see the test below): the
    // scorer's one session detects every frame in both runs.
    let queued = untimed(every_frame(
        &clip,
        &fitted,
        &["--threads", "2"],
        &dir.path().join("a.jsonl"),
    ));
    let drawn_dir = dir.path().join("drawn");
    let drawn_arg = drawn_dir.to_str().expect("a UTF-8 temporary path");
    let whole = untimed(every_frame(
        &clip,
        &fitted,
        &["--draw-dir", drawn_arg, "--threads", "2"],
        &dir.path().join("b.jsonl"),
    ));
    assert!(
        std::fs::read_dir(&drawn_dir).map_or(0, |d| d.count()) > 0,
        "--draw-dir drew nothing"
    );
    let objects: usize = queued
        .iter()
        .map(|r| r["objects"].as_array().map_or(0, Vec::len))
        .sum();
    assert!(objects > queued.len(), "hardly any detections ({objects})");
    assert_eq!(queued, whole);
}

/// Every frame's record of `clip` through the library's [`StreamScorer`], as `stream --stride 1`
/// writes them (no pictures), with `threads` per session; and how many of them the decode
/// thread's second detector found.
fn streamed(clip: &Path, detector: &Path, threads: Option<usize>) -> (Vec<Value>, u64) {
    let mut settings = util::settings(
        &root().join(fixture(BOXES_TINY)),
        BoxSource::Detector(detector.to_path_buf()),
        BackendKind::Ort,
    );
    settings.threads = threads;
    let mut scorer = Scorer::new(&settings).expect("the scorer");
    let options = StreamOptions {
        stride: Some(1),
        ..StreamOptions::default()
    };
    let mut streamer = StreamScorer::new(&mut scorer, clip, &options).expect("the clip opens");
    streamer.pictures(false);
    let mut records = Vec::new();
    while let Some(scored) = streamer.next_scored().expect("a record") {
        records.push(serde_json::to_value(&scored.report).expect("a JSON report"));
    }
    (records, streamer.detected_beside())
}

/// The second detector against the scorer's own: sessions of other thread counts may sum in
/// another order (the last bits of a float).
const BESIDE_BOX_TOL_PX: f64 = 0.01;
const BESIDE_SCORE_TOL: f64 = 1e-5;

/// With the runtime's thread count and two CPUs, `stream` without pictures runs a second copy of
/// the detector on its decode thread for every second frame (docs/architecture.md, "Speed"):
/// it takes exactly half of the frames, and the records are those of the scorer's detector
/// alone, in the same order with the same objects.
#[test]
fn a_second_detector_on_the_decode_thread_takes_every_other_frame_and_changes_no_record() {
    if importance_cli::runtime::max_threads() < 2 {
        eprintln!("one CPU: the second detector does not run");
        return;
    }
    let dir = temp_dir();
    let fitted = fitted_detector(dir.path());
    let clip = root().join(fixture(CLIPS[0]));
    // The runtime's thread count: the second detector runs.
    let (beside, taken) = streamed(&clip, &fitted, None);
    // An explicit thread count: the scorer's detector alone.
    let (alone, none) = streamed(&clip, &fitted, Some(2));
    assert!(beside.len() >= 30, "{} records", beside.len());
    assert_eq!(taken, beside.len() as u64 / 2, "every second frame");
    assert_eq!(none, 0);
    let (px, score, objects) = compare(CLIPS[0], &alone, &beside);
    assert!(objects > beside.len(), "hardly any detections ({objects})");
    assert!(
        px <= BESIDE_BOX_TOL_PX && score <= BESIDE_SCORE_TOL,
        "boxes {px} px, scores {score} apart"
    );
    let ids = |records: &[Value]| -> Vec<Value> {
        records
            .iter()
            .map(|r| {
                serde_json::json!([
                    r["frame"]["index"],
                    r["objects"]
                        .as_array()
                        .map(|o| o.iter().map(|x| x["track_id"].clone()).collect::<Vec<_>>())
                ])
            })
            .collect()
    };
    assert_eq!(
        ids(&beside),
        ids(&alone),
        "the same frames, objects and track ids in order"
    );
}
