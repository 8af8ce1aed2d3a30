//! Template registration and the measurement model.
//!
//! A template per link is sampled on a regular grid in the link's own frame
//! (along: fractions `[margin, 1 − margin]` of the link; across: `±across_frac`
//! of the capsule radius, so background pixels are excluded) from the first
//! frame at the known pose. At each frame, starting from a predicted pose,
//! every link is registered independently by a rigid motion `(t_x, t_y, θ)`
//! about its predicted centre: an exhaustive integer-translation search within
//! `search_radius_px`, then Gauss–Newton (Lucas–Kanade, forwards additive) on
//! the SSD. The registered link gives its two endpoints: the measurement
//! `y ∈ R^24` is `[a_x, a_y, b_x, b_y]` per link ([`LINKS`] order, pixels).
//!
//! The measurement model is `y = h(pose) + w` with `h` the planar forward
//! kinematics ([`PlanarFigure::endpoints_into`]) mapped through the camera and
//! `∂h/∂pose` from [`PlanarFigure::jacobian_into`]; `w ~ N(0, R)` with
//! `R = diag(σ²·(1 + ρ_k/ρ₀))` per link `k`, `ρ_k` the link's mean squared
//! registration residual (a badly matched — e.g. occluded — link counts less).

use super::scene::{link_frame, Camera, Image, SceneConfig, LINKS, N_LINKS};
use crate::error::{FigureError, Result};
use crate::figure::{PlanarFigure, N_DOF, N_POINTS};
use ndarray::Array2;

/// Measurement dimension (2 endpoints × 2 coordinates × 6 links).
pub const N_MEAS: usize = 4 * N_LINKS;

/// Registration and measurement-noise options.
#[derive(Clone, Debug, PartialEq)]
pub struct MeasureConfig {
    /// Half-width of the exhaustive translation search (px). Default 3.
    pub search_radius_px: f64,
    /// Step of the exhaustive search (px). Default 1.
    pub search_step_px: f64,
    /// Gauss–Newton iterations after the exhaustive search. Default 6.
    pub gn_iters: usize,
    /// Template grid spacing (px). Default 1.5.
    pub grid_step_px: f64,
    /// Fraction of the link length left out at each end. Default 0.12.
    pub along_margin: f64,
    /// Half-width of the template across the link, as a fraction of the radius. Default 0.7.
    pub across_frac: f64,
    /// Largest rotation of a link registration (rad). Default 0.35.
    pub max_rotation: f64,
    /// Measurement standard deviation σ of an endpoint (px). Default 1.5.
    pub meas_std_px: f64,
    /// Residual scale ρ₀ at which a link's noise variance doubles. Default 0.01.
    pub residual_scale: f64,
    /// Variance σ_a² of the appearance term `−Σ_k ρ_k / (2σ_a²)` added to a
    /// hypothesis' log-likelihood. Default 0.002.
    pub appearance_var: f64,
}

impl Default for MeasureConfig {
    fn default() -> Self {
        MeasureConfig {
            search_radius_px: 3.0,
            search_step_px: 1.0,
            gn_iters: 6,
            grid_step_px: 1.5,
            along_margin: 0.12,
            across_frac: 0.7,
            max_rotation: 0.35,
            meas_std_px: 1.5,
            residual_scale: 0.01,
            appearance_var: 0.002,
        }
    }
}

impl MeasureConfig {
    /// Checks every option.
    pub fn check(&self) -> Result<()> {
        let pos = |n: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(FigureError::config(n, v, "must be finite and positive"))
            }
        };
        if !(self.search_radius_px.is_finite() && self.search_radius_px >= 0.0) {
            return Err(FigureError::config(
                "search_radius_px",
                self.search_radius_px,
                "must be finite and >= 0",
            ));
        }
        pos("search_step_px", self.search_step_px)?;
        pos("grid_step_px", self.grid_step_px)?;
        pos("meas_std_px", self.meas_std_px)?;
        pos("residual_scale", self.residual_scale)?;
        pos("appearance_var", self.appearance_var)?;
        pos("max_rotation", self.max_rotation)?;
        if !(0.0..0.5).contains(&self.along_margin) {
            return Err(FigureError::config(
                "along_margin",
                self.along_margin,
                "must be in [0, 0.5)",
            ));
        }
        if !(self.across_frac > 0.0 && self.across_frac <= 1.0) {
            return Err(FigureError::config(
                "across_frac",
                self.across_frac,
                "must be in (0, 1]",
            ));
        }
        if self.search_radius_px / self.search_step_px > 50.0 {
            return Err(FigureError::config(
                "search_radius_px",
                self.search_radius_px,
                "more than 50 search steps per side",
            ));
        }
        Ok(())
    }
}

