//! The importance stage: `clip [1,3,T,H,W]` and `boxes [1,N,4]` in, `scores [1,N]` out.

use ndarray::{Array3, Array5};
use ort::value::TensorRef;

use crate::error::{Error, ModelError, Result};
use crate::model::{one_line, ImportanceModel, IMPORTANCE_CONTRACT};

/// Score every slot (padded ones included); the caller drops the hood slots.
pub fn score(
    model: &mut ImportanceModel,
    clip: &Array5<f32>,
    boxes: &Array3<f32>,
) -> Result<Vec<f32>> {
    let m = &model.meta;
    let want_clip = [1, 3, m.frames, m.height, m.width];
    let want_boxes = [1, m.proposals, 4];
    if clip.shape() != want_clip || boxes.shape() != want_boxes {
        return Err(Error::Internal(format!(
            "importance inputs are {:?} and {:?}, expected {want_clip:?} and {want_boxes:?}",
            clip.shape(),
            boxes.shape()
        )));
    }
    let n = m.proposals;
    let path = model.file.path.clone();
    let fail = |source| Error::model("importance", &path, source);
    let infer = |e: ort::Error| fail(ModelError::Inference(one_line(&e.to_string())));

    let clip = TensorRef::from_array_view(clip).map_err(infer)?;
    let boxes = TensorRef::from_array_view(boxes).map_err(infer)?;
    let outputs = model
        .session
        .run(ort::inputs!["clip" => clip, "boxes" => boxes])
        .map_err(infer)?;
    let scores = outputs.get("scores").ok_or_else(|| {
        fail(ModelError::Contract {
            reason: "no output `scores`".into(),
            contract: IMPORTANCE_CONTRACT,
        })
    })?;
    let (shape, values) = scores.try_extract_tensor::<f32>().map_err(infer)?;
    if **shape != [1, n as i64] {
        return Err(fail(ModelError::Contract {
            reason: format!("output `scores` has shape {shape}, expected [1, {n}]"),
            contract: IMPORTANCE_CONTRACT,
        }));
    }
    Ok(values.to_vec())
}
