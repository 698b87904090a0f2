//! `importance-cli --version`: the version, and what this binary finds from where it runs: the
//! ONNX Runtime library and its version, whether OpenVINO is built in (and its libraries), and
//! the default models (the look-up order of [`crate::locate`]).

use std::fmt::Write as _;

use crate::locate::{self, ModelSet, ModelsDir};
use crate::runtime::ort_backend;

/// The text after `importance-cli ` (clap prints the name): the crate version on the first
/// line, then one line each for ONNX Runtime, OpenVINO and the default models.
pub fn report() -> String {
    let mut text = String::from(env!("CARGO_PKG_VERSION"));
    let _ = write!(text, "\nONNX Runtime: {}", ort_line());
    let _ = write!(text, "\nOpenVINO: {}", openvino_line());
    let models = locate::default_models();
    let _ = write!(text, "\ndefault models: {}", models_line(&models));
    let _ = write!(text, "\n{}", sets_line());
    text
}

/// Which set `--models` takes by default, and why.
fn sets_line() -> String {
    let default = ModelSet::default();
    let others: Vec<String> = ModelSet::ALL
        .into_iter()
        .filter(|&set| set != default)
        .map(|set| format!("--models {}: {}", set.name(), set.description()))
        .collect();
    format!(
        "default model set: {} ({}); {}",
        default.name(),
        default.description(),
        others.join("; ")
    )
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
    // Relative to the models folder; a flat folder (no set folders) is every set's.
    let mut missing: Vec<String> = Vec::new();
    for set in ModelSet::ALL {
        let dir = models.set_dir(set);
        if !dir.is_dir() {
            missing.push(format!("{}/", set.name()));
            continue;
        }
        for file in [locate::IMPORTANCE_FILE, locate::DETECTOR_FILE] {
            let shown = match dir.strip_prefix(&models.dir) {
                Ok(sub) if !sub.as_os_str().is_empty() => format!("{}/{file}", sub.display()),
                _ => file.to_string(),
            };
            if !dir.join(file).is_file() && !missing.contains(&shown) {
                missing.push(shown);
            }
        }
    }
    let mut line = format!("{} ({})", models.dir.display(), models.source);
    if !missing.is_empty() {
        let _ = write!(line, ", without {}", missing.join(" and "));
    }
    line
}
