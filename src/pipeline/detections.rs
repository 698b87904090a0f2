//! `--detections FILE`: per-frame boxes in MOTChallenge `det.txt` form instead of the
//! detector (docs/cli.md, "Detections files").
//!
//! One box per line, `frame,id,left,top,width,height,conf,x,y,z`: frame numbers are 1-based
//! (a record's `frame.index` is the MOT frame − 1), the id and x, y, z are ignored (the last
//! three may be left out), the box is in pixels, `conf` becomes the object's `detector_score`.
//! Lines may come in any order; blank lines are skipped. MOTChallenge's format has no class:
//! such an object is labelled `object` (label id 0). Every line is an object, as with
//! `--proposals`: no score threshold, no class filter.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::pipeline::proposals::Proposal;

/// The label of a box from a detections file (MOTChallenge's format has no class).
pub const DETECTION_LABEL: &str = "object";
/// Its label id.
pub const DETECTION_LABEL_ID: i64 = 0;

/// The boxes of a detections file, by 0-based frame index.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameDetections {
    path: PathBuf,
    frames: BTreeMap<u64, Vec<Proposal>>,
    /// The highest 0-based frame index and the line that names it.
    last: Option<(u64, usize)>,
}

impl FrameDetections {
    /// Read and check a detections file (every line; the first bad one is the error).
    pub fn read(path: &Path) -> Result<FrameDetections> {
        let text = match crate::files::read_text_bounded(path, crate::files::DETECTIONS_LIMIT) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(Error::detections(path, None, "no such file"))
            }
            Err(e) => return Err(Error::detections(path, None, e.to_string())),
        };
        FrameDetections::parse(&text, path)
    }

    /// Parse the text of a detections file; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<FrameDetections> {
        let mut frames: BTreeMap<u64, Vec<Proposal>> = BTreeMap::new();
        let mut last: Option<(u64, usize)> = None;
        for (i, line) in text.lines().enumerate() {
            let number = i + 1;
            let line = line.trim();
            if line.is_empty() {
                continue;
            }
            let (index, proposal) =
                parse_line(line).map_err(|reason| Error::detections(path, Some(number), reason))?;
            if last.is_none_or(|(f, _)| index > f) {
                last = Some((index, number));
            }
            frames.entry(index).or_default().push(proposal);
        }
        Ok(FrameDetections {
            path: path.to_path_buf(),
            frames,
            last,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The boxes of frame `index` (0-based), in file order; empty for a frame without any.
    pub fn frame(&self, index: u64) -> Vec<Proposal> {
        self.frames.get(&index).cloned().unwrap_or_default()
    }

    /// Boxes in the file.
    pub fn len(&self) -> usize {
        self.frames.values().map(Vec::len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The highest 0-based frame index named, if any.
    pub fn last_frame(&self) -> Option<u64> {
        self.last.map(|(f, _)| f)
    }

    /// Frames with boxes, ascending, each with its boxes.
    pub fn iter(&self) -> impl Iterator<Item = (u64, &[Proposal])> {
        self.frames.iter().map(|(k, v)| (*k, v.as_slice()))
    }

    /// A file made for a clip of `frames` frames names none past its end (bad input, exit 3:
    /// a frame past the end, a file made for a longer clip).
    pub fn check_length(&self, frames: u64, clip: &Path) -> Result<()> {
        match self.last {
            Some((index, line)) if index >= frames => Err(Error::detections(
                &self.path,
                Some(line),
                format!(
                    "frame {} is past the end of {} ({frames} frames, MOT frames 1 to {frames}): \
                     a file for another clip?",
                    index + 1,
                    clip.display()
                ),
            )),
            _ => Ok(()),
        }
    }
}

const SHAPE: &str = "expected frame,id,left,top,width,height,conf[,x,y,z] (MOTChallenge det.txt)";

fn parse_line(line: &str) -> std::result::Result<(u64, Proposal), String> {
    let fields: Vec<&str> = line.split(',').map(str::trim).collect();
    if !(7..=10).contains(&fields.len()) {
        return Err(format!("{} fields; {SHAPE}", fields.len()));
    }
    let frame: u64 = fields[0]
        .parse()
        .map_err(|_| format!("frame `{}` is not a whole number; {SHAPE}", fields[0]))?;
    if frame == 0 {
        return Err("frame 0: MOTChallenge frames start at 1".into());
    }
    let number = |k: usize, name: &str| -> std::result::Result<f32, String> {
        fields[k]
            .parse::<f64>()
            .ok()
            .map(|v| v as f32)
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{name} `{}` is not a finite number; {SHAPE}", fields[k]))
    };
    number(1, "id")?;
    let (left, top) = (number(2, "left")?, number(3, "top")?);
    let (width, height) = (number(4, "width")?, number(5, "height")?);
    if width < 0.0 || height < 0.0 {
        return Err(format!("negative size {width} x {height}"));
    }
    let conf = number(6, "conf")?;
    for (k, name) in [(7, "x"), (8, "y"), (9, "z")] {
        if k < fields.len() {
            number(k, name)?;
        }
    }
    let box_px = [left, top, left + width, top + height];
    if !box_px.iter().all(|v| v.is_finite()) {
        return Err(format!("box {box_px:?} is not finite"));
    }
    Ok((
        frame - 1,
        Proposal {
            box_px,
            label_id: DETECTION_LABEL_ID,
            label: DETECTION_LABEL.into(),
            score: conf,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_mot_lines_by_zero_based_frame() {
        let text = "1,-1,10,20,30,40,0.9,-1,-1,-1\n\n3,7,0,0,5.5,6,0.25\r\n1, -1, 1, 2, 3, 4, 1\n";
        let d = FrameDetections::parse(text, Path::new("det.txt")).unwrap();
        assert_eq!(d.len(), 3);
        assert_eq!(d.last_frame(), Some(2));
        let f0 = d.frame(0);
        assert_eq!(f0.len(), 2);
        assert_eq!(f0[0].box_px, [10.0, 20.0, 40.0, 60.0]);
        assert_eq!(f0[0].score, 0.9);
        assert_eq!(f0[0].label, "object");
        assert_eq!(f0[1].box_px, [1.0, 2.0, 4.0, 6.0]);
        assert!(d.frame(1).is_empty());
        assert_eq!(d.frame(2)[0].box_px, [0.0, 0.0, 5.5, 6.0]);
        assert!(d.check_length(3, Path::new("c.mp4")).is_ok());
        let e = d
            .check_length(2, Path::new("c.mp4"))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("detections: det.txt:3: frame 3 is past the end"),
            "{e}"
        );
    }
}
