//! The metric's in-memory core: matching ranked predictions to ground-truth boxes, the
//! precision-recall curve, 11-point and all-point AP, and the figures at a threshold.

use std::cmp::Ordering;

use serde::Serialize;

/// A box (x1, y1, x2, y2) in pixels of the target frame.
pub type BoxPx = [f64; 4];

/// One predicted box of one clip (`clip` indexes the ground truth given to
/// [`match_predictions`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    pub clip: usize,
    pub bbox: BoxPx,
    pub score: f64,
}

/// One prediction at its place in the ranking.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ranked {
    /// Index of the prediction in the slice given to [`match_predictions`].
    pub index: usize,
    pub score: f64,
    /// The ground-truth box it matched (index within its clip), if a true positive.
    pub matched: Option<usize>,
}

impl Ranked {
    pub fn is_tp(&self) -> bool {
        self.matched.is_some()
    }
}

/// The ranking with each prediction marked true or false positive.
#[derive(Debug, Clone, PartialEq)]
pub struct Matching {
    /// Highest importance first; ties in input order.
    pub ranked: Vec<Ranked>,
    /// Ground-truth boxes, detected or not.
    pub num_gt: usize,
}

/// A point of the precision-recall curve: after the predictions down to `score`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PrPoint {
    pub recall: f64,
    pub precision: f64,
    pub score: f64,
}

/// Precision, recall and F1 of the predictions with importance ≥ a threshold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AtThreshold {
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    /// Predictions at or above the threshold.
    pub count: usize,
}

/// Intersection over union of two boxes (continuous coordinates: `[0,0,2,1]` and `[0,0,1,1]` have
/// IoU 0.5); 0 when the union is empty.
pub fn iou(a: &BoxPx, b: &BoxPx) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: &BoxPx| (r[2] - r[0]) * (r[3] - r[1]);
    let union = area(a) + area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Rank the predictions and match them greedily to the ground truth (`gt[clip]` are the
/// important boxes of clip `clip`), as the module documentation says. A prediction whose clip
/// is out of range of `gt` has nothing to match and is a false positive.
pub fn match_predictions(preds: &[Prediction], gt: &[Vec<BoxPx>], iou_threshold: f64) -> Matching {
    let mut order: Vec<usize> = (0..preds.len()).collect();
    // Stable: ties keep input order. Scores are finite; an incomparable pair counts as a tie.
    order.sort_by(|&a, &b| {
        preds[b]
            .score
            .partial_cmp(&preds[a].score)
            .unwrap_or(Ordering::Equal)
    });
    let mut taken: Vec<Vec<bool>> = gt.iter().map(|boxes| vec![false; boxes.len()]).collect();
    let ranked = order
        .into_iter()
        .map(|index| {
            let pred = &preds[index];
            let mut matched = None;
            if let (Some(boxes), Some(taken)) = (gt.get(pred.clip), taken.get_mut(pred.clip)) {
                let mut best: Option<(usize, f64)> = None;
                for (j, (gt_box, &is_taken)) in boxes.iter().zip(taken.iter()).enumerate() {
                    if is_taken {
                        continue;
                    }
                    let overlap = iou(&pred.bbox, gt_box);
                    if best.is_none_or(|(_, b)| overlap > b) {
                        best = Some((j, overlap));
                    }
                }
                if let Some((j, overlap)) = best {
                    if overlap > iou_threshold {
                        taken[j] = true;
                        matched = Some(j);
                    }
                }
            }
            Ranked {
                index,
                score: pred.score,
                matched,
            }
        })
        .collect();
    Matching {
        ranked,
        num_gt: gt.iter().map(Vec::len).sum(),
    }
}

impl Matching {
    /// True positives in the ranking.
    pub fn num_tp(&self) -> usize {
        self.ranked.iter().filter(|r| r.is_tp()).count()
    }

    /// Precision and recall after each prediction of the ranking (recall is non-decreasing).
    pub fn curve(&self) -> Vec<PrPoint> {
        let mut tp = 0usize;
        self.ranked
            .iter()
            .enumerate()
            .map(|(k, r)| {
                tp += usize::from(r.is_tp());
                PrPoint {
                    recall: ratio(tp, self.num_gt),
                    precision: ratio(tp, k + 1),
                    score: r.score,
                }
            })
            .collect()
    }

    /// Precision, recall and F1 of the predictions with importance ≥ `threshold` (a prefix of
    /// the ranking); 0 where undefined.
    pub fn at_threshold(&self, threshold: f64) -> AtThreshold {
        self.at_thresholds(|_| threshold)
    }

    /// [`Matching::at_threshold`] with a threshold per prediction (`threshold_of(index)`, the
    /// index into the slice given to [`match_predictions`]).
    pub fn at_thresholds(&self, threshold_of: impl Fn(usize) -> f64) -> AtThreshold {
        let taken: Vec<&Ranked> = self
            .ranked
            .iter()
            .filter(|r| r.score >= threshold_of(r.index))
            .collect();
        let count = taken.len();
        let tp = taken.iter().filter(|r| r.is_tp()).count();
        let precision = ratio(tp, count);
        let recall = ratio(tp, self.num_gt);
        let f1 = if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        };
        AtThreshold {
            precision,
            recall,
            f1,
            count,
        }
    }
}

