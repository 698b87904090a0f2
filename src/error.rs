//! Typed errors of the library and the exit codes they map to.
//!
//! Every message reads `<stage>: <file>: <cause>` so that the binary can print it as one line
//! after `importance-cli: ` and a user can tell which stage failed on which file.

use std::path::{Path, PathBuf};

/// The documented exit codes (docs/cli.md, "Exit codes").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitCode {
    Success = 0,
    /// Anything not covered below.
    Failure = 1,
    /// Bad command line (clap's own errors too).
    Usage = 2,
    /// Bad input: the clip or the proposals file.
    BadInput = 3,
    /// Model problem, a runtime library not found (or not built in) included.
    Model = 4,
    /// Stopped by Ctrl-C (SIGINT), after flushing what was finished (`batch`, `stream`).
    Interrupted = 130,
    /// Stopped by SIGTERM, likewise.
    Terminated = 143,
}

impl ExitCode {
    pub fn code(self) -> i32 {
        self as i32
    }
}

/// An error that a command ends with: it knows the exit code it maps to. The binary prints it
/// (with its chain of causes) as one line and exits with that code.
pub trait Failure: std::error::Error + Send + Sync + 'static {
    fn exit_code(&self) -> ExitCode;
}

/// What went wrong with a model file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("no such file (pass --{flag} FILE, or export one with scripts/export.py)")]
    NotFound { flag: &'static str },
    #[error("cannot read: {0}")]
    Unreadable(String),
    #[error("not an ONNX model ({reason}); expected {contract}")]
    NotOnnx {
        reason: String,
        contract: &'static str,
    },
    #[error("{found}; expected {contract}")]
    WrongKind {
        found: String,
        contract: &'static str,
    },
    #[error("bad `importance-cli` metadata: {reason}; expected {contract}")]
    BadMetadata {
        reason: String,
        contract: &'static str,
    },
    #[error("{reason}; expected {contract}")]
    Contract {
        reason: String,
        contract: &'static str,
    },
    /// The file passed the ONNX checks of another runtime, or is not a model at all, but this
    /// backend cannot read or compile it.
    #[error("{backend} cannot read it ({reason}); expected {contract}; if it is a valid ONNX model, try --backend ort")]
    Backend {
        backend: &'static str,
        reason: String,
        contract: &'static str,
    },
    #[error("inference failed: {0}")]
    Inference(String),
    /// The model and `--precision` do not go together (an int8 model, or int8 asked of a float one).
    #[error("{0}")]
    Precision(String),
}

/// What went wrong with a clip (stage `decode`).
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("{}: no such file or directory", .0.display())]
    NotFound(PathBuf),
    #[error("{}: {reason}", path.display())]
    Unreadable { path: PathBuf, reason: String },
    #[error("{}: not a video or frame directory ({reason})", path.display())]
    NotAVideo { path: PathBuf, reason: String },
    #[error("{}: corrupt or truncated video ({reason})", path.display())]
    Corrupt { path: PathBuf, reason: String },
    #[error("{}: only {found} frames, need {needed} (use --pad-short to repeat the first frame)", path.display())]
    TooShort {
        path: PathBuf,
        found: u64,
        needed: usize,
    },
    /// `--frame K` ends the window before T frames have passed.
    #[error("{}: --frame {frame} leaves only {found} frames (0 to {frame}) for the window, need {needed}: use --frame {} or later, or --pad-short to repeat the first frame", path.display(), needed - 1)]
    TooShortBeforeFrame {
        path: PathBuf,
        frame: u64,
        found: u64,
        needed: usize,
    },
    #[error("{}: --frame {requested} is past the last frame (the clip has {total} frames)", path.display())]
    FrameOutOfRange {
        path: PathBuf,
        requested: u64,
        total: u64,
    },
    /// `stream`: the clip ends before the first full window.
    #[error("{}: only {found} frames, need {needed} for one window", path.display())]
    TooShortForStream {
        path: PathBuf,
        found: u64,
        needed: usize,
    },
    /// `stream`: no target frame (k = T−1 + j·S) has its timestamp in the `--start/--end` range.
    #[error("{}: no target frame {range} (the last frame read, {last_index}, is at {last_s:.3} s)", path.display())]
    NoTargetInRange {
        path: PathBuf,
        /// E.g. `between 5 s and 6 s`.
        range: String,
        last_index: u64,
        last_s: f64,
    },
    /// A caller bug rather than bad input: a window of 0 frames has no target frame.
    #[error("{}: a window of 0 frames was requested", path.display())]
    EmptyWindow { path: PathBuf },
}

