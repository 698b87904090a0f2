//! The multi-object tracker (docs/architecture.md, "The tracker"): every detection of a frame
//! gets a track id that follows its object from frame to frame.
//!
//! ByteTrack's association (Zhang et al., 2022) over Kalman-filtered boxes:
//! - each track's box (centre x, centre y, width, height) is a constant-velocity Kalman filter,
//!   one position–velocity pair per coordinate, its noise proportional to the box's size and
//!   to the time since the last update (seconds, so the same settings serve 10 Hz annotations
//!   and 30 fps video at any stride);
//! - stage 1: the high-score detections (score ≥ [`TrackerParams::high_score`]) against every
//!   live track, tracked or lost, by IoU with the predicted boxes, assigned optimally
//!   (Hungarian); stage 2: the low-score detections against the tracked (not lost) tracks stage
//!   1 left, at a stricter IoU; stage 3: a track seen once (its velocity still unknown, so a
//!   fast object has moved off its box) against the detections left, by the distance of the
//!   centres relative to the box's size, of a similar size;
//! - before stage 1, where at least [`TrackerParams::shift_min`] tracks seen once agree on one
//!   shift to detections of their size (a turning camera moves a whole row of cars by about
//!   their spacing per frame at 10 Hz) and clearly more than agree on none, those tracks are
//!   moved by it; with the frame's size known, a box predicted partly outside the frame is
//!   compared by its part inside;
//! - birth: every detection still unmatched starts a track, because every object of a record
//!   has an id; death: a track lost for longer than [`TrackerParams::max_lost_s`] (and at least
//!   [`TrackerParams::max_lost_updates`] updates), or one that was last seen at the left or right
//!   edge of the frame and missed [`TrackerParams::edge_updates`] updates (it left the frame: kept,
//!   it would take over the next object entering there).
//!
//! Ids start at 1 and are never reused. Each track keeps its detector-matched boxes
//! ([`Observation`]s, not the filter's estimates) for the last [`TrackerParams::keep_s`]
//! seconds: the motion input of the importance model is sampled from them.

/// One detection handed to [`Tracker::update`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// (x1, y1, x2, y2) in pixels.
    pub box_px: [f32; 4],
    /// Detector confidence (1.0 where none is known).
    pub score: f32,
}

/// A box a track was matched to, and when.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub timestamp_s: f64,
    /// (x1, y1, x2, y2) in pixels, as detected.
    pub box_px: [f32; 4],
}

/// The tracker's settings; [`TrackerParams::default`] is what the CLI uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    /// Detections at or above this score are matched first (stage 1), the rest after (stage 2).
    pub high_score: f32,
    /// Stage 1 and 3 match a pair whose IoU is at least this.
    pub min_iou: f64,
    /// Stage 2 (low-score detections) needs at least this IoU.
    pub min_iou_low: f64,
    /// A confirmed track unmatched for longer than this (seconds) ...
    pub max_lost_s: f64,
    /// ... and for at least this many updates is deleted.
    pub max_lost_updates: u32,
    /// Observations older than this (seconds before the latest update) are forgotten.
    pub keep_s: f64,
    /// Stage 3 matches a track seen once to a detection whose centre is at most this many box
    /// sizes (the larger side) away, and whose width and height are within 0.7–1.4 times its.
    pub young_distance: f64,
    /// A box within this fraction of the frame's width from its left or right edge is at the
    /// edge (with [`Tracker::set_frame`]; without a frame size there is no edge rule).
    pub edge_fraction: f64,
    /// A track last seen at the edge is deleted after this many missed updates.
    pub edge_updates: u32,
    /// Process noise of a position, per second, as a fraction² of the box's size.
    pub q_position: f64,
    /// Process noise of a velocity, per second, as a fraction² of the box's size per second².
    pub q_velocity: f64,
    /// Standard deviation of a detected coordinate, as a fraction of the box's size.
    pub r_measure: f64,
    /// The common shift of the tracks seen once ([`Tracker::update`]) needs at least this
    /// many of them to agree on it ...
    pub shift_min: usize,
    /// ... within this many box sizes (the larger side) ...
    pub shift_tolerance: f64,
    /// ... and more of them than agree on no shift at all, by more than this many.
    pub shift_margin: usize,
}

