//! The pipeline (docs/architecture.md, "The pipeline"): a clip's window of frames in, a scored
//! [`Report`](crate::report::json::Report) out.
//!
//! - [`scorer`]: [`Scorer`] loads the runtime and both models once, then scores clips: decode
//!   (through [`crate::video`]), detect, select the proposals, preprocess, importance.
//! - [`detect`]: the detector stage, the target frame in, raw detections out.
//! - [`labels`]: label names by id, the detector's own or torchvision's COCO names.
//! - [`proposals`]: the boxes the importance model sees: filter, sort, normalise, pad with the
//!   hood box; or read from a `--proposals` file.
//! - [`preprocess`]: the window resized, scaled and packed as `[1, 3, T, H, W]`.
//! - [`history`]: each slot's past boxes at the model's time step, the `tracks` input of a
//!   model that reads it.
//! - [`importance`]: the importance model's stage, the packed clip, boxes and history in, one
//!   score per box out.
//! - [`sliding`]: the window slid along a whole video (`stream`).
//! - [`track`]: the multi-object tracker (Kalman-filtered boxes, ByteTrack's association).
//! - [`detections`]: `--detections` files (MOTChallenge `det.txt`) read and checked.

pub mod detect;
pub mod detections;
pub mod history;
pub mod importance;
pub mod labels;
pub mod preprocess;
pub mod proposals;
pub mod scorer;
pub mod sliding;
pub mod track;

pub use crate::pipeline::history::Observation;
pub use crate::pipeline::scorer::{
    BoxSource, Candidates, Histories, Prepared, Preparer, Scorer, SessionTimes, Settings,
};
