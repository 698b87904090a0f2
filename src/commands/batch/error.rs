//! The errors of a batch as a whole (a clip's own failure is a record, not one of these).

use std::fmt;
use std::io;
use std::path::{Path, PathBuf};

use crate::error::{Error, ExitCode, Failure};

/// Errors of a batch as a whole (a clip's own failure is a record, not one of these).
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    /// An INPUT that cannot be used (missing, unreadable, a glob matching nothing).
    #[error("input: {}: {reason}", path.display())]
    Input { path: PathBuf, reason: String },
    /// The inputs hold no clip at all.
    #[error(
        "input: no clips found in {0} (looked for .mp4 .mkv .mov .avi .webm files and \
         directories of .png/.jpg frames)"
    )]
    NoClips(String),
    /// The existing output cannot be resumed; nothing was changed.
    #[error("output: {}: {reason}", path.display())]
    Refused { path: PathBuf, reason: String },
    /// Writing the output failed.
    #[error("output: {}: {reason}", path.display())]
    Output { path: PathBuf, reason: String },
    /// `--out -` and the reader went away (`| head`): the batch stops, quietly.
    #[error("output: stdout")]
    StdoutClosed(#[source] io::Error),
    /// Loading the models (before any clip).
    #[error(transparent)]
    Scorer(#[from] Error),
}

impl Failure for BatchError {
    fn exit_code(&self) -> ExitCode {
        BatchError::exit_code(self)
    }
}

impl BatchError {
    pub fn exit_code(&self) -> ExitCode {
        match self {
            BatchError::Input { .. } | BatchError::NoClips(_) | BatchError::Refused { .. } => {
                ExitCode::Usage
            }
            BatchError::Output { .. } | BatchError::StdoutClosed(_) => ExitCode::Failure,
            BatchError::Scorer(e) => e.exit_code(),
        }
    }

    pub(super) fn input(path: &Path, reason: impl fmt::Display) -> Self {
        BatchError::Input {
            path: path.to_path_buf(),
            reason: reason.to_string(),
        }
    }

    pub(super) fn refused(path: &Path, reason: impl fmt::Display) -> Self {
        BatchError::Refused {
            path: path.to_path_buf(),
            reason: reason.to_string(),
        }
    }

    pub(super) fn output(path: &Path, reason: impl fmt::Display) -> Self {
        BatchError::Output {
            path: path.to_path_buf(),
            reason: reason.to_string(),
        }
    }
}

pub(super) fn io_reason(e: &io::Error) -> String {
    match e.kind() {
        io::ErrorKind::NotFound => "no such file or directory".into(),
        io::ErrorKind::PermissionDenied => "permission denied".into(),
        _ => e.to_string(),
    }
}
