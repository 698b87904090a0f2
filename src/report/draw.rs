//! Pictures of a scored frame (`score --draw`, `stream --draw-dir`, `stream --render`).
//!
//! Every object of the report gets its box, coloured from cool (blue, unimportant) to warm (red,
//! important) by its importance, with a line that grows thicker with the importance, and a label
//! `class 0.81` in an 8×8 bitmap font on a filled background of the box's colour. Objects at or
//! above the threshold (`important`) get a second, outer outline. Less important objects are
//! drawn first, so the important ones end up on top. Line widths, gaps and the font grow with
//! the frame height ([`scale`]), so the picture reads the same at 360p and at 720p. The hood
//! boxes that pad the model's input are not objects of the report, so they are never drawn.

use std::path::{Path, PathBuf};

use crate::report::json::Object;
use crate::video::Frame;

/// Colour stops of the importance ramp, from 0 to 1 in equal steps: blue, cyan, yellow, red.
const RAMP: [[f32; 3]; 4] = [
    [40.0, 110.0, 255.0],
    [0.0, 205.0, 215.0],
    [255.0, 210.0, 0.0],
    [235.0, 25.0, 25.0],
];

/// The dark edge around every line.
const CONTOUR: [u8; 3] = [0, 0, 0];

/// Frame height that [`scale`] 1 is designed for.
const BASE_HEIGHT: f64 = 360.0;

/// Glyph size of the bitmap font, in font pixels.
const GLYPH: u32 = 8;

/// A file could not be written (`draw` or `render` stage); exit code 1.
#[derive(Debug, thiserror::Error)]
#[error("{stage}: {}: {reason}", path.display())]
pub struct WriteError {
    pub stage: &'static str,
    pub path: PathBuf,
    pub reason: String,
}

impl WriteError {
    pub(crate) fn new(stage: &'static str, path: &Path, reason: impl ToString) -> Self {
        WriteError {
            stage,
            path: path.to_path_buf(),
            reason: reason.to_string(),
        }
    }
}

/// The colour of an importance in [0, 1] (clamped; NaN counts as 0): blue → cyan → yellow → red.
pub fn importance_colour(importance: f32) -> [u8; 3] {
    let x = if importance.is_nan() {
        0.0
    } else {
        importance.clamp(0.0, 1.0)
    };
    let segments = (RAMP.len() - 1) as f32;
    let pos = x * segments;
    let i = (pos.floor() as usize).min(RAMP.len() - 2);
    let t = pos - i as f32;
    let (a, b) = (RAMP[i], RAMP[i + 1]);
    std::array::from_fn(|c| (a[c] + (b[c] - a[c]) * t).round() as u8)
}

/// Drawing scale for a frame of this height: 1 up to about 540 rows (360p), 2 at 720p, 3 at
/// 1080p. Line widths, gaps and the font are multiples of it.
pub fn scale(height: u32) -> u32 {
    ((f64::from(height) / BASE_HEIGHT).round() as u32).max(1)
}

/// Width in pixels of a box's line: 1 to 4 times [`scale`], by importance.
pub fn line_width(importance: f32, height: u32) -> u32 {
    let x = if importance.is_nan() {
        0.0
    } else {
        importance.clamp(0.0, 1.0)
    };
    scale(height) * (1 + (3.0 * x).round() as u32)
}

/// The frame with the report's objects drawn on it (the input is left as it is).
pub fn annotate(frame: &Frame, objects: &[Object]) -> Frame {
    let mut out = frame.clone();
    let mut canvas = Canvas {
        width: frame.width,
        height: frame.height,
        rgb: &mut out.rgb,
    };
    if canvas.rgb.len() < frame.width as usize * frame.height as usize * 3 {
        // Not a whole picture: nothing sensible to draw on.
        return out;
    }
    let s = scale(frame.height);
    let mut order: Vec<&Object> = objects.iter().collect();
    // Least important first, so the important ones are drawn over them.
    order.sort_by(|a, b| a.importance.total_cmp(&b.importance));

    let rects: Vec<Option<Rect>> = order
        .iter()
        .map(|o| Rect::from_box(o.box_px, frame.width, frame.height))
        .collect();
    for (object, rect) in order.iter().zip(&rects) {
        let Some(rect) = rect else { continue };
        let colour = importance_colour(object.importance);
        let width = line_width(object.importance, frame.height);
        canvas.contoured_outline(*rect, width, colour, s);
        if object.important {
            // A second outline outside the first, a gap of 2·s between their dark contours:
            // contour (s) + gap (2s) + contour (s) + this line (2s) = 6s out.
            canvas.contoured_outline(rect.grow(6 * s), 2 * s, colour, s);
        }
    }
    // Labels are placed most important first, each where it covers no label placed before it
    // (where it can), and drawn least important first like the boxes.
    let texts: Vec<String> = order
        .iter()
        .map(|o| format!("{} {:.2}", o.label, o.importance))
        .collect();
    let mut placed: Vec<Option<Rect>> = vec![None; order.len()];
    let mut taken: Vec<Rect> = Vec::new();
    for i in (0..order.len()).rev() {
        if let Some(rect) = rects[i] {
            let spot = place_label(rect, &texts[i], s, frame.width, frame.height, &taken);
            taken.push(spot);
            placed[i] = Some(spot);
        }
    }
    for ((object, text), spot) in order.iter().zip(&texts).zip(&placed) {
        if let Some(spot) = spot {
            canvas.label(*spot, text, importance_colour(object.importance), s);
        }
    }
    out
}

