//! `importance-cli bench-sessions` (hidden): the benchmark's "sessions alone" baseline
//! (scripts/bench.py): the two sessions timed on one clip's prepared inputs, as JSON.

use std::path::PathBuf;
use std::time::Instant;

use crate::commands::console::{print_stdout, OutputError};
use crate::commands::score::ScoreError;
use crate::error::ExitCode;
use crate::pipeline::{Scorer, Settings};
use crate::video::Target;

/// What `bench-sessions` was asked to do.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub settings: Settings,
    pub clip: PathBuf,
    pub target: Target,
    /// Timed runs of each session (after one untimed warm-up run).
    pub repeat: usize,
}

pub fn execute(options: &BenchOptions) -> Result<ExitCode, ScoreError> {
    let started = Instant::now();
    let mut scorer = Scorer::new(&options.settings)?;
    let load_ms = started.elapsed().as_secs_f64() * 1e3;
    let prepared = scorer.preparer().prepare(&options.clip, options.target)?;
    let mut times = scorer.time_sessions(&prepared, options.repeat)?;
    times.load_ms = Some(load_ms);
    let mut json = serde_json::to_string(&times).map_err(OutputError::Json)?;
    json.push('\n');
    print_stdout(&json)?;
    Ok(ExitCode::Success)
}