/// `a / b`, 0 when `b` is 0.
fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

/// 11-point AP (PASCAL VOC 2007): the mean over t ∈ {0, 0.1, …, 1} of the highest precision at
/// recall ≥ t, 0 where no point reaches t.
pub fn ap11(curve: &[PrPoint]) -> f64 {
    let sum: f64 = (0..=10)
        .map(|i| {
            // i / 10 by division, so that t is the same double as a recall of equal value.
            let t = f64::from(i) / 10.0;
            curve
                .iter()
                .filter(|p| p.recall >= t)
                .map(|p| p.precision)
                .fold(0.0, f64::max)
        })
        .sum();
    sum / 11.0
}

/// All-point AP (PASCAL VOC 2010 and later): the area under the precision envelope, where the
/// envelope at recall r is the highest precision at any recall ≥ r. `curve` must be in ranking
/// order (recall non-decreasing), as [`Matching::curve`] gives it.
pub fn ap_all(curve: &[PrPoint]) -> f64 {
    let mut envelope: Vec<f64> = curve.iter().map(|p| p.precision).collect();
    for i in (0..envelope.len().saturating_sub(1)).rev() {
        envelope[i] = envelope[i].max(envelope[i + 1]);
    }
    let mut area = 0.0;
    let mut last_recall = 0.0;
    for (point, precision) in curve.iter().zip(envelope) {
        area += (point.recall - last_recall) * precision;
        last_recall = point.recall;
    }
    area
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    fn pred(clip: usize, bbox: BoxPx, score: f64) -> Prediction {
        Prediction { clip, bbox, score }
    }

    fn tp_flags(m: &Matching) -> Vec<bool> {
        m.ranked.iter().map(Ranked::is_tp).collect()
    }

    pub(in crate::commands::eval) fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    const A: BoxPx = [0.0, 0.0, 10.0, 10.0];

    #[test]
    fn iou_of_simple_boxes() {
        assert_eq!(iou(&A, &A), 1.0);
        assert_eq!(iou(&A, &[20.0, 0.0, 30.0, 10.0]), 0.0);
        assert_eq!(iou(&[0.0, 0.0, 2.0, 1.0], &[0.0, 0.0, 1.0, 1.0]), 0.5);
        // Degenerate boxes have no union.
        assert_eq!(iou(&[1.0, 1.0, 1.0, 1.0], &[1.0, 1.0, 1.0, 1.0]), 0.0);
    }

    #[test]
    fn perfect_ranking_gives_one() {
        let gt = vec![vec![A, [20.0, 0.0, 30.0, 10.0]], vec![A]];
        let preds = [
            pred(0, A, 0.9),
            pred(1, A, 0.8),
            pred(0, [20.0, 0.0, 30.0, 10.0], 0.7),
            pred(1, [50.0, 50.0, 60.0, 60.0], 0.1),
        ];
        let m = match_predictions(&preds, &gt, 0.5);
        assert_eq!(tp_flags(&m), [true, true, true, false]);
        let curve = m.curve();
        assert_eq!(ap11(&curve), 1.0);
        assert_eq!(ap_all(&curve), 1.0);
    }

    #[test]
    fn duplicate_prediction_is_a_false_positive() {
        let gt = vec![vec![A]];
        let preds = [pred(0, A, 0.9), pred(0, A, 0.8)];
        let m = match_predictions(&preds, &gt, 0.5);
        assert_eq!(tp_flags(&m), [true, false]);
        assert_eq!(m.ranked[0].matched, Some(0));
        let at = m.at_threshold(0.5);
        assert_eq!((at.precision, at.recall, at.count), (0.5, 1.0, 2));
        // Full recall is reached before the false positive.
        assert_eq!(ap11(&m.curve()), 1.0);
    }

    #[test]
    fn taken_best_box_falls_back_to_next_unmatched() {
        // g1 = A; g2 one pixel lower: IoU(A, g2) = 90/110 > 0.5.
        let g2 = [0.0, 1.0, 10.0, 11.0];
        let m = match_predictions(&[pred(0, A, 0.9), pred(0, A, 0.8)], &[vec![A, g2]], 0.5);
        assert_eq!(m.ranked[0].matched, Some(0));
        assert_eq!(m.ranked[1].matched, Some(1));
        assert_eq!(ap11(&m.curve()), 1.0);
        // ... but only if that next box overlaps enough: IoU(A, g3) = 20/180.
        let g3 = [0.0, 8.0, 10.0, 18.0];
        let m = match_predictions(&[pred(0, A, 0.9), pred(0, A, 0.8)], &[vec![A, g3]], 0.5);
        assert_eq!(tp_flags(&m), [true, false]);
    }

    #[test]
    fn best_iou_box_wins_among_unmatched() {
        // The prediction overlaps g1 by 90/110 and g2 by 1: it takes g2.
        let g1 = [0.0, 1.0, 10.0, 11.0];
        let m = match_predictions(&[pred(0, A, 0.9)], &[vec![g1, A]], 0.5);
        assert_eq!(m.ranked[0].matched, Some(1));
    }

    #[test]
    fn prediction_never_matches_another_clip() {
        let m = match_predictions(&[pred(1, A, 0.9), pred(7, A, 0.8)], &[vec![A], vec![]], 0.5);
        assert_eq!(tp_flags(&m), [false, false]);
        assert_eq!(m.num_gt, 1);
    }

    #[test]
    fn missed_box_caps_recall() {
        let gt = vec![vec![A], vec![[20.0, 0.0, 30.0, 10.0]]];
        let m = match_predictions(&[pred(0, A, 0.9)], &gt, 0.5);
        let curve = m.curve();
        assert_eq!(curve.last().map(|p| p.recall), Some(0.5));
        // Precision 1 up to recall 0.5 (t = 0, 0.1, …, 0.5), nothing above.
        assert!(close(ap11(&curve), 6.0 / 11.0));
        assert_eq!(ap_all(&curve), 0.5);
        let at = m.at_threshold(0.5);
        assert_eq!((at.precision, at.recall), (1.0, 0.5));
        assert!(close(at.f1, 2.0 / 3.0));
    }

    #[test]
    fn iou_exactly_half_is_not_a_match() {
        let gt = vec![vec![[0.0, 0.0, 1.0, 1.0]]];
        let preds = [pred(0, [0.0, 0.0, 2.0, 1.0], 0.9)];
        assert_eq!(iou(&preds[0].bbox, &gt[0][0]), 0.5);
        let m = match_predictions(&preds, &gt, 0.5);
        assert_eq!(tp_flags(&m), [false]);
        assert_eq!(ap11(&m.curve()), 0.0);
        let m = match_predictions(&preds, &gt, 0.499);
        assert_eq!(tp_flags(&m), [true]);
    }

    /// Worked by hand. Two clips, four ground-truth boxes:
    ///   clip 0: a1 = [0,0,10,10], a2 = [20,0,30,10];  clip 1: b1 = [0,0,10,10], b2 = [50,50,60,60].
    /// Five predictions, listed in this (file) order:
    ///   p3 clip 1 [1,0,11,10]      0.7   IoU with b1 = 90/110
    ///   p1 clip 0 [0,0,10,10]      0.9   = a1
    ///   p5 clip 0 [21,0,31,10]     0.5   IoU with a2 = 90/110
    ///   p2 clip 0 [0,0,10,10]      0.8   duplicate of a1
    ///   p4 clip 1 [100,100,110,110] 0.6  overlaps nothing
    /// Ranked: p1 0.9 TP(a1), p2 0.8 FP (a1 taken, a2 IoU 0), p3 0.7 TP(b1), p4 0.6 FP,
    /// p5 0.5 TP(a2); b2 is never found.
    ///   k  TP  precision  recall
    ///   1   1     1        1/4
    ///   2   1    1/2       1/4
    ///   3   2    2/3       2/4
    ///   4   2    2/4       2/4
    ///   5   3    3/5       3/4
    /// 11-point: t = 0, 0.1, 0.2 → 1; t = 0.3, 0.4, 0.5 → max(2/3, 1/2, 3/5) = 2/3;
    /// t = 0.6, 0.7 → 3/5; t = 0.8, 0.9, 1 → 0.
    ///   AP11 = (3·1 + 3·2/3 + 2·3/5) / 11 = (3 + 2 + 6/5) / 11 = 31/55 ≈ 0.563636.
    /// All-point: envelope 1 on (0, 1/4], 2/3 on (1/4, 1/2], 3/5 on (1/2, 3/4], 0 after.
    ///   AP = 1/4 · (1 + 2/3 + 3/5) = 1/4 · 34/15 = 17/30 ≈ 0.566667.
    /// At importance ≥ 0.5 (all five): P = 3/5, R = 3/4, F1 = 2·(9/20)/(27/20) = 2/3.
    /// At importance ≥ 0.55 (p1..p4): P = 1/2, R = 1/2, F1 = 1/2.
    #[test]
    fn hand_worked_example() {
        let gt = vec![
            vec![A, [20.0, 0.0, 30.0, 10.0]],
            vec![A, [50.0, 50.0, 60.0, 60.0]],
        ];
        let preds = [
            pred(1, [1.0, 0.0, 11.0, 10.0], 0.7),
            pred(0, A, 0.9),
            pred(0, [21.0, 0.0, 31.0, 10.0], 0.5),
            pred(0, A, 0.8),
            pred(1, [100.0, 100.0, 110.0, 110.0], 0.6),
        ];
        let m = match_predictions(&preds, &gt, 0.5);
        let order: Vec<usize> = m.ranked.iter().map(|r| r.index).collect();
        assert_eq!(order, [1, 3, 0, 4, 2]);
        assert_eq!(tp_flags(&m), [true, false, true, false, true]);
        let curve = m.curve();
        let table: Vec<(f64, f64)> = curve.iter().map(|p| (p.precision, p.recall)).collect();
        let expected = [
            (1.0, 0.25),
            (0.5, 0.25),
            (2.0 / 3.0, 0.5),
            (0.5, 0.5),
            (0.6, 0.75),
        ];
        assert_eq!(table, expected);
        assert!(close(ap11(&curve), 31.0 / 55.0), "{}", ap11(&curve));
        assert!(close(ap_all(&curve), 17.0 / 30.0), "{}", ap_all(&curve));
        let at = m.at_threshold(0.5);
        assert_eq!((at.precision, at.recall, at.count), (0.6, 0.75, 5));
        assert!(close(at.f1, 2.0 / 3.0));
        let at = m.at_threshold(0.55);
        assert_eq!(
            (at.precision, at.recall, at.f1, at.count),
            (0.5, 0.5, 0.5, 4)
        );
    }

    #[test]
    fn ties_keep_file_order() {
        // Same score: the off-target prediction comes first in the file, so it ranks first.
        let gt = vec![vec![A]];
        let off = [30.0, 30.0, 40.0, 40.0];
        let m = match_predictions(&[pred(0, off, 0.7), pred(0, A, 0.7)], &gt, 0.5);
        assert_eq!(m.ranked.iter().map(|r| r.index).collect::<Vec<_>>(), [0, 1]);
        assert_eq!(tp_flags(&m), [false, true]);
        assert_eq!(ap11(&m.curve()), 6.0 / 11.0 * 0.5 + 5.0 / 11.0 * 0.5);
        // Two predictions of the same box at the same score: the first in the file matches.
        let m = match_predictions(&[pred(0, A, 0.7), pred(0, A, 0.7)], &gt, 0.5);
        assert_eq!(m.ranked[0].index, 0);
        assert_eq!(tp_flags(&m), [true, false]);
    }

    #[test]
    fn nothing_to_find_or_nothing_predicted() {
        let m = match_predictions(&[pred(0, A, 0.9)], &[vec![]], 0.5);
        assert_eq!((ap11(&m.curve()), ap_all(&m.curve())), (0.0, 0.0));
        assert_eq!(m.at_threshold(0.5).f1, 0.0);
        let m = match_predictions(&[], &[vec![A]], 0.5);
        assert_eq!((ap11(&m.curve()), ap_all(&m.curve())), (0.0, 0.0));
        assert_eq!(m.at_threshold(0.5).precision, 0.0);
    }

    #[test]
    fn each_prediction_can_have_its_own_threshold() {
        // Two clips, one box each, both found; clip 0's record says 0.7, clip 1's 0.4.
        let b = [10.0, 10.0, 20.0, 20.0];
        let preds = [pred(0, A, 0.6), pred(1, b, 0.5)];
        let m = match_predictions(&preds, &[vec![A], vec![b]], 0.5);
        // One threshold: a prefix of the ranking.
        assert_eq!(m.at_threshold(0.55).count, 1);
        // Per prediction: 0.6 < 0.7 is left out although it ranks first, 0.5 ≥ 0.4 counts.
        let own = [0.7, 0.4];
        let at = m.at_thresholds(|i| own[i]);
        assert_eq!((at.count, at.precision, at.recall), (1, 1.0, 0.5));
        assert_eq!(m.at_thresholds(|_| 0.55), m.at_threshold(0.55));
    }

    /// xorshift64*: a tiny deterministic generator for the property test.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }
        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
        fn bbox(&mut self) -> BoxPx {
            let x = self.unit() * 600.0;
            let y = self.unit() * 300.0;
            [
                x,
                y,
                x + 1.0 + self.unit() * 80.0,
                y + 1.0 + self.unit() * 60.0,
            ]
        }
    }

    #[test]
    fn property_every_box_predicted_once_on_top_gives_one() {
        for seed in 1..=200u64 {
            let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
            let clips = 1 + rng.below(12) as usize;
            let mut gt: Vec<Vec<BoxPx>> = (0..clips)
                .map(|_| (0..rng.below(6)).map(|_| rng.bbox()).collect())
                .collect();
            if gt.iter().all(Vec::is_empty) {
                gt[0].push(rng.bbox());
            }
            let mut preds = Vec::new();
            // Everything else first in the file, and possibly on top of a true box: scores < 0.5.
            for _ in 0..rng.below(30) {
                let clip = rng.below(clips as u64) as usize;
                let bbox = match gt[clip].first() {
                    Some(&b) if rng.below(2) == 0 => b,
                    _ => rng.bbox(),
                };
                preds.push(pred(clip, bbox, rng.unit() * 0.5));
            }
            for (clip, boxes) in gt.iter().enumerate() {
                for &b in boxes {
                    preds.push(pred(clip, b, 0.5 + 0.5 * rng.unit()));
                }
            }
            // Shuffle the file order.
            for i in (1..preds.len()).rev() {
                preds.swap(i, rng.below(i as u64 + 1) as usize);
            }
            let m = match_predictions(&preds, &gt, 0.5);
            let curve = m.curve();
            assert_eq!(ap11(&curve), 1.0, "seed {seed}");
            assert!(
                close(ap_all(&curve), 1.0),
                "seed {seed}: {}",
                ap_all(&curve)
            );
            assert_eq!(m.num_tp(), m.num_gt, "seed {seed}");
        }
    }
}