/// A frame with its intensity gradients (central differences), computed once
/// and shared by every hypothesis' search.
#[derive(Clone, Debug)]
pub struct Frame {
    /// The image.
    pub image: Image,
    gx: Image,
    gy: Image,
}

impl Frame {
    /// Computes the gradients of `image`.
    pub fn new(image: Image) -> Self {
        let (w, h) = (image.w, image.h);
        let mut gx = Image {
            w,
            h,
            data: vec![0.0; w * h],
        };
        let mut gy = gx.clone();
        for r in 0..h {
            for c in 0..w {
                let (c0, c1) = (c.saturating_sub(1), (c + 1).min(w - 1));
                let (r0, r1) = (r.saturating_sub(1), (r + 1).min(h - 1));
                gx.data[r * w + c] = (image.get(c1, r) - image.get(c0, r)) / (c1 - c0) as f32;
                gy.data[r * w + c] = (image.get(c, r1) - image.get(c, r0)) / (r1 - r0) as f32;
            }
        }
        Frame { image, gx, gy }
    }
}

/// One link's template: grid points `(fraction along, px across)` and values.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkTemplate {
    /// Grid points in the link frame: fraction of the length along, pixels across.
    pub local: Vec<[f64; 2]>,
    /// Template intensities.
    pub values: Vec<f64>,
}

/// The six link templates, the figure and the camera they were taken with.
#[derive(Clone, Debug)]
pub struct Templates {
    /// Per link ([`LINKS`] order).
    pub links: Vec<LinkTemplate>,
    /// The person's planar figure.
    pub figure: PlanarFigure,
    /// The camera.
    pub camera: Camera,
}

impl Templates {
    /// Samples the templates from `image` at the known `pose`.
    pub fn from_frame(
        image: &Image,
        figure: &PlanarFigure,
        pose: &[f64],
        scene: &SceneConfig,
        cfg: &MeasureConfig,
    ) -> Result<Self> {
        scene.check()?;
        cfg.check()?;
        let cam = scene.camera;
        if (image.w, image.h) != (cam.width, cam.height) {
            return Err(FigureError::input(
                "template image",
                format!(
                    "size {}×{} (camera expects {}×{})",
                    image.w, image.h, cam.width, cam.height
                ),
            ));
        }
        let pts = cam.points_px(figure, pose)?;
        let mut links = Vec::with_capacity(N_LINKS);
        for (k, l) in LINKS.iter().enumerate() {
            let (a, b) = (pts[l.a], pts[l.b]);
            let (e, f, len) = link_frame(a, b);
            let half = cfg.across_frac * scene.link_radius[k] * cam.px_per_m;
            let na =
                (((1.0 - 2.0 * cfg.along_margin) * len / cfg.grid_step_px).floor() as usize).max(1);
            let nn = ((2.0 * half / cfg.grid_step_px).floor() as usize).max(1);
            let mut local = Vec::new();
            let mut values = Vec::new();
            for i in 0..=na {
                let sf = cfg.along_margin + (1.0 - 2.0 * cfg.along_margin) * i as f64 / na as f64;
                for j in 0..=nn {
                    let n = -half + 2.0 * half * j as f64 / nn as f64;
                    let q = [
                        a[0] + sf * len * e[0] + n * f[0],
                        a[1] + sf * len * e[1] + n * f[1],
                    ];
                    local.push([sf, n]);
                    values.push(image.sample(q[0], q[1]));
                }
            }
            links.push(LinkTemplate { local, values });
        }
        Ok(Templates {
            links,
            figure: *figure,
            camera: cam,
        })
    }

    /// Checks that `frame` matches the camera's image size (`what` names it).
    pub fn check_frame(&self, image: &Image, what: &str) -> Result<()> {
        if (image.w, image.h) != (self.camera.width, self.camera.height) {
            return Err(FigureError::input(
                what,
                format!(
                    "size {}×{} (templates taken at {}×{})",
                    image.w, image.h, self.camera.width, self.camera.height
                ),
            ));
        }
        Ok(())
    }
}

