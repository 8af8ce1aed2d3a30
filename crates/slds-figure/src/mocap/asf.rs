//! Acclaim skeleton files (`.asf`).

use super::{content_lines, decode, display_name, parse_f64, parse_v3, read_bytes, Channel};
use crate::error::{FigureError, Result};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// The `:units` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AsfUnits {
    /// `mass` (unused by the kinematics).
    pub mass: f64,
    /// `length`: the file's length unit is `1/length` inches (CMU: 0.45).
    pub length: f64,
    /// True when angles are in degrees (`angle deg`), false for radians.
    pub degrees: bool,
}

impl AsfUnits {
    /// Metres per file length unit: `0.0254 / length` (CMU: 0.0564 m).
    pub fn metres_per_unit(&self) -> f64 {
        0.0254 / self.length
    }
}

/// The `:root` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AsfRoot {
    /// Channel order of the root line in AMC files (CMU: `TX TY TZ RX RY RZ`).
    pub order: Vec<Channel>,
    /// Rotation application order (axis indices, first applied first; CMU: XYZ).
    pub axis_order: [usize; 3],
    /// Rest position (file units).
    pub position: [f64; 3],
    /// Rest orientation (file angle units).
    pub orientation: [f64; 3],
}

/// One bone of `:bonedata`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AsfBone {
    /// `id`.
    pub id: i64,
    /// `name`.
    pub name: String,
    /// Unit direction of the bone in the world frame of the rest pose.
    pub direction: [f64; 3],
    /// Length (file units).
    pub length: f64,
    /// Orientation of the bone's local frame (file angle units).
    pub axis: [f64; 3],
    /// Application order of `axis` (axis indices, first applied first).
    pub axis_order: [usize; 3],
    /// Degrees of freedom, in AMC value order.
    pub dof: Vec<Channel>,
    /// Joint limits, one `(min, max)` per dof (may be empty).
    pub limits: Vec<(f64, f64)>,
    /// Parent bone index (`None`: attached to the root).
    pub parent: Option<usize>,
}

/// A parsed ASF skeleton.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Asf {
    /// The file it was read from (or the name given to the parser).
    pub file: String,
    /// `:name`.
    pub name: String,
    /// `:units`.
    pub units: AsfUnits,
    /// `:root`.
    pub root: AsfRoot,
    /// `:bonedata`, in file order.
    pub bones: Vec<AsfBone>,
    /// Bones in an order where every parent precedes its children
    /// (only bones reachable from the root).
    pub topo_order: Vec<usize>,
}

impl Asf {
    /// Index of the bone called `name` (case-insensitive).
    pub fn bone(&self, name: &str) -> Option<usize> {
        self.bones
            .iter()
            .position(|b| b.name.eq_ignore_ascii_case(name))
    }

    /// Checks internal consistency (useful for hand-built values; parsed files
    /// always pass): indices in range, parents before children in
    /// `topo_order`, a positive length unit.
    pub fn validate(&self) -> Result<()> {
        let n = self.bones.len();
        let mut pos = vec![usize::MAX; n];
        for (i, &b) in self.topo_order.iter().enumerate() {
            if b >= n || pos[b] != usize::MAX {
                return Err(FigureError::input(
                    format!("{} topo_order[{i}]", self.file),
                    format!("{b} is out of range or repeated ({n} bones)"),
                ));
            }
            pos[b] = i;
        }
        for &b in &self.topo_order {
            if let Some(p) = self.bones[b].parent {
                if p >= n || pos[p] == usize::MAX || pos[p] >= pos[b] {
                    return Err(FigureError::input(
                        format!("{} bone '{}'", self.file, self.bones[b].name),
                        "its parent must come earlier in topo_order",
                    ));
                }
            }
        }
        if !(self.units.length.is_finite() && self.units.length > 0.0) {
            return Err(FigureError::input(
                format!("{} units.length", self.file),
                format!("{} is not positive", self.units.length),
            ));
        }
        Ok(())
    }

    /// Converts an angle in file units to radians.
    pub fn to_radians(&self, a: f64) -> f64 {
        if self.units.degrees {
            a.to_radians()
        } else {
            a
        }
    }
}

/// Reads an ASF file.
pub fn read_asf(path: &Path) -> Result<Asf> {
    let bytes = read_bytes(path)?;
    parse_asf(&bytes, &display_name(path))
}

