//! Pictures of a scored frame (`score --draw`, `stream --draw-dir`, `stream --render`).
//!
//! Every object of the report gets its box, coloured from cool (blue, unimportant) to warm (red,
//! important) by its importance, with a line that grows thicker with the importance, and a label
//! `class 0.81` in an 8×8 bitmap font on a filled background of the box's colour. Objects at or
//! above the threshold (`important`) get a second, outer outline. Less important objects are
//! drawn first, so the important ones end up on top. Line widths, gaps and the font grow with
//! the frame height ([`scale`]), so the picture reads the same at 360p and at 720p. The hood
//! boxes that pad the model's input are not objects of the report, so they are never drawn.
//!
//! Below the frame (which stays as it was, pixel for pixel, outside the boxes) a legend strip
//! ([`legend_height`] rows) shows the colour scale from importance 0 to 1 with the threshold
//! marked on it, the threshold in words, and the frame's index and time, so that a PNG or a
//! frame of a rendered video can be read on its own; on a narrow frame [`legend_layout`] leaves
//! out text by priority rather than let any of it overlap.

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
pub(crate) const GLYPH: u32 = 8;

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

/// Height of the legend strip below a frame of this height: two rows of text (2 + 8 + 2 font
/// pixels each) and a margin, in [`scale`] units.
pub fn legend_height(height: u32) -> u32 {
    26 * scale(height)
}

/// Background of the legend strip.
const STRIP: [u8; 3] = [24, 24, 24];
/// Its text and the threshold mark.
const INK: [u8; 3] = [255, 255, 255];

/// The frame with the report's objects drawn on it and the legend strip below it
/// ([`legend_height`] more rows); `threshold` is the report's, at or above which an object is
/// `important`. The input is left as it is.
pub fn annotate(frame: &Frame, objects: &[Object], threshold: f64) -> Frame {
    let mut out = frame.clone();
    let pixels = frame.width as usize * frame.height as usize * 3;
    if out.rgb.len() < pixels {
        // Not a whole picture: nothing sensible to draw on.
        return out;
    }
    out.rgb.truncate(pixels);
    draw_objects(&mut out, objects);
    let strip = legend_height(frame.height);
    out.rgb
        .resize(pixels + (frame.width * strip) as usize * 3, 0);
    out.height = frame.height + strip;
    let mut canvas = Canvas {
        width: out.width,
        height: out.height,
        rgb: &mut out.rgb,
    };
    draw_legend(&mut canvas, frame, threshold);
    out
}

/// Where the parts of the legend strip go, in pixels of the whole picture (the strip is the rows
/// from the frame's height down); from [`legend_layout`].
#[derive(Debug, Clone, PartialEq)]
struct LegendLayout {
    /// The colour bar from importance 0 to 1, if there is room for one.
    bar: Option<Rect>,
    /// The threshold's mark across the bar, dark contour included (drawn over the bar).
    mark: Option<Rect>,
    /// Texts in the 8×8 font at [`scale`], each with the box it fills: the `0` and `1` beside
    /// the bar, the threshold in words and the frame's index and time.
    texts: Vec<(Rect, String)>,
}

