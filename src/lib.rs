//! importance-cli: object importance estimation for on-road driving clips.
//!
//! Folders by layer, every import pointing down (docs/architecture.md; `tests/layout.rs` fails
//! on any import cycle):
//!
//! - [`commands`]: one module per subcommand (`score`, `batch`, `stream`, `eval`), each with an
//!   `execute` the binary calls;
//! - [`pipeline`]: one clip scored end to end ([`Scorer`]): detect, proposals, preprocess,
//!   importance, and the sliding window of `stream`;
//! - [`report`]: what comes out: the JSON record, pictures, rendered video;
//! - [`video`]: decoding a clip into RGB frames;
//! - [`model`]: model files, their metadata and the contract checks;
//! - [`runtime`]: the Session/Backend interface and the runtimes behind it (ONNX Runtime;
//!   OpenVINO with the cargo feature `openvino`);
//! - [`error`]: the typed errors and the exit codes they map to; [`locate`]: where the
//!   runtime libraries and the default models are looked for; [`files`]: reading user files
//!   with bounds.
//!
//! The library needs no command-line parsing: a caller builds [`Settings`] and scores clips.

pub mod commands;
pub mod error;
pub mod files;
pub mod locate;
pub mod model;
pub mod pipeline;
pub mod report;
pub mod runtime;
pub mod video;

pub use error::{Error, ExitCode, ModelError};
pub use pipeline::{BoxSource, Prepared, Preparer, Scorer, SessionTimes, Settings};
pub use runtime::session::{BackendKind, Precision};