/// The result of registering all links.
#[derive(Clone, Debug, PartialEq)]
pub struct Registration {
    /// Measured endpoints `[a_x, a_y, b_x, b_y]` per link (px).
    pub y: [f64; N_MEAS],
    /// Mean squared residual per link.
    pub residual: [f64; N_LINKS],
}

impl Registration {
    /// Diagonal of the measurement noise `R` (px²) for these residuals.
    pub fn noise_diag(&self, cfg: &MeasureConfig) -> [f64; N_MEAS] {
        let mut r = [0.0; N_MEAS];
        for k in 0..N_LINKS {
            let v = cfg.meas_std_px.powi(2) * (1.0 + self.residual[k] / cfg.residual_scale);
            r[4 * k..4 * k + 4].fill(v);
        }
        r
    }

    /// The appearance log-likelihood term `−Σ_k ρ_k / (2σ_a²)`.
    pub fn appearance_loglik(&self, cfg: &MeasureConfig) -> f64 {
        -self.residual.iter().sum::<f64>() / (2.0 * cfg.appearance_var)
    }
}

#[inline]
fn rot(th: f64, d: [f64; 2]) -> [f64; 2] {
    let (s, c) = th.sin_cos();
    [c * d[0] - s * d[1], s * d[0] + c * d[1]]
}

fn register_link(
    frame: &Frame,
    tpl: &LinkTemplate,
    a: [f64; 2],
    b: [f64; 2],
    cfg: &MeasureConfig,
    pts: &mut Vec<[f64; 2]>,
) -> ([f64; 2], [f64; 2], f64) {
    let (e, f, len) = link_frame(a, b);
    let c = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
    pts.clear();
    for l in &tpl.local {
        pts.push([
            a[0] + l[0] * len * e[0] + l[1] * f[0] - c[0],
            a[1] + l[0] * len * e[1] + l[1] * f[1] - c[1],
        ]);
    }
    let img = &frame.image;
    let ssd = |t: [f64; 2], th: f64| -> f64 {
        let mut s = 0.0;
        for (d, v) in pts.iter().zip(&tpl.values) {
            let q = rot(th, *d);
            let r = img.sample(c[0] + t[0] + q[0], c[1] + t[1] + q[1]) - v;
            s += r * r;
        }
        s
    };
    // Exhaustive translation search.
    let steps = (cfg.search_radius_px / cfg.search_step_px).floor() as i64;
    let mut best = ([0.0, 0.0], ssd([0.0, 0.0], 0.0));
    for iy in -steps..=steps {
        for ix in -steps..=steps {
            if ix == 0 && iy == 0 {
                continue;
            }
            let t = [
                ix as f64 * cfg.search_step_px,
                iy as f64 * cfg.search_step_px,
            ];
            let v = ssd(t, 0.0);
            if v < best.1 {
                best = (t, v);
            }
        }
    }
    let (mut t, mut th) = (best.0, 0.0);
    let mut cur = best.1;
    let tmax = cfg.search_radius_px + 2.0 * cfg.search_step_px;
    for _ in 0..cfg.gn_iters {
        let mut h = [0.0; 6]; // packed symmetric 3×3: 00 01 02 11 12 22
        let mut g = [0.0; 3];
        for (d, v) in pts.iter().zip(&tpl.values) {
            let q = rot(th, *d);
            let (x, y) = (c[0] + t[0] + q[0], c[1] + t[1] + q[1]);
            let r = img.sample(x, y) - v;
            let gx = frame.gx.sample(x, y);
            let gy = frame.gy.sample(x, y);
            let jt = gx * (-q[1]) + gy * q[0];
            let j = [gx, gy, jt];
            h[0] += j[0] * j[0];
            h[1] += j[0] * j[1];
            h[2] += j[0] * j[2];
            h[3] += j[1] * j[1];
            h[4] += j[1] * j[2];
            h[5] += j[2] * j[2];
            for k in 0..3 {
                g[k] -= j[k] * r;
            }
        }
        let damp = 1e-6 * (h[0] + h[3] + h[5]) + 1e-12;
        let m = [
            h[0] + damp,
            h[1],
            h[2],
            h[1],
            h[3] + damp,
            h[4],
            h[2],
            h[4],
            h[5] + damp,
        ];
        let mut l = [0.0; 9];
        if slds_gauss::dense::cholesky_slice(&m, 3, &mut l).is_err() {
            break;
        }
        super::linalg::chol_solve(&l, 3, &mut g, 1);
        let nt = [
            (t[0] + g[0]).clamp(-tmax, tmax),
            (t[1] + g[1]).clamp(-tmax, tmax),
        ];
        let nth = (th + g[2]).clamp(-cfg.max_rotation, cfg.max_rotation);
        let v = ssd(nt, nth);
        if v > cur {
            break;
        }
        let step = (nt[0] - t[0]).abs() + (nt[1] - t[1]).abs() + (nth - th).abs() * len / 2.0;
        t = nt;
        th = nth;
        cur = v;
        if step < 1e-3 {
            break;
        }
    }
    let end = |p: [f64; 2]| {
        let q = rot(th, [p[0] - c[0], p[1] - c[1]]);
        [c[0] + t[0] + q[0], c[1] + t[1] + q[1]]
    };
    (end(a), end(b), cur / tpl.values.len() as f64)
}

