//! What a command says: data on stdout in one write, messages on stderr, one line each.

use std::io::{self, Write};

use crate::error::{ExitCode, Failure};
use crate::pipeline::Scorer;

/// The output could not be made or written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("output: json")]
    Json(#[source] serde_json::Error),
    #[error("output: <stdout>")]
    Stdout(#[source] io::Error),
}

impl Failure for OutputError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::Failure
    }
}

/// Data goes to stdout in one write, so a failure never leaves half a document.
pub fn print_stdout(text: &str) -> Result<(), OutputError> {
    let mut stdout = io::stdout().lock();
    stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
        .map_err(OutputError::Stdout)
}

/// One line on stderr after `importance-cli: `; if stderr itself is gone there is nobody left
/// to tell.
pub fn message(text: &str) {
    let line = text.replace(['\n', '\r'], " ");
    let _ = writeln!(io::stderr(), "importance-cli: {line}");
}

/// The scorer's warnings and notes, one line each on stderr.
pub fn tell(scorer: &Scorer) {
    for warning in scorer.warnings() {
        message(&format!("warning: {warning}"));
    }
    for note in scorer.notes() {
        message(&format!("note: {note}"));
    }
}
