//! importance-cli: object importance estimation for on-road driving clips.
//!
//! Pipeline stages, one module each: `video` (decode, frame selection), `detect`,
//! `proposals` (filter, sort, normalise, pad), `preprocess` (resize, scale, pack),
//! `importance`, `model` (sessions, metadata, contract checks), `output` (JSON schema);
//! `pipeline` ties them together for one clip and needs no command-line parsing.

pub mod batch;
pub mod detect;
pub mod draw;
pub mod error;
pub mod eval;
pub mod importance;
pub mod model;
pub mod output;
pub mod pipeline;
pub mod preprocess;
pub mod proposals;
pub mod render;
pub mod stream;
pub mod video;

pub use error::{Error, ExitCode, ModelError};
pub use pipeline::{BoxSource, Prepared, Preparer, Scorer, SessionTimes, Settings};
