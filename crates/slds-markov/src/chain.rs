//! The discrete Markov chain `(pi0, Z)`.

use ndarray::{Array1, Array2};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::{MarkovError, STOCHASTIC_TOL};

/// A first-order Markov chain on `S` states.
///
/// `pi0[i] = P(s_0 = i)` and `z[[j, i]] = P(s_t = i | s_{t-1} = j)`
/// (row-stochastic, row = previous state; docs/math.md §1).
/// The element-wise logarithms are cached (`ln 0 = -inf`).
///
/// Serialises as `{ "pi0": .., "z": .. }`; deserialisation re-validates.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(try_from = "RawChain", into = "RawChain")]
pub struct MarkovChain {
    pi0: Array1<f64>,
    z: Array2<f64>,
    log_pi0: Array1<f64>,
    log_z: Array2<f64>,
}

/// Serialised form of [`MarkovChain`].
#[derive(Serialize, Deserialize)]
struct RawChain {
    pi0: Array1<f64>,
    z: Array2<f64>,
}

impl TryFrom<RawChain> for MarkovChain {
    type Error = MarkovError;
    fn try_from(r: RawChain) -> Result<Self, MarkovError> {
        MarkovChain::new(r.pi0, r.z)
    }
}

impl From<MarkovChain> for RawChain {
    fn from(c: MarkovChain) -> Self {
        RawChain { pi0: c.pi0, z: c.z }
    }
}

/// Check a probability vector: finite, non-negative, sums to one within
/// [`STOCHASTIC_TOL`]; returns the sum.
fn check_prob_row(
    values: impl Iterator<Item = f64>,
    param: &'static str,
    what: &'static str,
    row: Option<usize>,
) -> Result<f64, MarkovError> {
    let mut sum = 0.0;
    for (col, v) in values.enumerate() {
        if !v.is_finite() {
            return Err(MarkovError::NonFinite {
                param,
                row,
                col,
                value: v,
            });
        }
        if v < 0.0 {
            return Err(MarkovError::Negative {
                param,
                row,
                col,
                value: v,
            });
        }
        sum += v;
    }
    if (sum - 1.0).abs() > STOCHASTIC_TOL {
        return Err(MarkovError::NotStochastic { what, row, sum });
    }
    Ok(sum)
}

impl MarkovChain {
    /// Validate and build a chain.
    ///
    /// `pi0` must have length `S ≥ 1`, `z` shape `S × S`; every entry finite and
    /// `≥ 0` (zeros are allowed); `pi0` and every row of `z` must sum to one within
    /// [`STOCHASTIC_TOL`]. After the check they are renormalised exactly.
    pub fn new(pi0: Array1<f64>, z: Array2<f64>) -> Result<Self, MarkovError> {
        let s = pi0.len();
        if s == 0 {
            return Err(MarkovError::NoStates);
        }
        if z.dim() != (s, s) {
            return Err(MarkovError::ShapeMismatch {
                param: "transition",
                expected: vec![s, s],
                found: z.shape().to_vec(),
            });
        }
        let mut pi0 = pi0;
        let sum = check_prob_row(pi0.iter().copied(), "pi0", "pi0", None)?;
        pi0.mapv_inplace(|v| v / sum);
        // Own a standard-layout copy so the inference loops can use slices.
        let mut z = z.as_standard_layout().into_owned();
        for (j, mut row) in z.rows_mut().into_iter().enumerate() {
            let sum = check_prob_row(row.iter().copied(), "transition", "transition row", Some(j))?;
            row.mapv_inplace(|v| v / sum);
        }
        let log_pi0 = pi0.mapv(f64::ln);
        let log_z = z.mapv(f64::ln);
        Ok(MarkovChain {
            pi0,
            z,
            log_pi0,
            log_z,
        })
    }

    /// Number of states `S`.
    pub fn num_states(&self) -> usize {
        self.pi0.len()
    }

    /// Initial distribution `pi0`.
    pub fn pi0(&self) -> &Array1<f64> {
        &self.pi0
    }

    /// Transition matrix `Z` (row-stochastic, `z[[j, i]] = P(s_t = i | s_{t-1} = j)`),
    /// in standard (row-major) layout.
    pub fn transition(&self) -> &Array2<f64> {
        &self.z
    }

    /// `ln pi0` (`-inf` for zero entries).
    pub fn log_pi0(&self) -> &Array1<f64> {
        &self.log_pi0
    }

