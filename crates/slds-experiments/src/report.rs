//! `report.md` and `results.json` from [`Results`], and their verification.

use crate::paper::{ClassRecord, Results};
use crate::splice::frame_accuracy;
use anyhow::{bail, Context, Result};
use std::fmt::Write as _;
use std::path::Path;

fn atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    slds_figure::render::write_atomic(path, bytes)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
}

/// The classification record of the HMM or of an SLDS in the default variant.
fn find<'a>(r: &'a Results, kind: &str, s: usize, engine: &str) -> Option<&'a ClassRecord> {
    let variant = if kind == "hmm" {
        "hmm"
    } else {
        r.plan.default_variant.as_str()
    };
    find_variant(r, kind, s, engine, variant)
}

fn find_variant<'a>(
    r: &'a Results,
    kind: &str,
    s: usize,
    engine: &str,
    variant: &str,
) -> Option<&'a ClassRecord> {
    r.classification
        .iter()
        .find(|c| c.kind == kind && c.states == s && c.engine == engine && c.variant == variant)
}

/// Writes the figures of the example splices, `results.json` and `report.md`.
pub fn write(out: &Path, r: &Results) -> Result<()> {
    let tag = if r.synthetic {
        " — SYNTHETIC data"
    } else {
        ""
    };
    for ex in &r.examples {
        let strips: Vec<(&str, &[usize])> = std::iter::once(("truth", ex.truth.as_slice()))
            .chain(ex.labels.iter().map(|(n, l)| (n.as_str(), l.as_slice())))
            .collect();
        let soft = [("GPB2 P(jog)", ex.gpb2_p_jog.as_slice())];
        for ext in ["svg", "png"] {
            slds_figure::render::plot_label_strips(
                &out.join(format!("{}.{ext}", ex.figure)),
                &format!(
                    "walk (colour 0) / jog (colour 1): S = {} per class, SLDS order {}{tag}",
                    ex.states, ex.order
                ),
                &strips,
                &soft,
                &slds_figure::render::PlotOptions::default(),
            )
            .map_err(|e| anyhow::anyhow!("plotting {}: {e}", ex.figure))?;
        }
    }
    let json = serde_json::to_string_pretty(r).context("serialising results")?;
    atomic(&out.join("results.json"), json.as_bytes())?;
    atomic(&out.join("report.md"), markdown(r).as_bytes())?;
    Ok(())
}