impl Default for TrackerParams {
    fn default() -> Self {
        TrackerParams {
            high_score: 0.6,
            min_iou: 0.2,
            min_iou_low: 0.5,
            max_lost_s: 1.0,
            max_lost_updates: 2,
            keep_s: 2.0,
            young_distance: 1.5,
            edge_fraction: 0.02,
            edge_updates: 2,
            // Measured on TOI's drives (docs/architecture.md, "The tracker"): 4× ByteTrack's
            // position noise and 16× its velocity noise per second (position h/20, velocity
            // h/160 per frame at 30 fps); ByteTrack's measurement noise (h/20).
            q_position: 0.3,
            q_velocity: 16.0,
            r_measure: 0.05,
            shift_min: 3,
            shift_tolerance: 0.1,
            shift_margin: 1,
        }
    }
}

/// One coordinate: position and velocity with their 2×2 covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    p: f64,
    v: f64,
    /// Covariance [[pp, pv], [pv, vv]].
    pp: f64,
    pv: f64,
    vv: f64,
}

impl Axis {
    fn new(p: f64, scale: f64, params: &TrackerParams) -> Axis {
        let r = params.r_measure * scale;
        Axis {
            p,
            v: 0.0,
            pp: (2.0 * r).powi(2),
            // ByteTrack's initial velocity spread (10 × its velocity noise), per second.
            vv: 10.0 * params.q_velocity * scale * scale,
            pv: 0.0,
        }
    }

    fn predict(&mut self, dt: f64, scale: f64, params: &TrackerParams) {
        self.p += self.v * dt;
        // P = F P Fᵀ + Q with F = [[1, dt], [0, 1]].
        let pp = self.pp + 2.0 * dt * self.pv + dt * dt * self.vv;
        let pv = self.pv + dt * self.vv;
        let s2 = scale * scale;
        self.pp = pp + params.q_position * s2 * dt;
        self.pv = pv;
        self.vv += params.q_velocity * s2 * dt;
    }

    fn correct(&mut self, z: f64, scale: f64, params: &TrackerParams) {
        let r = (params.r_measure * scale).powi(2);
        let s = self.pp + r;
        if s <= 0.0 || !s.is_finite() {
            return;
        }
        let (kp, kv) = (self.pp / s, self.pv / s);
        let innovation = z - self.p;
        self.p += kp * innovation;
        self.v += kv * innovation;
        let (pp, pv, vv) = (self.pp, self.pv, self.vv);
        self.pp = (1.0 - kp) * pp;
        self.pv = (1.0 - kp) * pv;
        self.vv = vv - kv * pv;
    }
}

#[derive(Debug, Clone)]
struct Track {
    id: u64,
    /// cx, cy, w, h.
    axes: [Axis; 4],
    last_matched_s: f64,
    missed: u32,
    /// Updates it was matched on (its birth included).
    seen: u32,
    /// Its last detected box.
    last_box: [f32; 4],
    observations: Vec<Observation>,
}

/// Box size floor (pixels) in the noise model, so that a zero-size box still has noise.
const MIN_SCALE: f64 = 1.0;

impl Track {
    fn new(id: u64, d: &Detection, t: f64, params: &TrackerParams) -> Track {
        let [cx, cy, w, h] = centre_form(&d.box_px);
        let (sw, sh) = (w.max(MIN_SCALE), h.max(MIN_SCALE));
        Track {
            id,
            axes: [
                Axis::new(cx, sw, params),
                Axis::new(cy, sh, params),
                Axis::new(w, sw, params),
                Axis::new(h, sh, params),
            ],
            last_matched_s: t,
            missed: 0,
            seen: 1,
            last_box: d.box_px,
            observations: vec![Observation {
                timestamp_s: t,
                box_px: d.box_px,
            }],
        }
    }

    fn scales(&self) -> [f64; 4] {
        let w = self.axes[2].p.max(MIN_SCALE);
        let h = self.axes[3].p.max(MIN_SCALE);
        [w, h, w, h]
    }

    fn predict(&mut self, dt: f64, params: &TrackerParams) {
        let scales = self.scales();
        for (axis, scale) in self.axes.iter_mut().zip(scales) {
            axis.predict(dt, scale, params);
        }
        // A box cannot shrink below nothing.
        for k in [2, 3] {
            if self.axes[k].p < 0.0 {
                self.axes[k].p = 0.0;
                self.axes[k].v = 0.0;
            }
        }
    }