/// Where a label goes: above the box's top-left corner, else just inside its top, else below
/// it, else stacked further down inside it — the first of these that overlaps no label in
/// `taken` (the first one if all do); always within the frame.
fn place_label(target: Rect, text: &str, s: u32, width: u32, height: u32, taken: &[Rect]) -> Rect {
    let (w, h) = (i64::from(width), i64::from(height));
    let glyph = i64::from(GLYPH * s);
    let pad = i64::from(s);
    let label_w = text.chars().count() as i64 * glyph + 2 * pad;
    let label_h = glyph + 2 * pad;
    let at = |y: i64| {
        let x = target.x0.min(w - label_w).max(0);
        let y = y.min(h - label_h).max(0);
        Rect {
            x0: x,
            y0: y,
            x1: x + label_w - 1,
            y1: y + label_h - 1,
        }
    };
    let mut candidates = vec![at(target.y0 - label_h), at(target.y0), at(target.y1 + 1)];
    candidates.extend((1..4).map(|n| at(target.y0 + n * label_h)));
    let free = |r: &Rect| !taken.iter().any(|t| t.overlaps(r));
    candidates
        .iter()
        .copied()
        .find(free)
        .unwrap_or(candidates[0])
}

/// Write `frame` as a PNG: to a temporary name beside `path`, renamed when complete, so that a
/// failure leaves nothing behind.
pub fn write_png(frame: &Frame, path: &Path) -> Result<(), WriteError> {
    let image = image::RgbImage::from_raw(frame.width, frame.height, frame.rgb.clone())
        .ok_or_else(|| WriteError::new("draw", path, "the frame is not a whole RGB picture"))?;
    let temp = temp_path(path);
    let written = image
        .save_with_format(&temp, image::ImageFormat::Png)
        .map_err(|e| WriteError::new("draw", path, e))
        .and_then(|()| std::fs::rename(&temp, path).map_err(|e| WriteError::new("draw", path, e)));
    if written.is_err() {
        let _ = std::fs::remove_file(&temp);
    }
    written
}

/// A hidden name beside `path` for writing it in full before renaming: `dir/.NAME.partial-PID.EXT`
/// (the extension kept, for tools that go by it).
pub(crate) fn temp_path(path: &Path) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or_else(|| "out".into(), |s| s.to_string_lossy().into_owned());
    let mut name = format!(".{stem}.partial-{}", std::process::id());
    if let Some(ext) = path.extension() {
        name.push('.');
        name.push_str(&ext.to_string_lossy());
    }
    path.with_file_name(name)
}

/// An inclusive pixel rectangle; may reach outside the frame (drawing clips it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Rect {
    x0: i64,
    y0: i64,
    x1: i64,
    y1: i64,
}

impl Rect {
    /// The pixels a box `(x1, y1, x2, y2)` covers, clamped to the frame; `None` if it is empty
    /// or not finite.
    fn from_box(b: [f32; 4], width: u32, height: u32) -> Option<Rect> {
        if b.iter().any(|v| !v.is_finite()) || width == 0 || height == 0 {
            return None;
        }
        let (w, h) = (i64::from(width), i64::from(height));
        let x0 = (b[0].floor() as i64).clamp(0, w - 1);
        let y0 = (b[1].floor() as i64).clamp(0, h - 1);
        let x1 = (b[2].ceil() as i64 - 1).clamp(0, w - 1);
        let y1 = (b[3].ceil() as i64 - 1).clamp(0, h - 1);
        (x1 >= x0 && y1 >= y0).then_some(Rect { x0, y0, x1, y1 })
    }