fn markdown(r: &Results) -> String {
    let mut s = String::new();
    let first = if r.synthetic {
        "**SYNTHETIC DATA**: this report was made from the built-in synthetic walk/jog corpus, not from motion capture. Run `cargo xtask paper --data DIR` on real data."
    } else {
        "Data: real motion capture (see below)."
    };
    let _ = writeln!(s, "{first}\n");
    let _ = writeln!(
        s,
        "# Learning switching linear models of human motion — reproduction report\n"
    );
    let _ = writeln!(
        s,
        "Source: {}. Seed {}{}. Total wall time {:.0} s. Every number below is in `results.json`.\n",
        r.source,
        r.seed,
        if r.quick { ", **quick run** (reduced sizes)" } else { "" },
        r.seconds
    );
    let p = &r.plan;
    let _ = writeln!(
        s,
        "Setup: per class (walk, jog/run) an HMM (full covariance, k-means++ start, Baum–Welch ≤ {} iterations) and SLDS of order {:?} with S ∈ {:?} switching states, started from the HMM's Viterbi segmentation (least squares per regime) and refined by EM with each of the E-step engines {:?}. EM uses the library's default configuration (`EmConfig::new`, the defaults of `slds fit`) plus what the paper states — `C = I` and `d = 0` fixed (the state is the joint angles), so `A, Q, R, x₀, Z, π₀` are learned — with two departures that are stated: a per-regime bias `b` is learned (the library's default; the paper's model has none) and the iteration cap is {} (a compute budget; the traces below show how close the fits are to convergence). The ablation's options (stable dynamics, priors, tied R, switch-reset composites) are added per variant; the main tables use the variant **{}**, and the prior strength is chosen per fold by a two-fold cross-validation inside the training sequences (held-out one-step log-likelihood of the first variant with priors; see below), never on the test splices. Data are standardised per channel with the training set's mean and deviation. Composite walk⊕jog models leave a block with probability ε = {}. Splits are held out by subject ({} fold(s)).\n",
        p.hmm_iters, p.orders, p.states, p.engines, p.em_iters, p.default_variant, p.eps, p.folds
    );
    for cv in &r.prior_cv {
        let _ = writeln!(
            s,
            "- prior strength cross-validation ({:?}): held-out one-step log-likelihood per frame {} → chosen κ = {}",
            cv.setting,
            cv.grid
                .iter()
                .zip(&cv.scores)
                .map(|(g, v)| format!("κ = {g}: {v:.3}"))
                .collect::<Vec<_>>()
                .join(", "),
            cv.chosen
        );
    }
    for f in &r.folds {
        let _ = writeln!(
            s,
            "- fold {}: {} training / {} held-out sequences; {}",
            f.index,
            f.train.len(),
            f.test.len(),
            f.note
        );
    }
    // Classification table.
    let _ = writeln!(s, "\n## Classification of spliced walk/jog sequences\n");
    let _ = writeln!(
        s,
        "{} splices per fold, each {} segments of {}–{} frames from held-out sequences, joined with a cubic B-spline blend over ±{} frames. Frame accuracy, mean ± standard deviation over splices:\n",
        p.splices_per_fold, p.splice_segments, p.splice_min_len, p.splice_max_len, p.splice_blend
    );
    let _ = write!(s, "| model | ");
    for st in &p.states {
        let _ = write!(s, "S = {st} | ");
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "|---|{}", "---|".repeat(p.states.len()));
    let mut rows: Vec<(String, String, String)> =
        vec![("HMM (Viterbi)".into(), "hmm".into(), "viterbi".into())];
    for o in &p.orders {
        for e in &p.engines {
            rows.push((
                format!("SLDS order {o}, {e}"),
                format!("slds{o}"),
                e.clone(),
            ));
        }
    }
    for (label, kind, eng) in &rows {
        let _ = write!(s, "| {label} | ");
        for st in &p.states {
            match find(r, kind, *st, eng) {
                Some(c) => {
                    let _ = write!(s, "{:.3} ± {:.3} | ", c.mean, c.std);
                }
                None => {
                    let _ = write!(s, "— | ");
                }
            }
        }
        let _ = writeln!(s);
    }
    for ex in &r.examples {
        let _ = writeln!(
            s,
            "\n![example splice, S = {}, order {}]({}.svg)\n\nExample splice (fold 0), S = {} per class, SLDS order {}: {}.",
            ex.states,
            ex.order,
            ex.figure,
            ex.states,
            ex.order,
            ex.accuracy
                .iter()
                .map(|(m, a)| format!("{m} {a:.3}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    // Findings versus the paper's.
    let _ = writeln!(s, "\n### Against the paper's findings\n");
    for line in findings(r) {
        let _ = writeln!(s, "- {line}");
    }
    ablation(&mut s, r);
    em_traces(&mut s, r);
    learned_models(&mut s, r);
    // Learning.
    let _ = writeln!(s, "\n## Learning: do the engines learn different models?\n");
    let _ = writeln!(s, "Largest relative Frobenius difference of the learned `A_i` and `Q_i` (after the best regime matching) and largest difference of `Z`, between models learned with two E-step engines from the same HMM initialisation:\n");
    let _ = writeln!(
        s,
        "| fold | class | model | S | engines | ΔA (rel) | ΔQ (rel) | ΔZ (max) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for d in &r.engine_differences {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} vs {} | {:.3} | {:.3} | {:.3} |",
            d.fold,
            d.class,
            d.kind,
            d.states,
            d.engines.0,
            d.engines.1,
            d.rel_diff_a,
            d.rel_diff_q,
            d.max_diff_z
        );
    }
    // Prediction.
    let _ = writeln!(s, "\n## One-step-ahead prediction on held-out sequences\n");
    let _ = writeln!(s, "Walk models on held-out walks, jog models on held-out jogs; standardised units. SLDS predictions use the GPB2 forward filter (`log p(y_t | y_0..t-1)` is its approximation); the HMM's are exact.\n");
    let _ = writeln!(s, "Calibration is the mean of `eᵀ S⁻¹ e / M` over frames, with `e` the innovation and `S` the moment-matched predictive covariance: 1 for a calibrated model, above 1 when the model is over-confident.\n");
    let _ = writeln!(
        s,
        "| model | S | learned with | variant | log-lik per frame | RMSE | calibration | frames |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for q in &r.prediction {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.3} | {:.3} | {} | {} |",
            q.kind,
            q.states,
            q.learned_with,
            q.variant,
            q.loglik_per_frame,
            q.rmse,
            if q.calibration.is_finite() {
                format!("{:.2}", q.calibration)
            } else {
                "—".into()
            },
            q.frames
        );
    }
    // Synthesis.
    if let Some(sy) = &r.synthesis {
        let _ = writeln!(s, "\n## Synthesis\n");
        let _ = writeln!(
            s,
            "{} frames sampled from the {} (paper Fig. 2(f): frames superimposed along the path, discrete states below):\n\n![synthesis](fig2f_synthesis.svg)\n",
            sy.short_frames, sy.model
        );
        let _ = writeln!(
            s,
            "A longer sample of {} frames ({} regime switches): ![long sample](synthesis_long.svg)\n\nStandard deviation of the left hip angle per 50-frame window (rad): {}. The paper reports that synthesized walks become less realistic with time for lack of global constraints; compare the windows above with a real walk's.\n\nAgainst the training walks (standardised units, windows of {} frames): the per-window standard deviation of every channel is between {:.2} and {:.2} times the training walks' mean per-window deviation (the training walks' own windows: {:.2}–{:.2}); channels whose every window lies within 0.5× the smallest and 2× the largest training window: {} of 8; dominant frequency per channel (Hz), sample vs training median: {}; the legs (hips, knees) within 20 % of the training walks': {} of 4.",
            sy.long_frames,
            sy.long_switches,
            sy.long_hip_std_per_window
                .iter()
                .map(|v| format!("{v:.3}"))
                .collect::<Vec<_>>()
                .join(", "),
            sy.check.window,
            sy.check.ratio_range.0,
            sy.check.ratio_range.1,
            sy.check.train_ratio_range.0,
            sy.check.train_ratio_range.1,
            (0..8).filter(|&k| sy.check.within_train_range(k, 0.5, 2.0)).count(),
            slds_figure::CHANNELS
                .iter()
                .enumerate()
                .map(|(k, name)| format!(
                    "{name} {} vs {}",
                    sy.check.sample_freq_hz[k].map_or("—".into(), |f| format!("{f:.2}")),
                    sy.check.train_freq_hz[k].map_or("—".into(), |f| format!("{f:.2}"))
                ))
                .collect::<Vec<_>>()
                .join(", "),
            [3, 4, 5, 6]
                .iter()
                .filter(|&&k| sy.check.freq_within(k, 0.2))
                .count()
        );
    }
    // Tracking.
    if let Some(tr) = &r.tracking {
        let _ = writeln!(s, "\n## Tracking (paper Fig. 2(c)–(e))\n");
        let _ = writeln!(
            s,
            "Image sequences rendered from held-out walks (textured links, cluttered background, pixel noise, self-occlusion), templates from the first frame, both trackers started from the same known frames; the constant-velocity EKF's process noise is fitted on the training walks. SLDS tracker: the {}, as a multi-hypothesis predictor (S² predictions, best S kept by switching cost, an EKF update each). A tracker has lost the figure at the first frame whose mean endpoint error exceeds {} px.\n",
            tr.model, tr.lose_threshold_px
        );
        let _ = writeln!(
            s,
            "| sequence | frames | CV EKF mean px | CV lost at | SLDS mean px | SLDS lost at |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|");
        let lost = |l: Option<usize>| l.map_or("never".to_string(), |v| v.to_string());
        for q in &tr.sequences {
            let _ = writeln!(
                s,
                "| {} | {} | {:.2} | {} | {:.2} | {} |",
                q.source,
                q.frames,
                q.cv_mean_px,
                lost(q.cv_lost_at),
                q.slds_mean_px,
                lost(q.slds_lost_at)
            );
        }
        let _ = writeln!(
            s,
            "\nMean error: constant velocity {:.2} px, SLDS {:.2} px; mean frames kept before loss: {:.1} and {:.1}. Paper: the constant-velocity EKF fails by about frame 7, the SLDS tracker is aligned at frame 7 and drifts after about frame 20.\n",
            tr.mean_error_px.0, tr.mean_error_px.1, tr.mean_frames_kept.0, tr.mean_frames_kept.1
        );
        for f in &tr.figures {
            if f.ends_with(".png") {
                let _ = writeln!(s, "![{f}]({f})\n");
            }
        }
    }
    // Cost.
    let _ = writeln!(s, "\n## Cost\n");
    let _ = writeln!(s, "Wall time on this machine (segmenting the composite models on the splices; EM iterations of the SLDS fits, which ran in parallel over models, so per-iteration times include contention):\n");
    let _ = writeln!(s, "| engine | inference µs/frame | learning s/iteration |");
    let _ = writeln!(s, "|---|---|---|");
    for c in &r.cost {
        let _ = writeln!(
            s,
            "| {} | {:.1} | {:.3} |",
            c.engine, c.infer_us_per_frame, c.learn_s_per_iter
        );
    }
    s
}

/// The ablation table (issue 13): every variant at every (order, S) and
/// engine, with the accuracy near the joins and in the interior beside it.
fn ablation(s: &mut String, r: &Results) {
    let p = &r.plan;
    let _ = writeln!(s, "\n## Ablation: what each learning change buys\n");
    let _ = writeln!(s, "Mean frame accuracy over all splices; in brackets the accuracy on the frames within ±{} of a join / on the interior frames, and the share of all errors that are walk frames labelled jog. The HMM row is the same in every variant. The main tables above use the variant **{}**.\n", p.join_radius, p.default_variant);
    let _ = writeln!(s, "Switch-reset composites enter a block through each regime's occupancy distribution on the training sequences (the posterior mean and covariance of the stacked state while the regime is active, `slds_learn::occupancy_states`), not through the learned trial-start state: mocap trials start from standing, and a reset into a standing pose in mid-stride is all but impossible. The structured variational engine does not support resets at order 2 (a reset redraws the lagged states, which its un-stacked Gaussian chain cannot represent): those cells are —.\n");
    let _ = writeln!(
        s,
        "Variants: {}.\n",
        p.variants
            .iter()
            .map(|v| format!(
                "**{}** = stable dynamics {}, priors {}, tied R {}, switch-reset composite {}",
                v.name,
                yes(v.learn.stable),
                yes(v.learn.prior),
                yes(v.learn.tied_r),
                yes(v.reset)
            ))
            .collect::<Vec<_>>()
            .join("; ")
    );
    let cell = |c: &ClassRecord| {
        format!(
            "{:.3} ({:.2} / {:.2}, w→j {:.0} %)",
            c.mean,
            c.joins.near_accuracy(),
            c.joins.interior_accuracy(),
            100.0 * c.joins.walk_as_jog_share()
        )
    };
    let mut cols = Vec::new();
    for o in &p.orders {
        for st in &p.states {
            cols.push((*o, *st));
        }
    }
    for e in &p.engines {
        let _ = writeln!(s, "\n**E-step and segmentation engine: {e}**\n");
        let _ = write!(s, "| variant | ");
        for (o, st) in &cols {
            let _ = write!(s, "order {o}, S = {st} | ");
        }
        let _ = writeln!(s, "\n|---|{}", "---|".repeat(cols.len()));
        let _ = write!(s, "| HMM | ");
        for (_, st) in &cols {
            match find(r, "hmm", *st, "viterbi") {
                Some(c) => {
                    let _ = write!(s, "{} | ", cell(c));
                }
                None => {
                    let _ = write!(s, "— | ");
                }
            }
        }
        let _ = writeln!(s);
        for v in &p.variants {
            let _ = write!(s, "| {} | ", v.name);
            for (o, st) in &cols {
                match find_variant(r, &format!("slds{o}"), *st, e, &v.name) {
                    Some(c) => {
                        let _ = write!(s, "{} | ", cell(c));
                    }
                    None => {
                        let _ = write!(s, "— | ");
                    }
                }
            }
            let _ = writeln!(s);
        }
    }
}

/// Spectral radii and covariance eigenvalues of the learned models, per
/// class, model, S and learning configuration (over folds and engines).
fn learned_models(s: &mut String, r: &Results) {
    let _ = writeln!(s, "\n## Learned models: stability and noise levels\n");
    let _ = writeln!(s, "Over the folds and E-step engines: the largest spectral radius of any regime's (companion) dynamics, the share of regimes with radius ≥ 1 (unstable), the smallest eigenvalue of any `Q_i` and the range of the eigenvalues of `R` (standardised units; the eigenvalue floor is the library default {:.0e}).\n", slds_learn::EmConfig::new(slds_infer::AnyEngine::from_name("gpb2").expect("engine")).cov_floor);
    let _ = writeln!(
        s,
        "| class | model | S | learning | max radius | unstable regimes | min eig Q | eig R |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    let mut keys: Vec<(String, String, usize, String)> = Vec::new();
    for l in &r.learning {
        if let Some(k) = l.learn {
            let key = (l.class.clone(), l.kind.clone(), l.states, learn_name(r, k));
            if !keys.contains(&key) {
                keys.push(key);
            }
        }
    }
    for key in keys {
        let (mut rad, mut unst, mut nreg, mut qmin, mut rmin, mut rmax) =
            (0.0f64, 0usize, 0usize, f64::INFINITY, f64::INFINITY, 0.0f64);
        for l in &r.learning {
            let Some(k) = l.learn else { continue };
            if (l.class.clone(), l.kind.clone(), l.states, learn_name(r, k)) != key {
                continue;
            }
            if let Some(d) = &l.diagnostics {
                rad = rad.max(d.max_spectral_radius);
                for g in &d.regimes {
                    nreg += 1;
                    unst += usize::from(g.spectral_radius >= 1.0);
                    qmin = qmin.min(g.q_eigenvalues.first().copied().unwrap_or(f64::NAN));
                }
                for e in d.r_eigenvalues.iter().flatten() {
                    rmin = rmin.min(*e);
                    rmax = rmax.max(*e);
                }
            }
        }
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.3} | {} / {} | {:.1e} | {:.1e} – {:.1e} |",
            key.0, key.1, key.2, key.3, rad, unst, nreg, qmin, rmin, rmax
        );
    }
}

/// The name of a learning configuration: the first variant that uses it without reset.
fn learn_name(r: &Results, k: crate::learning::LearnKey) -> String {
    r.plan
        .variants
        .iter()
        .find(|v| v.learn == k && !v.reset)
        .or_else(|| r.plan.variants.iter().find(|v| v.learn == k))
        .map_or_else(|| format!("{k:?}"), |v| v.name.clone())
}

fn yes(b: bool) -> &'static str {
    if b {
        "on"
    } else {
        "off"
    }
}