    fn correct(&mut self, d: &Detection, t: f64, params: &TrackerParams) {
        let z = centre_form(&d.box_px);
        let scales = self.scales();
        for ((axis, z), scale) in self.axes.iter_mut().zip(z).zip(scales) {
            axis.correct(z, scale, params);
        }
        self.missed = 0;
        self.seen += 1;
        self.last_box = d.box_px;
        self.last_matched_s = t;
        self.observations.push(Observation {
            timestamp_s: t,
            box_px: d.box_px,
        });
    }

    /// The filter's box, (x1, y1, x2, y2).
    fn box_px(&self) -> [f64; 4] {
        let [cx, cy, w, h] = self.axes.map(|a| a.p);
        [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0]
    }
}

fn centre_form(b: &[f32; 4]) -> [f64; 4] {
    let [x1, y1, x2, y2] = b.map(f64::from);
    [(x1 + x2) / 2.0, (y1 + y2) / 2.0, x2 - x1, y2 - y1]
}

/// Intersection over union of two (x1, y1, x2, y2) boxes; 0 when either has no area.
pub fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let area = |r: [f64; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 && union.is_finite() {
        inter / union
    } else {
        0.0
    }
}

/// Optimal assignment of rows to columns minimising the summed cost (Hungarian method,
/// shortest augmenting paths, O(n²m)); `result[row]` is its column. Every row gets a column
/// when rows ≤ columns, and the other way round.
pub fn assign(cost: &[Vec<f64>], columns: usize) -> Vec<Option<usize>> {
    let rows = cost.len();
    if rows == 0 || columns == 0 {
        return vec![None; rows];
    }
    if rows > columns {
        let transposed: Vec<Vec<f64>> = (0..columns)
            .map(|c| (0..rows).map(|r| cost[r][c]).collect())
            .collect();
        let by_column = assign(&transposed, rows);
        let mut result = vec![None; rows];
        for (c, r) in by_column.into_iter().enumerate() {
            if let Some(r) = r {
                result[r] = Some(c);
            }
        }
        return result;
    }
    let (n, m) = (rows, columns);
    let mut u = vec![0.0f64; n + 1];
    let mut v = vec![0.0f64; m + 1];
    // p[j]: the row (1-based) holding column j; way[j]: the previous column on the path.
    let mut p = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=m {
                if used[j] {
                    continue;
                }
                let cur = cost[i0 - 1][j - 1] - u[i0] - v[j];
                if cur < minv[j] {
                    minv[j] = cur;
                    way[j] = j0;
                }
                if minv[j] < delta {
                    delta = minv[j];
                    j1 = j;
                }
            }
            if j1 == 0 {
                // Only non-finite costs left: cannot happen with the costs used here.
                break;
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        while j0 != 0 {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
        }
    }
    let mut result = vec![None; n];
    for j in 1..=m {
        if p[j] != 0 {
            result[p[j] - 1] = Some(j - 1);
        }
    }
    result
}

/// Match `tracks` (indices into `all`) to `dets` (indices into `detections`) by IoU at least
/// `min_iou`; returns the pairs (track index, detection index).
fn match_iou(
    all: &[Track],
    tracks: &[usize],
    detections: &[Detection],
    dets: &[usize],
    min_iou: f64,
    frame: Option<Frame>,
) -> Vec<(usize, usize)> {
    if tracks.is_empty() || dets.is_empty() {
        return Vec::new();
    }
    // The detector sees only what is inside the frame: a box predicted partly outside it is
    // compared by its part inside (an object entering or leaving at the side).
    let predicted: Vec<[f64; 4]> = tracks
        .iter()
        .map(|&t| frame.map_or(all[t].box_px(), |f| f.clip(all[t].box_px())))
        .collect();
    let cost: Vec<Vec<f64>> = predicted
        .iter()
        .map(|p| {
            dets.iter()
                .map(|&d| {
                    let overlap = iou(*p, detections[d].box_px.map(f64::from));
                    // Pairs below the gate cost more than any real pair, and are dropped after.
                    if overlap >= min_iou {
                        1.0 - overlap
                    } else {
                        2.0
                    }
                })
                .collect()
        })
        .collect();
    assigned(&cost, tracks, dets, 1.0 - min_iou)
}

