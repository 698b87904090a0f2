//! `stream --report report.html`: one self-contained page for a person reviewing a drive. No
//! network and no server: the timeline and the key frames are inline `data:` URIs, the CSS and
//! the script are in the page.
//!
//! The page holds the timeline ([`crate::report::timeline`]); a table of the tracks ordered by
//! peak (id, label, first and last time, peak and when, time at or above the threshold); and,
//! for a track clicked in the table or on its timeline row, its key frames: the frame at its
//! peak and, where the track was seen then, the frames [`KeyFrames::gap_s`] before and after it,
//! each drawn by [`crate::report::draw::annotate`] on a downscaled copy of the frame (about
//! [`THUMB_WIDTH`] pixels wide, JPEG) with the track's box outlined by the page.
//!
//! Bounds, so that a long drive keeps a small page and a small memory while streaming:
//! [`KEY_FRAMES_PER_TRACK`] frames for each of at most [`MAX_FRAMED_TRACKS`] tracks, those of
//! highest peak (the important ones, peak at or above the threshold, first); a frame shared by
//! several tracks is stored once. While streaming, [`KeyFrames`] holds the downscaled frames of
//! the last 2 × gap seconds and the key frames of the tracks it keeps, nothing else.

use std::collections::{HashMap, VecDeque};
use std::fmt::Write as _;
use std::sync::Arc;

use serde::Serialize;

use crate::report::draw;
use crate::report::json::Object;
use crate::report::timeline::Layout;
use crate::report::tracks::{by_peak, Seen, TrackSummary};
use crate::video::Frame;

/// Key frames are downscaled by a whole factor to about this width.
pub const THUMB_WIDTH: u32 = 320;
/// Key frames of one track: before, at and after its peak.
pub const KEY_FRAMES_PER_TRACK: usize = 3;
/// Tracks with key frames: those of highest peak (so the important ones first; in a drive where
/// nothing reached the threshold, still the most important ones).
pub const MAX_FRAMED_TRACKS: usize = 30;
/// Key frames' JPEG quality.
pub const JPEG_QUALITY: u8 = 80;
/// The least time between a track's peak and the frames before and after it.
pub const MIN_GAP_S: f64 = 0.5;

/// A scored frame, downscaled, with its objects' boxes scaled to it.
#[derive(Debug)]
struct Small {
    frame: Frame,
    objects: Vec<Object>,
}

struct Recent {
    small: Arc<Small>,
    /// (track id, box_norm, importance) of the frame's objects.
    seen: Vec<(u64, [f32; 4], f32)>,
}

#[derive(Debug, Clone)]
struct Shot {
    small: Arc<Small>,
    box_norm: [f32; 4],
    importance: f32,
}

#[derive(Debug, Clone)]
struct Framed {
    peak: f32,
    before: Option<Shot>,
    at: Shot,
    after: Option<Shot>,
    /// The time from which the next frame the track is seen in becomes `after`.
    after_due: Option<f64>,
}

/// The key frames of a stream's most important tracks, fed every scored frame.
pub struct KeyFrames {
    gap_s: f64,
    recent: VecDeque<Recent>,
    /// The highest importance so far of every track.
    peaks: HashMap<u64, f32>,
    framed: HashMap<u64, Framed>,
}

impl KeyFrames {
    /// `interval_s`: the time between target frames (the gap between a peak and the frames
    /// around it is the larger of it and [`MIN_GAP_S`]).
    pub fn new(interval_s: f64) -> KeyFrames {
        KeyFrames {
            gap_s: if interval_s.is_finite() {
                interval_s.max(MIN_GAP_S)
            } else {
                MIN_GAP_S
            },
            recent: VecDeque::new(),
            peaks: HashMap::new(),
            framed: HashMap::new(),
        }
    }

    pub fn gap_s(&self) -> f64 {
        self.gap_s
    }

