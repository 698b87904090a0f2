//! Frames to the importance model's `clip` input: bilinear resize to H×W, scale to [-1,1],
//! pack as `[1, 3, T, H, W]` (docs/architecture.md, "Resize").
//!
//! The resize is written out here rather than taken from the `image` crate because that crate's
//! Triangle filter antialiases when it shrinks, and the contract is plain half-pixel-centre
//! bilinear, as torch's `interpolate(mode="bilinear", align_corners=False)` computes it.

use ndarray::{Array3, Array5};

use crate::error::{Error, Result};
use crate::video::{RgbView, Window};

/// The two source samples and weights behind one output coordinate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tap {
    pub i0: usize,
    pub i1: usize,
    pub w0: f32,
    pub w1: f32,
}

/// The taps of a half-pixel-centre linear resize from `in_len` to `out_len` samples.
///
/// Follows torch's CPU kernel step by step, in f32: `scale = in/out`,
/// `src = max(scale·(dst+0.5) − 0.5, 0)`, `i0 = ⌊src⌋`, `i1 = min(i0+1, in−1)`,
/// `w1 = src − i0`, `w0 = 1 − w1`.
pub fn taps(in_len: usize, out_len: usize) -> Vec<Tap> {
    let scale = in_len as f32 / out_len as f32;
    let last = in_len.saturating_sub(1);
    (0..out_len)
        .map(|dst| {
            let src = (scale * (dst as f32 + 0.5) - 0.5).max(0.0);
            // Truncation is floor here since src ≥ 0; the min guards rounding at the far edge.
            let i0 = (src as usize).min(last);
            let w1 = src - i0 as f32;
            Tap {
                i0,
                i1: (i0 + 1).min(last),
                w0: 1.0 - w1,
                w1,
            }
        })
        .collect()
}

/// Resize an interleaved 8-bit image (`in_h × in_w × channels`) to `out_h × out_w × channels`
/// in f32, without rounding back to 8 bits. Separable: rows first, then columns, the order in
/// which torch combines the four neighbours.
pub fn resize_bilinear(
    src: &[u8],
    in_w: usize,
    in_h: usize,
    channels: usize,
    out_w: usize,
    out_h: usize,
) -> Vec<f32> {
    let xt = taps(in_w, out_w);
    let yt = taps(in_h, out_h);
    let row_len = out_w * channels;
    // Horizontal pass over the source rows the vertical taps use (all of them, unless shrinking
    // by more than 2).
    let mut needed = vec![false; in_h];
    for t in &yt {
        needed[t.i0] = true;
        needed[t.i1] = true;
    }
    let mut rows = vec![0f32; in_h * row_len];
    for y in (0..in_h).filter(|&y| needed[y]) {
        let line = &src[y * in_w * channels..(y + 1) * in_w * channels];
        let out = &mut rows[y * row_len..(y + 1) * row_len];
        for (x, t) in xt.iter().enumerate() {
            for c in 0..channels {
                let a = f32::from(line[t.i0 * channels + c]);
                let b = f32::from(line[t.i1 * channels + c]);
                out[x * channels + c] = t.w0 * a + t.w1 * b;
            }
        }
    }
    let mut dst = vec![0f32; out_h * row_len];
    for (y, t) in yt.iter().enumerate() {
        let r0 = &rows[t.i0 * row_len..(t.i0 + 1) * row_len];
        let r1 = &rows[t.i1 * row_len..(t.i1 + 1) * row_len];
        for ((d, a), b) in dst[y * row_len..(y + 1) * row_len]
            .iter_mut()
            .zip(r0)
            .zip(r1)
        {
            *d = t.w0 * a + t.w1 * b;
        }
    }
    dst
}

/// 8-bit value (after resizing, so possibly fractional) to the model's range [-1, 1].
#[inline]
pub fn scale_unit(v: f32) -> f32 {
    v / 127.5 - 1.0
}