/// Errors of the library; each knows its stage, its file and its exit code.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The clip: missing, unreadable, not a video, corrupt, too short.
    #[error("decode: {0}")]
    Video(VideoError),
    /// The `--proposals` file.
    #[error("proposals: {}: {reason}", path.display())]
    Proposals { path: PathBuf, reason: String },
    /// A `--detections` file (MOTChallenge `det.txt`); `line` is 1-based.
    #[error("detections: {}: {reason}", file_line(path, *line))]
    Detections {
        path: PathBuf,
        line: Option<usize>,
        reason: String,
    },
    /// An importance or detector model (`stage` is `model`, `detect` or `importance`).
    // The problem is part of this message rather than a `source`, so that printing the error
    // chain does not repeat it.
    #[error("{stage}: {}: {problem}", path.display())]
    Model {
        stage: &'static str,
        path: PathBuf,
        problem: ModelError,
    },
    /// No usable ONNX Runtime shared library.
    #[error("onnxruntime: {}: {reason}", path.display())]
    Runtime { path: PathBuf, reason: String },
    /// No usable OpenVINO libraries (or CPU plugin).
    #[error("openvino: {}: {reason}", path.display())]
    OpenVino { path: PathBuf, reason: String },
    /// A backend this binary was built without (a cargo feature that was off).
    #[error(
        "{backend}: this importance-cli was built without {title}; rebuild it with `cargo build \
         --release --features {backend}` (and get the libraries with scripts/fetch_{backend}.sh), \
         or use --backend ort"
    )]
    NotBuilt {
        /// As on the command line (`openvino`), which is also the cargo feature's name.
        backend: &'static str,
        /// As people call it (`OpenVINO`).
        title: &'static str,
    },
    /// A setting that is not valid (for callers that build a `Settings` by hand): a usage error,
    /// which reads `usage: …` like clap's own.
    #[error("usage: {0}")]
    Settings(String),
    /// A broken invariant between stages (a bug, not bad input).
    #[error("internal: {0}")]
    Internal(String),
}

impl Error {
    pub fn exit_code(&self) -> ExitCode {
        match self {
            Error::Video(_) | Error::Proposals { .. } | Error::Detections { .. } => {
                ExitCode::BadInput
            }
            Error::Model { .. }
            | Error::Runtime { .. }
            | Error::OpenVino { .. }
            | Error::NotBuilt { .. } => ExitCode::Model,
            Error::Settings(_) => ExitCode::Usage,
            Error::Internal(_) => ExitCode::Failure,
        }
    }

    /// The stage that failed, as the message starts with it (`decode`, `proposals`, `model`,
    /// `detect`, `importance`, `onnxruntime`, `openvino`, `usage`, `internal`); `batch` error records
    /// carry it as a field.
    pub fn stage(&self) -> &'static str {
        match self {
            Error::Video(_) => "decode",
            Error::Proposals { .. } => "proposals",
            Error::Detections { .. } => "detections",
            Error::Model { stage, .. } => stage,
            Error::Runtime { .. } => "onnxruntime",
            Error::OpenVino { .. } => "openvino",
            Error::NotBuilt { backend, .. } => backend,
            Error::Settings(_) => "usage",
            Error::Internal(_) => "internal",
        }
    }

    /// The message without its leading `<stage>: `.
    pub fn detail(&self) -> String {
        let text = self.to_string();
        match text
            .strip_prefix(self.stage())
            .and_then(|t| t.strip_prefix(": "))
        {
            Some(rest) => rest.to_string(),
            None => text,
        }
    }

    pub(crate) fn model(stage: &'static str, path: &Path, problem: ModelError) -> Self {
        Error::Model {
            stage,
            path: path.to_path_buf(),
            problem,
        }
    }

    pub(crate) fn detections(path: &Path, line: Option<usize>, reason: impl Into<String>) -> Self {
        Error::Detections {
            path: path.to_path_buf(),
            line,
            reason: reason.into(),
        }
    }

    pub(crate) fn proposals(path: &Path, reason: impl Into<String>) -> Self {
        Error::Proposals {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }
}

/// `FILE:LINE`, or `FILE` alone.
fn file_line(path: &Path, line: Option<usize>) -> String {
    match line {
        Some(n) => format!("{}:{n}", path.display()),
        None => path.display().to_string(),
    }
}

impl Failure for Error {
    fn exit_code(&self) -> ExitCode {
        Error::exit_code(self)
    }
}

impl From<VideoError> for Error {
    fn from(e: VideoError) -> Self {
        Error::Video(e)
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_stage_and_file() {
        let e = Error::proposals(Path::new("p.json"), "expected a JSON array");
        assert_eq!(e.to_string(), "proposals: p.json: expected a JSON array");
        assert_eq!(e.exit_code(), ExitCode::BadInput);

        let e = Error::model(
            "model",
            Path::new("m.onnx"),
            ModelError::NotFound {
                flag: "importance-model",
            },
        );
        assert!(e.to_string().starts_with("model: m.onnx: no such file"));
        assert_eq!(e.exit_code().code(), 4);

        let e = Error::from(VideoError::NotFound(PathBuf::from("c.mp4")));
        assert_eq!(e.to_string(), "decode: c.mp4: no such file or directory");
        assert_eq!(e.exit_code().code(), 3);
        assert_eq!(e.stage(), "decode");
        assert_eq!(e.detail(), "c.mp4: no such file or directory");
    }
}
