//! Frame directories: PNG/JPEG images in natural file-name order, one clip.

use std::cmp::Ordering;
use std::path::{Path, PathBuf};

use crate::error::VideoError;
use crate::video::frame::{Frame, Lookback, Target, Window, FRAME_DIR_FPS};
use crate::video::window::{corrupt, io_error, not_a_video, pad_front, plan_window, too_short};

/// File extensions (lower case) read from a frame directory.
const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// Extensions (lower case) of the video files that a folder of clips holds: what `batch` takes
/// from a directory it walks (any other container FFmpeg reads is scored when named directly).
pub const VIDEO_EXTENSIONS: [&str; 15] = [
    "mp4", "mkv", "mov", "avi", "webm", "ts", "m2ts", "mts", "flv", "m4v", "mpg", "mpeg", "wmv",
    "3gp", "ogv",
];

/// How many of `dir`'s files (not dot-files) are videos by their extension.
pub fn count_videos(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .filter_map(|e| e.ok())
        .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
        .filter(|e| {
            let path = e.path();
            path.is_file()
                && path
                    .extension()
                    .and_then(|x| x.to_str())
                    .is_some_and(|x| VIDEO_EXTENSIONS.contains(&x.to_ascii_lowercase().as_str()))
        })
        .count()
}

/// Natural order of file names: runs of digits compare by numeric value (`frame2` < `frame10`),
/// everything else byte-wise; ties (`01` vs `1`) fall back to plain byte order.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (mut x, mut y) = (a.as_bytes(), b.as_bytes());
    loop {
        match (x.first(), y.first()) {
            (None, None) => return a.cmp(b),
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(cx), Some(cy)) if cx.is_ascii_digit() && cy.is_ascii_digit() => {
                let (nx, rx) = split_digits(x);
                let (ny, ry) = split_digits(y);
                // Compare numbers of any length without parsing: strip leading zeros, then the
                // longer number is larger, then digit by digit.
                let (nx, ny) = (trim_zeros(nx), trim_zeros(ny));
                let ord = nx.len().cmp(&ny.len()).then_with(|| nx.cmp(ny));
                if ord != Ordering::Equal {
                    return ord;
                }
                (x, y) = (rx, ry);
            }
            (Some(cx), Some(cy)) => {
                if cx != cy {
                    return cx.cmp(cy);
                }
                (x, y) = (&x[1..], &y[1..]);
            }
        }
    }
}

fn split_digits(s: &[u8]) -> (&[u8], &[u8]) {
    let n = s.iter().take_while(|c| c.is_ascii_digit()).count();
    s.split_at(n)
}

fn trim_zeros(s: &[u8]) -> &[u8] {
    let n = s.iter().take_while(|&&c| c == b'0').count();
    &s[n..]
}

pub(super) fn read_frame_dir(
    dir: &Path,
    frames: usize,
    target: Target,
    pad_short: bool,
) -> Result<Window, VideoError> {
    read_frame_dir_looking_back(dir, frames, target, pad_short, None).map(|(window, _)| window)
}

/// [`read_frame_dir`], also returning the frames of `lookback` before the target.
pub(super) fn read_frame_dir_looking_back(
    dir: &Path,
    frames: usize,
    target: Target,
    pad_short: bool,
    lookback: Option<&Lookback<'_>>,
) -> Result<(Window, Vec<Frame>), VideoError> {
    let images = list_frame_dir(dir)?;
    let total = images.len() as u64;

    let available = match target {
        Target::Last => total,
        Target::Frame(k) if k < total => k + 1,
        Target::Frame(k) => {
            return Err(VideoError::FrameOutOfRange {
                path: dir.to_path_buf(),
                requested: k,
                total,
            })
        }
    };
    let plan = plan_window(available, frames, pad_short)
        .map_err(|()| too_short(dir, available, frames, target))?;

    let mut out = Vec::with_capacity(frames);
    for index in plan.first..available {
        out.push(load_image(&images[index as usize], index)?);
    }
    let mut back = Vec::new();
    if let (Some(l), Some(last)) = (lookback, out.last()) {
        let fps = l.frame_dir_fps.unwrap_or(FRAME_DIR_FPS);
        let target = available - 1;
        let from = target.saturating_sub(l.frames(fps) as u64);
        let time = |index: u64| index as f64 / fps;
        let times: Vec<(u64, f64)> = (from..target).map(|i| (i, time(i))).collect();
        let picked = (l.pick)(&times, (target, time(target)));
        for (k, index) in (from..target).enumerate() {
            let frame = if picked.get(k).copied().unwrap_or(false) {
                match index.checked_sub(plan.first) {
                    Some(i) => out[i as usize].clone(),
                    None => load_image(&images[index as usize], index)?,
                }
            } else {
                Frame {
                    index,
                    timestamp_s: time(index),
                    rgb: Vec::new(),
                    ..last.without_pixels()
                }
            };
            back.push(frame);
        }
    }
    pad_front(&mut out, plan.pad);
    let window = Window {
        frames: out,
        first_index: plan.first,
        padded: plan.pad > 0,
    };
    Ok((window, back))
}