    /// `ln Z` (`-inf` for zero entries).
    pub fn log_transition(&self) -> &Array2<f64> {
        &self.log_z
    }

    /// Sample a state path of length `t`.
    pub fn sample(&self, t: usize, rng: &mut impl Rng) -> Vec<usize> {
        let mut out = Vec::with_capacity(t);
        if t == 0 {
            return out;
        }
        let zs = self.z.as_slice().expect("standard layout by construction");
        let s = self.num_states();
        let mut cur = sample_categorical(self.pi0.as_slice().expect("owned 1-d"), rng);
        out.push(cur);
        for _ in 1..t {
            cur = sample_categorical(&zs[cur * s..(cur + 1) * s], rng);
            out.push(cur);
        }
        out
    }

    /// A stationary distribution `π = π Z`.
    ///
    /// Solved directly (`(Zᵀ − I) π = 0` with one equation replaced by `Σ π = 1`,
    /// Gaussian elimination with partial pivoting). If that system is singular
    /// (a reducible chain, whose stationary distribution is not unique), falls back
    /// to power iteration of the lazy chain `(I + Z)/2` started from `pi0`, which
    /// converges to the stationary distribution reached from `pi0`.
    pub fn stationary(&self) -> Array1<f64> {
        let s = self.num_states();
        // a = Zᵀ − I, last row replaced by ones.
        let mut a = vec![0.0; s * s];
        let mut b = vec![0.0; s];
        for r in 0..s {
            for c in 0..s {
                a[r * s + c] = self.z[[c, r]] - if r == c { 1.0 } else { 0.0 };
            }
        }
        for c in 0..s {
            a[(s - 1) * s + c] = 1.0;
        }
        b[s - 1] = 1.0;
        if let Some(x) = solve_dense(&mut a, &mut b, s) {
            if x.iter().all(|&v| v > -1e-10 && v.is_finite()) {
                let mut p = Array1::from(x).mapv(|v| v.max(0.0));
                let sum = p.sum();
                p /= sum;
                return p;
            }
        }
        // Fallback: lazy power iteration.
        let mut p = self.pi0.clone();
        let mut next = Array1::zeros(s);
        for _ in 0..1_000_000 {
            next.assign(&p.dot(&self.z));
            next += &p;
            next *= 0.5;
            let diff = next
                .iter()
                .zip(p.iter())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            std::mem::swap(&mut p, &mut next);
            if diff < 1e-15 {
                break;
            }
        }
        let sum = p.sum();
        p / sum
    }
}

/// Gaussian elimination with partial pivoting on a dense row-major `n × n`
/// system; `None` if singular (pivot below `1e-12` relative to the largest entry).
fn solve_dense(a: &mut [f64], b: &mut [f64], n: usize) -> Option<Vec<f64>> {
    let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    for k in 0..n {
        let (piv, pv) = (k..n)
            .map(|r| (r, a[r * n + k].abs()))
            .fold((k, -1.0), |acc, x| if x.1 > acc.1 { x } else { acc });
        if pv <= 1e-12 * scale {
            return None;
        }
        if piv != k {
            for c in 0..n {
                a.swap(k * n + c, piv * n + c);
            }
            b.swap(k, piv);
        }
        let d = a[k * n + k];
        for r in k + 1..n {
            let f = a[r * n + k] / d;
            if f != 0.0 {
                for c in k..n {
                    a[r * n + c] -= f * a[k * n + c];
                }
                b[r] -= f * b[k];
            }
        }
    }
    let mut x = vec![0.0; n];
    for k in (0..n).rev() {
        let mut acc = b[k];
        for c in k + 1..n {
            acc -= a[k * n + c] * x[c];
        }
        x[k] = acc / a[k * n + k];
    }
    Some(x)
}

/// Draw an index from an (approximately) normalised probability vector by
/// inverse CDF. Robust to round-off: falls back to the last positive entry.
pub(crate) fn sample_categorical(p: &[f64], rng: &mut impl Rng) -> usize {
    let total: f64 = p.iter().sum();
    let u = rng.random::<f64>() * total;
    let mut acc = 0.0;
    let mut last_pos = 0;
    for (i, &v) in p.iter().enumerate() {
        if v > 0.0 {
            acc += v;
            last_pos = i;
            if u < acc {
                return i;
            }
        }
    }
    last_pos
}