/// The optimal assignment of `cost` (rows `tracks`, columns `dets`), keeping the pairs that cost at
/// most `limit`, as (track, detection) indices.
fn assigned(
    cost: &[Vec<f64>],
    tracks: &[usize],
    dets: &[usize],
    limit: f64,
) -> Vec<(usize, usize)> {
    assign(cost, dets.len())
        .into_iter()
        .enumerate()
        .filter_map(|(row, col)| {
            let col = col?;
            (cost[row][col] <= limit).then(|| (tracks[row], dets[col]))
        })
        .collect()
}

fn record(pairs: Vec<(usize, usize)>, owner: &mut [Option<usize>], matched: &mut [bool]) {
    for (t, d) in pairs {
        owner[d] = Some(t);
        matched[t] = true;
    }
}

/// The shift of the image common to the tracks seen once (velocity unknown), where one is
/// clear: the offset from a track's box to a detection of a similar size that the most such
/// tracks share (within [`TrackerParams::shift_tolerance`] box sizes), when at least
/// [`TrackerParams::shift_min`] share it and more than share no shift at all. A turning camera
/// moves a row of parked cars by about their spacing from frame to frame at 10 Hz, so that
/// each one's new box lands on its neighbour's old one.
fn common_shift(
    tracks: &[Track],
    detections: &[Detection],
    params: &TrackerParams,
) -> Option<[f64; 2]> {
    let young: Vec<&Track> = tracks.iter().filter(|t| t.seen == 1).collect();
    if young.len() < params.shift_min || detections.is_empty() {
        return None;
    }
    let similar = |a: f64, b: f64| (0.7..=1.4).contains(&((b + 1.0) / (a + 1.0)));
    // Per young track: its size and the offsets to the detections it could be.
    let offsets: Vec<(f64, Vec<[f64; 2]>)> = young
        .iter()
        .map(|t| {
            let [cx, cy, w, h] = t.axes.map(|a| a.p);
            let size = w.max(h).max(MIN_SCALE);
            let near = detections
                .iter()
                .filter_map(|d| {
                    let [dx, dy, dw, dh] = centre_form(&d.box_px);
                    let o = [dx - cx, dy - cy];
                    (similar(w, dw)
                        && similar(h, dh)
                        && o[0].hypot(o[1]) <= params.young_distance * size)
                        .then_some(o)
                })
                .collect();
            (size, near)
        })
        .collect();
    let support = |o: [f64; 2]| {
        offsets
            .iter()
            .filter(|(size, near)| {
                near.iter()
                    .any(|n| (n[0] - o[0]).hypot(n[1] - o[1]) <= params.shift_tolerance * size)
            })
            .count()
    };
    let still = support([0.0, 0.0]);
    let (best, count) = offsets
        .iter()
        .flat_map(|(_, near)| near.iter().copied())
        .map(|o| (o, support(o)))
        .fold(([0.0, 0.0], 0), |acc, x| if x.1 > acc.1 { x } else { acc });
    (count >= params.shift_min && count > still + params.shift_margin).then_some(best)
}

/// Stage 3: tracks seen once against detections, by centre distance in box sizes.
fn match_young(
    all: &[Track],
    tracks: &[usize],
    detections: &[Detection],
    dets: &[usize],
    max_distance: f64,
) -> Vec<(usize, usize)> {
    if tracks.is_empty() || dets.is_empty() {
        return Vec::new();
    }
    let cost: Vec<Vec<f64>> = tracks
        .iter()
        .map(|&t| {
            let [cx, cy, w, h] = all[t].axes.map(|a| a.p);
            let size = w.max(h).max(MIN_SCALE);
            dets.iter()
                .map(|&d| {
                    let [dx, dy, dw, dh] = centre_form(&detections[d].box_px);
                    let similar = |a: f64, b: f64| (0.7..=1.4).contains(&((b + 1.0) / (a + 1.0)));
                    if similar(w, dw) && similar(h, dh) {
                        (dx - cx).hypot(dy - cy) / size
                    } else {
                        1e9
                    }
                })
                .collect()
        })
        .collect();
    assigned(&cost, tracks, dets, max_distance)
}

/// The frame's size in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Frame {
    width: f64,
    height: f64,
}

impl Frame {
    /// `b` (x1, y1, x2, y2) cut to the frame; a box wholly outside keeps no area.
    fn clip(self, b: [f64; 4]) -> [f64; 4] {
        let x1 = b[0].clamp(0.0, self.width);
        let y1 = b[1].clamp(0.0, self.height);
        [
            x1,
            y1,
            b[2].clamp(x1, self.width),
            b[3].clamp(y1, self.height),
        ]
    }
}

