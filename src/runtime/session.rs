//! The inference backends behind one interface: the pipeline hands a [`Session`] named `f32`
//! tensors and gets named tensors back, without knowing which runtime runs the model.
//!
//! [`crate::model`] builds sessions through a [`Backend`] from a model file's bytes and checks them
//! against the contract (DESIGN §2) the same way for every backend. ONNX Runtime
//! ([`crate::ort_backend`]) is always built; OpenVINO ([`crate::openvino_backend`]) only with the
//! cargo feature `openvino`.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use ndarray::ArrayViewD;
use serde::Serialize;

use crate::error::{Error, ModelError, Result};
use crate::model::Signature;

/// Which runtime runs the models (`--backend`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub enum BackendKind {
    /// ONNX Runtime, the default.
    #[default]
    #[serde(rename = "ort")]
    Ort,
    /// OpenVINO on the CPU (cargo feature `openvino`).
    #[serde(rename = "openvino")]
    OpenVino,
}

impl BackendKind {
    /// As on the command line and in the output (`ort`, `openvino`).
    pub fn name(self) -> &'static str {
        match self {
            BackendKind::Ort => "ort",
            BackendKind::OpenVino => "openvino",
        }
    }

    /// As people call it, for messages.
    pub fn title(self) -> &'static str {
        match self {
            BackendKind::Ort => "ONNX Runtime",
            BackendKind::OpenVino => "OpenVINO",
        }
    }
}

/// The precision the models run in (`--precision`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub enum Precision {
    #[default]
    #[serde(rename = "fp32")]
    Fp32,
    /// bfloat16 inside the runtime (inputs and outputs stay float32); OpenVINO only.
    #[serde(rename = "bf16")]
    Bf16,
}

impl Precision {
    pub fn name(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
        }
    }
}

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
}

/// An output tensor, copied out of the runtime.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Vec<i64>,
    pub data: TensorData,
}

/// The element types the contract uses.
#[derive(Debug, Clone, PartialEq)]
pub enum TensorData {
    F32(Vec<f32>),
    I64(Vec<i64>),
}

impl Tensor {
    pub fn f32(&self) -> Option<&[f32]> {
        match &self.data {
            TensorData::F32(v) => Some(v),
            TensorData::I64(_) => None,
        }
    }

    pub fn i64(&self) -> Option<&[i64]> {
        match &self.data {
            TensorData::I64(v) => Some(v),
            TensorData::F32(_) => None,
        }
    }
}

/// A model loaded into one runtime, ready to run.
pub trait Session: Send {
    /// The model's inputs and outputs as the runtime sees them, for the contract checks.
    fn signature(&self) -> Signature;

    /// The precision the runtime actually compiled the model for.
    fn precision(&self) -> Precision;