    /// Tracks that have key frames now.
    pub fn framed_tracks(&self) -> usize {
        self.framed.len()
    }

    /// Downscaled frames held now (the recent ones and the key frames, each counted once).
    pub fn frames_held(&self) -> usize {
        let mut held: Vec<*const Small> =
            self.recent.iter().map(|r| Arc::as_ptr(&r.small)).collect();
        for f in self.framed.values() {
            held.extend(f.shots().map(|s| Arc::as_ptr(&s.small)));
        }
        held.sort();
        held.dedup();
        held.len()
    }

    /// The next scored frame (the whole frame, not yet drawn on), its report's objects and the
    /// same objects as the summaries see them (with their track ids).
    pub fn push(&mut self, frame: &Frame, objects: &[Object], seen: &[Seen<'_>]) {
        let t = frame.timestamp_s;
        let small = Arc::new(shrink(frame, objects));
        let shot = |s: &Seen<'_>| Shot {
            small: Arc::clone(&small),
            box_norm: s.box_norm,
            importance: s.importance,
        };
        for s in seen {
            if let Some(f) = self.framed.get_mut(&s.track_id) {
                if f.after_due.is_some_and(|due| t >= due - 1e-9) {
                    f.after = Some(shot(s));
                    f.after_due = None;
                }
            }
        }
        for s in seen {
            let previous = self.peaks.get(&s.track_id).copied();
            if previous.is_some_and(|p| s.importance <= p) {
                continue;
            }
            self.peaks.insert(s.track_id, s.importance);
            if !self.framed.contains_key(&s.track_id) && self.framed.len() >= MAX_FRAMED_TRACKS {
                // Make room by the track of lowest peak (of highest id among equals), if it is
                // below this one.
                let lowest = self
                    .framed
                    .iter()
                    .min_by(|a, b| a.1.peak.total_cmp(&b.1.peak).then(b.0.cmp(a.0)))
                    .map(|(&id, f)| (id, f.peak));
                match lowest {
                    Some((id, peak)) if peak < s.importance => {
                        self.framed.remove(&id);
                    }
                    _ => continue,
                }
            }
            let before = self
                .recent
                .iter()
                .rev()
                .filter(|r| r.small.frame.timestamp_s <= t - self.gap_s + 1e-9)
                .find_map(|r| {
                    let (_, box_norm, importance) =
                        r.seen.iter().find(|(id, _, _)| *id == s.track_id)?;
                    Some(Shot {
                        small: Arc::clone(&r.small),
                        box_norm: *box_norm,
                        importance: *importance,
                    })
                });
            self.framed.insert(
                s.track_id,
                Framed {
                    peak: s.importance,
                    before,
                    at: shot(s),
                    after: None,
                    after_due: Some(t + self.gap_s),
                },
            );
        }
        while self
            .recent
            .front()
            .is_some_and(|r| r.small.frame.timestamp_s < t - 2.0 * self.gap_s - 1e-9)
        {
            self.recent.pop_front();
        }
        self.recent.push_back(Recent {
            seen: seen
                .iter()
                .map(|s| (s.track_id, s.box_norm, s.importance))
                .collect(),
            small,
        });
    }