/// The frame's left and right edges: a box within `margin` pixels of either is at the edge.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Edge {
    margin: f64,
    width: f64,
}

impl Edge {
    fn touches(self, b: &[f32; 4]) -> bool {
        f64::from(b[0]) <= self.margin || f64::from(b[2]) >= self.width - self.margin
    }
}

/// The tracks of one clip or stream; see the module documentation.
#[derive(Debug, Clone)]
pub struct Tracker {
    params: TrackerParams,
    tracks: Vec<Track>,
    next_id: u64,
    last_s: Option<f64>,
    /// The frame's size, for the edge rule and to cut predicted boxes to the frame.
    frame: Option<Frame>,
}

impl Default for Tracker {
    fn default() -> Self {
        Tracker::new(TrackerParams::default())
    }
}

impl Tracker {
    pub fn new(params: TrackerParams) -> Tracker {
        Tracker {
            params,
            tracks: Vec::new(),
            next_id: 1,
            last_s: None,
            frame: None,
        }
    }

    /// The frame's size in pixels, for the edge rule (boxes at its left or right edge) and to
    /// compare a box predicted partly outside the frame by its part inside.
    pub fn set_frame(&mut self, width: u32, height: u32) {
        self.frame = (width > 0 && height > 0).then_some(Frame {
            width: f64::from(width),
            height: f64::from(height),
        });
    }

    fn edge(&self) -> Option<Edge> {
        self.frame.map(|f| Edge {
            margin: f.width * self.params.edge_fraction,
            width: f.width,
        })
    }

    pub fn params(&self) -> &TrackerParams {
        &self.params
    }

    /// The detections of the frame at `timestamp_s` (later than the previous update's): the
    /// track id of each, in the same order.
    pub fn update(&mut self, timestamp_s: f64, detections: &[Detection]) -> Vec<u64> {
        let params = self.params;
        let dt = self
            .last_s
            .map_or(0.0, |last| (timestamp_s - last).max(0.0));
        self.last_s = Some(timestamp_s);
        for track in &mut self.tracks {
            track.predict(dt, &params);
        }
        if dt > 0.0 {
            if let Some([ox, oy]) = common_shift(&self.tracks, detections, &params) {
                for track in self.tracks.iter_mut().filter(|t| t.seen == 1) {
                    track.axes[0].p += ox;
                    track.axes[1].p += oy;
                    track.axes[0].v += ox / dt;
                    track.axes[1].v += oy / dt;
                }
            }
        }
        let mut owner: Vec<Option<usize>> = vec![None; detections.len()];
        let mut matched = vec![false; self.tracks.len()];
        let (high, low): (Vec<usize>, Vec<usize>) =
            (0..detections.len()).partition(|&d| detections[d].score >= params.high_score);

        // Stage 1: high-score detections, every track.
        let pool: Vec<usize> = (0..self.tracks.len()).collect();
        let pairs = match_iou(
            &self.tracks,
            &pool,
            detections,
            &high,
            params.min_iou,
            self.frame,
        );
        record(pairs, &mut owner, &mut matched);

        // Stage 2: low-score detections, the tracks left, lost ones too. ByteTrack keeps lost
        // tracks out of this stage, but it also starts no track from a low-score detection;
        // here one does, so a car missed for a frame and then found at a low score would get
        // a new id (solidWhiteRight.mp4's pickup behind another car, frames 214-215).
        let left: Vec<usize> = pool.iter().copied().filter(|&t| !matched[t]).collect();
        let pairs = match_iou(
            &self.tracks,
            &left,
            detections,
            &low,
            params.min_iou_low,
            self.frame,
        );
        record(pairs, &mut owner, &mut matched);

        // Stage 3: tracks seen once, the detections left.
        let young: Vec<usize> = pool
            .iter()
            .copied()
            .filter(|&t| !matched[t] && self.tracks[t].seen == 1)
            .collect();
        let rest: Vec<usize> = (0..detections.len())
            .filter(|&d| owner[d].is_none())
            .collect();
        let pairs = match_young(
            &self.tracks,
            &young,
            detections,
            &rest,
            params.young_distance,
        );
        record(pairs, &mut owner, &mut matched);

        for (d, t) in owner.iter().enumerate() {
            if let Some(t) = *t {
                self.tracks[t].correct(&detections[d], timestamp_s, &params);
            }
        }
        // Unmatched tracks are lost; long-lost ones die, and so do those that left the frame.
        let mut keep = vec![true; self.tracks.len()];
        let edge = self.edge();
        for (t, track) in self.tracks.iter_mut().enumerate() {
            if matched[t] {
                continue;
            }
            track.missed += 1;
            let at_edge = edge.is_some_and(|e| e.touches(&track.last_box));
            let long_lost = timestamp_s - track.last_matched_s > params.max_lost_s
                && track.missed >= params.max_lost_updates;
            if long_lost || (at_edge && track.missed >= params.edge_updates) {
                keep[t] = false;
            }
        }
        let mut ids: Vec<u64> = owner
            .iter()
            .map(|t| t.map_or(0, |t| self.tracks[t].id))
            .collect();
        let mut kept = keep.iter();
        self.tracks.retain(|_| kept.next().copied().unwrap_or(true));
        // Births, in detection order.
        for (d, id) in ids.iter_mut().enumerate() {
            if *id == 0 {
                *id = self.next_id;
                self.next_id += 1;
                self.tracks
                    .push(Track::new(*id, &detections[d], timestamp_s, &params));
            }
        }
        let horizon = timestamp_s - params.keep_s;
        for track in &mut self.tracks {
            let old = track
                .observations
                .iter()
                .take_while(|o| o.timestamp_s < horizon)
                .count();
            track.observations.drain(..old);
        }
        ids
    }