/// The window's frames, resized to `h × w`, scaled to [-1,1], as `[1, 3, T, h, w]` RGB.
///
/// The same arithmetic as [`resize_bilinear`] followed by [`scale_unit`], in the same order (so
/// the values are bit-identical), but written straight into the tensor's planes: the horizontal
/// pass splits the channels into planar rows, so that the vertical pass and the scaling run over
/// contiguous rows the compiler vectorises, with no interleaved intermediate image.
pub fn pack_clip(window: &Window, h: usize, w: usize) -> Result<Array5<f32>> {
    let t_len = window.frames.len();
    let mut clip = Array5::<f32>::zeros((1, 3, t_len, h, w));
    let data = clip
        .as_slice_mut()
        .ok_or_else(|| Error::Internal("a fresh tensor is not contiguous".into()))?;
    let plane = h * w;
    let mut resizer: Option<Resizer> = None;
    for (t, frame) in window.frames.iter().enumerate() {
        let (fw, fh) = (frame.width as usize, frame.height as usize);
        if fw == 0 || fh == 0 || frame.rgb.len() != fw * fh * 3 {
            return Err(Error::Internal(format!(
                "frame {} is {fw}×{fh} with {} bytes",
                frame.index,
                frame.rgb.len()
            )));
        }
        let resizer = match &mut resizer {
            Some(r) if r.in_w == fw && r.in_h == fh => r,
            slot => slot.insert(Resizer::new(fw, fh, w, h)),
        };
        resizer.rows(&frame.view());
        // Planes of [1, 3, T, h, w]: channel c of frame t starts at (c·T + t)·h·w.
        for c in 0..3 {
            let at = (c * t_len + t) * plane;
            resizer.columns(c, &mut data[at..at + plane], scale_unit);
        }
    }
    Ok(clip)
}

/// One RGB frame resized to `h × w` with the same bilinear as [`pack_clip`], as `[3, h, w]` with
/// value = pixel / 255: the detector's `image` at its working size. The same arithmetic as the
/// detectors' own resize inside their graphs (which gets pixel / 255 at the frame's size), up to
/// where the division by 255 falls.
pub fn resize_image(frame: RgbView<'_>, h: usize, w: usize) -> Result<Array3<f32>> {
    let (fw, fh) = (frame.width as usize, frame.height as usize);
    if fw == 0 || fh == 0 || w == 0 || h == 0 || !frame.is_complete() {
        return Err(Error::Internal(format!(
            "frame {} is {fw}×{fh} with {} bytes {} apart, to be resized to {w}×{h}",
            frame.index,
            frame.rgb.len(),
            frame.stride
        )));
    }
    let mut resizer = Resizer::new(fw, fh, w, h);
    resizer.rows(&frame);
    image(h, w, |data| {
        for (c, plane) in data.chunks_exact_mut(h * w).enumerate() {
            resizer.columns(c, plane, |v| v / 255.0);
        }
    })
}

/// A `[3, h, w]` tensor whose planes `fill` writes (given them as one slice, R then G then B).
pub fn image(h: usize, w: usize, fill: impl FnOnce(&mut [f32])) -> Result<Array3<f32>> {
    let mut image = Array3::<f32>::zeros((3, h, w));
    let data = image
        .as_slice_mut()
        .ok_or_else(|| Error::Internal("a fresh tensor is not contiguous".into()))?;
    fill(data);
    Ok(image)
}

/// Taps and scratch rows of an RGB resize, kept while the frame size stays the same.
struct Resizer {
    in_w: usize,
    in_h: usize,
    out_w: usize,
    xt: Vec<Tap>,
    yt: Vec<Tap>,
    /// The source rows some vertical tap reads.
    needed: Vec<bool>,
    /// Horizontally resized source rows, one plane per channel: `[c][y · out_w + x]`.
    rows: [Vec<f32>; 3],
}

impl Resizer {
    fn new(in_w: usize, in_h: usize, out_w: usize, out_h: usize) -> Resizer {
        let yt = taps(in_h, out_h);
        let mut needed = vec![false; in_h];
        for t in &yt {
            needed[t.i0] = true;
            needed[t.i1] = true;
        }
        let rows = std::array::from_fn(|_| vec![0f32; in_h * out_w]);
        Resizer {
            in_w,
            in_h,
            out_w,
            xt: taps(in_w, out_w),
            yt,
            needed,
            rows,
        }
    }

    /// Horizontal pass over the needed rows of an interleaved RGB image (complete, `in_w ×
    /// in_h`).
    fn rows(&mut self, image: &RgbView<'_>) {
        let out_w = self.out_w;
        let [r, g, b] = &mut self.rows;
        let lines = (0..self.in_h).map(|y| image.row(y));
        let planar = r
            .chunks_exact_mut(out_w)
            .zip(g.chunks_exact_mut(out_w))
            .zip(b.chunks_exact_mut(out_w));
        for ((line, ((r, g), b)), &needed) in lines.zip(planar).zip(&self.needed) {
            if !needed {
                continue;
            }
            for ((t, r), (g, b)) in self.xt.iter().zip(r).zip(g.iter_mut().zip(b)) {
                let (p, q) = (&line[t.i0 * 3..t.i0 * 3 + 3], &line[t.i1 * 3..t.i1 * 3 + 3]);
                *r = t.w0 * f32::from(p[0]) + t.w1 * f32::from(q[0]);
                *g = t.w0 * f32::from(p[1]) + t.w1 * f32::from(q[1]);
                *b = t.w0 * f32::from(p[2]) + t.w1 * f32::from(q[2]);
            }
        }
    }

