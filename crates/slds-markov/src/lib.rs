//! # slds-markov
//!
//! The discrete half of a switching linear dynamic system, and the
//! Gaussian-output HMM baseline (Pavlović, Rehg & MacCormick, NIPS 2000, §5;
//! `docs/math.md` §1, §7, §8).
//!
//! * [`MarkovChain`]: a validated `(pi0, Z)` with row-stochastic
//!   `Z[j][i] = P(s_t = i | s_{t-1} = j)`.
//! * Inference given a `T × S` matrix of per-state log-likelihoods (any engine
//!   that can produce one reuses these): [`forward_backward`] (or the reusable
//!   [`ForwardBackward`] workspace), [`forward_filter`], [`viterbi`], [`ffbs`].
//! * [`compose_blocks`]: block-diagonal composition of chains (walk ⊕ jog).
//! * [`GaussianHmm`]: HMM with full or diagonal Gaussian outputs; Baum–Welch EM
//!   over many sequences with [`HmmFitConfig`] (seeded k-means++ start, rayon
//!   over sequences, thread-count independent results); composition of HMMs
//!   with [`GaussianHmm::compose`].
//!
//! This crate knows nothing about the continuous state of the SLDS.
//!
//! ```
//! use ndarray::array;
//! use slds_markov::{forward_backward, viterbi, FbOptions, MarkovChain};
//!
//! let chain = MarkovChain::new(array![0.5, 0.5], array![[0.9, 0.1], [0.2, 0.8]])?;
//! let log_lik = array![[-1.0, -3.0], [-2.0, -0.5], [-0.1, -4.0]];
//! let post = forward_backward(&chain, log_lik.view(), &FbOptions::default())?;
//! assert!((post.marginals.row(0).sum() - 1.0).abs() < 1e-12);
//! let (path, score) = viterbi(&chain, log_lik.view())?;
//! assert_eq!(path.len(), 3);
//! assert!(score <= post.log_likelihood);
//! # Ok::<(), slds_markov::MarkovError>(())
//! ```
#![warn(missing_docs)]

mod chain;
mod compose;
mod error;
mod fit;
mod gauss;
mod hmm;
mod inference;

pub use chain::MarkovChain;
pub use compose::{compose_blocks, BlockChain};
pub use error::MarkovError;
pub use fit::{HmmFit, HmmFitConfig, HmmFitConfigBuilder};
pub use hmm::{CovarianceKind, Covariances, GaussianHmm, Predictive};
pub use inference::{
    ffbs, forward_backward, forward_filter, viterbi, FbOptions, Filtered, ForwardBackward,
    Posterior,
};

/// Tolerance on `|Σ p − 1|` for `pi0` and every row of the transition matrix
/// accepted by [`MarkovChain::new`] (rows are then renormalised exactly).
pub const STOCHASTIC_TOL: f64 = 1e-8;