    /// The kept key frames, drawn and encoded: each frame once, and which tracks show which.
    pub fn finish(&self, threshold: f64) -> Result<Shots, image::ImageError> {
        let mut images: Vec<(u64, String)> = Vec::new();
        let mut index_of: HashMap<*const Small, String> = HashMap::new();
        let mut tracks = HashMap::new();
        let mut ids: Vec<&u64> = self.framed.keys().collect();
        ids.sort();
        for id in ids {
            let Some(framed) = self.framed.get(id) else {
                continue;
            };
            let mut shots = Vec::new();
            for (role, shot) in [
                ("before", framed.before.as_ref()),
                ("peak", Some(&framed.at)),
                ("after", framed.after.as_ref()),
            ] {
                let Some(shot) = shot else { continue };
                let key = Arc::as_ptr(&shot.small);
                let name = match index_of.get(&key) {
                    Some(name) => name.clone(),
                    None => {
                        let name = format!("f{}", shot.small.frame.index);
                        let picture =
                            draw::annotate(&shot.small.frame, &shot.small.objects, threshold);
                        images.push((shot.small.frame.index, data_uri(&jpeg(&picture)?)));
                        index_of.insert(key, name.clone());
                        name
                    }
                };
                let (w, h) = (shot.small.frame.width, shot.small.frame.height);
                let total = f64::from(h + draw::legend_height(h));
                let b = shot.box_norm.map(f64::from);
                let pct = |v: f64| (v * 1000.0).round() / 10.0;
                shots.push(ShotInfo {
                    role,
                    image: name,
                    frame: shot.small.frame.index,
                    time_s: shot.small.frame.timestamp_s,
                    importance: shot.importance,
                    // left, top, width, height in % of the picture (the legend strip below the
                    // frame included).
                    mark: [
                        pct(b[0]),
                        pct(b[1] * f64::from(h) / total),
                        pct(b[2] - b[0]),
                        pct((b[3] - b[1]) * f64::from(h) / total),
                    ],
                    size: [w, h + draw::legend_height(h)],
                });
            }
            tracks.insert(*id, shots);
        }
        images.sort_by_key(|(index, _)| *index);
        Ok(Shots {
            images: images
                .into_iter()
                .map(|(index, uri)| (format!("f{index}"), uri))
                .collect(),
            tracks,
        })
    }
}

impl Framed {
    fn shots(&self) -> impl Iterator<Item = &Shot> {
        self.before
            .iter()
            .chain(std::iter::once(&self.at))
            .chain(self.after.iter())
    }
}

/// The key frames for the page: `images` by name, and each framed track's shots.
#[derive(Debug, Clone, Default)]
pub struct Shots {
    pub images: Vec<(String, String)>,
    pub tracks: HashMap<u64, Vec<ShotInfo>>,
}

/// One key frame of a track.
#[derive(Debug, Clone, Serialize)]
pub struct ShotInfo {
    /// `before`, `peak` or `after`.
    pub role: &'static str,
    /// The name of its picture in [`Shots::images`].
    pub image: String,
    pub frame: u64,
    pub time_s: f64,
    pub importance: f32,
    /// The track's box: left, top, width, height in % of the picture.
    pub mark: [f64; 4],
    /// The picture's width and height.
    pub size: [u32; 2],
}

/// The downscale factor for a frame `width` wide: the whole number that brings it nearest to
/// [`THUMB_WIDTH`], at least 1.
fn factor(width: u32) -> u32 {
    ((f64::from(width) / f64::from(THUMB_WIDTH)).round() as u32).max(1)
}

/// `frame` shrunk by [`factor`] (each pixel the mean of a k×k block; the last partial blocks
/// dropped) and `objects` with their boxes scaled to it.
fn shrink(frame: &Frame, objects: &[Object]) -> Small {
    let k = factor(frame.width);
    let (w, h) = ((frame.width / k).max(1), (frame.height / k).max(1));
    let row = frame.width as usize * 3;
    let whole = frame.rgb.len() >= row * frame.height as usize;
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    if whole && frame.width >= k && frame.height >= k {
        let (k, n) = (k as usize, k * k);
        let mut sums = vec![0u32; w as usize * 3];
        for y in 0..h as usize {
            sums.iter_mut().for_each(|s| *s = 0);
            for src in frame.rgb[y * k * row..].chunks_exact(row).take(k) {
                for (x, sum) in sums.chunks_exact_mut(3).enumerate() {
                    for px in src[x * k * 3..(x + 1) * k * 3].chunks_exact(3) {
                        for c in 0..3 {
                            sum[c] += u32::from(px[c]);
                        }
                    }
                }
            }
            let out = &mut rgb[y * w as usize * 3..(y + 1) * w as usize * 3];
            for (o, s) in out.iter_mut().zip(&sums) {
                *o = ((s + n / 2) / n) as u8;
            }
        }
    }
    let scale = 1.0 / k as f32;
    let objects = objects
        .iter()
        .map(|o| {
            let mut o = o.clone();
            o.box_px = o.box_px.map(|v| v * scale);
            o
        })
        .collect();
    Small {
        frame: Frame {
            index: frame.index,
            timestamp_s: frame.timestamp_s,
            width: w,
            height: h,
            rgb,
        },
        objects,
    }
}

