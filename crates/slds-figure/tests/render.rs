//! Renders: files exist, are written atomically, and are non-trivial.

mod common;

use slds_figure::render::*;
use slds_figure::*;
use std::path::Path;

/// Decodes a PNG and counts pixels that differ from white.
fn png_ink(path: &Path) -> (u32, u32, usize) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    let ink = buf[..info.buffer_size()]
        .chunks(ch)
        .filter(|p| p[..3].iter().any(|&v| v < 240))
        .count();
    (info.width, info.height, ink)
}

fn assert_svg(path: &Path, min_bytes: u64, needles: &[&str]) {
    let meta = std::fs::metadata(path).unwrap();
    assert!(
        meta.len() > min_bytes,
        "{} is only {} bytes",
        path.display(),
        meta.len()
    );
    let s = std::fs::read_to_string(path).unwrap();
    assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
    for n in needles {
        assert!(s.contains(n), "{} lacks {n}", path.display());
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    assert!(!Path::new(&tmp).exists(), "temporary file left behind");
}

#[test]
fn real_sequence_to_svg_and_png() {
    let Some(dir) = common::mocap_dir("real_sequence_to_svg_and_png") else {
        return;
    };
    let opts = LoadOptions::default();
    let asf = mocap::read_asf(&dir.join("amc/35.asf")).unwrap();
    let seq = load_sequence(
        &dir.join("amc/35_01.amc"),
        Some(&asf),
        MotionLabel::Walk,
        "35",
        &opts,
    )
    .unwrap();
    let out = tempfile::tempdir().unwrap();
    let states: Vec<usize> = (0..seq.n_frames()).map(|t| (t / 15) % 2).collect();
    let svg = out.path().join("35_01.svg");
    let png = out.path().join("35_01.png");
    render_sequence(&svg, &seq, Some(&states), &RenderOptions::default()).unwrap();
    render_sequence(&png, &seq, Some(&states), &RenderOptions::default()).unwrap();
    assert_svg(&svg, 20_000, &["<polyline", "<rect", "35 walk"]);
    let (w, h, ink) = png_ink(&png);
    assert_eq!((w, h), (900, 420));
    assert!(ink > 20_000, "only {ink} non-background pixels");
    assert!(std::fs::metadata(&png).unwrap().len() > 5_000);
    // One pose and a strip from the same sequence.
    let fig = seq.figure().unwrap();
    let p1 = out.path().join("pose.png");
    render_pose(
        &p1,
        &fig,
        &seq.data.row(10).to_vec(),
        0.0,
        &RenderOptions::default(),
    )
    .unwrap();
    assert!(png_ink(&p1).2 > 2_000);
    let p2 = out.path().join("strip.svg");
    render_strip(
        &p2,
        &fig,
        seq.data.view(),
        &[0, 5, 10, 15, 20, 25],
        &RenderOptions::default(),
    )
    .unwrap();
    assert_svg(&p2, 2_000, &["<polyline"]);
}

#[test]
fn synthetic_figure_renders_and_png_differs_with_states() {
    let ds = synthetic_corpus(&SyntheticOptions::default(), 3);
    let seq = &ds.sequences[0];
    let out = tempfile::tempdir().unwrap();
    let a = out.path().join("a.png");
    let b = out.path().join("b.png");
    render_sequence(&a, seq, None, &RenderOptions::default()).unwrap();
    let states = vec![1; seq.n_frames()];
    render_sequence(&b, seq, Some(&states), &RenderOptions::default()).unwrap();
    let (ia, ib) = (png_ink(&a).2, png_ink(&b).2);
    assert!(ia > 5_000 && ib > ia, "{ia} {ib}");
    let svg = out.path().join("a.svg");
    render_sequence(&svg, seq, None, &RenderOptions::default()).unwrap();
    assert_svg(&svg, 5_000, &["synthetic"]);
}

#[test]
fn line_plot_and_label_strips() {
    let out = tempfile::tempdir().unwrap();
    let a: Vec<f64> = (0..200).map(|t| (t as f64 * 0.1).sin()).collect();
    let b: Vec<f64> = (0..200)
        .map(|t| {
            if t == 50 {
                f64::NAN
            } else {
                (t as f64 * 0.05).cos()
            }
        })
        .collect();
    let opts = PlotOptions {
        x_step: 1.0 / 30.0,
        x_label: "time (s)".into(),
        ..Default::default()
    };
    for ext in ["svg", "png"] {
        let p = out.path().join(format!("lines.{ext}"));
        plot_lines(&p, "two series", &[("sin", &a), ("cos", &b)], &opts).unwrap();
        if ext == "svg" {
            assert_svg(&p, 3_000, &["two series", "sin", "cos", "time (s)"]);
        } else {
            assert!(png_ink(&p).2 > 2_000);
        }
    }
    let truth: Vec<usize> = (0..120).map(|t| usize::from(t >= 60)).collect();
    let pred: Vec<usize> = (0..120).map(|t| usize::from(t >= 55)).collect();
    let soft: Vec<f64> = (0..120)
        .map(|t| 1.0 / (1.0 + (-(t as f64 - 57.0) / 3.0).exp()))
        .collect();
    for ext in ["svg", "png"] {
        let p = out.path().join(format!("strips.{ext}"));
        plot_label_strips(
            &p,
            "walk/jog",
            &[("truth", &truth), ("viterbi", &pred)],
            &[("P(jog)", &soft)],
            &PlotOptions::default(),
        )
        .unwrap();
        if ext == "svg" {
            assert_svg(&p, 5_000, &["truth", "viterbi", "P(jog)"]);
        } else {
            assert!(png_ink(&p).2 > 10_000);
        }
    }
}

#[test]
fn render_errors() {
    let out = tempfile::tempdir().unwrap();
    let fig = PlanarFigure::new(LinkLengths::default()).unwrap();
    let e = render_pose(
        &out.path().join("x.jpg"),
        &fig,
        &[0.0; 8],
        0.0,
        &RenderOptions::default(),
    );
    assert!(matches!(e, Err(FigureError::Render { .. })));
    let small = RenderOptions {
        width: 3,
        ..Default::default()
    };
    assert!(matches!(
        render_pose(&out.path().join("x.svg"), &fig, &[0.0; 8], 0.0, &small),
        Err(FigureError::InvalidConfig { .. })
    ));
    let poses = ndarray::Array2::zeros((5, 8));
    let e = render_superimposed(
        &out.path().join("x.svg"),
        &fig,
        poses.view(),
        30.0,
        Some(&[0, 1]),
        &RenderOptions::default(),
    );
    assert!(e.unwrap_err().to_string().contains("states"));
    let e = render_strip(
        &out.path().join("x.svg"),
        &fig,
        poses.view(),
        &[7],
        &RenderOptions::default(),
    );
    assert!(e.unwrap_err().to_string().contains("frames[0]"));
    assert!(plot_lines(
        &out.path().join("l.svg"),
        "t",
        &[("a", &[f64::NAN])],
        &PlotOptions::default()
    )
    .is_err());
    assert!(plot_label_strips(
        &out.path().join("l.svg"),
        "t",
        &[],
        &[],
        &PlotOptions::default()
    )
    .is_err());
    // Writing into a missing directory is an I/O error, not a panic.
    let e = render_pose(
        &out.path().join("no/such/dir.svg"),
        &fig,
        &[0.0; 8],
        0.0,
        &RenderOptions::default(),
    );
    assert!(matches!(e, Err(FigureError::Io { .. })));
}
