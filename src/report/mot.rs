//! Tracks out in MOTChallenge form (`stream --mot-out`, `track --mot-out`), which TrackEval and
//! py-motmetrics read: one line per box, `frame,id,left,top,width,height,conf,-1,-1,-1`, frame
//! numbers 1-based (a record's `frame.index` + 1), sorted by frame, then id.
//!
//! The rows are every tracked object of every frame the tracker saw, with its detected box, plus
//! the boxes of a track that was missed and found again: at each frame the tracker saw between
//! two of its observations, its box is interpolated linearly (as ByteTrack's MOT results are).
//! Such a row's conf is the lower of its two neighbours'. The file is written under a temporary
//! name beside it and renamed, so it is either whole or absent.

use std::collections::BTreeMap;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// One box of a track at one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotRow {
    /// 0-based frame index.
    pub frame: u64,
    pub id: u64,
    /// (x1, y1, x2, y2) in pixels.
    pub box_px: [f32; 4],
    pub conf: f32,
}

/// The tracks of one clip or stream, gathered frame by frame.
#[derive(Debug, Clone, Default)]
pub struct MotTracks {
    rows: Vec<MotRow>,
    /// The frames the tracker saw, ascending.
    frames: Vec<u64>,
}

impl MotTracks {
    pub fn new() -> MotTracks {
        MotTracks::default()
    }

    /// The tracked boxes of frame `index` (later than the frames before): (id, box, conf).
    pub fn push_frame(
        &mut self,
        index: u64,
        boxes: impl IntoIterator<Item = (u64, [f32; 4], f32)>,
    ) {
        if self.frames.last().is_none_or(|&f| index > f) {
            self.frames.push(index);
        }
        self.rows
            .extend(boxes.into_iter().map(|(id, box_px, conf)| MotRow {
                frame: index,
                id,
                box_px,
                conf,
            }));
    }

    /// Every row, the gaps filled, sorted by frame then id.
    pub fn rows(&self) -> Vec<MotRow> {
        let mut by_track: BTreeMap<u64, Vec<MotRow>> = BTreeMap::new();
        for row in &self.rows {
            by_track.entry(row.id).or_default().push(*row);
        }
        let mut out = self.rows.clone();
        for rows in by_track.values() {
            for pair in rows.windows(2) {
                let (a, b) = (pair[0], pair[1]);
                let from = self.frames.partition_point(|&f| f <= a.frame);
                let to = self.frames.partition_point(|&f| f < b.frame);
                for &frame in &self.frames[from..to.max(from)] {
                    let w = (frame - a.frame) as f64 / (b.frame - a.frame) as f64;
                    let mut box_px = [0f32; 4];
                    for ((v, x), y) in box_px.iter_mut().zip(a.box_px).zip(b.box_px) {
                        let (x, y) = (f64::from(x), f64::from(y));
                        *v = (x + (y - x) * w) as f32;
                    }
                    out.push(MotRow {
                        frame,
                        id: a.id,
                        box_px,
                        conf: a.conf.min(b.conf),
                    });
                }
            }
        }
        out.sort_by_key(|r| (r.frame, r.id));
        out
    }

    /// The MOTChallenge text.
    pub fn to_text(&self) -> String {
        let mut text = String::new();
        for r in self.rows() {
            let [x1, y1, x2, y2] = r.box_px;
            text.push_str(&format!(
                "{},{},{},{},{},{},{},-1,-1,-1\n",
                r.frame + 1,
                r.id,
                x1,
                y1,
                x2 - x1,
                y2 - y1,
                r.conf
            ));
        }
        text
    }

    /// Write [`MotTracks::to_text`] to `path`, under a temporary name first.
    pub fn write(&self, path: &Path) -> io::Result<()> {
        write_atomic(path, self.to_text().as_bytes())
    }
}

/// `path`'s temporary sibling: `.NAME.PID.tmp`.
fn temporary(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map_or_else(|| "mot".into(), |n| n.to_string_lossy().into_owned());
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Write `bytes` to a temporary file beside `path`, then rename it to `path`; on failure the
/// temporary file is removed and `path` is left as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let partial = temporary(path);
    let written = std::fs::File::create(&partial)
        .and_then(|mut f| f.write_all(bytes).and_then(|()| f.sync_all()))
        .and_then(|()| std::fs::rename(&partial, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&partial);
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_sorted_and_gaps_interpolated_at_seen_frames() {
        let mut t = MotTracks::new();
        t.push_frame(
            0,
            [
                (2, [0.0, 0.0, 10.0, 10.0], 0.9),
                (1, [5.0, 5.0, 6.0, 6.0], 1.0),
            ],
        );
        t.push_frame(2, [(1, [7.0, 5.0, 8.0, 6.0], 1.0)]);
        // Frame 3 unseen (a stride): no row there; frame 4 is a seen frame without track 2.
        t.push_frame(4, []);
        t.push_frame(6, [(2, [30.0, 0.0, 40.0, 10.0], 0.5)]);
        let text = t.to_text();
        assert_eq!(
            text,
            "1,1,5,5,1,1,1,-1,-1,-1\n1,2,0,0,10,10,0.9,-1,-1,-1\n3,1,7,5,1,1,1,-1,-1,-1\n\
             3,2,10,0,10,10,0.5,-1,-1,-1\n5,2,20,0,10,10,0.5,-1,-1,-1\n7,2,30,0,10,10,0.5,-1,-1,-1\n"
        );
    }

    #[test]
    fn writes_whole_or_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.txt");
        let mut t = MotTracks::new();
        t.push_frame(0, [(1, [0.0, 0.0, 1.0, 1.0], 1.0)]);
        t.write(&path).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), t.to_text());
        // Into a folder that does not exist: an error, and no file left anywhere.
        let bad = dir.path().join("none").join("out.txt");
        assert!(t.write(&bad).is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
