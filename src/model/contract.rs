//! The model contract (v1): the `importance-cli` metadata an importance model and a detector
//! carry, and the checks of their inputs and outputs against it (docs/architecture.md, "The
//! model contract"). The checks work on a plain [`Signature`], so they are tested without any
//! runtime.

use std::collections::BTreeMap;

use serde_json::Value;

use crate::error::ModelError;
use crate::runtime::session::{Elem, Signature, TensorSpec};

/// The one contract version this build reads.
pub const CONTRACT_VERSION: u64 = 1;
/// The ONNX `metadata_props` key that holds the JSON metadata.
pub const METADATA_KEY: &str = "importance-cli";

pub const IMPORTANCE_CONTRACT: &str = "an importance model (contract v1: inputs `clip` float32 \
    [B,3,T,H,W] and `boxes` float32 [B,N,4], or only `boxes` with metadata \"inputs\":[\"boxes\"], \
    optionally `tracks` float32 [B,N,H,5] with \"tracks\" in \"inputs\" and `history_steps`, \
    `history_step_s`; output `scores` float32 [B,N])";
pub const DETECTOR_CONTRACT: &str =
    "a detector model (contract v1: input `image` float32 [3,h,w], \
    outputs `boxes` float32 [K,4], `labels` int64 [K], `scores` float32 [K])";

/// Paper defaults (docs/architecture.md, "The pipeline"), used for models without metadata.
pub const PAPER_HOOD_BOX: [f32; 4] = [0.07, 0.91, 0.97, 1.0];
pub const PAPER_ROAD_CLASSES: [i64; 9] = [1, 2, 3, 4, 6, 7, 8, 10, 13];
pub const DEFAULT_DETECTOR_THRESHOLD: f32 = 0.5;
/// The importance threshold for `important` when neither `--threshold` nor the model's metadata
/// gives one.
pub const DEFAULT_IMPORTANCE_THRESHOLD: f64 = 0.5;
/// Largest `frames`, `height`, `width` or `proposals` a model may ask for.
pub const MAX_DIM: u64 = 4096;

// ---------------------------------------------------------------------------------------------
// Metadata

/// What the importance model needs from the CLI.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportanceMeta {
    /// Whether the model reads the clip (input `clip`); a clip-free model (metadata
    /// `"inputs":["boxes"]`) reads only the boxes, so only the target frame is decoded, for the
    /// detector.
    pub reads_clip: bool,
    /// The window length T: 1 for a clip-free model (its window is the target frame).
    pub frames: usize,
    /// The clip's H and W; 0 for a clip-free model, which is fed no clip.
    pub height: usize,
    pub width: usize,
    pub proposals: usize,
    /// The motion input `tracks` `[B, N, H, 5]` (metadata `"inputs"` lists `"tracks"`): how many
    /// past rows each slot gets and how far apart; `None` for a model that reads no history.
    pub tracks: Option<TracksMeta>,
    pub hood_box: [f32; 4],
    /// `trained` from the metadata; `None` when absent.
    pub trained: Option<bool>,
    /// `importance_threshold`: the threshold for `important` that the model's trainer chose
    /// (e.g. on validation data); `None` when absent.
    pub importance_threshold: Option<f64>,
    /// `precision: "int8"`: quantized by `export.py quantize`, to be run with `--precision int8`.
    pub int8: bool,
    /// False when the model had no metadata and the paper defaults were used.
    pub from_metadata: bool,
}

/// The history an importance model reads through its input `tracks` `[B, N, H, 5]`: row h of
/// slot n is (x1, y1, x2, y2, valid) of slot n's object at `t_target - (H - h) * step_s`
/// (docs/architecture.md, "The model contract"; sampled by [`crate::pipeline::history`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracksMeta {
    /// H, metadata `history_steps`: rows per slot, the oldest first, the last one step before
    /// the target frame.
    pub steps: usize,
    /// Metadata `history_step_s`: seconds between rows, whatever the video's frame rate.
    pub step_s: f64,
}

impl TracksMeta {
    /// How far back (seconds before the target frame) an observation can still count: the
    /// oldest row is `steps` steps back and may interpolate from an observation 2 steps before
    /// it. A tracker needs to keep no older ones.
    pub fn reach_s(&self) -> f64 {
        (self.steps as f64 + 2.0) * self.step_s
    }
}

/// What the CLI needs to know about a detector.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorMeta {
    /// Label ids to keep.
    pub keep: Vec<i64>,
    /// Label names by id; `None` means the torchvision COCO names.
    pub labels: Option<BTreeMap<i64, String>>,
    pub score_threshold: Option<f32>,
    /// `working_size`: the size the detector looks at a frame at; a frame it shrinks is fed at
    /// that size (docs/architecture.md, the detector contract). `None`: fed whole.
    pub working_size: Option<WorkingSize>,
    pub from_metadata: bool,
}

impl DetectorMeta {
    /// A detector without metadata: the paper's road classes, COCO names, threshold 0.5.
    pub fn defaults() -> DetectorMeta {
        DetectorMeta {
            keep: PAPER_ROAD_CLASSES.to_vec(),
            labels: None,
            score_threshold: None,
            working_size: None,
            from_metadata: false,
        }
    }
}

/// A detector's `working_size`: the size it looks at a frame at (docs/architecture.md, the
/// detector contract):
/// scale = the smallest of `longest / max(w, h)` and `shortest / min(w, h)` over the sides given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WorkingSize {
    pub longest: Option<u32>,
    pub shortest: Option<u32>,
}