fn jpeg(picture: &Frame) -> Result<Vec<u8>, image::ImageError> {
    use image::ImageEncoder;
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, JPEG_QUALITY).write_image(
        &picture.rgb,
        picture.width,
        picture.height,
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(bytes)
}

fn data_uri(jpeg: &[u8]) -> String {
    format!("data:image/jpeg;base64,{}", base64(jpeg))
}

/// Standard base64 with padding (RFC 4648).
pub fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(char::from(ABC[(n >> (18 - 6 * i) & 63) as usize]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// What the page shows.
pub struct Page<'a> {
    pub clip: &'a str,
    pub threshold: f64,
    pub frames_scored: u64,
    pub time_range: Option<(f64, f64)>,
    pub summaries: &'a [TrackSummary],
    /// The timeline as PNG, and where its rows are.
    pub timeline_png: &'a [u8],
    pub layout: &'a Layout,
    pub shots: &'a Shots,
}

#[derive(Serialize)]
struct PageTrack<'a> {
    id: u64,
    label: &'a str,
    first_frame: u64,
    first_time_s: f64,
    last_frame: u64,
    last_time_s: f64,
    peak: f32,
    peak_frame: u64,
    peak_time_s: f64,
    important: bool,
    above_s: f64,
    frames: &'a [ShotInfo],
}

#[derive(Serialize)]
struct PageData<'a> {
    clip: &'a str,
    threshold: f64,
    layout: &'a Layout,
    tracks: Vec<PageTrack<'a>>,
    images: HashMap<&'a str, &'a str>,
}