    /// The detector-matched boxes of track `id` within [`TrackerParams::keep_s`] of the last
    /// update, oldest first (the last update's included when it was matched); empty for a track
    /// that no longer exists.
    pub fn observations(&self, id: u64) -> &[Observation] {
        self.tracks
            .iter()
            .find(|t| t.id == id)
            .map_or(&[], |t| t.observations.as_slice())
    }

    /// Live tracks (tracked and lost).
    pub fn live(&self) -> usize {
        self.tracks.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f32, y: f32, w: f32, h: f32) -> Detection {
        Detection {
            box_px: [x, y, x + w, y + h],
            score: 0.9,
        }
    }

    #[test]
    fn hungarian_finds_the_cheapest_assignment() {
        // Greedy would take (0,0) at 1 and then (1,1) at 9: 10; the optimum is 2 + 3 = 5.
        let cost = vec![vec![1.0, 2.0], vec![3.0, 9.0]];
        assert_eq!(assign(&cost, 2), vec![Some(1), Some(0)]);
        // More rows than columns: one row stays unassigned.
        let tall = vec![vec![5.0], vec![1.0], vec![3.0]];
        assert_eq!(assign(&tall, 1), vec![None, Some(0), None]);
        let wide = vec![vec![4.0, 1.0, 3.0]];
        assert_eq!(assign(&wide, 3), vec![Some(1)]);
        assert!(assign(&[], 3).is_empty());
    }

    #[test]
    fn iou_of_boxes() {
        assert_eq!(iou([0.0, 0.0, 2.0, 2.0], [0.0, 0.0, 2.0, 2.0]), 1.0);
        assert_eq!(iou([0.0, 0.0, 2.0, 2.0], [1.0, 0.0, 3.0, 2.0]), 1.0 / 3.0);
        assert_eq!(iou([0.0, 0.0, 1.0, 1.0], [2.0, 2.0, 3.0, 3.0]), 0.0);
        assert_eq!(iou([0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]), 0.0);
    }

    /// Two boxes moving towards each other along one line, overlapping while they pass (IoU up
    /// to 1), then apart: each keeps its id, because the filter's velocities carry each past
    /// the other.
    #[test]
    fn ids_survive_a_crossing() {
        let mut tracker = Tracker::default();
        let mut first = None;
        for k in 0..60 {
            let t = k as f64 / 30.0;
            let a = det(100.0 + 8.0 * k as f32, 200.0, 60.0, 40.0);
            let b = det(580.0 - 8.0 * k as f32, 204.0, 60.0, 40.0);
            let ids = tracker.update(t, &[a, b]);
            let ids = match first {
                None => {
                    first = Some(ids.clone());
                    ids
                }
                Some(_) => ids,
            };
            assert_eq!(
                Some(&ids),
                first.as_ref(),
                "frame {k}: ids swapped or changed"
            );
        }
        assert_eq!(first, Some(vec![1, 2]));
        assert_eq!(tracker.live(), 2);
    }

