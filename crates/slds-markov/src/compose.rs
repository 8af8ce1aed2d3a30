//! Block-diagonal composition of chains (docs/math.md §8).

use ndarray::{Array1, Array2, ArrayView2};
use serde::{Deserialize, Serialize};

use crate::{MarkovChain, MarkovError};

/// A chain made of `B` blocks, as built by [`compose_blocks`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BlockChain {
    /// The composite chain on `Σ_b S_b` states.
    pub chain: MarkovChain,
    /// `B + 1` offsets: block `b` is states `offsets[b]..offsets[b+1]`.
    pub offsets: Vec<usize>,
}

impl BlockChain {
    /// Number of blocks `B`.
    pub fn num_blocks(&self) -> usize {
        self.offsets.len() - 1
    }

    /// The block that composite state `state` belongs to, `None` if out of range.
    pub fn block_of(&self, state: usize) -> Option<usize> {
        if state >= *self.offsets.last()? {
            return None;
        }
        Some(self.offsets.partition_point(|&o| o <= state) - 1)
    }

    /// Block labels of a state path (e.g. a Viterbi path): the block of `s*_t`.
    /// Errors if a state is out of range.
    pub fn label_path(&self, path: &[usize]) -> Result<Vec<usize>, MarkovError> {
        path.iter()
            .enumerate()
            .map(|(t, &s)| {
                self.block_of(s).ok_or(MarkovError::ShapeMismatch {
                    param: "path (state index)",
                    expected: vec![self.chain.num_states()],
                    found: vec![t, s],
                })
            })
            .collect()
    }

    /// Posterior block masses `T × B`: `Σ_{i ∈ block b} P(s_t = i | Y)`.
    pub fn block_marginals(&self, marginals: ArrayView2<f64>) -> Result<Array2<f64>, MarkovError> {
        let (t, s) = marginals.dim();
        if s != self.chain.num_states() {
            return Err(MarkovError::ShapeMismatch {
                param: "marginals",
                expected: vec![t, self.chain.num_states()],
                found: vec![t, s],
            });
        }
        let b = self.num_blocks();
        let mut out = Array2::zeros((t, b));
        for (row, mut orow) in marginals.rows().into_iter().zip(out.rows_mut()) {
            for k in 0..b {
                orow[k] = row
                    .slice(ndarray::s![self.offsets[k]..self.offsets[k + 1]])
                    .sum();
            }
        }
        Ok(out)
    }

    /// Segmentation from marginals: frame `t` gets the block with the largest
    /// posterior mass (ties → lower block index).
    pub fn label_marginals(&self, marginals: ArrayView2<f64>) -> Result<Vec<usize>, MarkovError> {
        let bm = self.block_marginals(marginals)?;
        Ok(bm
            .rows()
            .into_iter()
            .map(|r| {
                let mut best = 0;
                for (k, &v) in r.iter().enumerate() {
                    if v > r[best] {
                        best = k;
                    }
                }
                best
            })
            .collect())
    }
}

/// Compose chains into one block chain (docs/math.md §8).
///
/// Within block `b`, row `j` of chain `b` is scaled by `1 − eps`, and the
/// remaining `eps` is split uniformly over the other `B − 1` blocks, each entered
/// through its own `pi0`: `Z[(b,j), (c,k)] = eps/(B−1) · pi0_c[k]` for `c ≠ b`.
/// The initial distribution is the concatenation of the `pi0_b / B`.
/// With a single chain, `eps` is validated but has no effect.
///
/// Errors: [`MarkovError::NoBlocks`] for an empty slice,
/// [`MarkovError::InvalidEpsilon`] unless `0 ≤ eps ≤ 1`.
pub fn compose_blocks(chains: &[&MarkovChain], eps: f64) -> Result<BlockChain, MarkovError> {
    if chains.is_empty() {
        return Err(MarkovError::NoBlocks);
    }
    if !(eps.is_finite() && (0.0..=1.0).contains(&eps)) {
        return Err(MarkovError::InvalidEpsilon { eps });
    }
    let nb = chains.len();
    let mut offsets = Vec::with_capacity(nb + 1);
    offsets.push(0);
    for c in chains {
        offsets.push(offsets.last().copied().unwrap_or(0) + c.num_states());
    }
    let s = offsets[nb];
    let mut pi0 = Array1::zeros(s);
    let mut z = Array2::zeros((s, s));
    let (stay, leave) = if nb == 1 {
        (1.0, 0.0)
    } else {
        (1.0 - eps, eps / (nb - 1) as f64)
    };
    for (b, cb) in chains.iter().enumerate() {
        let ob = offsets[b];
        for (i, &p) in cb.pi0().iter().enumerate() {
            pi0[ob + i] = p / nb as f64;
        }
        for j in 0..cb.num_states() {
            for (i, &v) in cb.transition().row(j).iter().enumerate() {
                z[[ob + j, ob + i]] = stay * v;
            }
            for (c, cc) in chains.iter().enumerate() {
                if c == b {
                    continue;
                }
                for (k, &p) in cc.pi0().iter().enumerate() {
                    z[[ob + j, offsets[c] + k]] = leave * p;
                }
            }
        }
    }
    Ok(BlockChain {
        chain: MarkovChain::new(pi0, z)?,
        offsets,
    })
}