    /// Vertical pass and scaling (`scale`) of channel `c` into an `out_h × out_w` plane.
    fn columns(&self, c: usize, plane: &mut [f32], scale: impl Fn(f32) -> f32) {
        let w = self.out_w;
        let rows = &self.rows[c];
        for (t, out) in self.yt.iter().zip(plane.chunks_exact_mut(w)) {
            let r0 = &rows[t.i0 * w..(t.i0 + 1) * w];
            let r1 = &rows[t.i1 * w..(t.i1 + 1) * w];
            for ((d, a), b) in out.iter_mut().zip(r0).zip(r1) {
                *d = scale(t.w0 * a + t.w1 * b);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::video::Frame;

    fn gray(values: &[u8]) -> Vec<u8> {
        values.to_vec()
    }

    fn close(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4)
    }

    #[test]
    fn upscale_2x2_to_4x4_by_hand() {
        // Source           (0 100)     Per axis the taps are: p0, 0.75p0+0.25p1, 0.25p0+0.75p1, p1.
        //                  (200 40)
        let src = gray(&[0, 100, 200, 40]);
        let out = resize_bilinear(&src, 2, 2, 1, 4, 4);
        let row0 = [0.0, 25.0, 75.0, 100.0];
        let row3 = [200.0, 160.0, 80.0, 40.0];
        let mix = |a: f32, b: f32, wa: f32| wa * a + (1.0 - wa) * b;
        let row1: Vec<f32> = (0..4).map(|i| mix(row0[i], row3[i], 0.75)).collect();
        let row2: Vec<f32> = (0..4).map(|i| mix(row0[i], row3[i], 0.25)).collect();
        assert!(close(&out[0..4], &row0), "{:?}", &out[0..4]);
        assert!(close(&out[4..8], &row1), "{:?}", &out[4..8]);
        assert!(close(&out[8..12], &row2), "{:?}", &out[8..12]);
        assert!(close(&out[12..16], &row3), "{:?}", &out[12..16]);
        // Row 1 by hand: 0.75·(0,25,75,100) + 0.25·(200,160,80,40) = (50, 58.75, 76.25, 85).
        assert!(close(&out[4..8], &[50.0, 58.75, 76.25, 85.0]));
    }

    #[test]
    fn downscale_by_two_averages_2x2_blocks_without_antialiasing() {
        let (w, h) = (6, 4);
        let src: Vec<u8> = (0..w * h).map(|i| ((i * 37) % 251) as u8).collect();
        let out = resize_bilinear(&src, w, h, 1, w / 2, h / 2);
        for y in 0..h / 2 {
            for x in 0..w / 2 {
                let at = |yy: usize, xx: usize| f32::from(src[yy * w + xx]);
                let mean = (at(2 * y, 2 * x)
                    + at(2 * y, 2 * x + 1)
                    + at(2 * y + 1, 2 * x)
                    + at(2 * y + 1, 2 * x + 1))
                    / 4.0;
                assert!((out[y * (w / 2) + x] - mean).abs() < 1e-4, "({x},{y})");
            }
        }
    }

    #[test]
    fn same_size_is_identity() {
        let src: Vec<u8> = (0..5 * 3 * 3).map(|i| (i * 7) as u8).collect();
        let out = resize_bilinear(&src, 5, 3, 3, 5, 3);
        let want: Vec<f32> = src.iter().map(|&v| f32::from(v)).collect();
        assert_eq!(out, want);
    }

    #[test]
    fn taps_clamp_at_both_edges() {
        let t = taps(4, 8);
        assert_eq!((t[0].i0, t[0].i1, t[0].w1), (0, 1, 0.0)); // src -0.25 clamped to 0
        let last = t[7]; // src = 3.25: both neighbours are the edge sample
        assert_eq!((last.i0, last.i1), (3, 3));
        // Shrinking 640 → 96 (the tiny model's width) stays in range.
        assert!(taps(640, 96).iter().all(|t| t.i1 < 640));
        assert!(taps(1, 5).iter().all(|t| t.i0 == 0 && t.i1 == 0));
    }

    #[test]
    fn scales_to_unit_range() {
        assert_eq!(scale_unit(0.0), -1.0);
        assert_eq!(scale_unit(255.0), 1.0);
        assert_eq!(scale_unit(127.5), 0.0);
    }

    #[test]
    fn packing_equals_resize_then_scale_bit_for_bit() {
        // Odd sizes, shrinking and enlarging, and a second frame size part-way through.
        let frame = |index: u64, w: u32, h: u32| Frame {
            index,
            timestamp_s: 0.0,
            width: w,
            height: h,
            rgb: (0..w * h * 3)
                .map(|i| ((i as u64 * 2654435761 + index) >> 7) as u8)
                .collect(),
        };
        // Sizes that change both sides, only the height, only the width, or stay.
        let cases = [
            (20, 9, [(37, 23), (37, 23), (11, 5)]),
            (20, 9, [(37, 23), (37, 17), (29, 17)]),
            (7, 13, [(5, 3); 3]),
        ];
        for (w, h, sizes) in cases {
            let frames: Vec<Frame> = sizes
                .iter()
                .enumerate()
                .map(|(i, &(fw, fh))| frame(i as u64, fw, fh))
                .collect();
            let window = Window {
                frames: frames.clone(),
                first_index: 0,
                padded: false,
            };
            let clip = pack_clip(&window, h, w).unwrap();
            for (t, f) in frames.iter().enumerate() {
                let resized = resize_bilinear(&f.rgb, f.width as usize, f.height as usize, 3, w, h);
                for y in 0..h {
                    for x in 0..w {
                        for c in 0..3 {
                            let want = scale_unit(resized[(y * w + x) * 3 + c]);
                            assert_eq!(clip[[0, c, t, y, x]].to_bits(), want.to_bits());
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_detector_image_is_the_same_resize_over_255() {
        let frame = Frame {
            index: 0,
            timestamp_s: 0.0,
            width: 37,
            height: 23,
            rgb: (0..37 * 23 * 3)
                .map(|i| ((i * 2654435761u64 as usize) >> 7) as u8)
                .collect(),
        };
        let image = resize_image(frame.view(), 9, 20).unwrap();
        assert_eq!(image.shape(), &[3, 9, 20]);
        let resized = resize_bilinear(&frame.rgb, 37, 23, 3, 20, 9);
        for y in 0..9 {
            for x in 0..20 {
                for c in 0..3 {
                    let want = resized[(y * 20 + x) * 3 + c] / 255.0;
                    assert_eq!(image[[c, y, x]].to_bits(), want.to_bits(), "c{c} ({x},{y})");
                }
            }
        }
        let short = Frame {
            rgb: vec![0; 5],
            ..frame
        };
        assert!(resize_image(short.view(), 9, 20).is_err());
    }

    #[test]
    fn packs_rgb_planes_in_time_order() {
        // Two 2×1 frames; each pixel's channels are distinct so the layout is visible.
        let frame = |index: u64, base: u8| Frame {
            index,
            timestamp_s: index as f64 / 30.0,
            width: 2,
            height: 1,
            rgb: vec![base, base + 1, base + 2, base + 3, base + 4, base + 5],
        };
        let window = Window {
            frames: vec![frame(0, 0), frame(1, 100)],
            first_index: 0,
            padded: false,
        };
        let clip = pack_clip(&window, 1, 2).unwrap();
        assert_eq!(clip.shape(), &[1, 3, 2, 1, 2]);
        for t in 0..2 {
            let base = if t == 0 { 0.0 } else { 100.0 };
            for c in 0..3 {
                for x in 0..2 {
                    let want = scale_unit(base + (x * 3 + c) as f32);
                    assert_eq!(clip[[0, c, t, 0, x]], want, "c{c} t{t} x{x}");
                }
            }
        }
        let bad = Window {
            frames: vec![Frame {
                rgb: vec![1, 2],
                ..frame(0, 0)
            }],
            first_index: 0,
            padded: false,
        };
        assert!(pack_clip(&bad, 1, 2).is_err());
        // A frame without width or without height is refused, even with as many bytes as it says.
        for (width, height) in [(0, 1), (2, 0)] {
            let empty = Window {
                frames: vec![Frame {
                    width,
                    height,
                    rgb: Vec::new(),
                    ..frame(0, 0)
                }],
                first_index: 0,
                padded: false,
            };
            assert!(pack_clip(&empty, 1, 2).is_err(), "{width}×{height}");
        }
    }
}