/// The legend strip's layout below a `width`×`height` frame. Nothing in it overlaps anything
/// else (but the mark, which is drawn across the bar) and all of it stays in the strip: on a
/// narrow frame the texts are shortened or left out by priority, as the strip keeps its height.
/// On the bar's row the `0` and `1` go first, then the bar; on the text row, the first of these
/// that fits: `threshold 0.55: double outline` and `frame 29  0.967 s`; `threshold 0.55` and
/// `frame 29  0.967 s`; `threshold 0.55` and `frame 29`; `frame 29`; `29`; nothing.
fn legend_layout(
    width: u32,
    height: u32,
    threshold: f64,
    index: u64,
    timestamp_s: f64,
) -> LegendLayout {
    let s = i64::from(scale(height));
    let glyph = i64::from(GLYPH) * s;
    let (w, top) = (i64::from(width), i64::from(height));
    let margin = 2 * s;
    let text_box = |x: i64, y: i64, text: &str| Rect {
        x0: x,
        y0: y,
        x1: x + text.chars().count() as i64 * glyph - 1,
        y1: y + glyph - 1,
    };
    let mut texts = Vec::new();

    // Row 1: "0", the ramp, "1" (the digits only where the bar keeps at least a glyph's length
    // between them); the threshold's mark reaches 2·s beyond the bar at either end.
    let row1 = top + 2 * s;
    let beside = margin + glyph + 2 * s;
    let (bar0, bar1) = if w - 1 - 2 * beside >= glyph {
        texts.push((text_box(margin, row1, "0"), "0".to_string()));
        texts.push((text_box(w - 1 - beside + 2 * s, row1, "1"), "1".to_string()));
        (beside, w - 1 - beside)
    } else {
        (margin, w - 1 - margin)
    };
    let (bar, mark) = if bar1 > bar0 {
        let span = (bar1 - bar0) as f32;
        let t = if threshold.is_nan() {
            0.0
        } else {
            threshold.clamp(0.0, 1.0) as f32
        };
        let x = bar0 + (t * span).round() as i64;
        let mark = Rect {
            x0: x - s,
            y0: row1 - s,
            x1: x + s - 1,
            y1: row1 + glyph + s - 1,
        };
        let bar = Rect {
            x0: bar0,
            y0: row1,
            x1: bar1,
            y1: row1 + glyph - 1,
        };
        (Some(bar), Some(mark.grow(s as u32)))
    } else {
        (None, None)
    };

    // Row 2: the threshold on the left, the frame on the right, a glyph's width apart at least.
    let row2 = row1 + glyph + 4 * s;
    let threshold_full = format!("threshold {threshold:.2}: double outline");
    let threshold_short = format!("threshold {threshold:.2}");
    let frame_full = format!("frame {index}  {timestamp_s:.3} s");
    let frame_short = format!("frame {index}");
    let frame_tiny = index.to_string();
    let ladder: [(Option<&str>, Option<&str>); 5] = [
        (Some(&threshold_full), Some(&frame_full)),
        (Some(&threshold_short), Some(&frame_full)),
        (Some(&threshold_short), Some(&frame_short)),
        (None, Some(&frame_short)),
        (None, Some(&frame_tiny)),
    ];
    let chars = |t: Option<&str>| t.map_or(0, |t| t.chars().count() as i64);
    let fits = |(left, right): &(Option<&str>, Option<&str>)| {
        let gap = if left.is_some() && right.is_some() {
            glyph
        } else {
            0
        };
        margin + (chars(*left) + chars(*right)) * glyph + gap + margin <= w
    };
    if let Some((left, right)) = ladder.iter().find(|rung| fits(rung)) {
        if let Some(left) = left {
            texts.push((text_box(margin, row2, left), (*left).to_string()));
        }
        if let Some(right) = right {
            let x = w - margin - chars(Some(right)) * glyph;
            texts.push((text_box(x, row2, right), (*right).to_string()));
        }
    }
    LegendLayout { bar, mark, texts }
}

/// The legend strip in the rows below `frame`, as [`legend_layout`] places it: a colour bar
/// from 0 to 1 with the threshold marked, then `threshold 0.55: double outline` and
/// `frame 29  0.967 s` (or less of them on a narrow frame).
fn draw_legend(canvas: &mut Canvas<'_>, frame: &Frame, threshold: f64) {
    let s = scale(frame.height);
    let layout = legend_layout(
        frame.width,
        frame.height,
        threshold,
        frame.index,
        frame.timestamp_s,
    );
    canvas.fill(
        Rect {
            x0: 0,
            y0: i64::from(frame.height),
            x1: i64::from(frame.width) - 1,
            y1: i64::from(canvas.height) - 1,
        },
        STRIP,
    );
    if let Some(bar) = layout.bar {
        let span = (bar.x1 - bar.x0) as f32;
        for x in bar.x0..=bar.x1 {
            let colour = importance_colour((x - bar.x0) as f32 / span);
            canvas.fill(
                Rect {
                    x0: x,
                    x1: x,
                    ..bar
                },
                colour,
            );
        }
    }
    if let Some(mark) = layout.mark {
        // The threshold: a white mark with dark edges across the bar, a little taller.
        canvas.fill(mark, CONTOUR);
        canvas.fill(mark.grow_by(-i64::from(s)), INK);
    }
    for (at, text) in &layout.texts {
        canvas.text(at.x0, at.y0, text, INK, i64::from(s));
    }
}