    fn overlaps(&self, other: &Rect) -> bool {
        self.x0 <= other.x1 && other.x0 <= self.x1 && self.y0 <= other.y1 && other.y0 <= self.y1
    }

    fn grow(self, by: u32) -> Rect {
        let by = i64::from(by);
        Rect {
            x0: self.x0 - by,
            y0: self.y0 - by,
            x1: self.x1 + by,
            y1: self.y1 + by,
        }
    }
}

struct Canvas<'a> {
    width: u32,
    height: u32,
    rgb: &'a mut [u8],
}

impl Canvas<'_> {
    /// Fill the inclusive rectangle, clipped to the frame.
    fn fill(&mut self, r: Rect, colour: [u8; 3]) {
        let (w, h) = (i64::from(self.width), i64::from(self.height));
        let (x0, x1) = (r.x0.max(0), r.x1.min(w - 1));
        let (y0, y1) = (r.y0.max(0), r.y1.min(h - 1));
        if x0 > x1 || y0 > y1 {
            return;
        }
        for y in y0..=y1 {
            let row = (y * w) as usize * 3;
            for px in
                self.rgb[row + x0 as usize * 3..row + (x1 as usize + 1) * 3].chunks_exact_mut(3)
            {
                px.copy_from_slice(&colour);
            }
        }
    }

    /// A rectangle's outline `width` pixels wide, drawn inwards from its edge.
    fn outline(&mut self, r: Rect, width: u32, colour: [u8; 3]) {
        let t = i64::from(width.max(1)) - 1;
        let Rect { x0, y0, x1, y1 } = r;
        self.fill(
            Rect {
                y1: (y0 + t).min(y1),
                ..r
            },
            colour,
        );
        self.fill(
            Rect {
                y0: (y1 - t).max(y0),
                ..r
            },
            colour,
        );
        self.fill(
            Rect {
                x1: (x0 + t).min(x1),
                ..r
            },
            colour,
        );
        self.fill(
            Rect {
                x0: (x1 - t).max(x0),
                ..r
            },
            colour,
        );
    }

    /// [`Canvas::outline`] with a dark contour `s` pixels wide on either side, so that a line
    /// stands out on any background (a green box on grass).
    fn contoured_outline(&mut self, r: Rect, width: u32, colour: [u8; 3], s: u32) {
        self.outline(r.grow(s), width + 2 * s, CONTOUR);
        self.outline(r, width, colour);
    }

    /// `text` on a filled background of `colour` filling `spot` (from [`place_label`]).
    fn label(&mut self, spot: Rect, text: &str, colour: [u8; 3], s: u32) {
        self.fill(spot, colour);
        let ink = text_colour(colour);
        let (pad, glyph) = (i64::from(s), i64::from(GLYPH * s));
        for (i, c) in text.chars().enumerate() {
            self.glyph(spot.x0 + pad + i as i64 * glyph, spot.y0 + pad, c, ink, s);
        }
    }

    fn glyph(&mut self, x: i64, y: i64, c: char, ink: [u8; 3], s: u32) {
        let code = if c.is_ascii() {
            c as usize
        } else {
            '?' as usize
        };
        let bitmap = font8x8::legacy::BASIC_LEGACY[code];
        let s = i64::from(s);
        for (row, bits) in bitmap.iter().enumerate() {
            for col in 0..GLYPH as i64 {
                // font8x8: bit 0 is the leftmost pixel.
                if bits & (1 << col) != 0 {
                    let (px, py) = (x + col * s, y + row as i64 * s);
                    self.fill(
                        Rect {
                            x0: px,
                            y0: py,
                            x1: px + s - 1,
                            y1: py + s - 1,
                        },
                        ink,
                    );
                }
            }
        }
    }
}

