//! The error type of this crate.

use thiserror::Error;

use crate::STOCHASTIC_TOL;

fn at(row: &Option<usize>, col: &usize) -> String {
    match row {
        Some(r) => format!("[{r}, {col}]"),
        None => format!("[{col}]"),
    }
}

fn row_suffix(row: &Option<usize>) -> String {
    match row {
        Some(r) => format!(" {r}"),
        None => String::new(),
    }
}

/// Everything that can go wrong in `slds-markov`.
///
/// Every variant names the parameter (and row / column / time step /
/// sequence) that caused it, so the caller can act on it.
#[derive(Debug, Clone, Error)]
#[non_exhaustive]
pub enum MarkovError {
    /// A probability vector (`what = "pi0"`) or a transition row
    /// (`what = "transition row"`, `row = Some(j)`) does not sum to one
    /// within [`STOCHASTIC_TOL`].
    #[error("{what}{} is not stochastic: its entries sum to {sum}, expected 1 within {tol}", row_suffix(.row), tol = STOCHASTIC_TOL)]
    NotStochastic {
        /// `"pi0"` or `"transition row"`.
        what: &'static str,
        /// The offending row of the transition matrix, `None` for `pi0`.
        row: Option<usize>,
        /// The sum that was found.
        sum: f64,
    },
    /// A probability is negative.
    #[error("{param}{} = {value} is negative; probabilities must be >= 0", at(.row, .col))]
    Negative {
        /// Which parameter (`"pi0"`, `"transition"`).
        param: &'static str,
        /// Row (for matrices), `None` for vectors.
        row: Option<usize>,
        /// Column (for matrices) or index (for vectors).
        col: usize,
        /// The negative value.
        value: f64,
    },
    /// An array has the wrong shape.
    #[error("{param} has shape {found:?}, expected {expected:?}")]
    ShapeMismatch {
        /// Which parameter.
        param: &'static str,
        /// The expected shape.
        expected: Vec<usize>,
        /// The shape that was passed.
        found: Vec<usize>,
    },
    /// An entry is NaN or infinite where that is not allowed.
    ///
    /// For log-likelihood matrices `row` is the time step and `col` the state;
    /// `-inf` log-likelihoods are allowed (impossible state), `NaN` and `+inf` are not.
    #[error("{param}{} = {value} is not finite", at(.row, .col))]
    NonFinite {
        /// Which parameter.
        param: &'static str,
        /// Row / time step, `None` for vectors.
        row: Option<usize>,
        /// Column / state / index.
        col: usize,
        /// The offending value.
        value: f64,
    },
    /// A sequence has no time steps.
    #[error("sequence {sequence} is empty (T = 0)")]
    EmptySequence {
        /// Index of the sequence (0 for single-sequence functions).
        sequence: usize,
    },
    /// A model with zero states.
    #[error("a Markov chain needs at least one state")]
    NoStates,
    /// The observations have probability zero under the model: no state
    /// sequence with non-zero prior probability has a finite log-likelihood
    /// at time step `t`.
    #[error("observations impossible under the model at time step {t} (sequence {sequence})")]
    ImpossibleObservations {
        /// Sequence index (0 for single-sequence functions).
        sequence: usize,
        /// The first time step at which the probability became zero.
        t: usize,
    },
    /// `compose_blocks` was called with an invalid `eps`.
    #[error("block switching probability eps = {eps} must be finite and in [0, 1]")]
    InvalidEpsilon {
        /// The offending value.
        eps: f64,
    },
    /// `compose_blocks` was called with no chains.
    #[error("compose_blocks needs at least one chain")]
    NoBlocks,
    /// An invalid configuration option.
    #[error("invalid option {param}: {reason}")]
    InvalidConfig {
        /// Which option.
        param: &'static str,
        /// What is wrong and what is allowed.
        reason: String,
    },
    /// A covariance matrix (or variance vector) is not positive definite.
    #[error(
        "covariance of state {state} is not positive definite (Cholesky pivot {pivot} = {value})"
    )]
    NotPositiveDefinite {
        /// The HMM state whose covariance failed.
        state: usize,
        /// The pivot index at which the factorisation failed.
        pivot: usize,
        /// The non-positive (or non-finite) pivot value.
        value: f64,
    },
    /// A sequence's observation dimension differs from the model's.
    #[error("sequence {sequence} has observation dimension {found}, expected {expected}")]
    DimensionMismatch {
        /// Sequence index.
        sequence: usize,
        /// The model's observation dimension.
        expected: usize,
        /// The sequence's dimension.
        found: usize,
    },
    /// Not enough data to initialise the requested number of states.
    #[error("need at least {needed} frames in total to fit {needed} states, found {found}")]
    TooFewFrames {
        /// Frames needed.
        needed: usize,
        /// Frames available.
        found: usize,
    },
    /// Models being composed are incompatible.
    #[error("cannot compose HMM {index}: {reason}")]
    IncompatibleModels {
        /// Index of the offending model.
        index: usize,
        /// What differs.
        reason: String,
    },
    /// A rayon thread pool could not be built (only `fit_with_threads`).
    #[error("could not build a thread pool: {0}")]
    ThreadPool(String),
}