impl WorkingSize {
    /// The size a `width × height` picture is scaled to, `(round(w·scale), round(h·scale))`, each
    /// at least 1; `None` when it would not shrink the frame (scale ≥ 1, or no side given): the
    /// frame is then fed whole.
    pub fn scaled_size(&self, width: u32, height: u32) -> Option<(u32, u32)> {
        if width == 0 || height == 0 {
            return None;
        }
        let (w, h) = (f64::from(width), f64::from(height));
        let scale = [
            self.longest.map(|l| f64::from(l) / w.max(h)),
            self.shortest.map(|s| f64::from(s) / w.min(h)),
        ]
        .into_iter()
        .flatten()
        .fold(f64::INFINITY, f64::min);
        if scale >= 1.0 || scale.is_nan() {
            return None;
        }
        let side = |v: f64| ((v * scale).round() as u32).max(1);
        let size = (side(w), side(h));
        // Rounding can give back the input size for a scale just below 1.
        (size != (width, height)).then_some(size)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Metadata {
    Importance(ImportanceMeta),
    Detector(DetectorMeta),
}

/// Parse and validate the `importance-cli` metadata JSON (required keys, contract, kind).
pub fn parse_metadata(json: &str) -> Result<Metadata, ModelError> {
    let bad = |reason: String, contract| ModelError::BadMetadata { reason, contract };
    let value: Value =
        serde_json::from_str(json).map_err(|e| bad(format!("not JSON ({e})"), "contract v1"))?;
    let obj = value
        .as_object()
        .ok_or_else(|| bad("not a JSON object".into(), "contract v1"))?;
    let kind = obj.get("kind").and_then(Value::as_str);
    let contract = match kind {
        Some("detector") => DETECTOR_CONTRACT,
        _ => IMPORTANCE_CONTRACT,
    };
    match obj.get("contract") {
        None => return Err(bad("missing key `contract`".into(), contract)),
        Some(v) if v.as_u64() == Some(CONTRACT_VERSION) => {}
        Some(v) => {
            return Err(bad(
                format!("contract {v} is not supported (this build reads contract 1)"),
                contract,
            ))
        }
    }
    // The bound keeps a corrupt or hostile model from making us allocate without limit; it is
    // far above any real input (the paper's is 16 × 200 × 320 with 40 boxes).
    let positive = |key: &str| -> Result<usize, ModelError> {
        match obj.get(key) {
            None => Err(bad(format!("missing key `{key}`"), contract)),
            Some(v) => v
                .as_u64()
                .filter(|&n| n > 0 && n <= MAX_DIM)
                .and_then(|n| usize::try_from(n).ok())
                .ok_or_else(|| {
                    bad(
                        format!("`{key}` must be an integer in 1..={MAX_DIM}, got {v}"),
                        contract,
                    )
                }),
        }
    };
    match kind {
        Some("importance") => {
            let inputs = parse_inputs(obj.get("inputs")).map_err(|r| bad(r, contract))?;
            let reads_clip = inputs.clip;
            // A clip-free model has no window: its `frames`, `height` and `width` are not read.
            let (frames, height, width) = if reads_clip {
                (positive("frames")?, positive("height")?, positive("width")?)
            } else {
                (1, 0, 0)
            };
            let proposals = positive("proposals")?;
            // Like the window keys, the history keys are read only where the input is.
            let tracks = if inputs.tracks {
                let step_s = obj
                    .get("history_step_s")
                    .ok_or_else(|| bad("missing key `history_step_s`".into(), contract))?;
                let step_s = step_s
                    .as_f64()
                    .filter(|s| s.is_finite() && *s > 0.0)
                    .ok_or_else(|| {
                        bad(
                            format!(
                                "`history_step_s` must be a number of seconds > 0, got {step_s}"
                            ),
                            contract,
                        )
                    })?;
                Some(TracksMeta {
                    steps: positive("history_steps")?,
                    step_s,
                })
            } else {
                None
            };
            let hood = obj
                .get("hood_box")
                .ok_or_else(|| bad("missing key `hood_box`".into(), contract))?;
            let hood_box = parse_box01(hood).ok_or_else(|| {
                bad(
                    format!("`hood_box` must be [x1,y1,x2,y2] in [0,1], got {hood}"),
                    contract,
                )
            })?;
            // Only one resize is implemented; a model asking for another would be fed wrong input.
            if let Some(resize) = obj.get("resize") {
                if resize.as_str() != Some("bilinear") {
                    return Err(bad(
                        format!("`resize` {resize} is not supported (only \"bilinear\")"),
                        contract,
                    ));
                }
            }
            let importance_threshold = optional_probability(obj, "importance_threshold")
                .map_err(|reason| bad(reason, contract))?;
            let int8 = match obj.get("precision") {
                None | Some(Value::Null) => false,
                Some(p) if p.as_str() == Some("int8") => true,
                Some(p) if p.as_str() == Some("fp32") => false,
                Some(p) => {
                    return Err(bad(
                        format!("`precision` {p} is not supported (\"int8\" or \"fp32\")"),
                        contract,
                    ))
                }
            };
            Ok(Metadata::Importance(ImportanceMeta {
                reads_clip,
                frames,
                height,
                width,
                proposals,
                tracks,
                hood_box,
                trained: obj.get("trained").and_then(Value::as_bool),
                importance_threshold,
                int8,
                from_metadata: true,
            }))
        }
        Some("detector") => {
            let keep = obj
                .get("keep")
                .ok_or_else(|| bad("missing key `keep`".into(), contract))?;
            let keep = keep
                .as_array()
                .and_then(|a| a.iter().map(Value::as_i64).collect::<Option<Vec<_>>>())
                .ok_or_else(|| {
                    bad(
                        format!("`keep` must be an array of label ids, got {keep}"),
                        contract,
                    )
                })?;
            let labels = match obj.get("labels") {
                None | Some(Value::Null) => None,
                Some(v) => Some(parse_labels(v).ok_or_else(|| {
                    bad(
                        "`labels` must map label ids (as strings) to names".into(),
                        contract,
                    )
                })?),
            };
            let score_threshold = optional_probability(obj, "score_threshold")
                .map_err(|reason| bad(reason, contract))?
                .map(|p| p as f32);
            let working_size =
                parse_working_size(obj.get("working_size")).map_err(|r| bad(r, contract))?;
            Ok(Metadata::Detector(DetectorMeta {
                keep,
                labels,
                score_threshold,
                working_size,
                from_metadata: true,
            }))
        }
        None => Err(bad("missing key `kind`".into(), contract)),
        Some(other) => Err(bad(
            format!("unknown kind {other:?} (expected \"importance\" or \"detector\")"),
            contract,
        )),
    }
}

/// The detector metadata's optional `working_size`: `{"longest": L}` and/or `{"shortest": S}`,
/// sides in pixels (1..=MAX_DIM); no other key.
fn parse_working_size(v: Option<&Value>) -> std::result::Result<Option<WorkingSize>, String> {
    let Some(v) = v.filter(|v| !v.is_null()) else {
        return Ok(None);
    };
    let expected = || {
        format!(
            "`working_size` must be {{\"longest\": L}} and/or {{\"shortest\": S}} with sides in \
             1..={MAX_DIM} pixels, got {v}"
        )
    };
    let obj = v.as_object().ok_or_else(expected)?;
    if obj.is_empty() || obj.keys().any(|k| k != "longest" && k != "shortest") {
        return Err(expected());
    }
    let side = |key: &str| -> std::result::Result<Option<u32>, String> {
        match obj.get(key) {
            None => Ok(None),
            Some(n) => n
                .as_u64()
                .filter(|&n| n > 0 && n <= MAX_DIM)
                .map(|n| Some(n as u32))
                .ok_or_else(expected),
        }
    };
    Ok(Some(WorkingSize {
        longest: side("longest")?,
        shortest: side("shortest")?,
    }))
}

/// Which of the optional inputs an importance model reads (`boxes` it always reads).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Inputs {
    clip: bool,
    tracks: bool,
}

/// The importance metadata's optional `inputs`: which of `clip`, `boxes` and `tracks` the model
/// reads (absent: `clip` and `boxes`, as every model before it).
fn parse_inputs(v: Option<&Value>) -> std::result::Result<Inputs, String> {
    let inputs = |clip, tracks| Ok(Inputs { clip, tracks });
    let Some(v) = v else {
        return inputs(true, false);
    };
    let names = v
        .as_array()
        .and_then(|a| a.iter().map(Value::as_str).collect::<Option<Vec<_>>>())
        .ok_or_else(|| format!("`inputs` must be an array of input names, got {v}"))?;
    let mut sorted = names.clone();
    sorted.sort_unstable();
    match sorted.as_slice() {
        ["boxes", "clip"] => inputs(true, false),
        ["boxes"] => inputs(false, false),
        ["boxes", "clip", "tracks"] => inputs(true, true),
        ["boxes", "tracks"] => inputs(false, true),
        _ => Err(format!(
            "`inputs` must be [\"clip\",\"boxes\"] or [\"boxes\"], either with \"tracks\" or \
             without, got {v}"
        )),
    }
}

fn parse_box01(v: &Value) -> Option<[f32; 4]> {
    let a = v.as_array().filter(|a| a.len() == 4)?;
    let mut b = [0f32; 4];
    for (dst, src) in b.iter_mut().zip(a) {
        let x = src.as_f64().filter(|x| (0.0..=1.0).contains(x))?;
        *dst = x as f32;
    }
    (b[0] <= b[2] && b[1] <= b[3]).then_some(b)
}

/// An optional metadata key holding a probability: absent or null is `None`, anything but a
/// number in [0,1] is the reason it is refused.
fn optional_probability(
    obj: &serde_json::Map<String, Value>,
    key: &str,
) -> std::result::Result<Option<f64>, String> {
    match obj.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => v
            .as_f64()
            .filter(|p| (0.0..=1.0).contains(p))
            .map(Some)
            .ok_or_else(|| format!("`{key}` must be a number in [0,1], got {v}")),
    }
}

