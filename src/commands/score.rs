//! `importance-cli score`: one clip, one JSON document on stdout (and a picture where asked for).

use std::path::PathBuf;

use crate::commands::console::{print_stdout, tell, OutputError};
use crate::commands::paths;
use crate::error::{Error, ExitCode, Failure};
use crate::pipeline::{Scorer, Settings};
use crate::report::draw::{self, WriteError};
use crate::report::json;
use crate::video::Target;

/// What `score` was asked to do; the binary fills it from its flags.
#[derive(Debug, Clone)]
pub struct ScoreOptions {
    pub settings: Settings,
    pub clip: PathBuf,
    pub target: Target,
    /// Indented JSON.
    pub pretty: bool,
    /// `--draw OUT.png`: also draw the target frame with its boxes.
    pub draw: Option<PathBuf>,
}

/// Why `score` (or `bench-sessions`) stopped.
#[derive(Debug, thiserror::Error)]
pub enum ScoreError {
    #[error(transparent)]
    Score(#[from] Error),
    #[error(transparent)]
    Draw(#[from] WriteError),
    #[error(transparent)]
    Output(#[from] OutputError),
}

impl Failure for ScoreError {
    fn exit_code(&self) -> ExitCode {
        match self {
            ScoreError::Score(e) => e.exit_code(),
            ScoreError::Draw(_) | ScoreError::Output(_) => ExitCode::Failure,
        }
    }
}

/// `score` from end to end. The JSON is rendered in full before the first byte is written, so
/// no failure leaves partial JSON.
pub fn execute(options: &ScoreOptions) -> Result<ExitCode, ScoreError> {
    if let Some(path) = &options.draw {
        paths::check_picture_name(path, "--draw")?;
        paths::check_not_an_input(
            path,
            &paths::inputs(&options.settings, &options.clip),
            "--draw",
        )?;
    }
    let mut scorer = Scorer::new(&options.settings)?;
    tell(&scorer);
    let prepared = scorer.preparer().prepare(&options.clip, options.target)?;
    let frame = options.draw.as_ref().map(|_| prepared.target.clone());
    let report = scorer.score_prepared(prepared)?;
    let json = json::to_json(&report, options.pretty).map_err(OutputError::Json)?;
    if let (Some(path), Some(frame)) = (&options.draw, frame) {
        let picture = draw::annotate(&frame, &report.objects, report.threshold);
        let format = draw::picture_format(path).unwrap_or(image::ImageFormat::Png);
        draw::write_picture(&picture, path, format)?;
    }
    print_stdout(&json)?;
    Ok(ExitCode::Success)
}