const STYLE: &str = r#"
body { font: 14px/1.4 system-ui, sans-serif; margin: 16px 24px; color: #1e1e1e; background: #fafafa; }
h1 { font-size: 20px; margin: 0 0 4px; } h2 { font-size: 16px; margin: 16px 0 6px; }
.meta { color: #555; margin: 0 0 12px; }
#timeline { display: block; max-width: 100%; border: 1px solid #ccc; cursor: pointer; background: #fff; }
table { border-collapse: collapse; margin-top: 8px; }
th, td { padding: 2px 10px; text-align: right; border-bottom: 1px solid #e2e2e2; }
th:nth-child(2), td:nth-child(2) { text-align: left; }
tr.track { cursor: pointer; } tr.track:hover { background: #eef3ff; }
tr.track.selected { background: #d8e4ff; } tr.track:focus { outline: 2px solid #4a78e0; }
td.imp { color: #b3005a; font-weight: 600; }
#frames { margin-top: 12px; } #frames[hidden] { display: none; }
.shots { display: flex; flex-wrap: wrap; gap: 12px; }
figure { margin: 0; } figcaption { font-size: 12px; color: #444; }
.shot { position: relative; line-height: 0; }
.shot img { display: block; width: 320px; height: auto; }
.mark { position: absolute; border: 2px solid #ff00ff; box-shadow: 0 0 0 1px #000; }
.empty { font-size: 16px; padding: 24px; background: #fff; border: 1px solid #ccc; }
.hint { color: #666; }
"#;

const SCRIPT: &str = r##"
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("review-data").textContent);
  var byId = new Map(data.tracks.map(function (t) { return [t.id, t]; }));
  var panel = document.getElementById("frames");
  function el(tag, cls, text) {
    var e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = text;
    return e;
  }
  function show(id) {
    var t = byId.get(id);
    if (!t || !panel) return;
    document.querySelectorAll("tr.track").forEach(function (r) {
      r.classList.toggle("selected", Number(r.dataset.track) === id);
    });
    panel.replaceChildren();
    panel.append(el("h2", "", "Track " + t.id + " (" + t.label + "): peak " + t.peak.toFixed(2) +
      " at " + t.peak_time_s.toFixed(2) + " s, frames " + t.first_frame + "\u2013" + t.last_frame));
    if (!t.frames.length) {
      panel.append(el("p", "hint", t.important
        ? "No key frames kept for this track: only the " + data.framed + " tracks of highest peak keep theirs."
        : "No key frames kept for this track (its peak is below the threshold " + data.threshold.toFixed(2) + "): only the " + data.framed + " tracks of highest peak keep theirs."));
    }
    var shots = el("div", "shots");
    t.frames.forEach(function (f) {
      var fig = el("figure", "key-frame");
      var box = el("div", "shot");
      var img = el("img");
      img.src = data.images[f.image];
      img.width = f.size[0];
      img.alt = f.role + " frame " + f.frame;
      box.append(img);
      var m = el("div", "mark");
      m.style.left = f.mark[0] + "%"; m.style.top = f.mark[1] + "%";
      m.style.width = f.mark[2] + "%"; m.style.height = f.mark[3] + "%";
      box.append(m);
      fig.append(box);
      fig.append(el("figcaption", "", f.role + ": frame " + f.frame + ", " + f.time_s.toFixed(2) +
        " s, importance " + f.importance.toFixed(2)));
      shots.append(fig);
    });
    panel.append(shots);
    panel.hidden = false;
    if (history.replaceState) history.replaceState(null, "", "#track-" + id);
  }
  document.querySelectorAll("tr.track").forEach(function (r) {
    var id = Number(r.dataset.track);
    r.addEventListener("click", function () { show(id); });
    r.addEventListener("keydown", function (e) { if (e.key === "Enter") show(id); });
  });
  var tl = document.getElementById("timeline");
  if (tl) {
    tl.addEventListener("click", function (e) {
      var r = tl.getBoundingClientRect();
      var y = (e.clientY - r.top) * tl.naturalHeight / r.height;
      var i = Math.floor((y - data.layout.top) / data.layout.row_height);
      if (i >= 0 && i < data.layout.rows.length) show(data.layout.rows[i]);
    });
  }
  var m = /^#track-(\d+)$/.exec(location.hash);
  if (m) show(Number(m[1]));
})();
"##;

/// Text for HTML: `&`, `<`, `>`, `"` and `'` escaped.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// The page, whole.
pub fn html(page: &Page<'_>) -> serde_json::Result<String> {
    let ordered = by_peak(page.summaries);
    let no_frames: Vec<ShotInfo> = Vec::new();
    let tracks = ordered
        .iter()
        .map(|t| PageTrack {
            id: t.track_id,
            label: &t.label,
            first_frame: t.first_frame,
            first_time_s: t.first_time_s,
            last_frame: t.last_frame,
            last_time_s: t.last_time_s,
            peak: t.peak_importance,
            peak_frame: t.peak_frame,
            peak_time_s: t.peak_time_s,
            important: t.important,
            above_s: t.time_at_or_above_threshold_s,
            frames: page
                .shots
                .tracks
                .get(&t.track_id)
                .map_or(&no_frames[..], |s| &s[..]),
        })
        .collect();
    let data = PageData {
        clip: page.clip,
        threshold: page.threshold,
        layout: page.layout,
        tracks,
        images: page
            .shots
            .images
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect(),
    };
    let mut json = serde_json::to_value(&data)?;
    json["framed"] = MAX_FRAMED_TRACKS.into();
    // Inside <script>, "</" could end the element: JSON lets "<\/" stand for it.
    let json = serde_json::to_string(&json)?.replace("</", "<\\/");

    let important = ordered.iter().filter(|t| t.important).count();
    let clip = escape(page.clip);
    let span = match page.time_range {
        Some((a, b)) => format!("{a:.2}\u{2013}{b:.2} s"),
        None => "no frame".into(),
    };
    let mut out = String::with_capacity(json.len() + 4096 + 160 * ordered.len());
    let _ = write!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>Review: {clip}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n\
         <h1>Review of {clip}</h1>\n<p class=\"meta\">{} scored frames, {span}; threshold {:.2}; \
         {} tracks, {important} important (peak at or above the threshold).</p>\n",
        page.frames_scored,
        page.threshold,
        ordered.len()
    );
    if ordered.is_empty() {
        let _ = writeln!(
            out,
            "<p class=\"empty\" id=\"no-tracks\">No track in this drive: no object was detected \
             in any of its {} scored frames.</p>",
            page.frames_scored
        );
    } else {
        let _ = write!(
            out,
            "<h2>Timeline</h2>\n<p class=\"hint\">One row per track, by peak importance; bars \
             coloured by importance, the magenta line is the threshold. Click a row or a track \
             below to see its key frames.</p>\n<img id=\"timeline\" alt=\"timeline of {} \
             tracks\" width=\"{}\" height=\"{}\" src=\"data:image/png;base64,{}\">\n\
             <div id=\"frames\" hidden></div>\n<h2>Tracks</h2>\n<table id=\"tracks\">\n\
             <thead><tr><th>track</th><th>label</th><th>first (s)</th><th>last (s)</th>\
             <th>peak</th><th>at (s)</th><th>time &ge; threshold (s)</th><th>key frames</th>\
             </tr></thead>\n<tbody>\n",
            ordered.len(),
            page.layout.width,
            page.layout.height,
            base64(page.timeline_png)
        );
        for t in &ordered {
            let kept = page.shots.tracks.get(&t.track_id).map_or(0, Vec::len);
            let _ = writeln!(
                out,
                "<tr class=\"track\" tabindex=\"0\" data-track=\"{}\"><td>{}</td><td>{}</td>\
                 <td>{:.2}</td><td>{:.2}</td><td{}>{:.2}</td><td>{:.2}</td><td>{:.2}</td>\
                 <td>{kept}</td></tr>",
                t.track_id,
                t.track_id,
                escape(&t.label),
                t.first_time_s,
                t.last_time_s,
                if t.important { " class=\"imp\"" } else { "" },
                t.peak_importance,
                t.peak_time_s,
                t.time_at_or_above_threshold_s,
            );
        }
        out.push_str("</tbody>\n</table>\n");
    }
    let _ = write!(
        out,
        "<script type=\"application/json\" id=\"review-data\">{json}</script>\n\
         <script>{SCRIPT}</script>\n</body>\n</html>\n"
    );
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(index: u64, t: f64) -> Frame {
        Frame {
            index,
            timestamp_s: t,
            width: 640,
            height: 360,
            rgb: vec![90; 640 * 360 * 3],
        }
    }

    fn seen(track_id: u64, importance: f32) -> Seen<'static> {
        Seen {
            track_id,
            label: "car",
            importance,
            box_norm: [0.25, 0.25, 0.5, 0.5],
        }
    }

    #[test]
    fn base64_vectors() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
    }

    #[test]
    fn escapes() {
        assert_eq!(
            escape("<a href='x'>&\""),
            "&lt;a href=&#39;x&#39;&gt;&amp;&quot;"
        );
    }

    #[test]
    fn shrinks_by_a_whole_factor() {
        let mut f = frame(3, 0.1);
        f.rgb[0] = 255; // one pixel of the first 2x2 block
        let s = shrink(&f, &[]);
        assert_eq!((s.frame.width, s.frame.height), (320, 180));
        assert_eq!(s.frame.rgb[0], ((255 + 3 * 90 + 2) / 4) as u8);
        assert_eq!(s.frame.rgb[3], 90);
        assert_eq!(factor(1280), 4);
        assert_eq!(factor(100), 1);
    }

    #[test]
    fn key_frames_before_at_and_after_the_peak() {
        let mut keys = KeyFrames::new(0.25);
        assert_eq!(keys.gap_s(), 0.5);
        let imp = [0.2, 0.4, 0.6, 0.8, 0.7, 0.6, 0.3, 0.2];
        for (i, v) in imp.iter().enumerate() {
            keys.push(
                &frame(i as u64, i as f64 * 0.25),
                &[],
                &[seen(1, *v), seen(2, 0.1)],
            );
        }
        let shots = keys.finish(0.5).unwrap();
        // Track 2 stays at 0.1: its peak is its first frame, the frame after it 0.5 s later.
        let two: Vec<(&str, u64)> = shots.tracks[&2].iter().map(|s| (s.role, s.frame)).collect();
        assert_eq!(two, [("peak", 0), ("after", 2)]);
        let one = &shots.tracks[&1];
        let frames: Vec<(&str, u64)> = one.iter().map(|s| (s.role, s.frame)).collect();
        // Peak at frame 3 (0.75 s): before = the latest at or before 0.25 s, after = the first
        // at or after 1.25 s.
        assert_eq!(frames, [("before", 1), ("peak", 3), ("after", 5)]);
        assert_eq!(one[1].importance, 0.8);
        assert_eq!(shots.images.len(), 5, "frames 0, 1, 2, 3, 5, each once");
        assert!(shots.images[0].1.starts_with("data:image/jpeg;base64,/9j/"));
        // The mark: the box's quarter of the frame, above the legend strip.
        assert_eq!(one[1].mark[0], 25.0);
        assert_eq!(one[1].size, [320, 180 + draw::legend_height(180)]);
        // Memory: the last 2 × gap s of frames and the key frames, no more.
        assert!(keys.frames_held() <= 5 + 3, "{}", keys.frames_held());
    }

    #[test]
    fn key_frames_are_bounded_to_the_tracks_of_highest_peak() {
        let mut keys = KeyFrames::new(1.0);
        let n = MAX_FRAMED_TRACKS as u64 + 20;
        for id in 0..n {
            let v = 0.5 + (id as f32) / (2.0 * n as f32);
            keys.push(&frame(id, id as f64), &[], &[seen(id + 1, v)]);
        }
        assert_eq!(keys.framed_tracks(), MAX_FRAMED_TRACKS);
        let shots = keys.finish(0.5).unwrap();
        let mut kept: Vec<u64> = shots.tracks.keys().copied().collect();
        kept.sort();
        assert_eq!(
            kept,
            (n - MAX_FRAMED_TRACKS as u64 + 1..=n).collect::<Vec<_>>()
        );
        assert!(keys.frames_held() <= MAX_FRAMED_TRACKS * KEY_FRAMES_PER_TRACK + 3);
    }

    #[test]
    fn a_page_without_tracks_says_so() {
        let layout = Layout::new(&[], 0.0, 1.0);
        let page = html(&Page {
            clip: "a<b>.mp4",
            threshold: 0.5,
            frames_scored: 7,
            time_range: Some((0.5, 1.5)),
            summaries: &[],
            timeline_png: &[],
            layout: &layout,
            shots: &Shots::default(),
        })
        .unwrap();
        assert!(page.contains("id=\"no-tracks\""), "{page}");
        assert!(page.contains("No track in this drive"));
        assert!(page.contains("a&lt;b&gt;.mp4"));
        assert!(!page.contains("<img"));
        assert!(!page.contains("http://") && !page.contains("https://"));
    }
}