/// Black on light backgrounds, white on dark ones.
fn text_colour(background: [u8; 3]) -> [u8; 3] {
    let [r, g, b] = background.map(f32::from);
    if 0.299 * r + 0.587 * g + 0.114 * b > 140.0 {
        [0, 0, 0]
    } else {
        [255, 255, 255]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hue in degrees (0 red, 60 yellow, 120 green, 180 cyan, 240 blue).
    fn hue(c: [u8; 3]) -> f32 {
        let [r, g, b] = c.map(|v| f32::from(v) / 255.0);
        let (max, min) = (r.max(g).max(b), r.min(g).min(b));
        let d = max - min;
        if d == 0.0 {
            return 0.0;
        }
        let h = if max == r {
            ((g - b) / d).rem_euclid(6.0)
        } else if max == g {
            (b - r) / d + 2.0
        } else {
            (r - g) / d + 4.0
        };
        60.0 * h
    }

    #[test]
    fn colour_runs_from_cool_to_warm() {
        let blue = importance_colour(0.0);
        let red = importance_colour(1.0);
        assert!(blue[2] > 200 && blue[0] < 100, "{blue:?}");
        assert!(red[0] > 200 && red[2] < 100, "{red:?}");
        // The hue runs from blue through cyan, green and yellow to red, never back.
        let mut last = f32::INFINITY;
        for i in 0..=100 {
            let h = hue(importance_colour(i as f32 / 100.0));
            assert!(
                h <= last + 0.5,
                "importance {}: hue {h} > {last}",
                i as f32 / 100.0
            );
            last = h;
        }
        assert!(hue(blue) > 200.0 && hue(red) < 10.0);
        // Out of range and NaN are clamped.
        assert_eq!(importance_colour(-1.0), blue);
        assert_eq!(importance_colour(2.0), red);
        assert_eq!(importance_colour(f32::NAN), blue);
        assert_eq!(importance_colour(1.0 / 3.0), [0, 205, 215]);
    }

    #[test]
    fn line_width_grows_with_importance_and_frame_height() {
        assert_eq!(line_width(0.0, 360), 1);
        assert_eq!(line_width(1.0, 360), 4);
        assert_eq!(line_width(0.0, 720), 2);
        assert_eq!(line_width(1.0, 720), 8);
        assert_eq!(line_width(1.0, 180), 4);
        let widths: Vec<u32> = (0..=10).map(|i| line_width(i as f32 / 10.0, 720)).collect();
        assert!(widths.windows(2).all(|w| w[0] <= w[1]), "{widths:?}");
        assert_eq!(
            (scale(360), scale(720), scale(1080), scale(100)),
            (1, 2, 3, 1)
        );
    }

    #[test]
    fn boxes_are_clamped_to_the_frame() {
        assert_eq!(
            Rect::from_box([10.2, 20.0, 30.0, 40.5], 64, 48),
            Some(Rect {
                x0: 10,
                y0: 20,
                x1: 29,
                y1: 40
            })
        );
        assert_eq!(
            Rect::from_box([-5.0, -5.0, 100.0, 100.0], 64, 48),
            Some(Rect {
                x0: 0,
                y0: 0,
                x1: 63,
                y1: 47
            })
        );
        assert_eq!(Rect::from_box([f32::NAN, 0.0, 1.0, 1.0], 64, 48), None);
    }

    fn object(b: [f32; 4], importance: f32) -> Object {
        Object {
            box_px: b,
            box_norm: [0.0; 4],
            label: "car".into(),
            label_id: 3,
            detector_score: 0.9,
            importance,
            important: importance >= 0.5,
        }
    }

    #[test]
    fn draws_outlines_and_leaves_the_rest() {
        let (w, h) = (200u32, 120u32);
        let frame = Frame {
            index: 0,
            timestamp_s: 0.0,
            width: w,
            height: h,
            rgb: vec![7; (w * h * 3) as usize],
        };
        let out = annotate(&frame, &[object([50.0, 60.0, 150.0, 110.0], 0.9)]);
        let px = |x: u32, y: u32| {
            let i = ((y * w + x) * 3) as usize;
            [out.rgb[i], out.rgb[i + 1], out.rgb[i + 2]]
        };
        let colour = importance_colour(0.9);
        assert_eq!(px(50, 85), colour, "left edge");
        assert_eq!(px(149, 85), colour, "right edge");
        assert_eq!(px(100, 109), colour, "bottom edge");
        assert_eq!(px(49, 85), [0, 0, 0], "dark contour outside the line");
        assert_eq!(px(47, 85), [7, 7, 7], "gap between the two outlines");
        assert_eq!(px(48, 85), [7, 7, 7], "gap between the two outlines");
        assert_eq!(px(46, 85), [0, 0, 0], "dark contour of the outer outline");
        assert_eq!(px(45, 85), colour, "outer outline of an important object");
        assert_eq!(px(100, 85), [7, 7, 7], "inside the box");
        assert_eq!(px(10, 10), [7, 7, 7], "far from the box");
        // The label sits above the box.
        assert!((50..58).any(|y| (50..120).any(|x| px(x, y) != [7, 7, 7])));
        assert_eq!((out.width, out.height), (w, h));
    }

    #[test]
    fn temp_names_keep_the_extension() {
        assert_eq!(
            temp_path(Path::new("a/out.mp4")),
            PathBuf::from(format!("a/.out.partial-{}.mp4", std::process::id()))
        );
    }
}
