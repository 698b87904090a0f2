//! The detector stage: the target frame in, raw detections out (docs/architecture.md, the
//! detector contract).

use ndarray::Array3;

use crate::error::{Error, ModelError, Result};
use crate::model::WorkingSize;
use crate::model::{DetectorModel, DETECTOR_CONTRACT};
use crate::pipeline::labels::Labels;
use crate::pipeline::preprocess;
use crate::pipeline::proposals::Proposal;
use crate::runtime::session::Tensor;
use crate::video::{Frame, RgbView};

/// What the detector is fed for one frame.
#[derive(Debug, Clone)]
pub struct DetectorInput {
    /// `[3, h', w']`, RGB, value = pixel / 255.
    pub image: Array3<f32>,
    /// Frame pixels per input pixel, (w / w', h / h'): (1, 1) for the whole frame.
    pub scale: [f32; 2],
}

/// The detector's input for `frame`: at the detector's working size (its metadata's
/// `working_size`) when that shrinks the frame, resized here as the detector's graph would
/// resize it; else the whole frame.
pub fn input(frame: &Frame, working_size: Option<WorkingSize>) -> Result<DetectorInput> {
    match shrunk_input(frame.view(), working_size) {
        Some(shrunk) => shrunk,
        None => Ok(DetectorInput {
            image: image_tensor(frame)?,
            scale: [1.0, 1.0],
        }),
    }
}

/// The detector's input at its working size, from any view of the frame (`stream` makes it on
/// the decode thread, from the converter's buffer); `None` when the working size does not
/// shrink the frame, which is then fed whole.
pub fn shrunk_input(
    view: RgbView<'_>,
    working_size: Option<WorkingSize>,
) -> Option<Result<DetectorInput>> {
    let (w, h) = working_size?.scaled_size(view.width, view.height)?;
    Some(
        preprocess::resize_image(view, h as usize, w as usize).map(|image| DetectorInput {
            image,
            scale: [view.width as f32 / w as f32, view.height as f32 / h as f32],
        }),
    )
}

/// Boxes in the input's pixels to the frame's.
pub fn to_frame_pixels(mut proposals: Vec<Proposal>, scale: [f32; 2]) -> Vec<Proposal> {
    if scale != [1.0, 1.0] {
        for p in &mut proposals {
            let b = &mut p.box_px;
            (b[0], b[1], b[2], b[3]) = (
                b[0] * scale[0],
                b[1] * scale[1],
                b[2] * scale[0],
                b[3] * scale[1],
            );
        }
    }
    proposals
}

/// The detector's input: `[3, h, w]`, RGB, value = pixel / 255, at the frame's size.
pub fn image_tensor(frame: &Frame) -> Result<Array3<f32>> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    if frame.rgb.len() != w * h * 3 {
        return Err(Error::Internal(format!(
            "frame {} has {} bytes, expected {w}×{h}×3",
            frame.index,
            frame.rgb.len()
        )));
    }
    preprocess::image(h, w, |data| {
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
    })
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

    fn gradient(width: u32, height: u32) -> Frame {
        Frame {
            index: 3,
            timestamp_s: 0.1,
            width,
            height,
            rgb: (0..width * height * 3).map(|i| (i % 251) as u8).collect(),
        }
    }

    #[test]
    fn a_detector_without_a_working_size_is_fed_the_whole_frame() {
        let frame = gradient(64, 36);
        let whole = input(&frame, None).unwrap();
        assert_eq!(whole.image.shape(), &[3, 36, 64]);
        assert_eq!(whole.scale, [1.0, 1.0]);
        assert_eq!(whole.image, image_tensor(&frame).unwrap());
        // A working size the frame already fits in: whole too.
        let large = WorkingSize {
            longest: Some(64),
            shortest: None,
        };
        assert_eq!(input(&frame, Some(large)).unwrap().image, whole.image);
    }

    #[test]
    fn a_working_size_shrinks_the_input_and_boxes_map_back() {
        let frame = gradient(64, 36);
        let ws = WorkingSize {
            longest: Some(32),
            shortest: None,
        };
        let small = input(&frame, Some(ws)).unwrap();
        assert_eq!(small.image.shape(), &[3, 18, 32]);
        assert_eq!(small.scale, [2.0, 2.0]);
        assert_eq!(
            small.image,
            preprocess::resize_image(frame.view(), 18, 32).unwrap()
        );
        let p = Proposal {
            box_px: [1.0, 2.0, 10.0, 17.5],
            label_id: 3,
            label: "car".into(),
            score: 0.9,
        };
        let mapped = to_frame_pixels(vec![p.clone()], [2.0, 3.0]);
        assert_eq!(mapped[0].box_px, [2.0, 6.0, 20.0, 52.5]);
        assert_eq!(
            to_frame_pixels(vec![p.clone()], [1.0, 1.0])[0].box_px,
            p.box_px
        );
    }
}
