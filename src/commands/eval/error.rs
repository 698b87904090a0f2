//! `eval`'s errors: bad input (exit 3), a bad option (2), an output that cannot be written (1).

use std::io;
use std::path::PathBuf;

use crate::commands::console::OutputError;
use crate::commands::eval::metric::BoxPx;
use crate::commands::eval::options::ClipKey;
use crate::error::{ExitCode, Failure};

/// Bad input or a failed output; each message is one line naming the file and, where there is
/// one, the line number (`eval: gt.jsonl:3: ...`).
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    // Not a `source`: the message already says it, and anyhow would print it twice.
    #[error("eval: {}: cannot read: {error}", path.display())]
    Read { path: PathBuf, error: io::Error },
    #[error("eval: {}: empty file (no {what})", path.display())]
    Empty { path: PathBuf, what: &'static str },
    #[error("eval: {}:{line}: malformed line: {reason}", path.display())]
    Malformed {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("eval: {}:{line}: {what}: not a finite number", path.display())]
    NonFinite {
        path: PathBuf,
        line: usize,
        what: String,
    },
    #[error("eval: {}:{line}: {what}: {bbox:?} has x2 < x1 or y2 < y1 (boxes are [x1, y1, x2, y2])",
        path.display())]
    BadBox {
        path: PathBuf,
        line: usize,
        what: String,
        bbox: BoxPx,
    },
    #[error("eval: {}:{line}: clip {clip:?} is not in the ground truth {} (clips are matched by \
             {key}; {})", path.display(), gt.display(), key_hint(*key, *stems_unique))]
    UnknownClip {
        path: PathBuf,
        line: usize,
        clip: String,
        gt: PathBuf,
        key: ClipKey,
        /// Whether the ground truth's clips have distinct file stems (else `--key stem` cannot
        /// match them either).
        stems_unique: bool,
    },
    #[error("eval: {}:{line}: duplicate clip {clip:?} (first on line {first}; clips are matched \
             by {key}{})", path.display(), duplicate_hint(*key))]
    DuplicateClip {
        path: PathBuf,
        line: usize,
        clip: String,
        first: usize,
        key: ClipKey,
    },
    #[error("eval: {option} must be {expected}, got {value}")]
    BadOption {
        option: &'static str,
        expected: &'static str,
        value: f64,
    },
    #[error("eval: {}: cannot write the plot: {reason}", path.display())]
    Plot { path: PathBuf, reason: String },
    /// The JSON on stdout.
    #[error(transparent)]
    Output(#[from] OutputError),
}

/// What to try when a clip is not found.
fn key_hint(key: ClipKey, stems_unique: bool) -> String {
    match (key, stems_unique) {
        (ClipKey::Path, true) => "try --key stem".to_string(),
        (ClipKey::Path, false) => "--key stem cannot help: the ground truth's clips share file \
                                   stems; write the clips' paths as the ground truth does"
            .to_string(),
        (ClipKey::Stem, _) => "try --key path".to_string(),
    }
}

fn duplicate_hint(key: ClipKey) -> &'static str {
    match key {
        ClipKey::Path => "",
        ClipKey::Stem => {
            ", and two clips have this file stem: --key stem needs every stem to \
                          be unique; use --key path"
        }
    }
}

impl EvalError {
    /// Bad input exits 3, a bad option 2, a plot or output that cannot be written 1.
    pub fn exit_code(&self) -> ExitCode {
        match self {
            EvalError::BadOption { .. } => ExitCode::Usage,
            EvalError::Plot { .. } | EvalError::Output(_) => ExitCode::Failure,
            _ => ExitCode::BadInput,
        }
    }
}

impl Failure for EvalError {
    fn exit_code(&self) -> ExitCode {
        EvalError::exit_code(self)
    }
}
