//! SVG figures of a run (plotters), like the paper's: desired vs actual per joint, tracking
//! error, applied vs model-predicted torque (Fig. 6), and β̂ vs the true friction (Fig. 7); plus
//! the CSV of the whole trace.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use plotters::prelude::*;

use super::ExperimentResult;
use super::trace::{Column, Trace};

/// At most this many points per plotted series (the CSV keeps every cycle).
const MAX_POINTS: usize = 1500;

/// One curve of a panel.
struct Series {
    label: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
}

/// Samples of `f(k)` against time, decimated to [`MAX_POINTS`].
fn series(tr: &Trace, label: String, color: RGBColor, f: impl Fn(usize) -> f64) -> Series {
    let stride = tr.len().div_ceil(MAX_POINTS).max(1);
    Series {
        label,
        color,
        points: (0..tr.len())
            .step_by(stride)
            .map(|k| (tr.time(k), f(k)))
            .filter(|(_, y)| y.is_finite())
            .collect(),
    }
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Panels in a grid of two columns, each with its own y range.
fn draw_panels(
    path: &Path,
    title: &str,
    y_desc: &str,
    panels: &[(String, Vec<Series>)],
) -> anyhow::Result<()> {
    let cols = if panels.len() > 1 { 2 } else { 1 };
    let rows = panels.len().div_ceil(cols);
    let size = (560 * cols as u32, 60 + 260 * rows as u32);
    let root = SVGBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    let areas = root.split_evenly((rows, cols));
    for ((caption, curves), area) in panels.iter().zip(areas.iter()) {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for s in curves {
            for &(x, y) in &s.points {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
        if x0 > x1 {
            continue;
        }
        if x1 - x0 < 1e-9 {
            x1 = x0 + 1.0;
        }
        let pad = ((y1 - y0) * 0.05).max(1e-9);
        let mut chart = ChartBuilder::on(area)
            .caption(caption, ("sans-serif", 15))
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(62)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .y_desc(y_desc)
            .label_style(("sans-serif", 11))
            .draw()?;
        for s in curves {
            let c = s.color;
            chart
                .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(1)))?
                .label(s.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 11))
            .draw()?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Writes `tracking.svg`, `error.svg`, `torque.svg`, `friction.svg` (PBAFC only) and `run.csv`
/// into `dir` (created if missing); returns the paths written. Needs the run's trace
/// ([`super::ExperimentSpec::record_trace`]).
pub fn write_outputs(dir: &Path, result: &ExperimentResult) -> anyhow::Result<Vec<PathBuf>> {
    let Some(tr) = result.trace.as_ref() else {
        bail!("the run has no trace: set ExperimentSpec::record_trace");
    };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let n = tr.dof();
    let tag = format!(
        "assembly {}, {}",
        result.assembly,
        result.controller.to_uppercase()
    );
    let mut written = Vec::new();

    let csv = dir.join("run.csv");
    let f = File::create(&csv).with_context(|| format!("creating {}", csv.display()))?;
    tr.write_csv(BufWriter::new(f))
        .with_context(|| format!("writing {}", csv.display()))?;
    written.push(csv);

    let tracking: Vec<(String, Vec<Series>)> = (0..n)
        .map(|j| {
            (
                format!("joint {}", j + 1),
                vec![
                    series(tr, "q_d".into(), RGBColor(0, 0, 0), |k| {
                        tr.value(k, Column::DesiredQ, j)
                    }),
                    series(tr, "q".into(), color(0), |k| tr.value(k, Column::Q, j)),
                ],
            )
        })
        .collect();
    let p = dir.join("tracking.svg");
    draw_panels(
        &p,
        &format!("Desired vs actual — {tag}"),
        "q (rad)",
        &tracking,
    )?;
    written.push(p);

    let error = vec![(
        "e = q_d − q".to_string(),
        (0..n)
            .map(|j| {
                series(tr, format!("joint {}", j + 1), color(j), |k| {
                    1e3 * (tr.value(k, Column::DesiredQ, j) - tr.value(k, Column::Q, j))
                })
            })
            .collect(),
    )];
    let p = dir.join("error.svg");
    draw_panels(&p, &format!("Tracking error — {tag}"), "e (mrad)", &error)?;
    written.push(p);

    let torque: Vec<(String, Vec<Series>)> = (0..n)
        .map(|j| {
            (
                format!("joint {}", j + 1),
                vec![
                    series(tr, "applied".into(), color(0), |k| {
                        tr.value(k, Column::Torque, j)
                    }),
                    series(tr, "model (on-the-fly)".into(), color(3), |k| {
                        tr.value(k, Column::ModelTorque, j)
                    }),
                ],
            )
        })
        .collect();
    let p = dir.join("torque.svg");
    draw_panels(
        &p,
        &format!("Applied torque vs on-the-fly model prediction — {tag}"),
        "τ (N·m)",
        &torque,
    )?;
    written.push(p);

    if result.friction_estimate.is_some() {
        let mut panels = Vec::new();
        for (c, col, name, unit) in [
            (0, Column::BetaV, "β̂_v", "N·m·s/rad"),
            (1, Column::BetaC, "β̂_c", "N·m"),
        ] {
            let mut curves = Vec::new();
            for j in 0..n {
                curves.push(series(
                    tr,
                    format!("{name} joint {}", j + 1),
                    color(j),
                    |k| tr.value(k, col, j),
                ));
                let truth = result.friction_true[j][c];
                let (t0, t1) = (tr.time(0), tr.time(tr.len().saturating_sub(1)));
                let mut s = series(tr, format!("true j{}", j + 1), color(j), |_| truth);
                s.points = vec![(t0, truth), (t1, truth)];
                s.color = RGBColor(
                    s.color.0 / 2 + 110,
                    s.color.1 / 2 + 110,
                    s.color.2 / 2 + 110,
                );
                curves.push(s);
            }
            panels.push((format!("{name} ({unit}); pale: plant's true value"), curves));
        }
        let p = dir.join("friction.svg");
        draw_panels(&p, &format!("Friction estimate — {tag}"), "β", &panels)?;
        written.push(p);
    }
    Ok(written)
}
