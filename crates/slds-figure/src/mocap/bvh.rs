//! Biovision hierarchy files (`.bvh`).

use super::{decode, display_name, parse_f64, read_bytes, Channel};
use crate::error::{FigureError, Result};
use ndarray::Array2;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Options of the BVH parser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BvhOptions {
    /// Drop the first motion frame. The CMU BVH conversions start with an
    /// added T-pose; the data-set loader turns this on by default, the bare
    /// parser does not.
    pub drop_first_frame: bool,
}

impl Default for BvhOptions {
    /// Keeps every frame.
    fn default() -> Self {
        BvhOptions {
            drop_first_frame: false,
        }
    }
}

/// One joint (or `End Site`) of a BVH hierarchy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BvhJoint {
    /// Name; end sites are named `<parent>_End`.
    pub name: String,
    /// Parent index (`None` for the root). Parents precede children.
    pub parent: Option<usize>,
    /// Offset from the parent joint (file units).
    pub offset: [f64; 3],
    /// Channels in file order (matrix product order: `Zrotation Yrotation
    /// Xrotation` means `Rz·Ry·Rx`).
    pub channels: Vec<Channel>,
    /// First column of this joint's channels in the motion table.
    pub channel_offset: usize,
    /// True for `End Site` entries.
    pub end_site: bool,
}

/// A parsed BVH file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bvh {
    /// The file it was read from (or the name given to the parser).
    pub file: String,
    /// Joints, parents first.
    pub joints: Vec<BvhJoint>,
    /// `Frame Time` in seconds.
    pub frame_time: f64,
    /// `Frames:` as written in the header.
    pub header_frames: usize,
    /// Whether the first frame was dropped ([`BvhOptions::drop_first_frame`]).
    pub dropped_first_frame: bool,
    /// `frames × channels`, angles in degrees, positions in file units.
    pub data: Array2<f64>,
}

impl Bvh {
    /// Index of the joint called `name` (case-insensitive).
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joints
            .iter()
            .position(|j| j.name.eq_ignore_ascii_case(name))
    }

    /// Total number of channels.
    pub fn n_channels(&self) -> usize {
        self.data.ncols()
    }

    /// Number of frames (after the optional drop).
    pub fn n_frames(&self) -> usize {
        self.data.nrows()
    }

    /// Checks internal consistency (useful for hand-built values; parsed files
    /// always pass): at least one joint, parents precede children, channel
    /// columns inside the motion table, a positive frame time.
    pub fn validate(&self) -> Result<()> {
        if self.joints.is_empty() {
            return Err(FigureError::input(format!("{} joints", self.file), "empty"));
        }
        for (j, jt) in self.joints.iter().enumerate() {
            if jt.parent.is_some_and(|p| p >= j) {
                return Err(FigureError::input(
                    format!("{} joint {j} ('{}')", self.file, jt.name),
                    "its parent must precede it",
                ));
            }
            if jt.channel_offset + jt.channels.len() > self.data.ncols() {
                return Err(FigureError::input(
                    format!("{} joint {j} ('{}')", self.file, jt.name),
                    format!("channels beyond the {} table columns", self.data.ncols()),
                ));
            }
        }
        if !(self.frame_time.is_finite() && self.frame_time > 0.0) {
            return Err(FigureError::input(
                format!("{} frame_time", self.file),
                format!("{} is not positive", self.frame_time),
            ));
        }
        Ok(())
    }

    /// Frames per second (`1 / frame_time`).
    pub fn fps(&self) -> f64 {
        1.0 / self.frame_time
    }
}

/// Reads a BVH file.
pub fn read_bvh(path: &Path, opts: &BvhOptions) -> Result<Bvh> {
    let bytes = read_bytes(path)?;
    parse_bvh(&bytes, &display_name(path), opts)
}

struct Tokens<'a> {
    toks: Vec<(usize, &'a str)>,
    pos: usize,
    file: &'a str,
}

impl<'a> Tokens<'a> {
    fn next(&mut self, expected: &str) -> Result<(usize, &'a str)> {
        let t = self
            .toks
            .get(self.pos)
            .copied()
            .ok_or_else(|| FigureError::parse(self.file, 0, expected, "end of file"))?;
        self.pos += 1;
        Ok(t)
    }

    fn expect(&mut self, word: &str) -> Result<usize> {
        let (ln, t) = self.next(&format!("'{word}'"))?;
        if t.eq_ignore_ascii_case(word) {
            Ok(ln)
        } else {
            Err(FigureError::parse(
                self.file,
                ln,
                format!("'{word}'"),
                format!("'{t}'"),
            ))
        }
    }

    fn float(&mut self, what: &str) -> Result<f64> {
        let (ln, t) = self.next(what)?;
        parse_f64(t, self.file, ln, what)
    }

    fn v3(&mut self, what: &str) -> Result<[f64; 3]> {
        Ok([self.float(what)?, self.float(what)?, self.float(what)?])
    }
}

