//! Spliced test sequences (paper §5): random walk and jog segments joined
//! with B-spline smoothing across each join, and frame accuracy.

use ndarray::{s, Array2, ArrayView2, Axis};
use rand::Rng;

/// One spliced test sequence and its per-frame truth.
#[derive(Clone, Debug)]
pub struct Splice {
    /// `T × M` observations (same units as the segments).
    pub y: Array2<f64>,
    /// Class index per frame (`0` = first class, e.g. walk; `1` = second).
    pub truth: Vec<usize>,
    /// Frame index of each join.
    pub joins: Vec<usize>,
}

/// How splices are drawn.
#[derive(Clone, Debug)]
pub struct SpliceConfig {
    /// Number of segments per splice (classes alternate, the first is random).
    pub segments: usize,
    /// Minimum and maximum segment length in frames.
    pub min_len: usize,
    /// Maximum segment length in frames.
    pub max_len: usize,
    /// Half-width in frames of the B-spline blend around each join.
    pub blend: usize,
}

impl Default for SpliceConfig {
    fn default() -> Self {
        Self {
            segments: 4,
            min_len: 20,
            max_len: 40,
            blend: 3,
        }
    }
}

/// Draws one splice from per-class pools of sequences (`pools[c]` holds the
/// held-out sequences of class `c`, each `T_k × M`). Segments alternate
/// between the classes; each is a random window of a random sequence of its
/// class (shorter sequences give shorter segments).
pub fn draw_splice(
    pools: &[Vec<ArrayView2<f64>>],
    cfg: &SpliceConfig,
    rng: &mut impl Rng,
) -> Splice {
    assert!(pools.len() >= 2 && pools.iter().all(|p| !p.is_empty()));
    let m = pools[0][0].ncols();
    let mut class = rng.random_range(0..pools.len());
    let mut parts: Vec<Array2<f64>> = Vec::new();
    let mut truth = Vec::new();
    let mut joins = Vec::new();
    for k in 0..cfg.segments {
        let pool = &pools[class];
        let si = rng.random_range(0..pool.len());
        let seq = pool[si];
        let want = rng.random_range(cfg.min_len..=cfg.max_len);
        let len = want.min(seq.nrows());
        let start = rng.random_range(0..=seq.nrows() - len);
        if !parts.is_empty() {
            joins.push(truth.len());
        }
        truth.extend(std::iter::repeat_n(class, len));
        parts.push(seq.slice(s![start..start + len, ..]).to_owned());
        if k + 1 < cfg.segments {
            class = (class + 1 + rng.random_range(0..pools.len() - 1)) % pools.len();
        }
    }
    let views: Vec<_> = parts.iter().map(|p| p.view()).collect();
    let mut y = ndarray::concatenate(Axis(0), &views).expect("same width");
    debug_assert_eq!(y.ncols(), m);
    for &j in &joins {
        bspline_blend(&mut y, j, cfg.blend);
    }
    Splice { y, truth, joins }
}

/// Replaces the frames strictly between `j-w` and `j+w` around a join at
/// frame `j` by a cubic Bézier segment (a clamped cubic B-spline with four
/// control points) from frame `j-w` to frame `j+w`, with end tangents taken
/// from the neighbouring untouched frames. The result is C¹ at both ends of
/// the blend, and the step at the join is spread over `2w` frames.
pub fn bspline_blend(y: &mut Array2<f64>, j: usize, w: usize) {
    let t = y.nrows();
    if w == 0 || j < w + 1 || j + w + 2 > t {
        return;
    }
    let a0 = j - w - 1;
    let a1 = j - w;
    let b1 = j + w;
    let b2 = j + w + 1;
    let n = 2 * w; // the curve spans frames a1 ..= b1
    for c in 0..y.ncols() {
        let ya0 = y[[a0, c]];
        let ya1 = y[[a1, c]];
        let yb1 = y[[b1, c]];
        let yb2 = y[[b2, c]];
        let p0 = ya1;
        let p1 = ya1 + (ya1 - ya0) * (n as f64) / 3.0;
        let p3 = yb1;
        let p2 = yb1 - (yb2 - yb1) * (n as f64) / 3.0;
        for k in 1..n {
            let u = k as f64 / n as f64;
            let v = 1.0 - u;
            let val = v * v * v * p0 + 3.0 * v * v * u * p1 + 3.0 * v * u * u * p2 + u * u * u * p3;
            y[[a1 + k, c]] = val;
        }
    }
}

/// Fraction of frames whose predicted class equals the truth.
pub fn frame_accuracy(truth: &[usize], pred: &[usize]) -> f64 {
    assert_eq!(truth.len(), pred.len(), "label lengths differ");
    if truth.is_empty() {
        return f64::NAN;
    }
    let hits = truth.iter().zip(pred).filter(|(a, b)| a == b).count();
    hits as f64 / truth.len() as f64
}

/// Mean and (sample) standard deviation.
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn accuracy_counts_frames() {
        assert_eq!(frame_accuracy(&[0, 0, 1, 1], &[0, 1, 1, 1]), 0.75);
    }

    #[test]
    fn splice_truth_matches_pieces() {
        let a = Array2::from_elem((60, 2), 0.0);
        let b = Array2::from_elem((60, 2), 10.0);
        let pools = vec![vec![a.view()], vec![b.view()]];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let sp = draw_splice(&pools, &SpliceConfig::default(), &mut rng);
        assert_eq!(sp.truth.len(), sp.y.nrows());
        assert_eq!(sp.joins.len(), SpliceConfig::default().segments - 1);
        // Away from the joins, values identify the class.
        for (t, &c) in sp.truth.iter().enumerate() {
            if sp.joins.iter().all(|&j| t + 4 < j || t > j + 4) {
                assert_eq!(sp.y[[t, 0]], if c == 0 { 0.0 } else { 10.0 });
            }
        }
        // The blend is monotone across a join between constant pieces.
        let j = sp.joins[0];
        let col: Vec<f64> = (j - 4..j + 4).map(|t| sp.y[[t, 0]]).collect();
        let up = col.windows(2).all(|w| w[1] >= w[0] - 1e-12);
        let down = col.windows(2).all(|w| w[1] <= w[0] + 1e-12);
        assert!(up || down, "blend not monotone: {col:?}");
        assert!(
            col.iter().any(|v| *v > 0.5 && *v < 9.5),
            "no blending: {col:?}"
        );
    }
}
