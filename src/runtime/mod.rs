//! The inference runtimes behind one interface ([`session`]): ONNX Runtime ([`ort_backend`]),
//! always built, and OpenVINO (`openvino_backend`), only with the cargo feature `openvino`.
//! [`open`] finds and loads the one the settings choose; [`crate::model`] then builds sessions
//! through it and checks them against the contract the same way for every backend.

pub mod cache;
#[cfg(feature = "openvino")]
pub mod openvino_backend;
pub mod ort_backend;
pub mod search;
pub mod session;

use std::path::PathBuf;

use crate::error::{Error, Result};
pub use crate::runtime::cache::CacheSetting;
use crate::runtime::session::{Backend, BackendKind, Precision};

/// Everything needed to open a backend.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct BackendOptions {
    pub kind: BackendKind,
    pub precision: Precision,
    /// Intra-op threads per session; `None` lets the runtime choose.
    pub threads: Option<usize>,
    /// `--ort-lib`: the ONNX Runtime shared library.
    pub ort_lib: Option<PathBuf>,
    /// `--openvino-lib`: the folder of the OpenVINO libraries (or its `libopenvino_c.so`).
    pub openvino_lib: Option<PathBuf>,
    /// `--cache-dir` / `--no-cache`: where the runtime keeps built models between processes.
    pub cache: CacheSetting,
}
/// The most threads a session gets: the CPUs this process may use. More never helps, and
/// thousands of them made ONNX Runtime's exit hang (`--threads 5000`).
pub fn max_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `requested` threads, capped at [`max_threads`].
pub fn capped_threads(requested: usize) -> usize {
    requested.min(max_threads())
}

/// Open the backend that `options` choose (loading its library, once per process). A thread
/// count above [`max_threads`] is capped.
pub fn open(options: &BackendOptions) -> Result<Box<dyn Backend>> {
    if options.threads == Some(0) {
        return Err(Error::Settings("threads must be at least 1".into()));
    }
    let options = &BackendOptions {
        threads: options.threads.map(capped_threads),
        ..options.clone()
    };
    match options.kind {
        BackendKind::Ort => {
            if options.precision != Precision::Fp32 {
                return Err(Error::Settings(format!(
                    "--precision {} needs --backend openvino (ONNX Runtime runs these models in fp32 only)",
                    options.precision.name()
                )));
            }
            let (lib, _) = crate::runtime::ort_backend::find_runtime(options.ort_lib.as_deref())?;
            Ok(Box::new(crate::runtime::ort_backend::OrtRuntime::load(
                &lib,
                options.threads,
                options.cache.root(),
            )?))
        }
        BackendKind::OpenVino => open_openvino(options),
    }
}

#[cfg(feature = "openvino")]
fn open_openvino(options: &BackendOptions) -> Result<Box<dyn Backend>> {
    let (lib, _) = crate::runtime::openvino_backend::find_library(options.openvino_lib.as_deref())?;
    Ok(Box::new(
        crate::runtime::openvino_backend::OpenVinoRuntime::load(
            &lib,
            options.precision,
            options.threads,
            options.cache.root(),
        )?,
    ))
}

#[cfg(not(feature = "openvino"))]
fn open_openvino(_: &BackendOptions) -> Result<Box<dyn Backend>> {
    Err(Error::NotBuilt {
        backend: BackendKind::OpenVino.name(),
        title: BackendKind::OpenVino.title(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_counts_are_capped_at_the_cpus() {
        let cpus = max_threads();
        assert!(cpus >= 1);
        assert_eq!(capped_threads(1), 1);
        assert_eq!(capped_threads(cpus), cpus);
        assert_eq!(capped_threads(65_535), cpus);
    }

    #[test]
    fn bf16_needs_openvino() {
        let options = BackendOptions {
            precision: Precision::Bf16,
            ..BackendOptions::default()
        };
        let err = open(&options).err().expect("bf16 with ort is refused");
        assert_eq!(err.exit_code().code(), 2);
        assert!(err.to_string().contains("--backend openvino"), "{err}");
    }

    #[cfg(not(feature = "openvino"))]
    #[test]
    fn openvino_without_the_feature_says_so() {
        let options = BackendOptions {
            kind: BackendKind::OpenVino,
            ..BackendOptions::default()
        };
        let err = open(&options).err().expect("not built");
        assert_eq!(err.exit_code().code(), 4);
        assert!(err.to_string().contains("built without OpenVINO"), "{err}");
    }
}
