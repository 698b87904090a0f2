//! What every runtime offers, in one file below the runtimes themselves: a [`Backend`] turns model
//! bytes into [`Session`]s, a session takes named `f32` tensors and gives named [`Tensor`]s back,
//! and a [`Signature`] describes a model's inputs and outputs for the contract checks. The
//! pipeline knows no more than this about whichever runtime runs the model.

use ndarray::ArrayViewD;
use serde::Serialize;

use crate::error::ModelError;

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
    /// The quantized operations of an int8 importance model (`export.py quantize`) in int8, the
    /// rest in float32; OpenVINO only. The detector runs in float32.
    #[serde(rename = "int8")]
    Int8,
}

impl Precision {
    pub fn name(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
            Precision::Int8 => "int8",
        }
    }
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

    /// Whether the runtime took the built model from its cache rather than building it; `None`
    /// for a backend without a cache.
    fn loaded_from_cache(&self) -> Option<bool> {
        None
    }

    /// Run the model on `inputs` (all `f32`) and return `outputs` in that order, `None` for a
    /// name the model does not have. An output of another element type than `f32` or `i64` is an
    /// error.
    fn run(
        &mut self,
        inputs: &[(&str, ArrayViewD<'_, f32>)],
        outputs: &[&str],
    ) -> Result<Vec<Option<Tensor>>, ModelError>;
}

/// Warnings a backend collects while the two models load side by side (a cache entry it could
/// not use), for [`Backend::warnings`].
#[derive(Debug, Default)]
pub struct LoadWarnings(std::sync::Mutex<Vec<String>>);

impl LoadWarnings {
    pub fn push(&self, warning: String) {
        if let Ok(mut warnings) = self.0.lock() {
            warnings.push(warning);
        }
    }

    pub fn all(&self) -> Vec<String> {
        self.0.lock().map(|w| w.clone()).unwrap_or_default()
    }
}

/// A runtime that turns model files into [`Session`]s; shared by the threads that load the two
/// models side by side, and `Send` so that a loaded `Scorer` can move to another thread (the
/// Python bindings release the GIL while it scores).
pub trait Backend: Send + Sync {
    fn kind(&self) -> BackendKind;

    /// The precision it was opened for (`--precision`).
    fn precision(&self) -> Precision {
        Precision::Fp32
    }

    /// Build a session from the bytes of an ONNX file. `sha256`: the file's hex SHA-256, given
    /// when [`Backend::caches`] says so (the key of its cache entry). `fixed_shapes`: every run
    /// has the same input and output shapes (the importance model; not the detector).
    /// `contract` is what the model should have been, for the message when the runtime cannot
    /// read it.
    fn load(
        &self,
        onnx: &[u8],
        sha256: Option<&str>,
        fixed_shapes: bool,
        contract: &'static str,
    ) -> Result<Box<dyn Session>, ModelError>;

    /// Whether [`Backend::load`] keeps what it builds in a cache between processes, and so
    /// needs the file's hash before it starts.
    fn caches(&self) -> bool {
        false
    }

    /// Things the user should be warned about (e.g. bf16 on a CPU without native bf16).
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
}

/// Runtime messages can span lines; ours are one line.
pub(crate) fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Element type of a model input or output.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Elem {
    F32,
    I64,
    Other(String),
}

/// One input or output: name, element type, dims (`-1` where dynamic).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    pub name: String,
    pub elem: Elem,
    pub dims: Vec<i64>,
}

impl TensorSpec {
    pub fn new(name: &str, elem: Elem, dims: &[i64]) -> TensorSpec {
        TensorSpec {
            name: name.into(),
            elem,
            dims: dims.to_vec(),
        }
    }
}

/// A model's inputs and outputs.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Signature {
    pub inputs: Vec<TensorSpec>,
    pub outputs: Vec<TensorSpec>,
}

impl Signature {
    pub(crate) fn input(&self, name: &str) -> Option<&TensorSpec> {
        self.inputs.iter().find(|t| t.name == name)
    }

    pub(crate) fn output(&self, name: &str) -> Option<&TensorSpec> {
        self.outputs.iter().find(|t| t.name == name)
    }

    pub(crate) fn input_names(&self) -> String {
        names_of(&self.inputs)
    }

    pub(crate) fn output_names(&self) -> String {
        names_of(&self.outputs)
    }
}

/// "`a`, `b`", or "none".
fn names_of(tensors: &[TensorSpec]) -> String {
    let names: Vec<_> = tensors.iter().map(|t| format!("`{}`", t.name)).collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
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
}
