//! Full 3-D forward kinematics of ASF/AMC and BVH skeletons, and the key
//! joints the 8-DOF figure is built from.
//!
//! World frame: the file's own (CMU: Y up), lengths converted to metres.

use crate::error::{FigureError, Result};
use crate::geom::{self, M3, V3};
use crate::mocap::{Amc, Asf, Bvh, Channel};

/// Number of key joints in a [`KeyTrack`] frame.
pub const N_KEY: usize = 9;

/// The key joints, in [`KeyTrack`] order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyJoint {
    /// The skeleton root (CMU: pelvis).
    Root = 0,
    /// Left hip joint (top of the left thigh).
    HipL = 1,
    /// Left knee.
    KneeL = 2,
    /// Left ankle.
    AnkleL = 3,
    /// Right hip joint.
    HipR = 4,
    /// Right knee.
    KneeR = 5,
    /// Right ankle.
    AnkleR = 6,
    /// Base of the neck (top of the thorax).
    NeckBase = 7,
    /// Top of the head.
    HeadTop = 8,
}

/// World positions (metres) of the key joints, per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyTrack {
    /// Source file.
    pub file: String,
    /// Frames per second.
    pub fps: f64,
    /// Index of the vertical axis (CMU: 1 = Y).
    pub up_axis: usize,
    /// Per frame, the [`N_KEY`] key joints in [`KeyJoint`] order.
    pub frames: Vec<[V3; N_KEY]>,
    /// The key joints in the rest pose (all channels zero, root at the origin).
    pub rest: [V3; N_KEY],
    /// Remarks (stand-in skeleton, …).
    pub notes: Vec<String>,
}

/// Bone index, C, Cᵀ, axis order, (axis, column) of the rotations, scaled rest vector.
type ChainBone = (usize, M3, M3, [usize; 3], Vec<(usize, usize)>, V3);

/// Precomputed ASF chain for repeated FK.
struct AsfChain {
    scale: f64,
    root_c: M3,
    root_ct: M3,
    root_axis_order: [usize; 3],
    root_cols: Vec<(Channel, usize)>,
    root_pos: V3,
    /// Per bone (in topo order): bone index, C, Cᵀ, axis order, (axis, column) of rotations,
    /// scaled rest vector.
    bones: Vec<ChainBone>,
}

fn application_order(order: [usize; 3], angles: V3) -> M3 {
    // First axis applied first: M = R(order[2]) · R(order[1]) · R(order[0]).
    geom::compose(&[
        (order[2], angles[order[2]]),
        (order[1], angles[order[1]]),
        (order[0], angles[order[0]]),
    ])
}

impl AsfChain {
    fn new(asf: &Asf, amc: Option<&Amc>, notes: &mut Vec<String>) -> Result<Self> {
        asf.validate()?;
        if let Some(amc) = amc {
            amc.validate()?;
        }
        let scale = asf.units.metres_per_unit();
        let ang = |v: V3| {
            [
                asf.to_radians(v[0]),
                asf.to_radians(v[1]),
                asf.to_radians(v[2]),
            ]
        };
        let root_c = application_order(asf.root.axis_order, ang(asf.root.orientation));
        let mut root_cols = Vec::new();
        if let Some(amc) = amc {
            match amc.bone_columns("root") {
                Some((off, n)) => {
                    if n != asf.root.order.len() {
                        return Err(FigureError::input(
                            format!("{} root line", amc.file),
                            format!(
                                "{n} values, but {} declares {} root channels",
                                asf.file,
                                asf.root.order.len()
                            ),
                        ));
                    }
                    root_cols = asf
                        .root
                        .order
                        .iter()
                        .enumerate()
                        .map(|(i, c)| (*c, off + i))
                        .collect();
                }
                None => notes.push(format!("{}: no root line; root kept at rest", amc.file)),
            }
        }
        let mut bones = Vec::with_capacity(asf.topo_order.len());
        let mut missing = Vec::new();
        for &b in &asf.topo_order {
            let bone = &asf.bones[b];
            let c = application_order(bone.axis_order, ang(bone.axis));
            let mut rots = Vec::new();
            if let Some(amc) = amc {
                if !bone.dof.is_empty() {
                    match amc.bone_columns(&bone.name) {
                        Some((off, n)) => {
                            if n != bone.dof.len() {
                                return Err(FigureError::input(
                                    format!("{} bone '{}'", amc.file, bone.name),
                                    format!(
                                        "{n} values, but {} declares {} dof",
                                        asf.file,
                                        bone.dof.len()
                                    ),
                                ));
                            }
                            for (i, d) in bone.dof.iter().enumerate() {
                                if d.is_rotation() {
                                    if let Some(ax) = d.axis() {
                                        rots.push((ax, off + i));
                                    }
                                }
                            }
                        }
                        None => missing.push(bone.name.clone()),
                    }
                }
            }
            let rest = geom::scale(&bone.direction, bone.length * scale);
            bones.push((b, c, geom::transpose(&c), bone.axis_order, rots, rest));
        }
        if !missing.is_empty() {
            notes.push(format!(
                "bones without AMC values (held at rest): {}",
                missing.join(", ")
            ));
        }
        Ok(AsfChain {
            scale,
            root_c,
            root_ct: geom::transpose(&root_c),
            root_axis_order: asf.root.axis_order,
            root_cols,
            root_pos: geom::scale(&asf.root.position, scale),
            bones,
        })
    }

