//! `importance-cli batch`: many clips, one set of sessions ([`execute`]).
//!
//! The steps, each usable on its own:
//! 1. [`expand`] turns INPUTs (clips, directories, globs, list files) into [`Clip`]s, natural
//!    order, no duplicates; [`Shard::contains`] keeps a deterministic 1/N of them.
//! 2. [`plan()`] reads what an earlier run left in the output (read only) and decides which clips
//!    still need scoring, and how the output has to be repaired first.
//! 3. [`run()`] repairs the output, then `jobs` decode workers prepare clips ahead of the single
//!    inference thread (the caller's [`Scorer`]) through a bounded channel; a record is written
//!    for each clip, in input order, each line with one `write_all` so that a crash leaves only
//!    whole lines (and at most one partial last line, which the next [`plan()`] drops).
//!
//! Files: [`inputs`] (step 1), [`plan`](mod@plan) (step 2, resuming), [`run`](mod@run) (step 3)
//! writing through [`sink`], [`progress`] (the bar and failure lines), [`error`].
//!
//! Resume key: a successful record carries `"source": {"size", "mtime_ns"}` of the clip
//! (docs/batch.md); a clip is skipped when a successful record with the same `clip`
//! path, size and mtime exists. Error records are always retried.

pub mod error;
pub mod inputs;
pub mod lock;
pub mod plan;
pub mod progress;
pub mod run;
pub mod sink;

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

pub use crate::commands::batch::error::BatchError;
pub use crate::commands::batch::inputs::{
    expand, expand_noting_skipped, fnv1a64, natural_path_cmp, normalise, Clip, Shard,
    LIST_EXTENSIONS, VIDEO_EXTENSIONS,
};
pub use crate::commands::batch::lock::OutputLock;
pub use crate::commands::batch::plan::{
    check_lines_target, fingerprint, parse_existing, parse_record, plan, ExistingLine,
    ExistingLines, MadeWith, Output, Plan, RecordInfo, Source,
};
pub use crate::commands::batch::progress::Progress;
pub use crate::commands::batch::run::{merge, run, Observer, Options, Silent, Summary};

use crate::commands::console::{message, tell};
use crate::commands::signals;
use crate::error::ExitCode;
use crate::pipeline::{BoxSource, Scorer, Settings};
use crate::video::Target;

/// What `batch` was asked to do; the binary fills it from its flags.
#[derive(Debug, Clone)]
pub struct BatchCommand {
    pub inputs: Vec<PathBuf>,
    /// `--shard K/N`: only the clips of that shard.
    pub shard: Option<Shard>,
    pub settings: Settings,
    pub output: Output,
    /// Decode workers (at least 1).
    pub jobs: usize,
    pub target: Target,
    pub fail_fast: bool,
    /// No progress bar, no per-clip failure lines, no summary.
    pub quiet: bool,
}

/// `batch` from end to end: inputs, then models, then the existing output (read only), so that a
/// usage or model problem stops with the output untouched; then the run. Returns the batch's
/// exit code (130 after Ctrl-C, 1 if a clip failed).
pub fn execute(command: &BatchCommand) -> Result<ExitCode, BatchError> {
    if let BoxSource::Detections(path) = &command.settings.boxes {
        if !path.is_dir() {
            return Err(BatchError::Scorer(crate::error::Error::Settings(format!(
                "--detections {}: batch takes a folder holding one MOTChallenge file per clip, \
                 <clip stem>.txt",
                path.display()
            ))));
        }
    }
    let (mut clips, skipped) = expand_noting_skipped(&command.inputs)?;
    if skipped.total() > 0 && !command.quiet {
        message(&format!(
            "note: skipped {} in the folders walked: not a video by its extension ({}); \
             name such a file directly to score it, as `score` reads any container FFmpeg reads",
            skipped.describe(),
            VIDEO_EXTENSIONS.join(", ")
        ));
    }
    if let Some(shard) = command.shard {
        let found = clips.len();
        clips.retain(|clip| shard.contains(&clip.path));
        if clips.is_empty() {
            message(&format!(
                "note: shard {shard} holds none of the {found} clip{} found: nothing to score",
                if found == 1 { "" } else { "s" }
            ));
        }
    }
    if let Output::Lines(path) = &command.output {
        check_lines_target(path)?;
    }
    let mut scorer = Scorer::new(&command.settings)?;
    tell(&scorer);
    // Held until the run ends: a second batch on the same --out is refused.
    let _lock = match &command.output {
        Output::Lines(path) => Some(OutputLock::acquire(path)?),
        Output::Dir(_) | Output::Stdout => None,
    };
    let models = serde_json::to_value(scorer.models_info())
        .map_err(|e| BatchError::Scorer(crate::error::Error::Internal(e.to_string())))?;
    let made_with = MadeWith::new(models, scorer.threshold());
    let plan = plan(clips, &command.output, Some(&made_with))?;

    // First Ctrl-C or SIGTERM: finish and write the clip being scored, then stop (exit 130 or
    // 143); a second one stops at once (whole lines only still: the next run drops a cut-off
    // last line).
    let cancel = signals::install().unwrap_or_else(|e| {
        message(&format!("note: Ctrl-C will not stop cleanly: {e}"));
        Arc::new(AtomicBool::new(false))
    });
    let options = Options {
        jobs: command.jobs,
        target: command.target,
        fail_fast: command.fail_fast,
        cancel,
    };
    let mut progress = Progress::new(std::io::stderr().is_terminal(), command.quiet);
    let summary = run(&mut scorer, plan, &options, &mut progress)?;
    Ok(summary.exit_code())
}