    /// Run the model on `inputs` (all `f32`) and return `outputs` in that order, `None` for a
    /// name the model does not have. An output of another element type than `f32` or `i64` is an
    /// error.
    fn run(
        &mut self,
        inputs: &[(&str, ArrayViewD<'_, f32>)],
        outputs: &[&str],
    ) -> Result<Vec<Option<Tensor>>, ModelError>;
}

/// A runtime that turns model files into [`Session`]s; shared by the threads that load the two
/// models side by side.
pub trait Backend: Sync {
    fn kind(&self) -> BackendKind;

    /// Build a session from the bytes of an ONNX file. `fixed_shapes`: every run has the same
    /// input and output shapes (the importance model; not the detector). `contract` is what the
    /// model should have been, for the message when the runtime cannot read it.
    fn load(
        &self,
        onnx: &[u8],
        fixed_shapes: bool,
        contract: &'static str,
    ) -> Result<Box<dyn Session>, ModelError>;

    /// Things the user should be warned about (e.g. bf16 on a CPU without native bf16).
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
}

/// Open the backend that `options` choose (loading its library, once per process).
pub fn open(options: &BackendOptions) -> Result<Box<dyn Backend>> {
    if options.threads == Some(0) {
        return Err(Error::Settings("threads must be at least 1".into()));
    }
    match options.kind {
        BackendKind::Ort => {
            if options.precision != Precision::Fp32 {
                return Err(Error::Settings(format!(
                    "--precision {} needs --backend openvino (ONNX Runtime runs these models in fp32 only)",
                    options.precision.name()
                )));
            }
            let lib = crate::ort_backend::find_runtime(options.ort_lib.as_deref())?;
            Ok(Box::new(crate::ort_backend::Runtime::load(
                &lib,
                options.threads,
            )?))
        }
        BackendKind::OpenVino => open_openvino(options),
    }
}

#[cfg(feature = "openvino")]
fn open_openvino(options: &BackendOptions) -> Result<Box<dyn Backend>> {
    let lib = crate::openvino_backend::find_library(options.openvino_lib.as_deref())?;
    Ok(Box::new(crate::openvino_backend::OpenVino::load(
        &lib,
        options.precision,
        options.threads,
    )?))
}

#[cfg(not(feature = "openvino"))]
fn open_openvino(_: &BackendOptions) -> Result<Box<dyn Backend>> {
    Err(Error::NotBuilt {
        backend: BackendKind::OpenVino,
    })
}

/// Whether this CPU computes bf16 natively; without it a runtime may fall back to fp32 or
/// emulate bf16 slowly. Every CPU with AMX also has AVX512-BF16, which is the one to ask for
/// (detecting AMX is not yet stable in Rust).
pub fn cpu_has_native_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Where a runtime's shared library is looked for, in this order: the command-line flag, the
/// environment variable, the project-local folder of the checkout the binary was built in, then
/// beside the executable. A path the user named (flag or variable) that holds no library is an
/// error rather than a reason to look further, so that a typo is never silently bypassed.
pub(crate) struct LibrarySearch<'a> {
    /// The flag's name and value (`--ort-lib`).
    pub flag: (&'static str, Option<&'a Path>),
    /// The variable's name and value (`ORT_DYLIB_PATH`).
    pub env: (&'static str, Option<OsString>),
    pub project: &'a Path,
    pub exe_dir: Option<&'a Path>,
    /// The library's file name, looked for beside the executable.
    pub file_name: &'static str,
    /// How to get the library, appended to every message.
    pub how_to_get: &'static str,
}

impl LibrarySearch<'_> {
    /// The first library found; `resolve` turns a candidate path into the library it names (or
    /// None), `fail` makes the backend's error from a path and a reason.
    pub(crate) fn find(
        self,
        resolve: impl Fn(&Path) -> Option<PathBuf>,
        fail: impl Fn(PathBuf, String) -> Error,
    ) -> Result<PathBuf> {
        let named = |path: &Path, source: &str| {
            resolve(path).ok_or_else(|| {
                fail(
                    path.to_path_buf(),
                    format!(
                        "no {} there (from {source}); {}",
                        self.file_name, self.how_to_get
                    ),
                )
            })
        };
        if let (name, Some(path)) = self.flag {
            return named(path, name);
        }
        if let (name, Some(env)) = (self.env.0, self.env.1.filter(|v| !v.is_empty())) {
            return named(Path::new(&env), name);
        }
        let beside = self.exe_dir.map(|dir| dir.join(self.file_name));
        if let Some(found) = resolve(self.project).or_else(|| beside.as_deref().and_then(&resolve))
        {
            return Ok(found);
        }
        Err(fail(
            PathBuf::from(self.file_name),
            format!(
                "not found (looked at {}, {}, {}, and beside the executable); {}",
                self.flag.0,
                self.env.0,
                self.project.display(),
                self.how_to_get
            ),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_as_on_the_command_line_and_in_the_output() {
        assert_eq!(BackendKind::default(), BackendKind::Ort);
        assert_eq!(Precision::default(), Precision::Fp32);
        assert_eq!(
            serde_json::to_string(&BackendKind::OpenVino).unwrap(),
            "\"openvino\""
        );
        assert_eq!(serde_json::to_string(&Precision::Bf16).unwrap(), "\"bf16\"");
        assert_eq!(BackendKind::Ort.name(), "ort");
        assert_eq!(Precision::Fp32.name(), "fp32");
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
