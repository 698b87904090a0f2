//! The importance stage: `clip [1,3,T,H,W]` (for a model that reads it), `boxes [1,N,4]` and
//! `tracks [1,N,H,5]` (for a model that reads it) in, `scores [1,N]` out.

use ndarray::{Array3, Array4, Array5};

use crate::error::{Error, ModelError, Result};
use crate::model::{ImportanceModel, IMPORTANCE_CONTRACT};
use crate::pipeline::history::ROW;
use crate::runtime::session::TensorData;

/// Score every slot (padded ones included); the caller drops the hood slots. `clip` is `None`
/// exactly when the model reads no clip, `tracks` exactly when it reads no history.
pub fn score(
    model: &mut ImportanceModel,
    clip: Option<&Array5<f32>>,
    boxes: &Array3<f32>,
    tracks: Option<&Array4<f32>>,
) -> Result<Vec<f32>> {
    let m = &model.meta;
    let want_clip = m.reads_clip.then_some([1, 3, m.frames, m.height, m.width]);
    let want_boxes = [1, m.proposals, 4];
    let want_tracks = m.tracks.map(|t| [1, m.proposals, t.steps, ROW]);
    let clip_shape = clip.map(|c| c.shape().to_vec());
    let tracks_shape = tracks.map(|t| t.shape().to_vec());
    if clip_shape != want_clip.map(|s| s.to_vec())
        || boxes.shape() != want_boxes
        || tracks_shape != want_tracks.map(|s| s.to_vec())
    {
        return Err(Error::Internal(format!(
            "importance inputs are {clip_shape:?}, {:?} and {tracks_shape:?}, expected \
             {want_clip:?}, {want_boxes:?} and {want_tracks:?}",
            boxes.shape()
        )));
    }
    let n = m.proposals;
    let path = model.file.path.clone();
    let fail = |source| Error::model("importance", &path, source);
    let contract = |reason: String| {
        fail(ModelError::Contract {
            reason,
            contract: IMPORTANCE_CONTRACT,
        })
    };

    let mut inputs = vec![("boxes", boxes.view().into_dyn())];
    if let Some(clip) = clip {
        inputs.insert(0, ("clip", clip.view().into_dyn()));
    }
    if let Some(tracks) = tracks {
        inputs.push(("tracks", tracks.view().into_dyn()));
    }
    let outputs = model.session.run(&inputs, &["scores"]).map_err(fail)?;
    let scores = outputs
        .into_iter()
        .next()
        .flatten()
        .ok_or_else(|| contract("no output `scores`".into()))?;
    let want = [1, n as i64];
    if scores.shape != want {
        return Err(contract(format!(
            "output `scores` has shape {:?}, expected {want:?}",
            scores.shape
        )));
    }
    let values = match scores.data {
        TensorData::F32(values) => values,
        TensorData::I64(_) => return Err(contract("output `scores` is int64, not float32".into())),
    };
    check_probabilities(&values).map_err(contract)?;
    Ok(values)
}

/// Scores must be probabilities: a NaN, an infinity or a value outside [0, 1] is the model's
/// fault, never a result (a NaN used to print as `"importance": null` with exit 0).
pub(crate) fn check_probabilities(values: &[f32]) -> std::result::Result<(), String> {
    match values.iter().position(|v| !(0.0..=1.0).contains(v)) {
        Some(slot) => Err(format!(
            "output `scores` has {} at slot {slot} (probabilities in [0, 1] expected)",
            values[slot]
        )),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_probabilities_pass() {
        assert!(check_probabilities(&[0.0, 0.5, 1.0]).is_ok());
        for (bad, shown) in [
            (f32::NAN, "NaN"),
            (f32::INFINITY, "inf"),
            (-0.01, "-0.01"),
            (1.5, "1.5"),
        ] {
            let err = check_probabilities(&[0.2, bad]).unwrap_err();
            assert!(err.contains(&format!("has {shown} at slot 1")), "{err}");
        }
    }
}
