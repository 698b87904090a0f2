//! `importance-cli score`: one clip, one JSON document on stdout (and a picture where asked for).

use std::path::PathBuf;

use crate::commands::console::{message, print_stdout, tell, OutputError};
use crate::commands::paths;
use crate::error::{Error, ExitCode, Failure};
use crate::pipeline::scorer::{Prepared, Preparer};
use crate::pipeline::{Scorer, Settings};
use crate::report::draw::{self, WriteError};
use crate::report::json;
use crate::video::{self, Target};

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

/// A clip prepared beside the models' loading: the preparer that did it (from the importance
/// model's metadata) and what it gave.
type Decoded = (Preparer, Result<Prepared, Error>);

/// The models, loaded while another thread decodes and prepares the clip (as the importance
/// model's metadata says: its window, and for a model that reads `tracks` its history's
/// frames): on two cores the clip is ready when the models are. A model problem is reported
/// before a clip problem, as without the overlap.
fn load_while_decoding(options: &ScoreOptions) -> (Result<Scorer, Error>, Option<Decoded>) {
    let settings = &options.settings;
    std::thread::scope(|scope| {
        let decoding = scope.spawn(|| {
            let preparer = Preparer::peek(settings)?;
            let prepared = preparer.prepare(&options.clip, options.target);
            Some((preparer, prepared))
        });
        let scorer = Scorer::new(settings);
        // A panic in the decoder thread: decode again on this one, where it is reported.
        (scorer, decoding.join().ok().flatten())
    })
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
        paths::check_output_folder(path, "draw")?;
    }
    let (scorer, decoded) = load_while_decoding(options);
    let mut scorer = scorer?;
    tell(&scorer);
    let preparer = scorer.preparer();
    let prepared = match decoded {
        // Prepared as the model really asks (the metadata and the model agree).
        Some((peeked, prepared)) if peeked == preparer => prepared?,
        _ => preparer.prepare(&options.clip, options.target)?,
    };
    let frame = options.draw.as_ref().map(|_| prepared.target.clone());
    let report = scorer.score_prepared(prepared)?;
    let json = json::to_json(&report, options.pretty).map_err(OutputError::Json)?;
    if let (Some(path), Some(frame)) = (&options.draw, frame) {
        let picture = draw::annotate(&frame, &report.objects, report.threshold);
        let format = draw::picture_format(path).unwrap_or(image::ImageFormat::Png);
        draw::write_picture(&picture, path, format)?;
    }
    if options.clip.is_dir() {
        let videos = video::count_videos(&options.clip);
        if videos > 0 {
            message(&format!(
                "note: {}: scored its png/jpg images as the frames of one clip; it also holds {videos} \
                 video file{}, which `importance-cli batch {}` scores",
                options.clip.display(),
                if videos == 1 { "" } else { "s" },
                options.clip.display()
            ));
        }
    }
    print_stdout(&json)?;
    Ok(ExitCode::Success)
}
