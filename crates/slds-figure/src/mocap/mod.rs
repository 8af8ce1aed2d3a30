//! Readers for the motion-capture formats of the CMU database: Acclaim ASF
//! skeletons, AMC motions and BVH files.
//!
//! The parsers are tolerant of CRLF line endings, `#` comments, blank lines and
//! any channel order; malformed input is a [`FigureError::Parse`] naming the
//! file, the 1-based line, what was expected and what was found. They never
//! panic, whatever the bytes (checked by a proptest).

mod amc;
mod asf;
mod bvh;

pub use amc::{parse_amc, read_amc, Amc};
pub use asf::{parse_asf, read_asf, Asf, AsfBone, AsfRoot, AsfUnits};
pub use bvh::{parse_bvh, read_bvh, Bvh, BvhJoint, BvhOptions};

use crate::error::{FigureError, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A degree of freedom of a joint: a translation or a rotation about one axis,
/// or the ASF length channel `l` (read but ignored by the kinematics).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Channel {
    /// Translation along x.
    Tx,
    /// Translation along y.
    Ty,
    /// Translation along z.
    Tz,
    /// Rotation about x.
    Rx,
    /// Rotation about y.
    Ry,
    /// Rotation about z.
    Rz,
    /// ASF bone-length channel.
    L,
}

impl Channel {
    /// Parses an ASF/AMC name (`tx`, `RX`, `l`, …; case-insensitive).
    pub fn from_asf(tok: &str) -> Option<Self> {
        Some(match tok.to_ascii_lowercase().as_str() {
            "tx" => Channel::Tx,
            "ty" => Channel::Ty,
            "tz" => Channel::Tz,
            "rx" => Channel::Rx,
            "ry" => Channel::Ry,
            "rz" => Channel::Rz,
            "l" => Channel::L,
            _ => return None,
        })
    }

    /// Parses a BVH name (`Xposition`, `Zrotation`, …; case-insensitive).
    pub fn from_bvh(tok: &str) -> Option<Self> {
        Some(match tok.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Tx,
            "yposition" => Channel::Ty,
            "zposition" => Channel::Tz,
            "xrotation" => Channel::Rx,
            "yrotation" => Channel::Ry,
            "zrotation" => Channel::Rz,
            _ => return None,
        })
    }

    /// The axis index (0 = x, 1 = y, 2 = z); `None` for the length channel.
    pub fn axis(self) -> Option<usize> {
        match self {
            Channel::Tx | Channel::Rx => Some(0),
            Channel::Ty | Channel::Ry => Some(1),
            Channel::Tz | Channel::Rz => Some(2),
            Channel::L => None,
        }
    }

    /// True for rotations.
    pub fn is_rotation(self) -> bool {
        matches!(self, Channel::Rx | Channel::Ry | Channel::Rz)
    }

    /// True for translations.
    pub fn is_translation(self) -> bool {
        matches!(self, Channel::Tx | Channel::Ty | Channel::Tz)
    }
}

/// Decodes UTF-8, reporting the first bad byte.
pub(crate) fn decode<'a>(bytes: &'a [u8], file: &str) -> Result<&'a str> {
    std::str::from_utf8(bytes).map_err(|e| FigureError::Encoding {
        file: file.to_string(),
        byte_offset: e.valid_up_to(),
    })
}

/// Reads a whole file.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| FigureError::io(path, e))
}

/// Lines with their 1-based numbers, `\r` and `#` comments removed, trimmed,
/// blank lines skipped.
pub(crate) fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.split('\n').enumerate().filter_map(|(i, l)| {
        let l = match l.find('#') {
            Some(p) => &l[..p],
            None => l,
        };
        let l = l.trim();
        if l.is_empty() {
            None
        } else {
            Some((i + 1, l))
        }
    })
}

/// Parses a finite float token.
pub(crate) fn parse_f64(tok: &str, file: &str, line: usize, what: &str) -> Result<f64> {
    match tok.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(FigureError::parse(file, line, what, format!("'{tok}'"))),
    }
}

/// Parses exactly three floats from the tokens.
pub(crate) fn parse_v3<'a>(
    toks: &mut impl Iterator<Item = &'a str>,
    file: &str,
    line: usize,
    what: &str,
) -> Result<[f64; 3]> {
    let mut v = [0.0; 3];
    for x in v.iter_mut() {
        let t = toks
            .next()
            .ok_or_else(|| FigureError::parse(file, line, what, "end of line"))?;
        *x = parse_f64(t, file, line, what)?;
    }
    Ok(v)
}

/// A file name for error messages.
pub(crate) fn display_name(path: &Path) -> String {
    path.display().to_string()
}
