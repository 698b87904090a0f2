//! `stream --timeline timeline.png`: one row per track, its importance over time on a time axis
//! shared by all rows, the threshold marked in every row, the rows ordered by peak importance
//! (highest at the top).
//!
//! Drawn with the project's own [`crate::report::draw`] canvas and 8×8 font and written as PNG by
//! `image`, like the annotated frames, rather than with plotters: its bitmap backend is a further
//! crate (plotters-bitmap) and draws no text without a font feature (font-kit with the system's
//! FreeType and fontconfig, or ab_glyph with a TTF file shipped in the repository), and the
//! pixel tests need to know exactly where each row, bar and line lands, which [`Layout`] says.
//!
//! Each row: the track's id, label and peak on the left; on the plot, every scored frame of the
//! track as a bar from the row's floor up to its importance, coloured as the boxes are
//! ([`crate::report::draw::importance_colour`]) and as wide as the time to the next target frame;
//! the threshold as a magenta line across the row. Above the rows: the time axis in seconds (or
//! minutes:seconds past three minutes) with faint grid lines through the rows.

use serde::Serialize;

use crate::report::draw::{importance_colour, Canvas, Rect, GLYPH};
use crate::report::tracks::{by_peak, TrackSummary};

/// Width of the picture.
pub const WIDTH: u32 = 1000;
/// Left edge of the plot (the label column is to its left).
pub const PLOT_X0: i64 = 176;
/// Right edge of the plot, inclusive.
pub const PLOT_X1: i64 = WIDTH as i64 - 12;
/// Height of the time axis above the rows.
pub const AXIS_HEIGHT: u32 = 26;
const BOTTOM: u32 = 6;
/// Row height up to [`TALL_ROWS`] tracks, and beyond.
const ROW_TALL: u32 = 20;
const ROW_SHORT: u32 = 12;
const TALL_ROWS: usize = 60;
/// Rows between the band's edge and the plotted range.
const ROW_PAD: i64 = 2;

/// The threshold's line.
pub const THRESHOLD_COLOUR: [u8; 3] = [200, 0, 200];
const BACKGROUND: [u8; 3] = [255, 255, 255];
const BANDS: [[u8; 3]; 2] = [[246, 246, 246], [232, 233, 238]];
const GRID: [u8; 3] = [205, 205, 205];
const INK: [u8; 3] = [30, 30, 30];

/// Where everything of a timeline is, in pixels.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Layout {
    pub width: u32,
    pub height: u32,
    /// The first row's top.
    pub top: u32,
    pub row_height: u32,
    /// The time at [`PLOT_X0`] and just past [`PLOT_X1`].
    pub t0: f64,
    pub t1: f64,
    /// Track ids, one per row from the top: by peak importance, highest first.
    pub rows: Vec<u64>,
}

impl Layout {
    /// Rows for `summaries` over the times [t0, t1).
    pub fn new(summaries: &[TrackSummary], t0: f64, t1: f64) -> Layout {
        let rows: Vec<u64> = by_peak(summaries).iter().map(|t| t.track_id).collect();
        let row_height = if rows.len() <= TALL_ROWS {
            ROW_TALL
        } else {
            ROW_SHORT
        };
        // An empty timeline keeps one row for its message.
        let height = AXIS_HEIGHT + rows.len().max(1) as u32 * row_height + BOTTOM;
        let (t0, t1) = if t0.is_finite() && t1.is_finite() && t1 > t0 {
            (t0, t1)
        } else {
            let t0 = if t0.is_finite() { t0 } else { 0.0 };
            (t0, t0 + 1.0)
        };
        Layout {
            width: WIDTH,
            height,
            top: AXIS_HEIGHT,
            row_height,
            t0,
            t1,
            rows,
        }
    }

    /// The column of time `t` (may lie outside the plot).
    pub fn x(&self, t: f64) -> i64 {
        let span = (PLOT_X1 + 1 - PLOT_X0) as f64;
        PLOT_X0 + ((t - self.t0) / (self.t1 - self.t0) * span).floor() as i64
    }

    /// The first and last pixel row of row `i`'s band.
    pub fn row_span(&self, i: usize) -> (i64, i64) {
        let y0 = i64::from(self.top) + i as i64 * i64::from(self.row_height);
        (y0, y0 + i64::from(self.row_height) - 1)
    }

    /// The pixel row of `importance` (clamped to [0, 1]) in row `i`: importance 0 at the
    /// plotted range's floor, 1 at its top.
    pub fn y(&self, i: usize, importance: f64) -> i64 {
        let (y0, y1) = self.row_span(i);
        let (top, floor) = (y0 + ROW_PAD, y1 - ROW_PAD);
        let v = if importance.is_nan() {
            0.0
        } else {
            importance.clamp(0.0, 1.0)
        };
        floor - (v * (floor - top) as f64).round() as i64
    }
}