fn parse_axis_order(tok: &str, file: &str, line: usize) -> Result<[usize; 3]> {
    let up = tok.to_ascii_uppercase();
    let b = up.as_bytes();
    let bad = || FigureError::parse(file, line, "an axis order such as XYZ", format!("'{tok}'"));
    if b.len() != 3 {
        return Err(bad());
    }
    let mut out = [0usize; 3];
    for (o, c) in out.iter_mut().zip(b) {
        *o = match c {
            b'X' => 0,
            b'Y' => 1,
            b'Z' => 2,
            _ => return Err(bad()),
        };
    }
    if out[0] == out[1] || out[1] == out[2] || out[0] == out[2] {
        return Err(bad());
    }
    Ok(out)
}

#[derive(PartialEq, Clone, Copy)]
enum Section {
    None,
    Skip,
    Units,
    Root,
    Bonedata,
    Hierarchy,
}

#[derive(Default)]
struct BoneBuilder {
    start_line: usize,
    id: Option<i64>,
    name: Option<String>,
    direction: Option<[f64; 3]>,
    length: Option<f64>,
    axis: Option<([f64; 3], [usize; 3])>,
    dof: Vec<Channel>,
    limits: Vec<(f64, f64)>,
    in_limits: bool,
}

fn parse_limits(rest: &str, file: &str, line: usize, out: &mut Vec<(f64, f64)>) -> Result<()> {
    let cleaned: String = rest
        .chars()
        .map(|c| if c == '(' || c == ')' { ' ' } else { c })
        .collect();
    let nums: Vec<&str> = cleaned.split_whitespace().collect();
    if nums.len() % 2 != 0 {
        return Err(FigureError::parse(
            file,
            line,
            "limits as pairs '(min max)'",
            format!("'{rest}'"),
        ));
    }
    for pair in nums.chunks(2) {
        let mut v = [0.0; 2];
        for (x, t) in v.iter_mut().zip(pair) {
            *x = t
                .parse::<f64>()
                .ok()
                .filter(|x| !x.is_nan())
                .ok_or_else(|| FigureError::parse(file, line, "a limit value", format!("'{t}'")))?;
        }
        out.push((v[0], v[1]));
    }
    Ok(())
}

