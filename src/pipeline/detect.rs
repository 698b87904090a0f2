//! The detector stage: the target frame in, raw detections out (DESIGN §2, detector contract).

use std::collections::BTreeMap;

use ndarray::Array3;

use crate::backend::Tensor;
use crate::error::{Error, ModelError, Result};
use crate::model::{DetectorMeta, DetectorModel, DETECTOR_CONTRACT};
use crate::proposals::Proposal;
use crate::video::Frame;

/// torchvision's COCO category names, indexed by category id ("N/A" for unused ids).
#[rustfmt::skip]
const COCO_NAMES: [&str; 91] = [
    /*  0 */ "__background__", "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    /* 10 */ "traffic light", "fire hydrant", "N/A", "stop sign", "parking meter", "bench", "bird", "cat", "dog", "horse",
    /* 20 */ "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "N/A", "backpack", "umbrella", "N/A",
    /* 30 */ "N/A", "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite", "baseball bat",
    /* 40 */ "baseball glove", "skateboard", "surfboard", "tennis racket", "bottle", "N/A", "wine glass", "cup", "fork", "knife",
    /* 50 */ "spoon", "bowl", "banana", "apple", "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza",
    /* 60 */ "donut", "cake", "chair", "couch", "potted plant", "bed", "N/A", "dining table", "N/A", "N/A",
    /* 70 */ "toilet", "N/A", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone", "microwave", "oven",
    /* 80 */ "toaster", "sink", "refrigerator", "N/A", "book", "clock", "vase", "scissors", "teddy bear", "hair drier",
    /* 90 */ "toothbrush",
];

/// Label names by id, both ways.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Labels {
    by_id: BTreeMap<i64, String>,
}

impl Labels {
    /// torchvision's COCO names (what a detector without a `labels` map is assumed to use).
    pub fn coco() -> Labels {
        let by_id = (0i64..)
            .zip(COCO_NAMES)
            .filter(|(id, name)| *id > 0 && *name != "N/A")
            .map(|(id, name)| (id, name.to_string()))
            .collect();
        Labels { by_id }
    }

    pub fn from_map(by_id: BTreeMap<i64, String>) -> Labels {
        Labels { by_id }
    }

    /// The detector's own names when its metadata has them, else COCO.
    pub fn for_detector(meta: &DetectorMeta) -> Labels {
        match &meta.labels {
            Some(map) => Labels::from_map(map.clone()),
            None => Labels::coco(),
        }
    }

    /// Name of `id`; an id without a name is written as its number, which [`Labels::id`] reads
    /// back, so that such objects can still be fed back with `--proposals`.
    pub fn name(&self, id: i64) -> String {
        self.by_id
            .get(&id)
            .cloned()
            .unwrap_or_else(|| id.to_string())
    }

    /// Id of a name (or of a number written as text).
    pub fn id(&self, name: &str) -> Option<i64> {
        self.by_id
            .iter()
            .find(|(_, n)| n.as_str() == name)
            .map(|(id, _)| *id)
            .or_else(|| name.parse().ok())
    }
}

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
    fn coco_names_match_torchvision_ids() {
        let l = Labels::coco();
        let road: Vec<_> = crate::model::PAPER_ROAD_CLASSES
            .iter()
            .map(|&id| l.name(id))
            .collect();
        assert_eq!(
            road,
            [
                "person",
                "bicycle",
                "car",
                "motorcycle",
                "bus",
                "train",
                "truck",
                "traffic light",
                "stop sign"
            ]
        );
        assert_eq!(l.id("stop sign"), Some(13));
        // Checked against torchvision's COCO_V1 categories, past the last gaps.
        assert_eq!(
            (l.name(82), l.name(84), l.name(90)),
            ("refrigerator".into(), "book".into(), "toothbrush".into())
        );
        assert_eq!(l.id("N/A"), None);
        assert_eq!(l.id("no such thing"), None);
        assert_eq!(l.name(12), "12");
        assert_eq!(l.id("12"), Some(12));
    }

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