    /// FK of one frame (`row` = AMC values, `None` = rest pose). Writes the start
    /// and end of every bone (indexed by bone) and returns the root position.
    fn fk(
        &self,
        asf: &Asf,
        row: Option<&[f64]>,
        starts: &mut [V3],
        ends: &mut [V3],
        rots: &mut [M3],
    ) -> V3 {
        let conv = |v: f64| asf.to_radians(v);
        let mut t = [0.0; 3];
        let mut r = [0.0; 3];
        if let Some(row) = row {
            for &(c, col) in &self.root_cols {
                let v = row[col];
                match c {
                    Channel::Tx | Channel::Ty | Channel::Tz => {
                        t[c.axis().unwrap_or(0)] = v * self.scale
                    }
                    Channel::Rx | Channel::Ry | Channel::Rz => r[c.axis().unwrap_or(0)] = conv(v),
                    Channel::L => {}
                }
            }
        }
        let root_p = geom::add(&self.root_pos, &t);
        let m = application_order(self.root_axis_order, r);
        let root_r = geom::mul(&geom::mul(&self.root_c, &m), &self.root_ct);
        for (b, c, ct, order, cols, rest) in &self.bones {
            let mut a = [0.0; 3];
            if let Some(row) = row {
                for &(ax, col) in cols {
                    a[ax] = conv(row[col]);
                }
            }
            let local = geom::mul(&geom::mul(c, &application_order(*order, a)), ct);
            let (pr, ps) = match asf.bones[*b].parent {
                Some(p) => (rots[p], ends[p]),
                None => (root_r, root_p),
            };
            let w = geom::mul(&pr, &local);
            rots[*b] = w;
            starts[*b] = ps;
            ends[*b] = geom::add(&ps, &geom::mul_v(&w, rest));
        }
        root_p
    }
}

fn find(names: &[&str], lookup: impl Fn(&str) -> Option<usize>) -> Option<usize> {
    names.iter().find_map(|n| lookup(n))
}

fn missing(file: &str, joint: &str, names: &[&str]) -> FigureError {
    FigureError::MissingJoint {
        file: file.to_string(),
        joint: joint.to_string(),
        candidates: names.join(", "),
    }
}

/// World start and end point (metres) of every ASF bone at one AMC frame
/// (`frame = None`: the rest pose). Bones not reachable from the root stay at
/// the origin.
pub fn asf_bone_positions(
    asf: &Asf,
    amc: &Amc,
    frame: Option<usize>,
) -> Result<(Vec<V3>, Vec<V3>)> {
    let mut notes = Vec::new();
    let chain = AsfChain::new(asf, Some(amc), &mut notes)?;
    let n = asf.bones.len();
    let (mut s, mut e, mut r) = (
        vec![[0.0; 3]; n],
        vec![[0.0; 3]; n],
        vec![geom::IDENTITY; n],
    );
    if let Some(f) = frame {
        if f >= amc.n_frames() {
            return Err(FigureError::input(
                "frame",
                format!("{f} out of range ({} frames)", amc.n_frames()),
            ));
        }
    }
    let row: Option<Vec<f64>> = frame.map(|f| amc.data.row(f).to_vec());
    chain.fk(asf, row.as_deref(), &mut s, &mut e, &mut r);
    Ok((s, e))
}