/// The timeline of `summaries` over [t0, t1), `interval_s` being the time each scored frame
/// stands for: an RGB picture and where its parts are.
pub fn draw(
    summaries: &[TrackSummary],
    threshold: f64,
    t0: f64,
    t1: f64,
    interval_s: f64,
) -> (image::RgbImage, Layout) {
    let layout = Layout::new(summaries, t0, t1);
    let mut image =
        image::RgbImage::from_pixel(layout.width, layout.height, image::Rgb(BACKGROUND));
    let (width, height) = (layout.width, layout.height);
    let mut canvas = Canvas {
        width,
        height,
        rgb: &mut image,
    };
    let whole = |y0: i64, y1: i64| Rect {
        x0: 0,
        y0,
        x1: i64::from(width) - 1,
        y1,
    };
    let rows_end = i64::from(height - BOTTOM) - 1;
    for i in 0..layout.rows.len().max(1) {
        let (y0, y1) = layout.row_span(i);
        canvas.fill(whole(y0, y1), BANDS[i % 2]);
    }
    // The axis: ticks and their times, grid lines through the rows.
    let step = tick_step(layout.t1 - layout.t0);
    let mut k = (layout.t0 / step).ceil() as i64;
    let minutes = layout.t1 > 180.0;
    loop {
        let t = k as f64 * step;
        if t >= layout.t1 {
            break;
        }
        let x = layout.x(t);
        canvas.fill(rect(x, i64::from(AXIS_HEIGHT) - 6, x, rows_end), GRID);
        let text = tick_text(t, step, minutes);
        let w = text.len() as i64 * i64::from(GLYPH);
        let tx = (x - w / 2).clamp(PLOT_X0 - 8, i64::from(width) - w - 1);
        canvas.text(tx, 6, &text, INK, 1);
        k += 1;
    }
    canvas.text(
        4,
        6,
        &format!("threshold {threshold:.2}"),
        THRESHOLD_COLOUR,
        1,
    );

    if layout.rows.is_empty() {
        let (y0, _) = layout.row_span(0);
        canvas.text(PLOT_X0, y0 + 6, "no track", INK, 1);
        return (image, layout);
    }
    let threshold_y = |i| layout.y(i, threshold);
    for (i, track) in by_peak(summaries).into_iter().enumerate() {
        let (y0, y1) = layout.row_span(i);
        let floor = y1 - ROW_PAD;
        for p in &track.series {
            let x0 = layout.x(p.time_s()).max(PLOT_X0);
            let x1 = (layout.x(p.time_s() + interval_s) - 1).clamp(x0, PLOT_X1);
            if x0 > PLOT_X1 {
                continue;
            }
            let imp = f64::from(p.importance());
            canvas.fill(
                rect(x0, layout.y(i, imp), x1, floor),
                importance_colour(p.importance()),
            );
        }
        let ty = threshold_y(i);
        canvas.fill(rect(PLOT_X0, ty, PLOT_X1, ty), THRESHOLD_COLOUR);
        // `#12 car` and the peak, vertically centred.
        let ty = y0 + (i64::from(layout.row_height) - i64::from(GLYPH)) / 2;
        let peak = format!("{:.2}", track.peak_importance);
        let peak_x = PLOT_X0 - 8 - peak.len() as i64 * i64::from(GLYPH);
        let room = ((peak_x - 12) / i64::from(GLYPH)).max(0) as usize;
        let name: String = format!("#{} {}", track.track_id, track.label)
            .chars()
            .take(room)
            .collect();
        canvas.text(4, ty, &name, INK, 1);
        canvas.text(peak_x, ty, &peak, INK, 1);
    }
    (image, layout)
}

fn rect(x0: i64, y0: i64, x1: i64, y1: i64) -> Rect {
    Rect { x0, y0, x1, y1 }
}

/// The axis' step for a span of `span` seconds: the smallest of 0.1, 0.2, 0.5, 1, 2, 5, 10, 15,
/// 30 s, 1, 2, 5, 10, 15, 30, 60 min that leaves at most 10 ticks.
fn tick_step(span: f64) -> f64 {
    const STEPS: [f64; 16] = [
        0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 15.0, 30.0, 60.0, 120.0, 300.0, 600.0, 900.0, 1800.0,
        3600.0,
    ];
    STEPS
        .into_iter()
        .find(|s| span / s <= 10.0)
        .unwrap_or_else(|| (span / 10.0 / 3600.0).ceil() * 3600.0)
}

fn tick_text(t: f64, step: f64, minutes: bool) -> String {
    if minutes {
        let s = t.round() as i64;
        format!("{}:{:02}", s / 60, s % 60)
    } else if step < 1.0 {
        format!("{t:.1} s")
    } else {
        format!("{t:.0} s")
    }
}