/// Parses ASF text (`file` is used in error messages).
pub fn parse_asf(bytes: &[u8], file: &str) -> Result<Asf> {
    let text = decode(bytes, file)?;
    let mut section = Section::None;
    let mut name = String::new();
    let mut units = AsfUnits {
        mass: 1.0,
        length: 1.0,
        degrees: true,
    };
    let mut root = AsfRoot {
        order: vec![
            Channel::Tx,
            Channel::Ty,
            Channel::Tz,
            Channel::Rx,
            Channel::Ry,
            Channel::Rz,
        ],
        axis_order: [0, 1, 2],
        position: [0.0; 3],
        orientation: [0.0; 3],
    };
    let mut seen_root = false;
    let mut bones: Vec<AsfBone> = Vec::new();
    let mut current: Option<BoneBuilder> = None;
    let mut hierarchy: Vec<(usize, String, Vec<String>)> = Vec::new();
    let mut in_hier_block = false;
    let mut seen_hierarchy = false;

    for (ln, l) in content_lines(text) {
        if let Some(rest) = l.strip_prefix(':') {
            if current.is_some() {
                return Err(FigureError::parse(file, ln, "'end' of the bone block", l));
            }
            let mut toks = rest.split_whitespace();
            let key = toks.next().unwrap_or("").to_ascii_lowercase();
            section = match key.as_str() {
                "units" => Section::Units,
                "root" => {
                    seen_root = true;
                    Section::Root
                }
                "bonedata" => Section::Bonedata,
                "hierarchy" => {
                    seen_hierarchy = true;
                    Section::Hierarchy
                }
                "name" => {
                    name = toks.collect::<Vec<_>>().join(" ");
                    Section::None
                }
                _ => Section::Skip,
            };
            continue;
        }
        let mut toks = l.split_whitespace();
        let key_raw = toks.next().unwrap_or("");
        let key = key_raw.to_ascii_lowercase();
        match section {
            Section::None => {
                return Err(FigureError::parse(file, ln, "a ':section' keyword", l));
            }
            Section::Skip => {}
            Section::Units => {
                let v = toks.next();
                match key.as_str() {
                    "mass" | "length" => {
                        let v = v.ok_or_else(|| {
                            FigureError::parse(file, ln, "a unit value", "end of line")
                        })?;
                        let x = parse_f64(v, file, ln, "a unit value")?;
                        if key == "length" {
                            if x <= 0.0 {
                                return Err(FigureError::parse(
                                    file,
                                    ln,
                                    "a positive length unit",
                                    v,
                                ));
                            }
                            units.length = x;
                        } else {
                            units.mass = x;
                        }
                    }
                    "angle" => {
                        units.degrees = match v.map(|s| s.to_ascii_lowercase()) {
                            Some(s) if s.starts_with("deg") => true,
                            Some(s) if s.starts_with("rad") => false,
                            other => {
                                return Err(FigureError::parse(
                                    file,
                                    ln,
                                    "'deg' or 'rad'",
                                    other.unwrap_or_else(|| "end of line".into()),
                                ))
                            }
                        }
                    }
                    _ => {}
                }
            }
            Section::Root => match key.as_str() {
                "order" => {
                    root.order = toks
                        .map(|t| {
                            Channel::from_asf(t).ok_or_else(|| {
                                FigureError::parse(file, ln, "a channel (TX … RZ)", t)
                            })
                        })
                        .collect::<Result<_>>()?;
                }
                "axis" => {
                    let t = toks.next().ok_or_else(|| {
                        FigureError::parse(file, ln, "an axis order", "end of line")
                    })?;
                    root.axis_order = parse_axis_order(t, file, ln)?;
                }
                "position" => root.position = parse_v3(&mut toks, file, ln, "a root position")?,
                "orientation" => {
                    root.orientation = parse_v3(&mut toks, file, ln, "a root orientation")?
                }
                _ => {}
            },
            Section::Bonedata => {
                if let Some(b) = current.as_mut() {
                    if key == "end" {
                        let b = current.take().unwrap_or_default();
                        let missing = |what: &str| {
                            FigureError::parse(
                                file,
                                ln,
                                format!(
                                    "'{what}' in the bone block starting at line {}",
                                    b.start_line
                                ),
                                "'end'",
                            )
                        };
                        let bname = b.name.clone().ok_or_else(|| missing("name"))?;
                        let direction = b.direction.ok_or_else(|| missing("direction"))?;
                        let length = b.length.ok_or_else(|| missing("length"))?;
                        let (axis, axis_order) = b.axis.unwrap_or(([0.0; 3], [0, 1, 2]));
                        if !b.limits.is_empty() && b.limits.len() != b.dof.len() {
                            return Err(FigureError::parse(
                                file,
                                ln,
                                format!("{} limit pairs for bone '{bname}'", b.dof.len()),
                                format!("{}", b.limits.len()),
                            ));
                        }
                        if bones.iter().any(|o| o.name.eq_ignore_ascii_case(&bname)) {
                            return Err(FigureError::parse(
                                file,
                                ln,
                                "unique bone names",
                                format!("a second bone '{bname}'"),
                            ));
                        }
                        bones.push(AsfBone {
                            id: b.id.unwrap_or(bones.len() as i64 + 1),
                            name: bname,
                            direction,
                            length,
                            axis,
                            axis_order,
                            dof: b.dof,
                            limits: b.limits,
                            parent: None,
                        });
                        continue;
                    }
                    if key.starts_with('(') && b.in_limits {
                        parse_limits(l, file, ln, &mut b.limits)?;
                        continue;
                    }
                    b.in_limits = false;
                    match key.as_str() {
                        "id" => {
                            let t = toks.next().unwrap_or("end of line");
                            b.id = Some(t.parse::<i64>().map_err(|_| {
                                FigureError::parse(file, ln, "an integer bone id", t)
                            })?);
                        }
                        "name" => {
                            b.name = Some(
                                toks.next()
                                    .ok_or_else(|| {
                                        FigureError::parse(file, ln, "a bone name", "end of line")
                                    })?
                                    .to_string(),
                            )
                        }
                        "direction" => {
                            b.direction = Some(parse_v3(&mut toks, file, ln, "a direction vector")?)
                        }
                        "length" => {
                            let t = toks.next().unwrap_or("end of line");
                            let x = parse_f64(t, file, ln, "a bone length")?;
                            if x < 0.0 {
                                return Err(FigureError::parse(
                                    file,
                                    ln,
                                    "a non-negative bone length",
                                    t,
                                ));
                            }
                            b.length = Some(x);
                        }
                        "axis" => {
                            let v = parse_v3(&mut toks, file, ln, "three axis angles")?;
                            let ord = match toks.next() {
                                Some(t) => parse_axis_order(t, file, ln)?,
                                None => [0, 1, 2],
                            };
                            b.axis = Some((v, ord));
                        }
                        "dof" => {
                            b.dof = toks
                                .map(|t| {
                                    Channel::from_asf(t).ok_or_else(|| {
                                        FigureError::parse(
                                            file,
                                            ln,
                                            "a dof (rx ry rz tx ty tz l)",
                                            t,
                                        )
                                    })
                                })
                                .collect::<Result<_>>()?;
                        }
                        "limits" => {
                            b.in_limits = true;
                            let rest = l[key_raw.len()..].trim();
                            parse_limits(rest, file, ln, &mut b.limits)?;
                        }
                        "begin" => {
                            return Err(FigureError::parse(file, ln, "'end' of the bone block", l))
                        }
                        _ => {}
                    }
                } else if key == "begin" {
                    current = Some(BoneBuilder {
                        start_line: ln,
                        ..Default::default()
                    });
                } else {
                    return Err(FigureError::parse(file, ln, "'begin' of a bone block", l));
                }
            }
            Section::Hierarchy => {
                if key == "begin" {
                    in_hier_block = true;
                } else if key == "end" {
                    in_hier_block = false;
                } else if in_hier_block {
                    hierarchy.push((
                        ln,
                        key_raw.to_string(),
                        toks.map(|s| s.to_string()).collect(),
                    ));
                } else {
                    return Err(FigureError::parse(file, ln, "'begin' of the hierarchy", l));
                }
            }
        }
    }
    if current.is_some() {
        return Err(FigureError::parse(
            file,
            0,
            "'end' of the last bone block",
            "end of file",
        ));
    }
    if !seen_root {
        return Err(FigureError::parse(
            file,
            0,
            "a ':root' section",
            "end of file",
        ));
    }
    if !seen_hierarchy {
        return Err(FigureError::parse(
            file,
            0,
            "a ':hierarchy' section",
            "end of file",
        ));
    }
    // Resolve the hierarchy.
    let index: HashMap<String, usize> = bones
        .iter()
        .enumerate()
        .map(|(i, b)| (b.name.to_ascii_lowercase(), i))
        .collect();
    let mut assigned = vec![false; bones.len()];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); bones.len() + 1]; // last = root
    for (ln, parent, kids) in &hierarchy {
        let p = if parent.eq_ignore_ascii_case("root") {
            bones.len()
        } else {
            *index.get(&parent.to_ascii_lowercase()).ok_or_else(|| {
                FigureError::parse(
                    file,
                    *ln,
                    "a bone name declared in :bonedata",
                    parent.as_str(),
                )
            })?
        };
        for k in kids {
            let c = *index.get(&k.to_ascii_lowercase()).ok_or_else(|| {
                FigureError::parse(file, *ln, "a bone name declared in :bonedata", k.as_str())
            })?;
            if assigned[c] {
                return Err(FigureError::parse(
                    file,
                    *ln,
                    "each bone to have one parent",
                    format!("a second parent for '{k}'"),
                ));
            }
            assigned[c] = true;
            bones[c].parent = if p == bones.len() { None } else { Some(p) };
            children[p].push(c);
        }
    }
    // Topological order from the root (breadth first; cycles are unreachable).
    let mut topo_order = Vec::with_capacity(bones.len());
    let mut queue = std::collections::VecDeque::from(children[bones.len()].clone());
    while let Some(b) = queue.pop_front() {
        if topo_order.len() > bones.len() {
            break;
        }
        topo_order.push(b);
        queue.extend(children[b].iter().copied());
    }
    Ok(Asf {
        file: file.to_string(),
        name,
        units,
        root,
        bones,
        topo_order,
    })
}
