//! The synthetic corpus: deterministic, labelled, walks and jogs differ as in real data.

use slds_figure::figure::{HIP_L, HIP_R, KNEE_L, KNEE_R, TORSO_PITCH, TORSO_VX};
use slds_figure::synthetic::synthetic_schedule;
use slds_figure::*;

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn default_corpus_shape_labels_and_determinism() {
    let opts = SyntheticOptions::default();
    let a = synthetic_corpus(&opts, 11);
    let b = synthetic_corpus(&opts, 11);
    let c = synthetic_corpus(&opts, 12);
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert_eq!(a.len(), 6 * 2 * 3);
    assert_eq!(a.subjects().len(), 6);
    for (subj, seqs) in a.by_subject() {
        assert!(subj.starts_with("synthetic-"));
        assert_eq!(seqs.len(), 6);
        assert_eq!(a.select(subj, MotionLabel::Walk).len(), 3);
    }
    for s in &a.sequences {
        assert_eq!(s.source, "synthetic");
        assert!(s.notes.iter().all(|n| n.contains("synthetic")));
        assert!((50..=100).contains(&s.n_frames()));
        assert_eq!(s.fps, 30.0);
        assert_eq!(s.channels, CHANNELS.to_vec());
        assert!(s.data.iter().all(|v| v.is_finite()));
    }
    // Serde round trip.
    let json = serde_json::to_string(&a.sequences[0]).unwrap();
    let back: MotionSequence = serde_json::from_str(&json).unwrap();
    let orig = &a.sequences[0];
    assert_eq!(back.data.dim(), orig.data.dim());
    // serde_json's default float parsing may differ in the last ulp.
    for (x, y) in back.data.iter().zip(orig.data.iter()) {
        assert!((x - y).abs() <= 1e-15 * y.abs().max(1.0));
    }
    assert_eq!(
        (
            &back.channels,
            &back.label,
            &back.subject,
            &back.notes,
            back.fps
        ),
        (
            &orig.channels,
            &orig.label,
            &orig.subject,
            &orig.notes,
            orig.fps
        )
    );
}

#[test]
fn jogs_differ_from_walks_like_real_data() {
    let ds = synthetic_corpus(&SyntheticOptions::default(), 5);
    let stat = |label, f: &dyn Fn(&MotionSequence) -> f64| {
        mean(&ds.by_label(label).iter().map(|s| f(s)).collect::<Vec<_>>())
    };
    let col_mean = |c: usize| move |s: &MotionSequence| mean(&s.data.column(c).to_vec());
    let knee_max = |s: &MotionSequence| s.data.column(KNEE_L).fold(f64::MIN, |m, v| m.max(*v));
    let zero_cross = |s: &MotionSequence| {
        // Stride frequency from sign changes of hip_l − hip_r.
        let d: Vec<f64> = (0..s.n_frames())
            .map(|t| s.data[[t, HIP_L]] - s.data[[t, HIP_R]])
            .collect();
        let n = d
            .windows(2)
            .filter(|w| w[0].signum() != w[1].signum())
            .count();
        n as f64 / 2.0 / (s.n_frames() as f64 / s.fps)
    };
    use MotionLabel::*;
    assert!(stat(Run, &col_mean(TORSO_VX)) > 2.0 * stat(Walk, &col_mean(TORSO_VX)));
    assert!(stat(Run, &col_mean(TORSO_PITCH)) > stat(Walk, &col_mean(TORSO_PITCH)) + 0.08);
    assert!(stat(Run, &knee_max) > stat(Walk, &knee_max) + 0.4);
    assert!(stat(Run, &zero_cross) > 1.3 * stat(Walk, &zero_cross));
    assert!(stat(Walk, &col_mean(KNEE_R)) > 0.0);
}

#[test]
fn schedules_switch_gait_and_report_labels() {
    let opts = SyntheticOptions::default();
    let people = synthetic_people(&opts, 1);
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(4);
    let (seq, labels) = synthetic_schedule(
        &people[0],
        &[(MotionLabel::Walk, 60), (MotionLabel::Run, 60)],
        8,
        &opts,
        &mut rng,
    )
    .unwrap();
    assert_eq!(labels.len(), 120);
    assert_eq!(labels[59], MotionLabel::Walk);
    assert_eq!(labels[60], MotionLabel::Run);
    let v: Vec<f64> = seq.data.column(TORSO_VX).to_vec();
    assert!(mean(&v[70..]) > 1.8 * mean(&v[..50]));
    assert!(synthetic_schedule(&people[0], &[(MotionLabel::Walk, 1)], 0, &opts, &mut rng).is_err());
}

#[test]
fn config_validation() {
    let ok = SyntheticConfig::default();
    assert!(ok.check().is_ok());
    for bad in [
        SyntheticConfig {
            people: 0,
            ..ok.clone()
        },
        SyntheticConfig {
            min_frames: 1,
            ..ok.clone()
        },
        SyntheticConfig {
            max_frames: 10,
            ..ok.clone()
        },
        SyntheticConfig {
            fps: 0.0,
            ..ok.clone()
        },
        SyntheticConfig {
            angle_noise: -1.0,
            ..ok.clone()
        },
        SyntheticConfig {
            velocity_noise: f64::NAN,
            ..ok.clone()
        },
    ] {
        assert!(
            matches!(bad.check(), Err(FigureError::InvalidConfig { .. })),
            "{bad:?}"
        );
    }
    let noiseless = SyntheticConfig {
        angle_noise: 0.0,
        height_noise: 0.0,
        velocity_noise: 0.0,
        ..ok
    }
    .check()
    .unwrap();
    let ds = synthetic_corpus(&noiseless, 2);
    // Without noise the two legs are exact half-cycle copies around the same mean.
    let s = &ds.sequences[0];
    let m = |c: usize| mean(&s.data.column(c).to_vec());
    assert!((m(HIP_L) - m(HIP_R)).abs() < 0.1);
}
