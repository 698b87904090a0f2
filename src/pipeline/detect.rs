//! The detector stage: the target frame in, raw detections out (docs/architecture.md, the
//! detector contract).

use ndarray::Array3;

use crate::error::{Error, ModelError, Result};
use crate::model::{DetectorModel, DETECTOR_CONTRACT};
use crate::pipeline::labels::Labels;
use crate::pipeline::proposals::Proposal;
use crate::runtime::session::Tensor;
use crate::video::Frame;

/// The detector's input: `[3, h, w]`, RGB, value = pixel / 255, full resolution.
pub fn image_tensor(frame: &Frame) -> Result<Array3<f32>> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    if frame.rgb.len() != w * h * 3 {
        return Err(Error::Internal(format!(
            "frame {} has {} bytes, expected {w}×{h}×3",
            frame.index,
            frame.rgb.len()
        )));
    }
    let mut image = Array3::<f32>::zeros((3, h, w));
    let data = image
        .as_slice_mut()
        .ok_or_else(|| Error::Internal("a fresh tensor is not contiguous".into()))?;
    // One pass over the pixels, writing the three planes.
    let (r, gb) = data.split_at_mut(w * h);
    let (g, b) = gb.split_at_mut(w * h);
    for (px, (r, (g, b))) in frame
        .rgb
        .chunks_exact(3)
        .zip(r.iter_mut().zip(g.iter_mut().zip(b)))
    {
        *r = f32::from(px[0]) / 255.0;
        *g = f32::from(px[1]) / 255.0;
        *b = f32::from(px[2]) / 255.0;
    }
    Ok(image)
}

/// Run the detector on the target frame's [`image_tensor`]: every detection, in the detector's
/// order, unfiltered.
pub fn detect(
    model: &mut DetectorModel,
    image: &Array3<f32>,
    labels: &Labels,
) -> Result<Vec<Proposal>> {
    let path = model.file.path.clone();
    let fail = |source| Error::model("detect", &path, source);
    let contract = |reason: String| {
        fail(ModelError::Contract {
            reason,
            contract: DETECTOR_CONTRACT,
        })
    };

    const OUTPUTS: [&str; 3] = ["boxes", "labels", "scores"];
    let outputs = model
        .session
        .run(&[("image", image.view().into_dyn())], &OUTPUTS)
        .map_err(fail)?;
    let [boxes, ids, scores]: [Option<Tensor>; 3] = outputs
        .try_into()
        .map_err(|_| Error::Internal("the backend returned another number of outputs".into()))?;
    let present =
        |t: Option<Tensor>, name: &str| t.ok_or_else(|| contract(format!("no output `{name}`")));
    let (boxes, ids, scores) = (
        present(boxes, "boxes")?,
        present(ids, "labels")?,
        present(scores, "scores")?,
    );
    let box_shape = &boxes.shape;
    let (Some(boxes), Some(ids), Some(scores)) = (boxes.f32(), ids.i64(), scores.f32()) else {
        return Err(contract(
            "outputs `boxes` and `scores` must be float32, `labels` int64".into(),
        ));
    };
    let k = scores.len();
    if box_shape.len() != 2 || box_shape[1] != 4 || boxes.len() != 4 * k || ids.len() != k {
        return Err(contract(format!(
            "outputs disagree: `boxes` {box_shape:?}, {} labels, {k} scores",
            ids.len()
        )));
    }
    if let Some(i) = boxes.iter().position(|v| !v.is_finite()) {
        return Err(contract(format!(
            "output `boxes` has {} in detection {}",
            boxes[i],
            i / 4
        )));
    }
    if let Some(i) = scores.iter().position(|v| !(0.0..=1.0).contains(v)) {
        return Err(contract(format!(
            "output `scores` has {} in detection {i} (probabilities in [0, 1] expected)",
            scores[i]
        )));
    }
    Ok(boxes
        .chunks_exact(4)
        .zip(ids)
        .zip(scores)
        .map(|((b, &label_id), &score)| Proposal {
            box_px: [b[0], b[1], b[2], b[3]],
            label_id,
            label: labels.name(label_id),
            score,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_tensor_is_planar_and_scaled() {
        let frame = Frame {
            index: 0,
            timestamp_s: 0.0,
            width: 2,
            height: 1,
            rgb: vec![0, 51, 255, 102, 153, 204],
        };
        let t = image_tensor(&frame).unwrap();
        assert_eq!(t.shape(), &[3, 1, 2]);
        assert_eq!(t[[0, 0, 0]], 0.0);
        assert_eq!(t[[1, 0, 0]], 0.2);
        assert_eq!(t[[2, 0, 0]], 1.0);
        assert_eq!(t[[0, 0, 1]], 0.4);
        let bad = Frame {
            rgb: vec![0; 5],
            ..frame
        };
        assert!(image_tensor(&bad).is_err());
    }
}