/// Where EM's objective fell, split by whether the E-step is exact.
fn em_traces(s: &mut String, r: &Results) {
    let _ = writeln!(s, "\n## EM traces\n");
    let mut exact = (0usize, 0usize, 0.0f64, 0.0f64);
    let mut approx = (0usize, 0usize, 0.0f64, 0.0f64);
    let mut conv = (0usize, 0usize);
    for l in &r.learning {
        let e = if l.exact_e_step {
            &mut exact
        } else {
            &mut approx
        };
        e.0 += 1;
        if l.trace_check.falls > 0 {
            e.1 += 1;
        }
        e.2 = e.2.max(l.trace_check.max_fall);
        e.3 = e.3.max(l.trace_check.max_rel_fall);
        if l.kind != "hmm" {
            conv.0 += 1;
            conv.1 += usize::from(l.converged);
        }
    }
    let _ = writeln!(s, "Every fit's objective after each iteration is in `results.json` (`learning[].trace`). Where the E-step is exact (the HMM's Baum–Welch, and every SLDS engine at S = 1) EM must never lower it: {} of {} such fits fell at some iteration, by at most {:.3e} ({:.1e} relative). With the approximate E-steps (S > 1) the engine's own objective is not guaranteed to rise: {} of {} fits fell at some iteration, by at most {:.3e} ({:.1e} relative). {} of {} SLDS fits met the tolerance before the cap of {} iterations.\n", exact.1, exact.0, exact.2, exact.3, approx.1, approx.0, approx.2, approx.3, conv.1, conv.0, r.plan.em_iters);
}