    /// The same crossing with the detector's order swapped every frame and a frame missing:
    /// ids follow the objects, not the order.
    #[test]
    fn ids_follow_objects_not_detection_order() {
        let mut tracker = Tracker::default();
        for k in 0..40 {
            if k == 20 {
                tracker.update(k as f64 / 30.0, &[]);
                continue;
            }
            let a = det(100.0 + 8.0 * k as f32, 200.0, 60.0, 40.0);
            let b = det(420.0 - 8.0 * k as f32, 200.0, 60.0, 40.0);
            let (dets, expect) = if k % 2 == 0 {
                (vec![a, b], vec![1, 2])
            } else {
                (vec![b, a], vec![2, 1])
            };
            assert_eq!(tracker.update(k as f64 / 30.0, &dets), expect, "frame {k}");
        }
    }

    #[test]
    fn births_deaths_and_observations() {
        let mut tracker = Tracker::default();
        assert_eq!(tracker.update(0.0, &[det(0.0, 0.0, 10.0, 10.0)]), vec![1]);
        // A newcomer far away is a track of its own.
        assert_eq!(
            tracker.update(
                0.1,
                &[det(0.0, 0.0, 10.0, 10.0), det(500.0, 0.0, 10.0, 10.0)]
            ),
            vec![1, 2]
        );
        assert_eq!(tracker.update(0.2, &[det(0.0, 0.0, 10.0, 10.0)]), vec![1]);
        assert_eq!(tracker.update(0.3, &[det(500.0, 0.0, 10.0, 10.0)]), vec![2]);
        // Track 1 is lost now; within max_lost_s it is found again where it stood.
        assert_eq!(tracker.update(0.9, &[det(0.0, 0.0, 10.0, 10.0)]), vec![1]);
        assert_eq!(tracker.observations(1).len(), 4);
        assert_eq!(
            tracker.observations(1).last().map(|o| o.timestamp_s),
            Some(0.9)
        );
        // Lost for more than max_lost_s (and two updates): gone.
        tracker.update(1.5, &[]);
        tracker.update(2.5, &[]);
        assert_eq!(tracker.update(2.6, &[det(0.0, 0.0, 10.0, 10.0)]), vec![3]);
        assert!(tracker.observations(1).is_empty());
    }

    #[test]
    fn a_track_that_left_at_the_edge_is_not_handed_to_the_next_object() {
        for (frame, expect) in [(None, 1), (Some((1000, 500)), 2)] {
            let mut tracker = Tracker::default();
            if let Some((w, h)) = frame {
                tracker.set_frame(w, h);
            }
            // A box at the left edge, then gone for two updates, then another box there.
            tracker.update(0.0, &[det(0.0, 100.0, 50.0, 80.0)]);
            tracker.update(0.1, &[]);
            tracker.update(0.2, &[]);
            let ids = tracker.update(0.3, &[det(0.0, 100.0, 50.0, 80.0)]);
            assert_eq!(ids, vec![expect], "frame {frame:?}");
        }
    }

    #[test]
    fn a_fast_object_seen_once_is_followed_by_its_centre() {
        let mut tracker = Tracker::default();
        tracker.update(0.0, &[det(100.0, 100.0, 20.0, 50.0)]);
        // Moved by its own width: IoU 0, but one box size away and the same size.
        assert_eq!(
            tracker.update(0.1, &[det(120.0, 100.0, 20.0, 50.0)]),
            vec![1]
        );
        // Its velocity known now, the IoU stages follow it.
        assert_eq!(
            tracker.update(0.2, &[det(140.0, 100.0, 20.0, 50.0)]),
            vec![1]
        );
        // A box of another size at the same distance is another object.
        let mut other = Tracker::default();
        other.update(0.0, &[det(100.0, 100.0, 20.0, 50.0)]);
        assert_eq!(other.update(0.1, &[det(120.0, 100.0, 40.0, 50.0)]), vec![2]);
    }