/// Reusable buffers for [`register_into`].
#[derive(Clone, Debug, Default)]
pub struct RegisterWs {
    pts: Vec<[f64; 2]>,
}

/// Registers every link starting from the predicted pose; writes into `out`.
pub fn register_into(
    frame: &Frame,
    templates: &Templates,
    predicted: &[f64],
    cfg: &MeasureConfig,
    ws: &mut RegisterWs,
    out: &mut Registration,
) -> Result<()> {
    templates.check_frame(&frame.image, "frame")?;
    let pts = templates.camera.points_px(&templates.figure, predicted)?;
    for (k, l) in LINKS.iter().enumerate() {
        let (a, b, res) = register_link(
            frame,
            &templates.links[k],
            pts[l.a],
            pts[l.b],
            cfg,
            &mut ws.pts,
        );
        out.y[4 * k..4 * k + 2].copy_from_slice(&a);
        out.y[4 * k + 2..4 * k + 4].copy_from_slice(&b);
        out.residual[k] = res;
    }
    Ok(())
}

/// Registers every link starting from the predicted pose.
pub fn register(
    frame: &Frame,
    templates: &Templates,
    predicted: &[f64],
    cfg: &MeasureConfig,
) -> Result<Registration> {
    let mut out = Registration {
        y: [0.0; N_MEAS],
        residual: [0.0; N_LINKS],
    };
    register_into(
        frame,
        templates,
        predicted,
        cfg,
        &mut RegisterWs::default(),
        &mut out,
    )?;
    Ok(out)
}

/// Buffers of [`measurement_into`].
#[derive(Clone, Debug)]
pub struct MeasWs {
    jac: Array2<f64>,
    pts: [[f64; 2]; N_POINTS],
}

impl Default for MeasWs {
    fn default() -> Self {
        MeasWs {
            jac: Array2::zeros((2 * N_POINTS, N_DOF)),
            pts: [[0.0; 2]; N_POINTS],
        }
    }
}

/// The measurement model: `h(pose)` into `y` and, if given, `∂h/∂pose`
/// (`N_MEAS × N_DOF`, row-major) into `jac`.
pub fn measurement_into(
    figure: &PlanarFigure,
    camera: &Camera,
    pose: &[f64],
    ws: &mut MeasWs,
    y: &mut [f64; N_MEAS],
    jac: Option<&mut [f64]>,
) -> Result<()> {
    figure.endpoints_into(pose, 0.0, &mut ws.pts)?;
    for (k, l) in LINKS.iter().enumerate() {
        let a = camera.to_px(ws.pts[l.a]);
        let b = camera.to_px(ws.pts[l.b]);
        y[4 * k..4 * k + 2].copy_from_slice(&a);
        y[4 * k + 2..4 * k + 4].copy_from_slice(&b);
    }
    if let Some(out) = jac {
        if out.len() != N_MEAS * N_DOF {
            return Err(FigureError::input(
                "jac",
                format!("length {} (expected {})", out.len(), N_MEAS * N_DOF),
            ));
        }
        figure.jacobian_into(pose, ws.jac.view_mut())?;
        let s = camera.px_per_m;
        for (k, l) in LINKS.iter().enumerate() {
            for (e, pt) in [l.a, l.b].into_iter().enumerate() {
                let row = 4 * k + 2 * e;
                for d in 0..N_DOF {
                    out[row * N_DOF + d] = s * ws.jac[[2 * pt, d]];
                    out[(row + 1) * N_DOF + d] = -s * ws.jac[[2 * pt + 1, d]];
                }
            }
        }
    }
    Ok(())
}