/// Plain statements of what the runs show, against each hypothesis of the paper.
pub fn findings(r: &Results) -> Vec<String> {
    let p = &r.plan;
    let mut out = Vec::new();
    // 1. SLDS vs HMM.
    let mut better = 0;
    let mut total = 0;
    for &st in &p.states {
        if let Some(h) = find(r, "hmm", st, "viterbi") {
            for o in &p.orders {
                for e in &p.engines {
                    if let Some(c) = find(r, &format!("slds{o}"), st, e) {
                        total += 1;
                        if c.mean > h.mean {
                            better += 1;
                        }
                    }
                }
            }
        }
    }
    out.push(format!(
        "Paper: SLDS segments better than the HMM. Here: {better} of {total} SLDS (order, S, engine) settings have a higher mean accuracy than the HMM with the same S."
    ));
    // 1b. Where the errors are (join-stratified).
    let mut hmm_j = crate::diagnose::JoinCounts::default();
    let mut slds_j = crate::diagnose::JoinCounts::default();
    for c in &r.classification {
        if c.kind == "hmm" {
            hmm_j.add(&c.joins);
        } else if c.variant == p.default_variant {
            slds_j.add(&c.joins);
        }
    }
    if hmm_j.near_frames + hmm_j.interior_frames > 0 && slds_j.near_frames > 0 {
        let near_share =
            hmm_j.near_frames as f64 / (hmm_j.near_frames + hmm_j.interior_frames) as f64;
        out.push(format!(
            "Where the errors are (all S, orders and engines pooled; frames within ±{} of a join are {:.0} % of all frames): SLDS accuracy {:.3} near joins, {:.3} in the interior, {:.0} % of its errors near a join, {:.0} % of its errors walk frames labelled jog; HMM {:.3} near joins, {:.3} in the interior, {:.0} % of its errors near a join.",
            p.join_radius,
            100.0 * near_share,
            slds_j.near_accuracy(),
            slds_j.interior_accuracy(),
            100.0 * slds_j.errors_near_share(),
            100.0 * slds_j.walk_as_jog_share(),
            hmm_j.near_accuracy(),
            hmm_j.interior_accuracy(),
            100.0 * hmm_j.errors_near_share(),
        ));
    }
    // 2. Accuracy vs S.
    let mut parts = Vec::new();
    for o in &p.orders {
        for e in &p.engines {
            let v: Vec<String> = p
                .states
                .iter()
                .filter_map(|&st| {
                    find(r, &format!("slds{o}"), st, e).map(|c| format!("{:.3}", c.mean))
                })
                .collect();
            parts.push(format!("order {o} {e}: {}", v.join(" → ")));
        }
    }
    let hv: Vec<String> = p
        .states
        .iter()
        .filter_map(|&st| find(r, "hmm", st, "viterbi").map(|c| format!("{:.3}", c.mean)))
        .collect();
    parts.push(format!("HMM: {}", hv.join(" → ")));
    out.push(format!(
        "Paper: accuracy grows with the number of switching states. Here, mean accuracy for S = {:?}: {}.",
        p.states,
        parts.join("; ")
    ));
    // 3. Order.
    if p.orders.len() >= 2 {
        let mut up = 0;
        let mut n = 0;
        for &st in &p.states {
            for e in &p.engines {
                if let (Some(a), Some(b)) = (find(r, "slds1", st, e), find(r, "slds2", st, e)) {
                    n += 1;
                    if b.mean > a.mean {
                        up += 1;
                    }
                }
            }
        }
        out.push(format!(
            "Paper: accuracy grows with the model order. Here: second order beats first order in {up} of {n} (S, engine) settings."
        ));
    }
    // 4. Engines close.
    let mut spread: f64 = 0.0;
    for o in &p.orders {
        for &st in &p.states {
            let v: Vec<f64> = p
                .engines
                .iter()
                .filter_map(|e| find(r, &format!("slds{o}"), st, e).map(|c| c.mean))
                .collect();
            if v.len() > 1 {
                let mx = v.iter().cloned().fold(f64::MIN, f64::max);
                let mn = v.iter().cloned().fold(f64::MAX, f64::min);
                spread = spread.max(mx - mn);
            }
        }
    }
    out.push(format!(
        "Paper: the three SLDS engines give very similar accuracies. Here: the largest spread of mean accuracy between engines at the same order and S is {spread:.3}."
    ));
    // 5. Viterbi fastest.
    let fastest = r
        .cost
        .iter()
        .filter(|c| c.infer_us_per_frame > 0.0)
        .min_by(|a, b| a.infer_us_per_frame.total_cmp(&b.infer_us_per_frame));
    if let Some(f) = fastest {
        out.push(format!(
            "Paper: Viterbi is the fastest. Here: the fastest segmentation engine is {} ({:.1} µs/frame; {}).",
            f.engine,
            f.infer_us_per_frame,
            r.cost
                .iter()
                .map(|c| format!("{} {:.1}", c.engine, c.infer_us_per_frame))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    // 6. Prediction.
    for &st in &p.states {
        let h = r
            .prediction
            .iter()
            .find(|q| q.kind == "hmm" && q.states == st);
        let best = r
            .prediction
            .iter()
            .filter(|q| q.kind != "hmm" && q.states == st && q.variant == p.default_variant)
            .max_by(|a, b| a.loglik_per_frame.total_cmp(&b.loglik_per_frame));
        if let (Some(h), Some(b)) = (h, best) {
            out.push(format!(
                "One-step prediction, S = {st}: HMM {:.2} nats/frame (RMSE {:.3}); best SLDS ({} learned with {}) {:.2} nats/frame (RMSE {:.3}).",
                h.loglik_per_frame, h.rmse, b.kind, b.learned_with, b.loglik_per_frame, b.rmse
            ));
        }
    }
    out
}

/// Checks a written report: files exist; every accuracy is a mean of its
/// per-splice values in [0, 1]; the example accuracies are recomputed from
/// the stored labels, and flipping the truth changes them as it must.
pub fn verify(out: &Path) -> Result<()> {
    let report = std::fs::read_to_string(out.join("report.md")).context("reading report.md")?;
    if report.len() < 500 {
        bail!("report.md is suspiciously short ({} bytes)", report.len());
    }
    let text = std::fs::read_to_string(out.join("results.json")).context("reading results.json")?;
    let v: serde_json::Value = serde_json::from_str(&text).context("parsing results.json")?;
    let synthetic = v["synthetic"].as_bool().unwrap_or(true);
    let first = report.lines().next().unwrap_or("");
    if synthetic != first.contains("SYNTHETIC") {
        bail!("report.md's first line does not state the data source correctly: {first:?}");
    }
    let cls = v["classification"]
        .as_array()
        .context("no classification table")?;
    if cls.is_empty() {
        bail!("empty classification table");
    }
    for c in cls {
        let per: Vec<f64> = c["per_splice"]
            .as_array()
            .context("per_splice")?
            .iter()
            .filter_map(|x| x.as_f64())
            .collect();
        let mean = c["mean"].as_f64().context("mean")?;
        if per.is_empty() || per.iter().any(|a| !(0.0..=1.0).contains(a)) {
            bail!("bad per-splice accuracies in {c}");
        }
        let m = per.iter().sum::<f64>() / per.len() as f64;
        if (m - mean).abs() > 1e-9 {
            bail!("mean accuracy {mean} is not the mean of its splices ({m})");
        }
    }
    let exs = v["examples"].as_array().context("no examples")?;
    if exs.is_empty() {
        bail!("no example splices");
    }
    for ex in exs {
        let truth: Vec<usize> = ex["truth"]
            .as_array()
            .context("truth")?
            .iter()
            .filter_map(|x| x.as_u64().map(|u| u as usize))
            .collect();
        let labels = ex["labels"].as_array().context("labels")?;
        let accs = ex["accuracy"].as_array().context("accuracy")?;
        for (l, a) in labels.iter().zip(accs) {
            let pred: Vec<usize> = l[1]
                .as_array()
                .context("labels")?
                .iter()
                .filter_map(|x| x.as_u64().map(|u| u as usize))
                .collect();
            let stored = a[1].as_f64().context("accuracy value")?;
            let acc = frame_accuracy(&truth, &pred);
            if (acc - stored).abs() > 1e-12 {
                bail!("example accuracy {stored} does not match its labels ({acc})");
            }
            let flipped: Vec<usize> = truth.iter().map(|&t| 1 - t.min(1)).collect();
            let fa = frame_accuracy(&flipped, &pred);
            if (fa - (1.0 - acc)).abs() > 1e-12 {
                bail!("accuracy does not respond to the labels");
            }
        }
        let fig = ex["figure"].as_str().context("figure")?;
        for ext in ["svg", "png"] {
            let f = out.join(format!("{fig}.{ext}"));
            let n = std::fs::metadata(&f)
                .with_context(|| format!("missing figure {}", f.display()))?
                .len();
            if n < 1000 {
                bail!("figure {} is nearly empty", f.display());
            }
        }
    }
    Ok(())
}