    /// A row of parked cars seen from a turning camera at 10 Hz (TOI's drive 0022): every box
    /// moves by most of the cars' spacing from one frame to the next, so that each new box
    /// overlaps its neighbour's old one more than its own. The shift the row shares keeps each
    /// car's id.
    #[test]
    fn a_row_moving_by_its_spacing_keeps_its_ids() {
        let row = |k: usize| -> Vec<Detection> {
            (0..4)
                .map(|i| det(100.0 + 45.0 * i as f32 + 36.0 * k as f32, 190.0, 60.0, 45.0))
                .collect()
        };
        for (params, keeps) in [
            (TrackerParams::default(), true),
            (
                TrackerParams {
                    shift_min: usize::MAX,
                    ..TrackerParams::default()
                },
                false,
            ),
        ] {
            let mut tracker = Tracker::new(params);
            tracker.set_frame(1242, 375);
            let ids: Vec<Vec<u64>> = (0..8)
                .map(|k| tracker.update(k as f64 / 10.0, &row(k)))
                .collect();
            let held = ids.iter().all(|frame| *frame == ids[0]);
            assert_eq!(held, keeps, "{ids:?}");
        }
    }

    /// A box predicted partly outside the frame is compared by its part inside: a car leaving
    /// at the left edge, its box cut to a sliver, keeps its id.
    #[test]
    fn a_car_leaving_at_the_edge_is_compared_by_its_part_inside() {
        for (frame, expect) in [(Some((1242, 375)), 1), (None, 2)] {
            let mut tracker = Tracker::default();
            if let Some((w, h)) = frame {
                tracker.set_frame(w, h);
            }
            // Moving left by 50 px a frame, predicted at (-40..30) next, detected cut by the
            // edge to (2..12): IoU 1/7 with the whole predicted box, 1/3 with its part inside.
            let mut ids = Vec::new();
            for (k, x) in [260.0f32, 210.0, 160.0, 110.0, 60.0, 10.0]
                .into_iter()
                .enumerate()
            {
                ids = tracker.update(k as f64 / 10.0, &[det(x, 150.0, 70.0, 140.0)]);
            }
            assert_eq!(ids, vec![1]);
            let cut = Detection {
                box_px: [2.0, 150.0, 12.0, 290.0],
                score: 0.9,
            };
            assert_eq!(tracker.update(0.6, &[cut]), vec![expect], "{frame:?}");
        }
    }

    /// A far car the detector finds only now and then, at low scores: missed for a frame, its lost
    /// track is found again by the next low-score detection on it rather than given a new id.
    #[test]
    fn a_low_score_detection_finds_a_lost_track_again() {
        let low = |x: f32| Detection {
            score: 0.35,
            ..det(x, 300.0, 40.0, 30.0)
        };
        let mut tracker = Tracker::default();
        for k in 0..5 {
            assert_eq!(tracker.update(f64::from(k) / 25.0, &[low(280.0)]), vec![1]);
        }
        tracker.update(5.0 / 25.0, &[]);
        assert_eq!(tracker.update(6.0 / 25.0, &[low(281.0)]), vec![1]);
    }

    #[test]
    fn observations_are_kept_for_keep_s() {
        let mut tracker = Tracker::default();
        for k in 0..40 {
            tracker.update(k as f64 * 0.1, &[det(k as f32, 0.0, 10.0, 10.0)]);
        }
        let obs = tracker.observations(1);
        // Last update at 3.9 s: from 1.9 s (within rounding: 3.9 - 2.0 is a hair above 1.9)
        // to 3.9 s, 20 or 21 observations.
        assert!((20..=21).contains(&obs.len()), "{}", obs.len());
        assert!(obs[0].timestamp_s >= 3.9 - 2.0 - 1e-9);
        assert!((obs[obs.len() - 1].timestamp_s - 3.9).abs() < 1e-9);
    }

    #[test]
    fn low_score_detections_only_extend_tracks_at_a_stricter_overlap() {
        let mut tracker = Tracker::default();
        // Seen twice, so that only the IoU stages apply to it.
        tracker.update(0.0, &[det(0.0, 0.0, 100.0, 100.0)]);
        tracker.update(0.05, &[det(0.0, 0.0, 100.0, 100.0)]);
        // IoU 0.33 with the track: enough for a high-score detection, not for a low one.
        let shifted = Detection {
            score: 0.3,
            ..det(50.0, 0.0, 100.0, 100.0)
        };
        let mut other = tracker.clone();
        assert_eq!(tracker.update(0.1, &[shifted]), vec![2]);
        let high = Detection {
            score: 0.9,
            ..shifted
        };
        assert_eq!(other.update(0.1, &[high]), vec![1]);
    }
}