/// The picture as PNG bytes (best compression: the timeline is mostly flat colour).
pub fn png(image: &image::RgbImage) -> Result<Vec<u8>, image::ImageError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let mut bytes = Vec::new();
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Best, FilterType::Adaptive)
        .write_image(
            image.as_raw(),
            image.width(),
            image.height(),
            image::ExtendedColorType::Rgb8,
        )?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tracks::{Seen, Tracks};

    fn px(image: &image::RgbImage, x: i64, y: i64) -> [u8; 3] {
        image.get_pixel(x as u32, y as u32).0
    }

    /// Three tracks whose peaks (0.9, 0.6, 0.3) come in another order than their ids.
    fn three() -> Tracks {
        let mut tracks = Tracks::new(0.5, 1.0);
        let o = |track_id, importance| Seen {
            track_id,
            label: "car",
            importance,
            box_norm: [0.0; 4],
        };
        for t in 0..10u64 {
            let mut seen = vec![o(1, 0.3)];
            if t >= 2 {
                seen.push(o(2, if t == 5 { 0.9 } else { 0.2 }));
            }
            if t < 6 {
                seen.push(o(3, if t == 1 { 0.6 } else { 0.1 }));
            }
            tracks.push(t, t as f64, seen);
        }
        tracks
    }

    #[test]
    fn one_row_per_track_by_peak_with_the_threshold() {
        let tracks = three();
        let s = tracks.summaries();
        let (image, layout) = draw(&s, 0.5, 0.0, 10.0, 1.0);
        assert_eq!(layout.rows, [2, 3, 1]);
        assert_eq!(
            image.height(),
            AXIS_HEIGHT + 3 * layout.row_height + BOTTOM,
            "one row per track"
        );
        // Each track's peak bar is in its own row: track 2's at 5 s reaches 0.9 in row 0, track
        // 3's at 1 s 0.6 in row 1; track 1 never passes 0.3 in row 2.
        let mid = |t: f64| layout.x(t) + 20;
        for (row, t, peak) in [(0, 5.0, 0.9f32), (1, 1.0, 0.6), (2, 3.0, 0.3)] {
            let peak = f64::from(peak);
            let y = layout.y(row, peak);
            let c = px(&image, mid(t), y);
            assert_eq!(
                c,
                importance_colour(peak as f32),
                "row {row}: the bar at {t} s"
            );
            // Above the peak: the band (no bar of any track).
            let above = layout.y(row, peak) - 1;
            assert_eq!(px(&image, mid(t), above), BANDS[row % 2], "row {row}");
        }
        // Outside a track's frames its row is empty: track 3 ends at 5 s, track 2 starts at 2 s.
        assert_eq!(px(&image, mid(7.0), layout.y(1, 0.0)), BANDS[1]);
        assert_eq!(px(&image, mid(0.0), layout.y(0, 0.0)), BANDS[0]);
        // The threshold across every row, over the bars too, and nowhere else in the row.
        for row in 0..3 {
            let y = layout.y(row, 0.5);
            for x in [PLOT_X0, mid(5.0), PLOT_X1] {
                assert_eq!(px(&image, x, y), THRESHOLD_COLOUR, "row {row} x {x}");
            }
            for dy in [-2, 2] {
                assert_ne!(px(&image, PLOT_X1 - 3, y + dy), THRESHOLD_COLOUR);
            }
        }
        // Label text in the label column of every row.
        for row in 0..3 {
            let (y0, y1) = layout.row_span(row);
            let inked = (y0..=y1).any(|y| (4..60).any(|x| px(&image, x, y) == INK));
            assert!(inked, "row {row} has its label");
        }
        let bytes = png(&image).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    }

    #[test]
    fn many_tracks_get_short_rows_and_none_a_message() {
        let mut tracks = Tracks::new(0.5, 1.0);
        for id in 0..100u64 {
            tracks.push(
                id,
                id as f64,
                [Seen {
                    track_id: id + 1,
                    label: "car",
                    importance: (id as f32) / 100.0,
                    box_norm: [0.0; 4],
                }],
            );
        }
        let (image, layout) = draw(&tracks.summaries(), 0.5, 0.0, 100.0, 1.0);
        assert_eq!(layout.row_height, ROW_SHORT);
        assert_eq!(layout.rows[0], 100);
        assert_eq!(image.height(), AXIS_HEIGHT + 100 * ROW_SHORT + BOTTOM);
        let (image, layout) = draw(&[], 0.5, 0.0, 0.0, 1.0);
        assert!(layout.rows.is_empty());
        assert_eq!(image.height(), AXIS_HEIGHT + ROW_TALL + BOTTOM);
    }

    #[test]
    fn ticks() {
        assert_eq!(tick_step(1.5), 0.2);
        assert_eq!(tick_step(10.0), 1.0);
        assert_eq!(tick_step(600.0), 60.0);
        assert_eq!(tick_text(90.0, 60.0, true), "1:30");
        assert_eq!(tick_text(0.4, 0.2, false), "0.4 s");
    }
}