fn parse_labels(v: &Value) -> Option<BTreeMap<i64, String>> {
    v.as_object()?
        .iter()
        .map(|(k, name)| Some((k.parse().ok()?, name.as_str()?.to_string())))
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Contract checks, on a plain description of the model's inputs and outputs so they can be tested
// without ONNX Runtime.

fn contract_err(reason: String, contract: &'static str) -> ModelError {
    ModelError::Contract { reason, contract }
}

/// Type and rank of one tensor, and the wrong-kind hint when the other contract's input is there.
fn expect_tensor<'a>(
    sig: &'a Signature,
    name: &str,
    input: bool,
    elem: Elem,
    rank: usize,
    contract: &'static str,
) -> Result<&'a TensorSpec, ModelError> {
    let (what, found, present) = if input {
        ("input", sig.input(name), sig.input_names())
    } else {
        ("output", sig.output(name), sig.output_names())
    };
    let t = found.ok_or_else(|| {
        contract_err(
            format!("has no {what} `{name}` ({what}s: {present})"),
            contract,
        )
    })?;
    if t.elem != elem {
        return Err(contract_err(
            format!("{what} `{name}` is {:?}, not {elem:?}", t.elem),
            contract,
        ));
    }
    if t.dims.len() != rank {
        return Err(contract_err(
            format!("{what} `{name}` has shape {:?}, not rank {rank}", t.dims),
            contract,
        ));
    }
    Ok(t)
}

/// A static dim must equal `want`; a dynamic one (-1) is accepted.
fn dim_agrees(got: i64, want: usize) -> bool {
    got < 0 || usize::try_from(got).is_ok_and(|g| g == want)
}

impl ImportanceMeta {
    /// A model without metadata: T, H, W, N from its static input shapes, paper hood box.
    pub fn from_shapes(sig: &Signature) -> Result<ImportanceMeta, ModelError> {
        if sig.input("image").is_some() && sig.input("clip").is_none() {
            return Err(ModelError::WrongKind {
                found: "looks like a detector model (input `image`, no metadata)".into(),
                contract: IMPORTANCE_CONTRACT,
            });
        }
        let c = IMPORTANCE_CONTRACT;
        let fixed = |d: i64, what: &str| -> Result<usize, ModelError> {
            let bounded = u64::try_from(d).ok().filter(|&d| d > 0 && d <= MAX_DIM);
            bounded
                .and_then(|d| usize::try_from(d).ok())
                .ok_or_else(|| {
                    contract_err(
                        format!(
                        "has no `importance-cli` metadata and its {what} dimension is not static \
                         (or not in 1..={MAX_DIM})"
                    ),
                        c,
                    )
                })
        };
        // The history's time step is in no shape: such a model needs its metadata.
        if sig.input("tracks").is_some() {
            return Err(contract_err(
                "has an input `tracks` but no `importance-cli` metadata to give its \
                 `history_steps` and `history_step_s`"
                    .into(),
                c,
            ));
        }
        // The one input `boxes`: a clip-free model, which needs no T, H or W.
        let reads_clip = !(sig.inputs.len() == 1 && sig.input("boxes").is_some());
        let boxes = |sig| expect_tensor(sig, "boxes", true, Elem::F32, 3, c);
        let (frames, height, width) = if reads_clip {
            let clip = expect_tensor(sig, "clip", true, Elem::F32, 5, c)?;
            boxes(sig)?;
            (
                fixed(clip.dims[2], "`clip` T")?,
                fixed(clip.dims[3], "`clip` H")?,
                fixed(clip.dims[4], "`clip` W")?,
            )
        } else {
            (1, 0, 0)
        };
        Ok(ImportanceMeta {
            reads_clip,
            frames,
            height,
            width,
            proposals: fixed(boxes(sig)?.dims[1], "`boxes` N")?,
            tracks: None,
            hood_box: PAPER_HOOD_BOX,
            trained: None,
            importance_threshold: None,
            int8: false,
            from_metadata: false,
        })
    }
}