/// The objects' boxes and labels, drawn into `out` (a whole picture).
fn draw_objects(out: &mut Frame, objects: &[Object]) {
    let frame_width = out.width;
    let frame_height = out.height;
    let mut canvas = Canvas {
        width: frame_width,
        height: frame_height,
        rgb: &mut out.rgb,
    };
    let s = scale(frame_height);
    let mut order: Vec<&Object> = objects.iter().collect();
    // Least important first, so the important ones are drawn over them.
    order.sort_by(|a, b| a.importance.total_cmp(&b.importance));

    let rects: Vec<Option<Rect>> = order
        .iter()
        .map(|o| Rect::from_box(o.box_px, frame_width, frame_height))
        .collect();
    for (object, rect) in order.iter().zip(&rects) {
        let Some(rect) = rect else { continue };
        let colour = importance_colour(object.importance);
        let width = line_width(object.importance, frame_height);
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
            let spot = place_label(rect, &texts[i], s, frame_width, frame_height, &taken);
            taken.push(spot);
            placed[i] = Some(spot);
        }
    }
    for ((object, text), spot) in order.iter().zip(&texts).zip(&placed) {
        if let Some(spot) = spot {
            canvas.label(*spot, text, importance_colour(object.importance), s);
        }
    }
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

/// The picture format a file name asks for: PNG for `.png`, JPEG for `.jpg` or `.jpeg` (any
/// case); `None` for anything else.
pub fn picture_format(path: &Path) -> Option<image::ImageFormat> {
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    match ext.as_str() {
        "png" => Some(image::ImageFormat::Png),
        "jpg" | "jpeg" => Some(image::ImageFormat::Jpeg),
        _ => None,
    }
}

/// Write `frame` as a PNG.
pub fn write_png(frame: &Frame, path: &Path) -> Result<(), WriteError> {
    write_picture(frame, path, image::ImageFormat::Png)
}

/// Write `frame` in `format`: to a temporary name beside `path`, renamed when complete, so that
/// a failure leaves nothing behind.
pub fn write_picture(
    frame: &Frame,
    path: &Path,
    format: image::ImageFormat,
) -> Result<(), WriteError> {
    let image = image::RgbImage::from_raw(frame.width, frame.height, frame.rgb.clone())
        .ok_or_else(|| WriteError::new("draw", path, "the frame is not a whole RGB picture"))?;
    let temp = temp_path(path);
    let written = image
        .save_with_format(&temp, format)
        .map_err(|e| WriteError::new("draw", path, e))
        .and_then(|()| std::fs::rename(&temp, path).map_err(|e| WriteError::new("draw", path, e)));
    if written.is_err() {
        let _ = std::fs::remove_file(&temp);
    }
    written
}

/// Write `bytes` to `path` whole: to a temporary name beside it ([`temp_path`]), renamed when
/// complete, so that a failure leaves nothing behind.
pub(crate) fn write_whole(
    stage: &'static str,
    path: &Path,
    bytes: &[u8],
) -> Result<(), WriteError> {
    let temp = temp_path(path);
    let written = std::fs::write(&temp, bytes)
        .and_then(|()| std::fs::rename(&temp, path))
        .map_err(|e| WriteError::new(stage, path, e));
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
pub(crate) struct Rect {
    pub(crate) x0: i64,
    pub(crate) y0: i64,
    pub(crate) x1: i64,
    pub(crate) y1: i64,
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
        self.grow_by(i64::from(by))
    }

    /// [`Rect::grow`] by a signed amount (negative: shrink).
    fn grow_by(self, by: i64) -> Rect {
        Rect {
            x0: self.x0 - by,
            y0: self.y0 - by,
            x1: self.x1 + by,
            y1: self.y1 + by,
        }
    }
}

/// An RGB picture being drawn on (also the timeline's, [`crate::report::timeline`]).
pub(crate) struct Canvas<'a> {
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) rgb: &'a mut [u8],
}

