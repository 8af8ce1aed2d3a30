//! Acclaim motion files (`.amc`).

use super::{content_lines, decode, display_name, parse_f64, read_bytes};
use crate::error::{FigureError, Result};
use ndarray::Array2;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// A parsed AMC motion: one row of values per frame, columns laid out bone by
/// bone in the order of the first frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Amc {
    /// The file it was read from (or the name given to the parser).
    pub file: String,
    /// `:DEGREES` (true) or `:RADIANS` (false); degrees when neither is given.
    pub degrees: bool,
    /// Whether `:FULLY-SPECIFIED` was present.
    pub fully_specified: bool,
    /// `(bone name, number of values)` in column order.
    pub bones: Vec<(String, usize)>,
    /// The frame numbers as written in the file.
    pub frame_numbers: Vec<i64>,
    /// `frames × values`, in file units (angles in degrees or radians, lengths
    /// in skeleton units).
    pub data: Array2<f64>,
}

impl Amc {
    /// Number of frames.
    pub fn n_frames(&self) -> usize {
        self.data.nrows()
    }

    /// Checks internal consistency (useful for hand-built values; parsed files
    /// always pass): bone value counts add up to the table width, one frame
    /// number per row.
    pub fn validate(&self) -> Result<()> {
        let width: usize = self.bones.iter().map(|(_, n)| n).sum();
        if width != self.data.ncols() || self.frame_numbers.len() != self.data.nrows() {
            return Err(FigureError::input(
                format!("{} table", self.file),
                format!(
                    "{}×{} values for {} frame numbers and {width} bone values",
                    self.data.nrows(),
                    self.data.ncols(),
                    self.frame_numbers.len()
                ),
            ));
        }
        Ok(())
    }

    /// Column offset and value count of `bone` (case-insensitive).
    pub fn bone_columns(&self, bone: &str) -> Option<(usize, usize)> {
        let mut off = 0;
        for (n, c) in &self.bones {
            if n.eq_ignore_ascii_case(bone) {
                return Some((off, *c));
            }
            off += c;
        }
        None
    }
}

/// Reads an AMC file.
pub fn read_amc(path: &Path) -> Result<Amc> {
    let bytes = read_bytes(path)?;
    parse_amc(&bytes, &display_name(path))
}

/// Parses AMC text (`file` is used in error messages).
pub fn parse_amc(bytes: &[u8], file: &str) -> Result<Amc> {
    let text = decode(bytes, file)?;
    let mut degrees = true;
    let mut fully_specified = false;
    let mut bones: Vec<(String, usize)> = Vec::new();
    let mut layout: HashMap<String, (usize, usize, usize)> = HashMap::new(); // off, n, bone idx
    let mut width = 0usize;
    let mut values: Vec<f64> = Vec::new();
    let mut frame_numbers: Vec<i64> = Vec::new();
    let mut row: Vec<f64> = Vec::new();
    let mut seen: Vec<bool> = Vec::new();
    let mut frame_line = 0usize;
    let mut in_frame = false;

    // Closes the current frame, checking it is complete.
    let finish = |row: &mut Vec<f64>,
                  seen: &mut Vec<bool>,
                  values: &mut Vec<f64>,
                  bones: &[(String, usize)],
                  frame_line: usize,
                  at_line: usize|
     -> Result<()> {
        if let Some(i) = seen.iter().position(|s| !s) {
            return Err(FigureError::parse(
                file,
                at_line,
                format!(
                    "a '{}' line in the frame starting at line {frame_line}",
                    bones[i].0
                ),
                if at_line == 0 {
                    "end of file".to_string()
                } else {
                    "the next frame".to_string()
                },
            ));
        }
        values.extend_from_slice(row);
        seen.iter_mut().for_each(|s| *s = false);
        Ok(())
    };

    for (ln, l) in content_lines(text) {
        if let Some(rest) = l.strip_prefix(':') {
            let key = rest
                .split_whitespace()
                .next()
                .unwrap_or("")
                .to_ascii_uppercase();
            match key.as_str() {
                "FULLY-SPECIFIED" => fully_specified = true,
                "DEGREES" => degrees = true,
                "RADIANS" => degrees = false,
                _ => {}
            }
            continue;
        }
        let mut toks = l.split_whitespace();
        let first = toks.next().unwrap_or("");
        let rest: Vec<&str> = toks.collect();
        if rest.is_empty() {
            if let Ok(n) = first.parse::<i64>() {
                // A new frame.
                if in_frame {
                    if frame_numbers.len() == 1 {
                        // First frame defines the layout.
                        width = row.len();
                        seen = vec![true; bones.len()];
                    }
                    finish(&mut row, &mut seen, &mut values, &bones, frame_line, ln)?;
                }
                if let Some(&prev) = frame_numbers.last() {
                    if n <= prev {
                        return Err(FigureError::parse(
                            file,
                            ln,
                            format!("a frame number greater than {prev}"),
                            n.to_string(),
                        ));
                    }
                }
                frame_numbers.push(n);
                frame_line = ln;
                in_frame = true;
                if frame_numbers.len() > 1 {
                    row.clear();
                    row.resize(width, f64::NAN);
                }
                continue;
            }
        }
        if !in_frame {
            return Err(FigureError::parse(file, ln, "a frame number", l));
        }
        let mut vals = Vec::with_capacity(rest.len());
        for t in &rest {
            vals.push(parse_f64(
                t,
                file,
                ln,
                &format!("a value for bone '{first}'"),
            )?);
        }
        let key = first.to_ascii_lowercase();
        if frame_numbers.len() == 1 {
            if layout.contains_key(&key) {
                return Err(FigureError::parse(
                    file,
                    ln,
                    "each bone once per frame",
                    format!("a second '{first}' line"),
                ));
            }
            layout.insert(key, (row.len(), vals.len(), bones.len()));
            bones.push((first.to_string(), vals.len()));
            row.extend_from_slice(&vals);
        } else {
            let &(off, n, bi) = layout.get(&key).ok_or_else(|| {
                FigureError::parse(
                    file,
                    ln,
                    "a bone that appears in the first frame",
                    format!("'{first}'"),
                )
            })?;
            if n != vals.len() {
                return Err(FigureError::parse(
                    file,
                    ln,
                    format!("{n} values for bone '{first}'"),
                    format!("{}", vals.len()),
                ));
            }
            if seen[bi] {
                return Err(FigureError::parse(
                    file,
                    ln,
                    "each bone once per frame",
                    format!("a second '{first}' line"),
                ));
            }
            seen[bi] = true;
            row[off..off + n].copy_from_slice(&vals);
        }
    }
    if in_frame {
        if frame_numbers.len() == 1 {
            width = row.len();
            seen = vec![true; bones.len()];
        }
        finish(&mut row, &mut seen, &mut values, &bones, frame_line, 0)?;
    }
    if frame_numbers.is_empty() {
        return Err(FigureError::parse(
            file,
            0,
            "at least one frame",
            "end of file",
        ));
    }
    let data = Array2::from_shape_vec((frame_numbers.len(), width), values)
        .map_err(|e| FigureError::parse(file, 0, "a rectangular frame table", e.to_string()))?;
    Ok(Amc {
        file: file.to_string(),
        degrees,
        fully_specified,
        bones,
        frame_numbers,
        data,
    })
}
