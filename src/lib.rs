//! importance-cli: object importance estimation for on-road driving clips.
//!
//! Pipeline stages, one module each: `video` (decode, frame selection), `detect`,
//! `proposals` (filter, sort, normalise, pad), `preprocess` (resize, scale, pack),
//! `importance`, `model` (loading, metadata, contract checks), `output` (JSON schema);
//! `pipeline` ties them together for one clip and needs no command-line parsing. `backend` is the
//! interface the runtimes implement: `ort_backend` (ONNX Runtime) and, with the cargo feature
//! `openvino`, `openvino_backend`.

pub mod backend;
pub mod batch;
pub mod detect;
pub mod draw;
pub mod error;
pub mod eval;
pub mod importance;
pub mod model;
#[cfg(feature = "openvino")]
pub mod openvino_backend;
pub mod ort_backend;
pub mod output;
pub mod pipeline;
pub mod preprocess;
pub mod proposals;
pub mod render;
pub mod stream;
pub mod video;

pub use backend::{BackendKind, Precision};
pub use error::{Error, ExitCode, ModelError};
pub use pipeline::{BoxSource, Prepared, Preparer, Scorer, SessionTimes, Settings};
