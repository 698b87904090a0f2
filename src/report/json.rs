//! The JSON result, schema v2 (docs/cli.md, "Output"). Field order here is the order on the wire.
//!
//! Version 2 (issue 34) added every object's `track_id`.

use serde::Serialize;

use crate::error::Error;
use crate::runtime::session::{BackendKind, Precision};

pub const SCHEMA_VERSION: u32 = 2;

/// One scored clip.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub schema_version: u32,
    /// The clip's path as given.
    pub clip: String,
    pub frame: FrameInfo,
    pub window: WindowInfo,
    pub models: ModelsInfo,
    /// Importance threshold for `important`.
    pub threshold: f64,
    /// Real detections only, by importance, highest first.
    pub objects: Vec<Object>,
    /// Where the time went (`--timings`); absent otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timings_ms: Option<Timings>,
}

/// Wall-clock milliseconds per stage of one clip (`--timings`). `total` is the clip's own work
/// from opening it to the finished report (the stages plus proposal handling and bookkeeping),
/// without loading the models and, in `batch`, without the time the prepared clip waited for
/// the inference thread.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Timings {
    /// Demuxing, decoding and converting the window's frames to RGB (in `stream`: every frame
    /// read since the previous record, skipped ones included, on the decode thread beside the
    /// models).
    pub decode: f64,
    /// The detector's ONNX Runtime session.
    pub detect: f64,
    /// Resizing and packing the clip tensor, and the detector's input image (resized to its
    /// working size where it has one).
    pub preprocess: f64,
    /// The importance model's ONNX Runtime session.
    pub importance: f64,
    pub total: f64,
}

