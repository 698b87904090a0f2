//! `importance-cli --version`: the version, and what this binary finds from where it runs: the
//! ONNX Runtime library and its version, whether OpenVINO is built in (and its libraries), and
//! the default models (the look-up order of [`crate::locate`]).

use std::fmt::Write as _;

use crate::locate::{self, ModelsDir};
use crate::runtime::ort_backend;

/// The text after `importance-cli ` (clap prints the name): the crate version on the first
/// line, then one line each for ONNX Runtime, OpenVINO and the default models.
pub fn report() -> String {
    let mut text = String::from(env!("CARGO_PKG_VERSION"));
    let _ = write!(text, "\nONNX Runtime: {}", ort_line());
    let _ = write!(text, "\nOpenVINO: {}", openvino_line());
    let _ = write!(
        text,
        "\ndefault models: {}",
        models_line(&locate::default_models())
    );
    text
}

fn ort_line() -> String {
    match ort_backend::find_runtime(None) {
        Ok((lib, source)) => match ort_backend::library_version(&lib) {
            Ok(version) => format!("{version}, {} ({source})", lib.display()),
            Err(reason) => format!(
                "{} ({source}), but its version cannot be read: {reason}",
                lib.display()
            ),
        },
        Err(e) => format!("not found: {}", e.detail()),
    }
}

#[cfg(feature = "openvino")]
fn openvino_line() -> String {
    match crate::runtime::openvino_backend::find_library(None) {
        Ok((lib, source)) => format!("built in; libraries {} ({source})", lib.display()),
        Err(e) => format!("built in; libraries not found: {}", e.detail()),
    }
}

#[cfg(not(feature = "openvino"))]
fn openvino_line() -> String {
    "not built in (a build with `--features openvino` has it)".into()
}

fn models_line(models: &ModelsDir) -> String {
    if !models.exists {
        return format!(
            "not found: {} is not a folder ({}); set {} or pass --importance-model and \
             --detector-model",
            models.dir.display(),
            models.source,
            locate::MODELS_ENV
        );
    }
    let missing: Vec<&str> = [locate::IMPORTANCE_FILE, locate::DETECTOR_FILE]
        .into_iter()
        .filter(|file| !models.dir.join(file).is_file())
        .collect();
    let mut line = format!("{} ({})", models.dir.display(), models.source);
    if !missing.is_empty() {
        let _ = write!(line, ", without {}", missing.join(" and "));
    }
    line
}