/// Key joints of an ASF skeleton driven by an AMC motion at `fps`.
///
/// Hip = start of `lfemur`/`rfemur`, knee = its end, ankle = end of the
/// tibia, neck base = start of `lowerneck` (end of `thorax`), head top = end
/// of `head`.
pub fn asf_key_track(asf: &Asf, amc: &Amc, fps: f64) -> Result<KeyTrack> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(FigureError::input("fps", format!("{fps} is not positive")));
    }
    let mut notes = Vec::new();
    let chain = AsfChain::new(asf, Some(amc), &mut notes)?;
    let need = |names: &[&str], role: &str| {
        find(names, |n| asf.bone(n)).ok_or_else(|| missing(&asf.file, role, names))
    };
    let femur_l = need(&["lfemur", "lupperleg", "lthigh"], "left femur")?;
    let tibia_l = need(&["ltibia", "llowerleg", "lshin"], "left tibia")?;
    let femur_r = need(&["rfemur", "rupperleg", "rthigh"], "right femur")?;
    let tibia_r = need(&["rtibia", "rlowerleg", "rshin"], "right tibia")?;
    let neck = need(&["lowerneck", "neck"], "lower neck")?;
    let head = need(&["head"], "head")?;
    let n = asf.bones.len();
    let (mut s, mut e, mut r) = (
        vec![[0.0; 3]; n],
        vec![[0.0; 3]; n],
        vec![geom::IDENTITY; n],
    );
    let pick = |root: V3, s: &[V3], e: &[V3]| -> [V3; N_KEY] {
        [
            root, s[femur_l], e[femur_l], e[tibia_l], s[femur_r], e[femur_r], e[tibia_r], s[neck],
            e[head],
        ]
    };
    let root = chain.fk(asf, None, &mut s, &mut e, &mut r);
    let rest = pick(root, &s, &e);
    let mut frames = Vec::with_capacity(amc.n_frames());
    let mut row = vec![0.0; amc.data.ncols()];
    for f in 0..amc.n_frames() {
        for (d, v) in row.iter_mut().zip(amc.data.row(f).iter()) {
            *d = *v;
        }
        let root = chain.fk(asf, Some(&row), &mut s, &mut e, &mut r);
        frames.push(pick(root, &s, &e));
    }
    Ok(KeyTrack {
        file: amc.file.clone(),
        fps,
        up_axis: 1,
        frames,
        rest,
        notes,
    })
}

/// World position (file units ×`metres_per_unit`) of every BVH joint and end
/// site at one frame (`None`: rest pose). Writes into `pos` (one per joint).
pub fn bvh_joint_positions_into(
    bvh: &Bvh,
    frame: Option<usize>,
    metres_per_unit: f64,
    pos: &mut [V3],
    rots: &mut [M3],
) -> Result<()> {
    bvh.validate()?;
    let nj = bvh.joints.len();
    if pos.len() != nj || rots.len() != nj {
        return Err(FigureError::input(
            "pos/rots",
            format!(
                "buffers of length {nj} needed, got {}/{}",
                pos.len(),
                rots.len()
            ),
        ));
    }
    if let Some(f) = frame {
        if f >= bvh.n_frames() {
            return Err(FigureError::input(
                "frame",
                format!("{f} out of range ({} frames)", bvh.n_frames()),
            ));
        }
    }
    let mut rot_list: [(usize, f64); 6] = [(0, 0.0); 6];
    for (j, joint) in bvh.joints.iter().enumerate() {
        let mut t = joint.offset;
        let mut nr = 0;
        for (i, c) in joint.channels.iter().enumerate() {
            let v = match frame {
                Some(f) => bvh.data[[f, joint.channel_offset + i]],
                None => 0.0,
            };
            match c.axis() {
                Some(ax) if c.is_translation() => t[ax] += v,
                Some(ax) if c.is_rotation() && nr < 6 => {
                    rot_list[nr] = (ax, v.to_radians());
                    nr += 1;
                }
                _ => {}
            }
        }
        let local = geom::compose(&rot_list[..nr]);
        let t = geom::scale(&t, metres_per_unit);
        match joint.parent {
            Some(p) if p < j => {
                let pr = rots[p];
                pos[j] = geom::add(&pos[p], &geom::mul_v(&pr, &t));
                rots[j] = geom::mul(&pr, &local);
            }
            _ => {
                pos[j] = t;
                rots[j] = local;
            }
        }
    }
    Ok(())
}