/// Milliseconds since `start`.
pub fn elapsed_ms(start: std::time::Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

/// The target frame.
#[derive(Debug, Clone, Serialize)]
pub struct FrameInfo {
    pub index: u64,
    pub timestamp_s: f64,
    pub width: u32,
    pub height: u32,
}

#[derive(Debug, Clone, Serialize)]
pub struct WindowInfo {
    pub first_index: u64,
    pub frames: usize,
    pub padded: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct ModelsInfo {
    pub importance: ImportanceInfo,
    pub detector: DetectorInfo,
}

#[derive(Debug, Clone, Serialize)]
pub struct ImportanceInfo {
    pub path: String,
    pub sha256: String,
    /// From the model's metadata; `null` when it does not say.
    pub trained: Option<bool>,
    /// The runtime that ran it (`ort`, `openvino`).
    pub backend: BackendKind,
    /// What the runtime computed in (`fp32`, `bf16`).
    pub precision: Precision,
}

/// Where the boxes came from.
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum DetectorInfo {
    /// `{"path": ..., "sha256": ..., "backend": ..., "precision": ...}`
    Model {
        path: String,
        sha256: String,
        backend: BackendKind,
        precision: Precision,
    },
    /// `{"proposals": "<path of the --proposals file>"}`
    Proposals { proposals: String },
    /// `{"detections": "<path of the --detections file or folder>"}`
    Detections { detections: String },
}

#[derive(Debug, Clone, Serialize)]
pub struct Object {
    /// (x1, y1, x2, y2) in pixels of the target frame, clamped to it.
    #[serde(rename = "box")]
    pub box_px: [f32; 4],
    pub box_norm: [f32; 4],
    pub label: String,
    pub label_id: i64,
    pub detector_score: f32,
    pub importance: f32,
    pub important: bool,
    /// The object's track (1, 2, …, per clip or stream; see docs/architecture.md, "The tracker").
    pub track_id: u64,
}

/// Sort objects by importance, highest first; ties keep slot order (the sort is stable).
pub fn sort_objects(objects: &mut [Object]) {
    objects.sort_by(|a, b| b.importance.total_cmp(&a.importance));
}

/// The report as one JSON document with a trailing newline; compact unless `pretty`.
pub fn to_json(report: &Report, pretty: bool) -> serde_json::Result<String> {
    let mut text = if pretty {
        serde_json::to_string_pretty(report)?
    } else {
        serde_json::to_string(report)?
    };
    text.push('\n');
    Ok(text)
}

/// A clip that could not be scored, as `batch` records it:
/// `{"schema_version":1,"clip":"...","error":{"stage":"decode","message":"..."}}`.
#[derive(Debug, Clone, Serialize)]
pub struct ErrorRecord {
    pub schema_version: u32,
    /// The clip's path as given.
    pub clip: String,
    pub error: ErrorInfo,
}

#[derive(Debug, Clone, Serialize)]
pub struct ErrorInfo {
    /// `decode`, `detect`, `importance`, ... (see [`crate::Error::stage`]).
    pub stage: String,
    /// The one-line message without its stage prefix.
    pub message: String,
}

impl ErrorRecord {
    pub fn new(clip: impl Into<String>, err: &Error) -> Self {
        ErrorRecord {
            schema_version: SCHEMA_VERSION,
            clip: clip.into(),
            error: ErrorInfo {
                stage: err.stage().to_string(),
                message: err.detail(),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn object(importance: f32, label: &str) -> Object {
        Object {
            box_px: [1.0, 2.0, 3.0, 4.0],
            box_norm: [0.1, 0.2, 0.3, 0.4],
            label: label.into(),
            label_id: 3,
            detector_score: 0.97,
            importance,
            important: importance >= 0.5,
            track_id: 7,
        }
    }

    fn report(detector: DetectorInfo) -> Report {
        Report {
            schema_version: SCHEMA_VERSION,
            clip: "c.mp4".into(),
            frame: FrameInfo {
                index: 29,
                timestamp_s: 0.9666666666666667,
                width: 640,
                height: 360,
            },
            window: WindowInfo {
                first_index: 14,
                frames: 16,
                padded: false,
            },
            models: ModelsInfo {
                importance: ImportanceInfo {
                    path: "i.onnx".into(),
                    sha256: "ab".into(),
                    trained: None,
                    backend: BackendKind::Ort,
                    precision: Precision::Fp32,
                },
                detector,
            },
            threshold: 0.5,
            objects: vec![object(0.81, "car")],
            timings_ms: None,
        }
    }

    #[test]
    fn keys_in_schema_order() {
        let json = to_json(
            &report(DetectorInfo::Model {
                path: "d.onnx".into(),
                sha256: "cd".into(),
                backend: BackendKind::OpenVino,
                precision: Precision::Bf16,
            }),
            false,
        )
        .unwrap();
        assert_eq!(
            json,
            concat!(
                r#"{"schema_version":2,"clip":"c.mp4","#,
                r#""frame":{"index":29,"timestamp_s":0.9666666666666667,"width":640,"height":360},"#,
                r#""window":{"first_index":14,"frames":16,"padded":false},"#,
                r#""models":{"importance":{"path":"i.onnx","sha256":"ab","trained":null,"#,
                r#""backend":"ort","precision":"fp32"},"#,
                r#""detector":{"path":"d.onnx","sha256":"cd","backend":"openvino","precision":"bf16"}},"#,
                r#""threshold":0.5,"#,
                r#""objects":[{"box":[1.0,2.0,3.0,4.0],"box_norm":[0.1,0.2,0.3,0.4],"#,
                r#""label":"car","label_id":3,"detector_score":0.97,"importance":0.81,"important":true,"#,
                r#""track_id":7}]}"#,
                "\n"
            )
        );
    }

    #[test]
    fn proposals_source_and_pretty() {
        let json = to_json(
            &report(DetectorInfo::Proposals {
                proposals: "p.json".into(),
            }),
            true,
        )
        .unwrap();
        assert!(
            json.contains("\"detector\": {\n      \"proposals\": \"p.json\"\n    }"),
            "{json}"
        );
        assert!(json.ends_with("}\n"));
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["models"]["detector"]["proposals"], "p.json");
    }

    #[test]
    fn error_record_shape() {
        let err = Error::Video(crate::error::VideoError::NotFound("c.mp4".into()));
        let json = serde_json::to_string(&ErrorRecord::new("c.mp4", &err)).unwrap();
        assert_eq!(
            json,
            r#"{"schema_version":2,"clip":"c.mp4","error":{"stage":"decode","message":"c.mp4: no such file or directory"}}"#
        );
    }

    #[test]
    fn sorts_by_importance_stably() {
        let mut objects = vec![
            object(0.2, "a"),
            object(0.9, "b"),
            object(0.2, "c"),
            object(0.5, "d"),
        ];
        sort_objects(&mut objects);
        let order: Vec<_> = objects.iter().map(|o| o.label.as_str()).collect();
        assert_eq!(order, ["b", "d", "a", "c"]);
    }
}