impl Canvas<'_> {
    /// Fill the inclusive rectangle, clipped to the frame.
    pub(crate) fn fill(&mut self, r: Rect, colour: [u8; 3]) {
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
        let pad = i64::from(s);
        self.text(
            spot.x0 + pad,
            spot.y0 + pad,
            text,
            text_colour(colour),
            i64::from(s),
        );
    }

    /// `text` in `ink` with its top-left corner at (x, y), clipped to the picture.
    pub(crate) fn text(&mut self, x: i64, y: i64, text: &str, ink: [u8; 3], s: i64) {
        let glyph = i64::from(GLYPH) * s;
        let s = u32::try_from(s).unwrap_or(1);
        for (i, c) in text.chars().enumerate() {
            self.glyph(x + i as i64 * glyph, y, c, ink, s);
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
            track_id: 1,
        }
    }

    /// A `w`×`h` frame of grey 7, frame `index` at 30 fps.
    fn grey_frame(w: u32, h: u32, index: u64) -> Frame {
        Frame {
            index,
            timestamp_s: index as f64 / 30.0,
            width: w,
            height: h,
            rgb: vec![7; (w * h * 3) as usize],
        }
    }

    #[test]
    fn draws_outlines_and_leaves_the_rest() {
        let (w, h) = (200u32, 120u32);
        let frame = grey_frame(w, h, 0);
        let out = annotate(&frame, &[object([50.0, 60.0, 150.0, 110.0], 0.9)], 0.5);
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
        // The legend strip below the frame.
        assert_eq!((out.width, out.height), (w, h + legend_height(h)));
        assert_eq!(out.rgb.len(), (w * out.height * 3) as usize);
        assert_eq!(px(0, h), STRIP, "the strip's corner");
    }

    /// The strip's colour bar runs from importance 0 to 1 with the threshold marked, and its
    /// text names the threshold and the frame.
    #[test]
    fn the_legend_shows_the_scale_the_threshold_and_the_frame() {
        let (w, h) = (400u32, 100u32);
        let frame = grey_frame(w, h, 45);
        let strip_row = |out: &Frame, y: u32| -> Vec<[u8; 3]> {
            (0..w)
                .map(|x| {
                    let i = (((h + y) * w + x) * 3) as usize;
                    [out.rgb[i], out.rgb[i + 1], out.rgb[i + 2]]
                })
                .collect()
        };
        let low = annotate(&frame, &[], 0.2);
        let high = annotate(&frame, &[], 0.8);
        // The middle of the bar's row: both ends of the ramp are there.
        let row = strip_row(&low, 6);
        assert!(row.contains(&importance_colour(0.0)), "{:?}", &row[..40]);
        assert!(row.contains(&importance_colour(1.0)));
        // The white threshold mark: left of the middle at 0.2, right of it at 0.8.
        let mark = |out: &Frame| {
            let row = strip_row(out, 6);
            // Inside the bar, away from the "0" and "1" beside it.
            let xs: Vec<u32> = (20..w - 20).filter(|&x| row[x as usize] == INK).collect();
            (
                xs.iter().sum::<u32>() as f64 / xs.len().max(1) as f64,
                xs.len(),
            )
        };
        let ((at_low, n_low), (at_high, n_high)) = (mark(&low), mark(&high));
        assert!(n_low > 0 && n_high > 0);
        assert!(at_low < f64::from(w) / 2.0 && at_high > f64::from(w) / 2.0);
        // Text on the second row differs with the threshold (the "0.20" vs "0.80"), and with
        // the frame (index and time at the right end).
        let text =
            |out: &Frame| -> Vec<Vec<[u8; 3]>> { (14..22).map(|y| strip_row(out, y)).collect() };
        assert_ne!(text(&low), text(&high));
        let later = annotate(&grey_frame(w, h, 46), &[], 0.2);
        assert_ne!(text(&low), text(&later));
        // The frame itself is left as it was.
        assert!(low.rgb[..(w * h * 3) as usize].iter().all(|&v| v == 7));
    }

    /// Frame widths and heights the legend layout is checked at: tiny to 4K, scales 1 to 6.
    const LEGEND_WIDTHS: [u32; 22] = [
        1, 2, 5, 8, 13, 16, 29, 32, 50, 64, 96, 100, 128, 160, 200, 256, 320, 400, 640, 854, 1280,
        1920,
    ];
    const LEGEND_HEIGHTS: [u32; 6] = [90, 180, 360, 720, 1080, 2160];

    /// Every box of the legend's layout: the bar, the mark and the texts, with their names.
    fn legend_boxes(layout: &LegendLayout) -> Vec<(String, Rect)> {
        let mut boxes: Vec<(String, Rect)> = layout
            .texts
            .iter()
            .map(|(r, t)| (format!("text {t:?}"), *r))
            .collect();
        boxes.extend(layout.bar.map(|r| ("bar".to_string(), r)));
        boxes.extend(layout.mark.map(|r| ("mark".to_string(), r)));
        boxes
    }

    /// The strip's texts, the bar and the threshold's mark never overlap (the mark is drawn
    /// across the bar, so those two may) and stay inside the strip, at any width: a narrow
    /// frame gets shorter texts, not overlapping ones.
    #[test]
    fn the_legend_never_overlaps_and_stays_in_the_strip() {
        for &h in &LEGEND_HEIGHTS {
            let (s, glyph) = (i64::from(scale(h)), i64::from(GLYPH * scale(h)));
            let (top, bottom) = (i64::from(h), i64::from(h + legend_height(h)) - 1);
            for &w in &LEGEND_WIDTHS {
                for threshold in [0.0, 0.5, 0.55, 1.0, f64::NAN] {
                    for (index, time) in [(19, 0.633), (29, 0.967), (999_999, 33_333.3)] {
                        let layout = legend_layout(w, h, threshold, index, time);
                        let boxes = legend_boxes(&layout);
                        let at = format!("{w}x{h}, threshold {threshold}, frame {index}");
                        for (name, r) in &boxes {
                            assert!(
                                r.x0 >= 0 && r.x1 < i64::from(w) && r.y0 >= top && r.y1 <= bottom,
                                "{at}: {name} {r:?} leaves the strip"
                            );
                            assert!(r.x0 <= r.x1 && r.y0 <= r.y1, "{at}: {name} {r:?} empty");
                        }
                        for (i, (a, ra)) in boxes.iter().enumerate() {
                            for (b, rb) in &boxes[i + 1..] {
                                let bar_and_mark = a == "bar" && b == "mark";
                                assert!(
                                    bar_and_mark || !ra.overlaps(rb),
                                    "{at}: {a} {ra:?} overlaps {b} {rb:?}"
                                );
                            }
                        }
                        for (r, text) in &layout.texts {
                            // A text's box is exactly its glyphs, and texts side by side keep
                            // a glyph's width apart.
                            assert_eq!(r.x1 - r.x0 + 1, text.chars().count() as i64 * glyph);
                            assert_eq!(r.y1 - r.y0 + 1, glyph);
                            for (other, text2) in &layout.texts {
                                if text != text2 && r.y0 == other.y0 && r.x1 < other.x0 {
                                    assert!(
                                        other.x0 - r.x1 > glyph.min(2 * s),
                                        "{at}: {text:?} and {text2:?} too close"
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// What the strip says, by width: everything where there is room, then less, by priority.
    #[test]
    fn a_narrow_legend_shortens_its_texts_by_priority() {
        let says = |w: u32, h: u32| -> Vec<String> {
            legend_layout(w, h, 0.5, 19, 0.633)
                .texts
                .into_iter()
                .map(|(_, t)| t)
                .collect()
        };
        let full = [
            "0",
            "1",
            "threshold 0.50: double outline",
            "frame 19  0.633 s",
        ];
        assert_eq!(says(640, 360), full);
        assert_eq!(says(1920, 1080), full);
        assert_eq!(
            says(320, 180),
            ["0", "1", "threshold 0.50", "frame 19  0.633 s"]
        );
        assert_eq!(says(640, 1080), ["0", "1", "threshold 0.50", "frame 19"]);
        assert_eq!(says(160, 180), ["0", "1", "frame 19"]);
        assert_eq!(says(96, 180), ["0", "1", "frame 19"]);
        assert_eq!(says(40, 180), ["0", "1", "19"]);
        assert_eq!(says(30, 180), ["19"]);
        assert!(says(8, 180).is_empty());
        // The bar stays while there is room for it; the digits beside it go first.
        assert!(legend_layout(40, 180, 0.5, 19, 0.633).bar.is_some());
        assert!(legend_layout(5, 180, 0.5, 19, 0.633).bar.is_none());
    }

    /// The drawing follows the layout: every pixel of the strip that is not its background lies
    /// in one of the layout's boxes.
    #[test]
    fn the_legend_draws_only_inside_its_layout() {
        for (w, h) in [
            (96, 180),
            (160, 180),
            (320, 180),
            (640, 360),
            (200, 720),
            (13, 90),
        ] {
            let frame = grey_frame(w, h, 19);
            let out = annotate(&frame, &[], 0.5);
            let boxes = legend_boxes(&legend_layout(w, h, 0.5, 19, frame.timestamp_s));
            for y in h..out.height {
                for x in 0..w {
                    let i = ((y * w + x) * 3) as usize;
                    let px = [out.rgb[i], out.rgb[i + 1], out.rgb[i + 2]];
                    let (x, y) = (i64::from(x), i64::from(y));
                    let inside = boxes
                        .iter()
                        .any(|(_, r)| (r.x0..=r.x1).contains(&x) && (r.y0..=r.y1).contains(&y));
                    assert!(px == STRIP || inside, "{w}x{h}: {px:?} at ({x},{y})");
                }
            }
        }
    }

    #[test]
    fn temp_names_keep_the_extension() {
        assert_eq!(
            temp_path(Path::new("a/out.mp4")),
            PathBuf::from(format!("a/.out.partial-{}.mp4", std::process::id()))
        );
    }
}