/// Key joints of a BVH motion (lengths × `metres_per_unit`).
///
/// Joint names looked for (case-insensitive): hips `LeftUpLeg`/`RightUpLeg`
/// (or `LHip`, `LeftHip`, `LThigh`…), knees `LeftLeg`/`RightLeg` (or `LKnee`,
/// `LeftKnee`, `LShin`…), ankles `LeftFoot`/`RightFoot` (or `LAnkle`, …), neck
/// base `Neck`, head top the end site of `Head` (or `Head` itself).
pub fn bvh_key_track(bvh: &Bvh, metres_per_unit: f64) -> Result<KeyTrack> {
    if !(metres_per_unit.is_finite() && metres_per_unit > 0.0) {
        return Err(FigureError::input(
            "metres_per_unit",
            format!("{metres_per_unit} is not positive"),
        ));
    }
    bvh.validate()?;
    let need = |names: &[&str], role: &str| {
        find(names, |n| bvh.joint(n)).ok_or_else(|| missing(&bvh.file, role, names))
    };
    let hip_l = need(
        &["LeftUpLeg", "LeftHip", "LHip", "LeftThigh", "LThigh"],
        "left hip",
    )?;
    let knee_l = need(
        &["LeftLeg", "LeftKnee", "LKnee", "LeftShin", "LShin"],
        "left knee",
    )?;
    let ankle_l = need(&["LeftFoot", "LeftAnkle", "LAnkle", "LFoot"], "left ankle")?;
    let hip_r = need(
        &["RightUpLeg", "RightHip", "RHip", "RightThigh", "RThigh"],
        "right hip",
    )?;
    let knee_r = need(
        &["RightLeg", "RightKnee", "RKnee", "RightShin", "RShin"],
        "right knee",
    )?;
    let ankle_r = need(
        &["RightFoot", "RightAnkle", "RAnkle", "RFoot"],
        "right ankle",
    )?;
    let neck = need(&["Neck", "LowerNeck", "Neck1"], "neck base")?;
    let head = need(&["Head_End", "HeadEnd", "Head"], "head top")?;
    let nj = bvh.joints.len();
    let mut pos = vec![[0.0; 3]; nj];
    let mut rots = vec![geom::IDENTITY; nj];
    let pick = |p: &[V3]| -> [V3; N_KEY] {
        [
            p[0], p[hip_l], p[knee_l], p[ankle_l], p[hip_r], p[knee_r], p[ankle_r], p[neck],
            p[head],
        ]
    };
    bvh_joint_positions_into(bvh, None, metres_per_unit, &mut pos, &mut rots)?;
    let rest = pick(&pos);
    let mut frames = Vec::with_capacity(bvh.n_frames());
    for f in 0..bvh.n_frames() {
        bvh_joint_positions_into(bvh, Some(f), metres_per_unit, &mut pos, &mut rots)?;
        frames.push(pick(&pos));
    }
    let mut notes = Vec::new();
    if bvh.dropped_first_frame {
        notes.push("first BVH frame (T-pose) dropped".to_string());
    }
    Ok(KeyTrack {
        file: bvh.file.clone(),
        fps: bvh.fps(),
        up_axis: 1,
        frames,
        rest,
        notes,
    })
}