/// The importance model's inputs and outputs agree with the contract and with `meta`.
pub fn check_importance(meta: &ImportanceMeta, sig: &Signature) -> Result<(), ModelError> {
    let c = IMPORTANCE_CONTRACT;
    if sig.input("image").is_some() && sig.input("clip").is_none() {
        return Err(ModelError::WrongKind {
            found: "looks like a detector model (input `image`)".into(),
            contract: c,
        });
    }
    let clip = if meta.reads_clip {
        Some(expect_tensor(sig, "clip", true, Elem::F32, 5, c)?)
    } else {
        None
    };
    let boxes = expect_tensor(sig, "boxes", true, Elem::F32, 3, c)?;
    let tracks = match meta.tracks {
        Some(_) => Some(expect_tensor(sig, "tracks", true, Elem::F32, 4, c)?),
        None => None,
    };
    let scores = expect_tensor(sig, "scores", false, Elem::F32, 2, c)?;
    let declared: Vec<&str> = [
        (meta.reads_clip, "clip"),
        (true, "boxes"),
        (tracks.is_some(), "tracks"),
    ]
    .into_iter()
    .filter_map(|(read, name)| read.then_some(name))
    .collect();
    if let Some(extra) = sig
        .inputs
        .iter()
        .find(|t| !declared.contains(&t.name.as_str()))
    {
        let reason = if ["clip", "tracks"].contains(&extra.name.as_str()) {
            // ONNX Runtime would need it fed, and the CLI feeds only what the metadata lists.
            let names: Vec<String> = declared.iter().map(|n| format!("`{n}`")).collect();
            let quoted: Vec<String> = declared.iter().map(|n| format!("\"{n}\"")).collect();
            format!(
                "has an input `{}` but its metadata says it reads only {} (\"inputs\":[{}])",
                extra.name,
                names.join(", "),
                quoted.join(",")
            )
        } else {
            format!("has an unexpected input `{}`", extra.name)
        };
        return Err(contract_err(reason, c));
    }
    let mismatch = |what: &str, got: i64, want: usize, key: &str| {
        contract_err(
            format!("{what} is {got} but the metadata says {key} = {want}"),
            c,
        )
    };
    // Batch: we feed one clip; a static batch of more could not be fed.
    for (name, t) in [
        ("clip", clip),
        ("boxes", Some(boxes)),
        ("tracks", tracks),
        ("scores", Some(scores)),
    ] {
        let Some(t) = t else { continue };
        if !dim_agrees(t.dims[0], 1) {
            return Err(contract_err(
                format!(
                    "`{name}` has a static batch of {}, expected 1 or dynamic",
                    t.dims[0]
                ),
                c,
            ));
        }
    }
    if let Some(clip) = clip {
        if !dim_agrees(clip.dims[1], 3) {
            return Err(contract_err(
                format!("`clip` has {} channels, expected 3 (RGB)", clip.dims[1]),
                c,
            ));
        }
        for (i, key, want) in [
            (2, "frames", meta.frames),
            (3, "height", meta.height),
            (4, "width", meta.width),
        ] {
            if !dim_agrees(clip.dims[i], want) {
                return Err(mismatch(
                    &format!("`clip` dimension {i} ({key})"),
                    clip.dims[i],
                    want,
                    key,
                ));
            }
        }
    }
    for (name, t) in [
        ("boxes", Some(boxes)),
        ("tracks", tracks),
        ("scores", Some(scores)),
    ] {
        let Some(t) = t else { continue };
        if !dim_agrees(t.dims[1], meta.proposals) {
            return Err(mismatch(
                &format!("`{name}` dimension 1 (N)"),
                t.dims[1],
                meta.proposals,
                "proposals",
            ));
        }
    }
    if !dim_agrees(boxes.dims[2], 4) {
        return Err(contract_err(
            format!(
                "`boxes` has {} coordinates per box, expected 4",
                boxes.dims[2]
            ),
            c,
        ));
    }
    if let (Some(t), Some(history)) = (tracks, meta.tracks) {
        if !dim_agrees(t.dims[2], history.steps) {
            return Err(mismatch(
                "`tracks` dimension 2 (H)",
                t.dims[2],
                history.steps,
                "history_steps",
            ));
        }
        if !dim_agrees(t.dims[3], 5) {
            return Err(contract_err(
                format!(
                    "`tracks` has {} values per row, expected 5 (x1, y1, x2, y2, valid)",
                    t.dims[3]
                ),
                c,
            ));
        }
    }
    Ok(())
}