/// The images of a frame directory in natural file-name order, every one's header read and all
/// of one size (every frame of a clip must have one size, not just those in a window).
pub(super) fn list_frame_dir(dir: &Path) -> Result<Vec<PathBuf>, VideoError> {
    let entries = std::fs::read_dir(dir).map_err(|e| io_error(dir, &e))?;
    let mut images: Vec<(String, PathBuf)> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| io_error(dir, &e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let path = entry.path();
        let is_image = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()));
        // Dot-files (e.g. macOS `._frame1.png`) are metadata, not frames.
        if is_image && !name.starts_with('.') && path.is_file() {
            images.push((name, path));
        }
    }
    if images.is_empty() {
        let reason = match count_videos(dir) {
            0 => "no png/jpg images in the directory".to_string(),
            n => format!(
                "no png/jpg images in the directory, but {n} video file{}: a directory is one clip \
                 of frame images; `importance-cli batch DIR` scores a folder of videos",
                if n == 1 { "" } else { "s" }
            ),
        };
        return Err(not_a_video(dir, reason));
    }
    images.sort_by(|a, b| natural_cmp(&a.0, &b.0));

    // Headers only.
    let mut size = None;
    for (_, path) in &images {
        let dims = image::ImageReader::open(path)
            .map_err(|e| io_error(path, &e))?
            .with_guessed_format()
            .map_err(|e| io_error(path, &e))?
            .into_dimensions()
            .map_err(|e| corrupt(path, format!("cannot read image header: {e}")))?;
        match size {
            None => size = Some(dims),
            Some(first) if first != dims => {
                return Err(not_a_video(
                    path,
                    format!(
                        "frame is {}x{}, earlier frames are {}x{}",
                        dims.0, dims.1, first.0, first.1
                    ),
                ));
            }
            Some(_) => {}
        }
    }
    Ok(images.into_iter().map(|(_, path)| path).collect())
}

pub(super) fn load_image(path: &Path, index: u64) -> Result<Frame, VideoError> {
    let img = image::ImageReader::open(path)
        .map_err(|e| io_error(path, &e))?
        .with_guessed_format()
        .map_err(|e| io_error(path, &e))?
        .decode()
        .map_err(|e| corrupt(path, format!("cannot decode image: {e}")))?
        .to_rgb8();
    Ok(Frame {
        index,
        timestamp_s: index as f64 / FRAME_DIR_FPS,
        width: img.width(),
        height: img.height(),
        rgb: img.into_raw(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_sort_orders_numbers_by_value() {
        let mut names = vec![
            "frame_10.png",
            "frame_2.png",
            "frame_1.png",
            "frame_100.png",
            "frame_20.png",
            "frame_02.png",
            "a.png",
        ];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            vec![
                "a.png",
                "frame_1.png",
                "frame_02.png",
                "frame_2.png",
                "frame_10.png",
                "frame_20.png",
                "frame_100.png",
            ]
        );
    }

    #[test]
    fn natural_sort_handles_huge_numbers_and_prefixes() {
        assert_eq!(
            natural_cmp("x99999999999999999999999", "x100000000000000000000000"),
            Ordering::Less
        );
        assert_eq!(natural_cmp("img", "img1"), Ordering::Less);
        assert_eq!(natural_cmp("2b", "10a"), Ordering::Less);
        assert_eq!(natural_cmp("a2", "a2"), Ordering::Equal);
        assert_eq!(natural_cmp("", ""), Ordering::Equal);
    }
}
