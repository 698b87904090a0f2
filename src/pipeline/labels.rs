//! Label names by id, both ways: the detector's own map, else torchvision's COCO names.

use std::collections::BTreeMap;

use crate::model::DetectorMeta;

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

    /// The id has a name.
    pub fn knows(&self, id: i64) -> bool {
        self.by_id.contains_key(&id)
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
}