/// The detector's inputs and outputs agree with the contract.
pub fn check_detector(sig: &Signature) -> Result<(), ModelError> {
    let c = DETECTOR_CONTRACT;
    if sig.input("clip").is_some() && sig.input("image").is_none() {
        return Err(ModelError::WrongKind {
            found: "looks like an importance model (input `clip`)".into(),
            contract: c,
        });
    }
    let image = expect_tensor(sig, "image", true, Elem::F32, 3, c)?;
    if sig.inputs.len() != 1 {
        return Err(contract_err(
            format!("has inputs {}, expected only `image`", sig.input_names()),
            c,
        ));
    }
    if !dim_agrees(image.dims[0], 3) {
        return Err(contract_err(
            format!("`image` has {} channels, expected 3 (RGB)", image.dims[0]),
            c,
        ));
    }
    let boxes = expect_tensor(sig, "boxes", false, Elem::F32, 2, c)?;
    if !dim_agrees(boxes.dims[1], 4) {
        return Err(contract_err(
            format!("output `boxes` has shape {:?}, expected [K,4]", boxes.dims),
            c,
        ));
    }
    expect_tensor(sig, "labels", false, Elem::I64, 1, c)?;
    expect_tensor(sig, "scores", false, Elem::F32, 1, c)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD_IMPORTANCE: &str = r#"{"contract":1,"kind":"importance","frames":16,"height":64,
        "width":96,"proposals":40,"hood_box":[0.07,0.91,0.97,1.0],"resize":"bilinear",
        "trained":false,"preset":"tiny"}"#;
    const GOOD_DETECTOR: &str = r#"{"contract":1,"kind":"detector","labels":{"1":"person","3":"car"},
        "keep":[1,3],"score_threshold":0.3,"arch":"x"}"#;

    fn importance_sig(t: i64, h: i64, w: i64, n: i64) -> Signature {
        Signature {
            inputs: vec![
                TensorSpec::new("clip", Elem::F32, &[-1, 3, t, h, w]),
                TensorSpec::new("boxes", Elem::F32, &[-1, n, 4]),
            ],
            outputs: vec![TensorSpec::new("scores", Elem::F32, &[-1, n])],
        }
    }

    fn detector_sig() -> Signature {
        Signature {
            inputs: vec![TensorSpec::new("image", Elem::F32, &[3, -1, -1])],
            outputs: vec![
                TensorSpec::new("boxes", Elem::F32, &[-1, 4]),
                TensorSpec::new("labels", Elem::I64, &[-1]),
                TensorSpec::new("scores", Elem::F32, &[-1]),
            ],
        }
    }

    fn importance(json: &str) -> ImportanceMeta {
        match parse_metadata(json) {
            Ok(Metadata::Importance(m)) => m,
            other => panic!("expected importance metadata, got {other:?}"),
        }
    }

    fn with_key(json: &str, key: &str, value: Option<&str>) -> String {
        let mut v: Value = serde_json::from_str(json).unwrap();
        let obj = v.as_object_mut().unwrap();
        match value {
            Some(val) => {
                obj.insert(key.into(), serde_json::from_str(val).unwrap());
            }
            None => {
                obj.remove(key);
            }
        }
        v.to_string()
    }

    #[test]
    fn parses_good_importance_metadata() {
        let m = importance(GOOD_IMPORTANCE);
        assert_eq!((m.frames, m.height, m.width, m.proposals), (16, 64, 96, 40));
        assert_eq!(m.hood_box, [0.07, 0.91, 0.97, 1.0]);
        assert_eq!(m.trained, Some(false));
        assert!(m.from_metadata);
        check_importance(&m, &importance_sig(16, 64, 96, 40)).unwrap();
        // `trained` is informational: absent means unknown.
        let m = importance(&with_key(GOOD_IMPORTANCE, "trained", None));
        assert_eq!(m.trained, None);
    }

    #[test]
    fn an_importance_threshold_in_the_metadata_is_read_and_checked() {
        assert_eq!(importance(GOOD_IMPORTANCE).importance_threshold, None);
        let m = importance(&with_key(
            GOOD_IMPORTANCE,
            "importance_threshold",
            Some("0.3"),
        ));
        assert_eq!(m.importance_threshold, Some(0.3));
        for bad in ["1.5", "-0.1", "\"high\""] {
            let err = parse_metadata(&with_key(
                GOOD_IMPORTANCE,
                "importance_threshold",
                Some(bad),
            ))
            .expect_err("out of [0,1] is refused");
            assert!(
                err.to_string()
                    .contains("`importance_threshold` must be a number in [0,1]"),
                "{err}"
            );
        }
    }

    #[test]
    fn the_precision_in_the_metadata_marks_an_int8_model() {
        assert!(!importance(GOOD_IMPORTANCE).int8);
        let with = |value: &str| with_key(GOOD_IMPORTANCE, "precision", Some(value));
        assert!(importance(&with("\"int8\"")).int8);
        assert!(!importance(&with("\"fp32\"")).int8);
        assert!(!importance(&with("null")).int8);
        for bad in ["\"fp16\"", "8", "true"] {
            let err = parse_metadata(&with(bad)).expect_err("an unknown precision is refused");
            assert!(
                err.to_string().contains("`precision`") && err.to_string().contains("int8"),
                "{err}"
            );
        }
    }

    #[test]
    fn parses_good_detector_metadata() {
        let Ok(Metadata::Detector(m)) = parse_metadata(GOOD_DETECTOR) else {
            panic!("expected detector metadata");
        };
        assert_eq!(m.keep, vec![1, 3]);
        assert_eq!(m.score_threshold, Some(0.3));
        assert_eq!(m.labels.as_ref().unwrap()[&3], "car");
        check_detector(&detector_sig()).unwrap();
        // `labels` and `score_threshold` are optional.
        let json = with_key(
            &with_key(GOOD_DETECTOR, "labels", None),
            "score_threshold",
            None,
        );
        let Ok(Metadata::Detector(m)) = parse_metadata(&json) else {
            panic!("expected detector metadata");
        };
        assert_eq!((m.labels, m.score_threshold), (None, None));
    }

    #[test]
    fn missing_required_keys_are_named() {
        for key in [
            "contract",
            "kind",
            "frames",
            "height",
            "width",
            "proposals",
            "hood_box",
        ] {
            let err = parse_metadata(&with_key(GOOD_IMPORTANCE, key, None)).unwrap_err();
            let msg = err.to_string();
            assert!(
                msg.contains(&format!("missing key `{key}`")),
                "{key}: {msg}"
            );
            assert!(msg.contains("contract v1"), "{msg}");
        }
        let err = parse_metadata(&with_key(GOOD_DETECTOR, "keep", None)).unwrap_err();
        assert!(err.to_string().contains("missing key `keep`"));
    }

    #[test]
    fn a_working_size_scales_by_the_tighter_side_and_never_enlarges() {
        let yolox = WorkingSize {
            longest: Some(416),
            shortest: None,
        };
        assert_eq!(yolox.scaled_size(1280, 720), Some((416, 234)));
        assert_eq!(yolox.scaled_size(1920, 1080), Some((416, 234)));
        assert_eq!(yolox.scaled_size(3840, 2160), Some((416, 234)));
        assert_eq!(yolox.scaled_size(720, 1280), Some((234, 416)));
        assert_eq!(yolox.scaled_size(416, 234), None);
        assert_eq!(yolox.scaled_size(320, 180), None);
        // torchvision's min_size 800, max_size 1333: a 720p frame is enlarged there, so fed as it is.
        let rcnn = WorkingSize {
            longest: Some(1333),
            shortest: Some(800),
        };
        assert_eq!(rcnn.scaled_size(1280, 720), None);
        assert_eq!(rcnn.scaled_size(1920, 1080), Some((1333, 750)));
        assert_eq!(rcnn.scaled_size(3840, 1080), Some((1333, 375)));
        let none = WorkingSize {
            longest: None,
            shortest: None,
        };
        assert_eq!(none.scaled_size(1920, 1080), None);
        assert_eq!(yolox.scaled_size(0, 10), None);
        // A sliver keeps at least one pixel.
        assert_eq!(yolox.scaled_size(10_000, 2), Some((416, 1)));
    }

    #[test]
    fn a_detectors_working_size_is_optional_and_checked() {
        let Ok(Metadata::Detector(m)) = parse_metadata(GOOD_DETECTOR) else {
            panic!("expected detector metadata");
        };
        assert_eq!(m.working_size, None);
        let parsed =
            |value: &str| parse_metadata(&with_key(GOOD_DETECTOR, "working_size", Some(value)));
        let Ok(Metadata::Detector(m)) = parsed(r#"{"longest":416}"#) else {
            panic!("expected detector metadata");
        };
        assert_eq!(
            m.working_size,
            Some(WorkingSize {
                longest: Some(416),
                shortest: None
            })
        );
        let Ok(Metadata::Detector(m)) = parsed(r#"{"shortest":800,"longest":1333}"#) else {
            panic!("expected detector metadata");
        };
        assert_eq!(
            m.working_size,
            Some(WorkingSize {
                longest: Some(1333),
                shortest: Some(800)
            })
        );
        for bad in [
            "{}",
            "416",
            r#"{"longest":0}"#,
            r#"{"longest":416.5}"#,
            r#"{"longest":-1}"#,
            r#"{"longest":100000}"#,
            r#"{"width":416}"#,
            r#"{"longest":416,"height":1}"#,
        ] {
            let err = parsed(bad).unwrap_err().to_string();
            assert!(err.contains("`working_size` must be"), "{bad}: {err}");
            assert!(err.contains(DETECTOR_CONTRACT), "{bad}: {err}");
        }
    }

    #[test]
    fn a_detectors_metadata_errors_name_the_detector_contract() {
        for json in [
            with_key(GOOD_DETECTOR, "contract", None),
            with_key(GOOD_DETECTOR, "contract", Some("2")),
        ] {
            let msg = parse_metadata(&json).unwrap_err().to_string();
            assert!(msg.ends_with(DETECTOR_CONTRACT), "{msg}");
        }
        let msg = parse_metadata(&with_key(GOOD_IMPORTANCE, "contract", None))
            .unwrap_err()
            .to_string();
        assert!(msg.ends_with(IMPORTANCE_CONTRACT), "{msg}");
    }

    #[test]
    fn bad_values_are_refused() {
        for (key, value) in [
            ("contract", "2"),
            ("kind", "\"segmenter\""),
            ("frames", "0"),
            ("frames", "100000000"),
            ("height", "\"64\""),
            ("hood_box", "[0.1,0.2,0.3]"),
            ("hood_box", "[0.5,0.9,0.4,1.0]"),
            ("hood_box", "[0.0,0.9,1.0,1.5]"),
            ("resize", "\"nearest\""),
        ] {
            let json = with_key(GOOD_IMPORTANCE, key, Some(value));
            assert!(
                matches!(parse_metadata(&json), Err(ModelError::BadMetadata { .. })),
                "{key} = {value}"
            );
        }
        for (key, value) in [
            ("keep", "[1,\"car\"]"),
            ("score_threshold", "1.5"),
            ("labels", "[1]"),
        ] {
            let json = with_key(GOOD_DETECTOR, key, Some(value));
            assert!(parse_metadata(&json).is_err(), "{key} = {value}");
        }
        assert!(parse_metadata("not json").is_err());
        assert!(parse_metadata("[1,2]").is_err());
    }

    #[test]
    fn shapes_must_agree_with_metadata() {
        let m = importance(GOOD_IMPORTANCE);
        for sig in [
            importance_sig(8, 64, 96, 40),
            importance_sig(16, 200, 96, 40),
            importance_sig(16, 64, 320, 40),
            importance_sig(16, 64, 96, 20),
        ] {
            let err = check_importance(&m, &sig).unwrap_err();
            assert!(err.to_string().contains("but the metadata says"), "{err}");
        }
        // Dynamic dims are fine when the metadata says what to feed.
        check_importance(&m, &importance_sig(-1, -1, -1, -1)).unwrap();
        // A static batch other than 1 cannot be fed.
        let mut sig = importance_sig(16, 64, 96, 40);
        sig.inputs[0].dims[0] = 2;
        assert!(check_importance(&m, &sig).is_err());
        // Wrong element type.
        let mut sig = importance_sig(16, 64, 96, 40);
        sig.inputs[1].elem = Elem::I64;
        assert!(check_importance(&m, &sig).is_err());
        // No output `scores`: the outputs it has are named, not its inputs.
        let mut sig = importance_sig(16, 64, 96, 40);
        sig.outputs[0].name = "probabilities".into();
        let err = check_importance(&m, &sig).unwrap_err().to_string();
        assert!(err.contains("(outputs: `probabilities`)"), "{err}");
    }

    #[test]
    fn wrong_kind_is_refused_both_ways() {
        let m = importance(GOOD_IMPORTANCE);
        let err = check_importance(&m, &detector_sig()).unwrap_err();
        assert!(matches!(err, ModelError::WrongKind { .. }));
        assert!(
            err.to_string().contains("expected an importance model"),
            "{err}"
        );
        let err = check_detector(&importance_sig(16, 64, 96, 40)).unwrap_err();
        assert!(
            err.to_string().contains("expected a detector model"),
            "{err}"
        );
        assert!(ImportanceMeta::from_shapes(&detector_sig()).is_err());
    }

    #[test]
    fn no_metadata_needs_static_shapes() {
        let m = ImportanceMeta::from_shapes(&importance_sig(16, 200, 320, 40)).unwrap();
        assert_eq!(
            (m.frames, m.height, m.width, m.proposals),
            (16, 200, 320, 40)
        );
        assert_eq!(m.hood_box, PAPER_HOOD_BOX);
        assert!(!m.from_metadata);
        let err = ImportanceMeta::from_shapes(&importance_sig(-1, 200, 320, 40)).unwrap_err();
        assert!(err.to_string().contains("not static"), "{err}");
    }

    #[test]
    fn static_dims_outside_1_to_max_dim_are_refused_without_metadata() {
        let too_big = i64::try_from(MAX_DIM).unwrap() + 1;
        for (t, n) in [(0, 40), (16, 0), (too_big, 40), (16, too_big)] {
            let err = ImportanceMeta::from_shapes(&importance_sig(t, 200, 320, n)).unwrap_err();
            assert!(
                err.to_string().contains("not static"),
                "T {t}, N {n}: {err}"
            );
        }
        let m = ImportanceMeta::from_shapes(&importance_sig(1, 200, 320, 40)).unwrap();
        assert_eq!(m.frames, 1);
        let max = i64::try_from(MAX_DIM).unwrap();
        let m = ImportanceMeta::from_shapes(&importance_sig(16, 200, 320, max)).unwrap();
        assert_eq!(m.proposals, MAX_DIM as usize);
    }

    const CLIP_FREE: &str = r#"{"contract":1,"kind":"importance","inputs":["boxes"],
        "proposals":40,"hood_box":[0.07,0.91,0.97,1.0]}"#;

    fn boxes_only_sig(n: i64) -> Signature {
        let mut sig = importance_sig(16, 64, 96, n);
        sig.inputs.remove(0);
        sig
    }

    #[test]
    fn a_clip_free_model_reads_one_frame_and_no_clip() {
        let m = importance(CLIP_FREE);
        assert!(!m.reads_clip);
        assert_eq!((m.frames, m.height, m.width, m.proposals), (1, 0, 0, 40));
        check_importance(&m, &boxes_only_sig(40)).unwrap();
        // Its window keys are not read, so a clip-free model need not have them.
        assert_eq!(
            importance(&with_key(CLIP_FREE, "frames", Some("16"))).frames,
            1
        );
        // Both inputs, in either order, is the model of before.
        for inputs in [r#"["clip","boxes"]"#, r#"["boxes","clip"]"#] {
            let m = importance(&with_key(GOOD_IMPORTANCE, "inputs", Some(inputs)));
            assert!(m.reads_clip);
            assert_eq!(m.frames, 16);
        }
        assert!(importance(GOOD_IMPORTANCE).reads_clip);
        // Without metadata, the one input `boxes` is a clip-free model.
        let m = ImportanceMeta::from_shapes(&boxes_only_sig(40)).unwrap();
        assert_eq!((m.reads_clip, m.frames, m.proposals), (false, 1, 40));
        assert!(
            ImportanceMeta::from_shapes(&importance_sig(16, 64, 96, 40))
                .unwrap()
                .reads_clip
        );
    }

    #[test]
    fn a_clip_free_model_is_checked_against_its_own_contract() {
        let m = importance(CLIP_FREE);
        // A `clip` input the metadata says is not read would have to be fed.
        let msg = check_importance(&m, &importance_sig(16, 64, 96, 40))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("input `clip` but its metadata says it reads only `boxes`"),
            "{msg}"
        );
        let msg = check_importance(&m, &boxes_only_sig(20))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("proposals = 40"), "{msg}");
        // A model of before whose metadata does not say so still needs its clip.
        let msg = check_importance(&importance(GOOD_IMPORTANCE), &boxes_only_sig(40))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("has no input `clip`"), "{msg}");
        for bad in [
            r#"["clip"]"#,
            r#"[]"#,
            r#"["boxes","image"]"#,
            r#""boxes""#,
            r#"["boxes","boxes"]"#,
        ] {
            let err = parse_metadata(&with_key(CLIP_FREE, "inputs", Some(bad))).unwrap_err();
            assert!(err.to_string().contains("`inputs` must be"), "{bad}: {err}");
        }
        // The window keys stay required where the clip is read.
        let err = parse_metadata(&with_key(CLIP_FREE, "inputs", None)).unwrap_err();
        assert!(err.to_string().contains("missing key `frames`"), "{err}");
    }

    const WITH_TRACKS: &str = r#"{"contract":1,"kind":"importance","inputs":["boxes","tracks"],
        "proposals":40,"hood_box":[0.07,0.91,0.97,1.0],"history_steps":6,"history_step_s":0.1}"#;

    /// `boxes` [-1,n,4] and `tracks` [-1,n,h,rows], the motion model's inputs.
    fn tracks_sig(n: i64, h: i64, rows: i64) -> Signature {
        let mut sig = boxes_only_sig(n);
        sig.inputs
            .push(TensorSpec::new("tracks", Elem::F32, &[-1, n, h, rows]));
        sig
    }

    #[test]
    fn a_model_that_reads_tracks_declares_their_steps() {
        let m = importance(WITH_TRACKS);
        assert!(!m.reads_clip);
        assert_eq!(
            m.tracks,
            Some(TracksMeta {
                steps: 6,
                step_s: 0.1
            })
        );
        assert_eq!((m.frames, m.proposals), (1, 40));
        check_importance(&m, &tracks_sig(40, 6, 5)).unwrap();
        check_importance(&m, &tracks_sig(-1, -1, -1)).unwrap();
        // In either order, and beside the clip.
        let m = importance(&with_key(
            WITH_TRACKS,
            "inputs",
            Some(r#"["tracks","boxes"]"#),
        ));
        assert_eq!(m.tracks.map(|t| t.steps), Some(6));
        let clip_and_tracks = with_key(
            &with_key(WITH_TRACKS, "inputs", Some(r#"["clip","boxes","tracks"]"#)),
            "frames",
            Some("16"),
        );
        let m = importance(&with_key(
            &with_key(&clip_and_tracks, "height", Some("64")),
            "width",
            Some("96"),
        ));
        assert!(m.reads_clip && m.tracks.is_some());
        assert_eq!((m.frames, m.height, m.width), (16, 64, 96));
        let mut sig = importance_sig(16, 64, 96, 40);
        sig.inputs
            .push(TensorSpec::new("tracks", Elem::F32, &[1, 40, 6, 5]));
        check_importance(&m, &sig).unwrap();
        // Where `tracks` is not read, the history keys are not read either (like the window
        // keys of a clip-free model).
        let m = importance(&with_key(WITH_TRACKS, "inputs", Some(r#"["boxes"]"#)));
        assert_eq!(m.tracks, None);
        let m = importance(&with_key(
            &with_key(WITH_TRACKS, "inputs", Some(r#"["boxes"]"#)),
            "history_steps",
            Some("0"),
        ));
        assert_eq!(m.tracks, None);
        assert_eq!(importance(GOOD_IMPORTANCE).tracks, None);
    }

    #[test]
    fn the_history_keys_are_required_and_checked_where_tracks_are_read() {
        for key in ["history_steps", "history_step_s"] {
            let msg = parse_metadata(&with_key(WITH_TRACKS, key, None))
                .unwrap_err()
                .to_string();
            assert!(msg.contains(&format!("missing key `{key}`")), "{msg}");
            assert!(msg.ends_with(IMPORTANCE_CONTRACT), "{msg}");
        }
        for (key, value, says) in [
            ("history_steps", "0", "`history_steps` must be an integer"),
            ("history_steps", "-1", "`history_steps` must be an integer"),
            ("history_steps", "1.5", "`history_steps` must be an integer"),
            (
                "history_steps",
                "\"6\"",
                "`history_steps` must be an integer",
            ),
            (
                "history_steps",
                "100000000",
                "`history_steps` must be an integer",
            ),
            (
                "history_step_s",
                "0",
                "`history_step_s` must be a number of seconds > 0",
            ),
            (
                "history_step_s",
                "-0.1",
                "`history_step_s` must be a number of seconds > 0",
            ),
            (
                "history_step_s",
                "\"0.1\"",
                "`history_step_s` must be a number of seconds > 0",
            ),
            (
                "history_step_s",
                "null",
                "`history_step_s` must be a number of seconds > 0",
            ),
        ] {
            let err = parse_metadata(&with_key(WITH_TRACKS, key, Some(value))).unwrap_err();
            assert!(
                matches!(err, ModelError::BadMetadata { .. }),
                "{key} = {value}"
            );
            assert!(err.to_string().contains(says), "{key} = {value}: {err}");
        }
        // One step is enough.
        let m = importance(&with_key(WITH_TRACKS, "history_steps", Some("1")));
        assert_eq!(m.tracks.map(|t| t.steps), Some(1));
        for bad in [
            r#"["tracks"]"#,
            r#"["clip","tracks"]"#,
            r#"["boxes","tracks","tracks"]"#,
        ] {
            let err = parse_metadata(&with_key(WITH_TRACKS, "inputs", Some(bad))).unwrap_err();
            assert!(err.to_string().contains("`inputs` must be"), "{bad}: {err}");
        }
    }

    #[test]
    fn the_tracks_input_is_checked_against_n_and_h() {
        let m = importance(WITH_TRACKS);
        for (sig, says) in [
            (
                tracks_sig(40, 4, 5),
                "`tracks` dimension 2 (H) is 4 but the metadata says history_steps = 6",
            ),
            (
                tracks_sig(40, 6, 4),
                "`tracks` has 4 values per row, expected 5",
            ),
            (
                boxes_only_sig(40),
                "has no input `tracks` (inputs: `boxes`)",
            ),
        ] {
            let msg = check_importance(&m, &sig).unwrap_err().to_string();
            assert!(msg.contains(says), "{msg}");
            assert!(msg.ends_with(IMPORTANCE_CONTRACT), "{msg}");
        }
        // N must agree with `proposals` (and `boxes`).
        let mut sig = tracks_sig(40, 6, 5);
        sig.inputs[1].dims[1] = 20;
        let msg = check_importance(&m, &sig).unwrap_err().to_string();
        assert!(
            msg.contains("`tracks` dimension 1 (N) is 20 but the metadata says proposals = 40"),
            "{msg}"
        );
        let mut sig = tracks_sig(40, 6, 5);
        sig.inputs[1].dims = vec![-1, 40, 30];
        let msg = check_importance(&m, &sig).unwrap_err().to_string();
        assert!(msg.contains("not rank 4"), "{msg}");
        let mut sig = tracks_sig(40, 6, 5);
        sig.inputs[1].elem = Elem::I64;
        let msg = check_importance(&m, &sig).unwrap_err().to_string();
        assert!(msg.contains("input `tracks` is I64, not F32"), "{msg}");
        let mut sig = tracks_sig(40, 6, 5);
        sig.inputs[1].dims[0] = 2;
        let msg = check_importance(&m, &sig).unwrap_err().to_string();
        assert!(msg.contains("`tracks` has a static batch of 2"), "{msg}");
    }

    #[test]
    fn a_tracks_input_the_metadata_does_not_list_is_refused() {
        // It would have to be fed, and the CLI feeds only what the metadata lists.
        for (json, says) in [
            (CLIP_FREE, r#"reads only `boxes` ("inputs":["boxes"])"#),
            (
                GOOD_IMPORTANCE,
                r#"reads only `clip`, `boxes` ("inputs":["clip","boxes"])"#,
            ),
        ] {
            let mut sig = if json == CLIP_FREE {
                boxes_only_sig(40)
            } else {
                importance_sig(16, 64, 96, 40)
            };
            sig.inputs
                .push(TensorSpec::new("tracks", Elem::F32, &[1, 40, 6, 5]));
            let msg = check_importance(&importance(json), &sig)
                .unwrap_err()
                .to_string();
            assert!(
                msg.contains("has an input `tracks` but its metadata says it")
                    && msg.contains(says),
                "{msg}"
            );
        }
        // Without metadata the step cannot be known.
        let msg = ImportanceMeta::from_shapes(&tracks_sig(40, 6, 5))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("has an input `tracks` but no `importance-cli` metadata"),
            "{msg}"
        );
    }

    #[test]
    fn a_model_without_clip_or_image_input_is_told_what_is_missing() {
        let meta = importance(GOOD_IMPORTANCE);
        let mut sig = importance_sig(16, 64, 96, 40);
        sig.inputs[0].name = "frames".into();
        for msg in [
            ImportanceMeta::from_shapes(&sig).unwrap_err().to_string(),
            check_importance(&meta, &sig).unwrap_err().to_string(),
        ] {
            assert!(!msg.contains("looks like"), "{msg}");
            assert!(msg.contains("`clip`"), "{msg}");
        }
        let mut sig = detector_sig();
        sig.inputs[0].name = "picture".into();
        let msg = check_detector(&sig).unwrap_err().to_string();
        assert!(
            !msg.contains("looks like") && msg.contains("`image`"),
            "{msg}"
        );
    }

    #[test]
    fn a_model_with_both_clip_and_image_is_not_taken_for_the_other_kind() {
        let image = TensorSpec::new("image", Elem::F32, &[3, -1, -1]);
        let mut sig = importance_sig(16, 64, 96, 40);
        sig.inputs.push(image);
        assert_eq!(ImportanceMeta::from_shapes(&sig).unwrap().frames, 16);
        let msg = check_importance(&importance(GOOD_IMPORTANCE), &sig)
            .unwrap_err()
            .to_string();
        assert!(msg.starts_with("has an unexpected input `image`"), "{msg}");
        let mut sig = detector_sig();
        sig.inputs
            .push(TensorSpec::new("clip", Elem::F32, &[-1, 3, 16, 64, 96]));
        let msg = check_detector(&sig).unwrap_err().to_string();
        assert!(msg.starts_with("has inputs `image`, `clip`"), "{msg}");
    }

    #[test]
    fn a_static_dim_of_zero_never_agrees() {
        assert!(!dim_agrees(0, 1));
        assert!(dim_agrees(-1, 1) && dim_agrees(7, 7) && !dim_agrees(7, 8));
    }

    #[test]
    fn detector_contract_checks() {
        let mut sig = detector_sig();
        sig.outputs[1].elem = Elem::F32;
        assert!(check_detector(&sig).is_err());
        let mut sig = detector_sig();
        sig.outputs.remove(2);
        let err = check_detector(&sig).unwrap_err().to_string();
        // The outputs it has are listed, not its inputs (`image`).
        assert!(
            err.contains("has no output `scores` (outputs: `boxes`, `labels`)"),
            "{err}"
        );
        let mut sig = detector_sig();
        sig.inputs[0].dims = vec![1, 3, -1, -1];
        assert!(check_detector(&sig).is_err());
    }
}
