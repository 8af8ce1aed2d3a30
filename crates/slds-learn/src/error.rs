//! The crate's error type.

use slds_infer::InferError;
use slds_markov::MarkovError;
use thiserror::Error;

/// Everything that can go wrong in `slds-learn`.
///
/// Variants name the regime, parameter, sequence, time step or file field
/// involved, so that the caller knows what to change.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum LearnError {
    /// An error from the inference layer (model validation, an E-step engine).
    #[error(transparent)]
    Infer(#[from] InferError),
    /// An error from the discrete layer (chain validation, HMM inference).
    #[error(transparent)]
    Markov(#[from] MarkovError),
    /// An E-step failed on one sequence.
    #[error("E-step failed on sequence {sequence} (EM iteration {iteration}): {source}")]
    EStep {
        /// Index of the sequence.
        sequence: usize,
        /// EM iteration (1-based).
        iteration: usize,
        /// The engine's error.
        #[source]
        source: InferError,
    },
    /// A training sequence does not fit the model (wrong width, infinite entry, empty).
    #[error("training sequence {sequence}: {source}")]
    InvalidSequence {
        /// Index of the sequence.
        sequence: usize,
        /// What is wrong.
        #[source]
        source: InferError,
    },
    /// A configuration option is invalid.
    #[error("invalid configuration `{param}`: {reason}")]
    InvalidConfig {
        /// Option name.
        param: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The training data are unusable (empty, wrong width, non-finite, too short).
    #[error("invalid data: {reason}")]
    InvalidData {
        /// What is wrong, naming the sequence / time step / component.
        reason: String,
    },
    /// A Cholesky solve of the M-step (or of the least-squares initialisation)
    /// failed: the statistics matrix is not positive definite.
    #[error(
        "M-step solve for `{param}` of regime {regime} failed: the statistics matrix is not positive \
         definite (pivot {pivot}); add a ridge or hold the parameter fixed"
    )]
    SolveFailed {
        /// Regime (0 for the shared emission, whose row is named in `param`, e.g. `c[3]`).
        regime: usize,
        /// Parameter being estimated (`a`, `b`, `c`, …).
        param: String,
        /// Failing pivot.
        pivot: usize,
    },
    /// An estimated covariance is not positive definite after the floor (e.g. the floor is 0).
    #[error(
        "estimated covariance `{param}` of regime {regime} is not positive definite (smallest eigenvalue \
         {min_eig:e}); use a positive covariance floor"
    )]
    NotPositiveDefinite {
        /// Regime (0 for the shared emission).
        regime: usize,
        /// Parameter (`q`, `r`, `initial.cov`).
        param: &'static str,
        /// Smallest eigenvalue after the floor.
        min_eig: f64,
    },
    /// The engine's objective became non-finite.
    #[error("objective is not finite at EM iteration {iteration}: {value}")]
    NonFiniteObjective {
        /// EM iteration (1-based).
        iteration: usize,
        /// The value.
        value: f64,
    },
    /// A file could not be read or written.
    #[error("I/O error on `{path}`: {source}")]
    Io {
        /// The path.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A model file is malformed (bad JSON, truncated or corrupted bincode).
    #[error("malformed model file: {reason}")]
    Format {
        /// What is wrong.
        reason: String,
    },
    /// A model file has an unknown magic, format name or kind.
    #[error("not an slds model file: {reason}")]
    WrongKind {
        /// What was found.
        reason: String,
    },
    /// A model file has an unsupported version.
    #[error("unsupported model file version {found} (this build reads version {supported})")]
    WrongVersion {
        /// Version in the file.
        found: u64,
        /// Version this build reads and writes.
        supported: u64,
    },
    /// A model file field is inconsistent (counts vs arrays, ragged rows).
    #[error("model file field `{field}`: {reason}")]
    Field {
        /// Field path, e.g. `dynamics[1].a[3]`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A checkpoint to resume from was written for another fit.
    #[error("checkpoint `{path}` does not belong to this fit: {what}; start afresh without --resume (or with the original options and data)")]
    CheckpointMismatch {
        /// The checkpoint file.
        path: String,
        /// What differs (kind of fit, data, options, with both values).
        what: String,
    },
    /// A checkpoint file is unreadable (wrong magic, version, truncated).
    #[error("checkpoint `{path}`: {reason}")]
    BadCheckpoint {
        /// The checkpoint file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A run that the resumed checkpoint records as failed.
    #[error("failed before the checkpoint was resumed: {message}")]
    FailedBefore {
        /// The run's error message.
        message: String,
    },
    /// A feature the learner does not support for this model.
    #[error("unsupported: {reason}")]
    Unsupported {
        /// What and why.
        reason: String,
    },
}

impl LearnError {
    pub(crate) fn config(param: &'static str, reason: impl Into<String>) -> Self {
        LearnError::InvalidConfig {
            param,
            reason: reason.into(),
        }
    }
    pub(crate) fn data(reason: impl Into<String>) -> Self {
        LearnError::InvalidData {
            reason: reason.into(),
        }
    }
    pub(crate) fn field(field: impl Into<String>, reason: impl Into<String>) -> Self {
        LearnError::Field {
            field: field.into(),
            reason: reason.into(),
        }
    }
}
