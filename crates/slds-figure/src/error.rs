//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in `slds-figure`: malformed files, missing
/// joints, bad configuration values, bad poses, failed renders.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FigureError {
    /// A file could not be read or written.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A text file is not valid UTF-8.
    #[error("{file}: not valid UTF-8 at byte {byte_offset}")]
    Encoding {
        /// The file (or name given to the parser).
        file: String,
        /// First invalid byte.
        byte_offset: usize,
    },
    /// A parse error at a given line (1-based; 0 = end of file / whole file).
    #[error("{file}:{line}: expected {expected}, found {found}")]
    Parse {
        /// The file (or name given to the parser).
        file: String,
        /// 1-based line number (0 when the problem is the end of the file).
        line: usize,
        /// What the parser expected.
        expected: String,
        /// What it found instead.
        found: String,
    },
    /// A joint needed by the 8-DOF figure is absent from the skeleton.
    #[error("{file}: skeleton has no {joint} joint (looked for {candidates})")]
    MissingJoint {
        /// The skeleton file.
        file: String,
        /// The role of the joint (e.g. "left knee").
        joint: String,
        /// The names looked for.
        candidates: String,
    },
    /// A configuration value is out of range.
    #[error("invalid configuration: {param} = {value}: {reason}")]
    InvalidConfig {
        /// The parameter name.
        param: String,
        /// Its value, formatted.
        value: String,
        /// Why it is rejected.
        reason: String,
    },
    /// Input data of the wrong shape or with non-finite values.
    #[error("invalid input {what}: {reason}")]
    InvalidInput {
        /// Which argument / index / time step.
        what: String,
        /// What is wrong.
        reason: String,
    },
    /// A motion has too few frames or a degenerate trajectory.
    #[error("{source_name}: {reason}")]
    Degenerate {
        /// The motion.
        source_name: String,
        /// What is degenerate.
        reason: String,
    },
    /// The SLDS layer rejected a model or a tracking step (`track`).
    #[error("{context}: {source}")]
    Infer {
        /// What was being done.
        context: String,
        /// The underlying error.
        #[source]
        source: slds_infer::InferError,
    },
    /// Rendering failed.
    #[error("render to {path} failed: {reason}")]
    Render {
        /// The output file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

impl FigureError {
    pub(crate) fn parse(
        file: &str,
        line: usize,
        expected: impl Into<String>,
        found: impl Into<String>,
    ) -> Self {
        let mut found: String = found.into();
        if found.len() > 80 {
            let mut cut = 80;
            while !found.is_char_boundary(cut) {
                cut -= 1;
            }
            found.truncate(cut);
            found.push('…');
        }
        FigureError::Parse {
            file: file.to_string(),
            line,
            expected: expected.into(),
            found,
        }
    }

    pub(crate) fn config(param: &str, value: impl std::fmt::Display, reason: &str) -> Self {
        FigureError::InvalidConfig {
            param: param.to_string(),
            value: value.to_string(),
            reason: reason.to_string(),
        }
    }

    pub(crate) fn input(what: impl Into<String>, reason: impl Into<String>) -> Self {
        FigureError::InvalidInput {
            what: what.into(),
            reason: reason.into(),
        }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        FigureError::Io {
            path: path.into(),
            source,
        }
    }
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, FigureError>;