/// Parses BVH text (`file` is used in error messages).
pub fn parse_bvh(bytes: &[u8], file: &str, opts: &BvhOptions) -> Result<Bvh> {
    let text = decode(bytes, file)?;
    let lines: Vec<&str> = text.split('\n').collect();
    // Hierarchy tokens up to the MOTION keyword.
    let mut toks = Vec::new();
    let mut motion_line = None;
    'outer: for (i, raw) in lines.iter().enumerate() {
        let l = match raw.find('#') {
            Some(p) => &raw[..p],
            None => raw,
        };
        for t in l.split_whitespace() {
            if t.eq_ignore_ascii_case("MOTION") {
                motion_line = Some(i);
                break 'outer;
            }
            toks.push((i + 1, t));
        }
    }
    let mut tk = Tokens { toks, pos: 0, file };
    tk.expect("HIERARCHY")?;
    tk.expect("ROOT")?;
    let (_, root_name) = tk.next("a root joint name")?;
    let mut joints: Vec<BvhJoint> = vec![BvhJoint {
        name: root_name.to_string(),
        parent: None,
        offset: [0.0; 3],
        channels: Vec::new(),
        channel_offset: 0,
        end_site: false,
    }];
    tk.expect("{")?;
    let mut stack: Vec<usize> = vec![0];
    let mut n_channels = 0usize;
    while let Some(&cur) = stack.last() {
        let (ln, t) = tk.next("OFFSET, CHANNELS, JOINT, End Site or '}'")?;
        match t.to_ascii_uppercase().as_str() {
            "OFFSET" => joints[cur].offset = tk.v3("an OFFSET value")?,
            "CHANNELS" => {
                let (cl, c) = tk.next("a channel count")?;
                let n: usize = c
                    .parse()
                    .ok()
                    .filter(|&n| n <= 6)
                    .ok_or_else(|| FigureError::parse(file, cl, "a channel count 0..=6", c))?;
                let mut chans = Vec::with_capacity(n);
                for _ in 0..n {
                    let (cl, c) = tk.next("a channel name")?;
                    chans.push(Channel::from_bvh(c).ok_or_else(|| {
                        FigureError::parse(file, cl, "a channel name such as Zrotation", c)
                    })?);
                }
                joints[cur].channel_offset = n_channels;
                n_channels += n;
                joints[cur].channels = chans;
            }
            "JOINT" => {
                let (_, name) = tk.next("a joint name")?;
                joints.push(BvhJoint {
                    name: name.to_string(),
                    parent: Some(cur),
                    offset: [0.0; 3],
                    channels: Vec::new(),
                    channel_offset: n_channels,
                    end_site: false,
                });
                tk.expect("{")?;
                stack.push(joints.len() - 1);
            }
            "END" => {
                tk.expect("Site")?;
                tk.expect("{")?;
                tk.expect("OFFSET")?;
                let offset = tk.v3("an OFFSET value")?;
                tk.expect("}")?;
                joints.push(BvhJoint {
                    name: format!("{}_End", joints[cur].name),
                    parent: Some(cur),
                    offset,
                    channels: Vec::new(),
                    channel_offset: n_channels,
                    end_site: true,
                });
            }
            "}" => {
                stack.pop();
            }
            _ => {
                return Err(FigureError::parse(
                    file,
                    ln,
                    "OFFSET, CHANNELS, JOINT, End Site or '}'",
                    format!("'{t}'"),
                ))
            }
        }
    }
    if let Some(&(ln, t)) = tk.toks.get(tk.pos) {
        return Err(FigureError::parse(
            file,
            ln,
            "MOTION after the (single) root joint",
            format!("'{t}'"),
        ));
    }
    let Some(ml) = motion_line else {
        return Err(FigureError::parse(file, 0, "MOTION", "end of file"));
    };
    // Motion header.
    let mut rest = lines[ml + 1..]
        .iter()
        .enumerate()
        .map(|(i, l)| (ml + 2 + i, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (fl, frames_l) = rest
        .next()
        .ok_or_else(|| FigureError::parse(file, 0, "'Frames: <n>'", "end of file"))?;
    let nf = frames_l
        .strip_prefix("Frames:")
        .or_else(|| frames_l.strip_prefix("FRAMES:"))
        .and_then(|s| s.trim().parse::<usize>().ok())
        .ok_or_else(|| FigureError::parse(file, fl, "'Frames: <n>'", frames_l))?;
    let (tl, time_l) = rest
        .next()
        .ok_or_else(|| FigureError::parse(file, 0, "'Frame Time: <seconds>'", "end of file"))?;
    let dt = time_l
        .strip_prefix("Frame Time:")
        .and_then(|s| s.trim().parse::<f64>().ok())
        .filter(|d| d.is_finite() && *d > 0.0)
        .ok_or_else(|| FigureError::parse(file, tl, "'Frame Time: <positive seconds>'", time_l))?;
    let mut values = Vec::with_capacity(nf.min(1 << 20) * n_channels);
    let mut got = 0usize;
    for (ln, l) in rest {
        if got == nf {
            return Err(FigureError::parse(
                file,
                ln,
                format!("end of file after {nf} frames"),
                format!("'{l}'"),
            ));
        }
        let before = values.len();
        for t in l.split_whitespace() {
            values.push(parse_f64(t, file, ln, "a channel value")?);
        }
        if values.len() - before != n_channels {
            return Err(FigureError::parse(
                file,
                ln,
                format!("{n_channels} channel values"),
                format!("{}", values.len() - before),
            ));
        }
        got += 1;
    }
    if got != nf {
        return Err(FigureError::parse(
            file,
            0,
            format!("{nf} frames (Frames: header)"),
            format!("{got} frames"),
        ));
    }
    let mut data = Array2::from_shape_vec((nf, n_channels), values)
        .map_err(|e| FigureError::parse(file, 0, "a rectangular motion table", e.to_string()))?;
    let dropped = opts.drop_first_frame && nf > 0;
    if dropped {
        data = data.slice(ndarray::s![1.., ..]).to_owned();
    }
    Ok(Bvh {
        file: file.to_string(),
        joints,
        frame_time: dt,
        header_frames: nf,
        dropped_first_frame: dropped,
        data,
    })
}
