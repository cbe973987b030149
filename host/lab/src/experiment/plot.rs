//! Figures of a run (plotters), each as SVG and PNG in one size and style, like the paper's: the tracking error per joint in mrad, all
//! joints' errors together, applied vs model-predicted torque (Fig. 6), and β̂ vs the true
//! friction (Fig. 7); plus the CSV of the whole trace. One size and style for all: [`WIDTH`] px
//! wide, [`ROW_HEIGHT`] px per row of panels, legends beside the data area, units on every axis.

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

/// Every figure is this wide (px as shown), its panels in one style: two columns (one for a
/// single panel), each panel row [`ROW_HEIGHT`] tall with its legend beside the data area.
const WIDTH: u32 = 1200;
/// Height of one row of panels, px.
const ROW_HEIGHT: u32 = 300;
/// Height of the figure title, px.
const TITLE_HEIGHT: u32 = 44;
/// Width of the legend column right of each panel's data area, px.
const LEGEND_WIDTH: u32 = 150;
/// SVG figures are drawn at this multiple of their size and shown at 1× through the SVG
/// viewBox: plotters places points on whole pixels, so lines land on 1/SCALE px instead of
/// staircases.
const SCALE: u32 = 4;
/// PNG figures are rasterized at this multiple of their size and averaged down to it (2 × 2
/// samples per pixel: anti-aliased lines and text at a quarter of the cost of [`SCALE`]).
const PNG_SCALE: u32 = 2;
/// Font sizes (px as shown): title, panel caption, axis labels and legend.
const FONT_TITLE: u32 = 20;
const FONT_CAPTION: u32 = 15;
const FONT_LABEL: u32 = 13;

/// One panel: caption, y-axis label with unit, curves, and an optional legend note.
struct Panel {
    caption: String,
    y_desc: String,
    curves: Vec<Series>,
    note: Option<String>,
}

/// Lengths of a drawing at `scale` × the shown size.
#[derive(Clone, Copy)]
struct Scale(u32);

impl Scale {
    /// `v` px as shown → px of the drawing.
    fn px(self, v: u32) -> u32 {
        v * self.0
    }

    /// [`Self::px`] as a coordinate.
    fn at(self, v: u32) -> i32 {
        i32::try_from(self.px(v)).unwrap_or(i32::MAX)
    }

    /// The figures' font at `size` px as shown.
    fn font(self, size: u32) -> (&'static str, f64) {
        ("sans-serif", f64::from(self.px(size)))
    }
}

/// Registers the embedded DejaVu Sans as plotters' `sans-serif` (text is measured and, in PNG,
/// rasterized with it; SVG names the family and the viewer draws it). Once per process.
fn register_fonts() -> anyhow::Result<()> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .is_ok()
    });
    if !ok {
        bail!("the embedded DejaVu Sans font does not load");
    }
    Ok(())
}

/// The figure's size as shown, px: [`WIDTH`] × (title + one [`ROW_HEIGHT`] per row of panels).
fn figure_size(panels: &[Panel]) -> (u32, u32) {
    let cols = if panels.len() > 1 { 2 } else { 1 };
    let rows = panels.len().div_ceil(cols).max(1);
    (WIDTH, TITLE_HEIGHT + ROW_HEIGHT * rows as u32)
}

/// Draws the figure on `root` (any plotters backend, `k` × the shown size).
fn draw_on<DB>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    k: Scale,
    title: &str,
    panels: &[Panel],
) -> anyhow::Result<()>
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
{
    let cols = if panels.len() > 1 { 2 } else { 1 };
    let rows = panels.len().div_ceil(cols).max(1);
    root.fill(&WHITE)?;
    // A margin above the title: plotters puts its top on the edge (cut off in the PNG).
    let root = root
        .margin(k.px(6), 0, 0, 0)
        .titled(title, k.font(FONT_TITLE))?;
    let areas = root.split_evenly((rows, cols));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let (w, _) = area.dim_in_pixel();
        let (plot_area, legend_area) =
            area.split_horizontally(w.saturating_sub(k.px(LEGEND_WIDTH)));
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for c in &panel.curves {
            for &(x, y) in &c.points {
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
        let mut chart = ChartBuilder::on(&plot_area)
            .caption(&panel.caption, k.font(FONT_CAPTION))
            .margin(k.px(6))
            .x_label_area_size(k.px(40))
            .y_label_area_size(k.px(64))
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .y_desc(panel.y_desc.as_str())
            .label_style(k.font(FONT_LABEL))
            .axis_desc_style(k.font(FONT_LABEL))
            .light_line_style(RGBColor(235, 235, 235).stroke_width(k.px(1)))
            .bold_line_style(RGBColor(215, 215, 215).stroke_width(k.px(1)))
            .axis_style(BLACK.stroke_width(k.px(1)))
            .draw()?;
        for c in &panel.curves {
            chart.draw_series(LineSeries::new(
                c.points.iter().copied(),
                c.color.stroke_width(k.px(1)),
            ))?;
        }
        // The legend, beside the data area.
        let line_h = k.at(FONT_LABEL + 6);
        let mut y = k.at(40);
        let x = k.at(6);
        let dx = k.at(22);
        for c in panel.curves.iter().filter(|c| !c.label.is_empty()) {
            let mid = y + line_h / 2;
            legend_area.draw(&PathElement::new(
                vec![(x, mid), (x + dx, mid)],
                c.color.stroke_width(k.px(2)),
            ))?;
            legend_area.draw(&Text::new(
                c.label.clone(),
                (x + dx + x, y),
                k.font(FONT_LABEL),
            ))?;
            y += line_h;
        }
        if let Some(note) = &panel.note {
            legend_area.draw(&Text::new(
                note.clone(),
                (x, y + line_h / 2),
                k.font(FONT_LABEL).into_font().color(&RGBColor(90, 90, 90)),
            ))?;
        }
    }
    root.present()?;
    Ok(())
}

/// Averages `scale` × `scale` blocks of an RGB image `w` × `h` (px) into one pixel: the
/// figure drawn at [`PNG_SCALE`] × its size becomes an anti-aliased image of its shown size.
fn downsample(rgb: &[u8], w: usize, h: usize, scale: usize) -> Vec<u8> {
    let (ow, oh) = (w / scale, h / scale);
    let n = (scale * scale) as u32;
    let mut acc = vec![0u32; ow * 3];
    let mut out = Vec::with_capacity(ow * oh * 3);
    for block in rgb.chunks_exact(w * 3 * scale).take(oh) {
        acc.fill(0);
        for row in block.chunks_exact(w * 3) {
            for (a, px) in acc.chunks_exact_mut(3).zip(row.chunks_exact(3 * scale)) {
                for p in px.chunks_exact(3) {
                    a[0] += u32::from(p[0]);
                    a[1] += u32::from(p[1]);
                    a[2] += u32::from(p[2]);
                }
            }
        }
        out.extend(acc.iter().map(|&a| ((a + n / 2) / n) as u8));
    }
    out
}

/// Panels in a grid (see [`WIDTH`]); x is time in s for all. Curves with an empty label are
/// drawn but not listed in the legend. Writes the figure twice, in one size and style: `path`
/// with the extension `svg` and with `png` (the same drawing rasterized at [`PNG_SCALE`] × and
/// averaged down, so lines and text are anti-aliased); returns both paths.
fn draw_panels(path: &Path, title: &str, panels: &[Panel]) -> anyhow::Result<[PathBuf; 2]> {
    register_fonts()?;
    let started = std::time::Instant::now();
    let size = figure_size(panels);
    let (svg_path, png_path) = (path.with_extension("svg"), path.with_extension("png"));
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut svg = String::new();
    let k = Scale(SCALE);
    {
        let root =
            SVGBackend::with_string(&mut svg, (k.px(size.0), k.px(size.1))).into_drawing_area();
        draw_on(root, k, title, panels)
            .with_context(|| format!("drawing {}", svg_path.display()))?;
    }
    // Shown at 1×: the drawing's coordinates stay, its displayed size shrinks by SCALE.
    let header = format!("width=\"{}\" height=\"{}\"", k.px(size.0), k.px(size.1));
    let shown = format!("width=\"{}\" height=\"{}\"", size.0, size.1);
    let svg = svg.replacen(&header, &shown, 1);
    std::fs::write(&svg_path, svg).with_context(|| format!("writing {}", svg_path.display()))?;
    let svg_s = started.elapsed().as_secs_f64();

    let k = Scale(PNG_SCALE);
    let (w, h) = (k.px(size.0) as usize, k.px(size.1) as usize);
    let mut rgb = vec![0u8; w * h * 3];
    {
        let root =
            BitMapBackend::with_buffer(&mut rgb, (k.px(size.0), k.px(size.1))).into_drawing_area();
        draw_on(root, k, title, panels)
            .with_context(|| format!("drawing {}", png_path.display()))?;
    }
    let drawn_s = started.elapsed().as_secs_f64();
    let small = downsample(&rgb, w, h, PNG_SCALE as usize);
    drop(rgb);
    let averaged_s = started.elapsed().as_secs_f64();
    let f = File::create(&png_path).with_context(|| format!("creating {}", png_path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(f), size.0, size.1);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()
        .and_then(|mut wr| wr.write_image_data(&small))
        .with_context(|| format!("writing {}", png_path.display()))?;
    tracing::debug!(
        figure = %svg_path.display(),
        svg_ms = svg_s * 1e3,
        raster_ms = (drawn_s - svg_s) * 1e3,
        average_ms = (averaged_s - drawn_s) * 1e3,
        png_ms = (started.elapsed().as_secs_f64() - averaged_s) * 1e3,
        "figure written (SVG and PNG)"
    );
    Ok([svg_path, png_path])
}

/// Writes `tracking`, `error`, `torque`, `friction` (PBAFC only) as `.svg` and `.png`, and `run.csv`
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

    let err_mrad =
        |k: usize, j: usize| 1e3 * (tr.value(k, Column::DesiredQ, j) - tr.value(k, Column::Q, j));
    let tracking: Vec<Panel> = (0..n)
        .map(|j| {
            let (lo, hi) = (0..tr.len())
                .map(|k| tr.value(k, Column::DesiredQ, j))
                .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
            Panel {
                caption: format!("joint {}: tracking error e = q_d − q", j + 1),
                y_desc: "e (mrad)".into(),
                curves: vec![series(tr, format!("e{}", j + 1), color(j), |k| {
                    err_mrad(k, j)
                })],
                note: Some(format!("q_d {lo:.2}…{hi:.2} rad")),
            }
        })
        .collect();
    written.extend(draw_panels(
        &dir.join("tracking.svg"),
        &format!("Tracking error per joint — {tag}"),
        &tracking,
    )?);

    let error = vec![Panel {
        caption: "e = q_d − q, all joints".to_string(),
        y_desc: "e (mrad)".into(),
        curves: (0..n)
            .map(|j| series(tr, format!("joint {}", j + 1), color(j), |k| err_mrad(k, j)))
            .collect(),
        note: None,
    }];
    written.extend(draw_panels(
        &dir.join("error.svg"),
        &format!("Tracking error — {tag}"),
        &error,
    )?);

    let torque: Vec<Panel> = (0..n)
        .map(|j| Panel {
            caption: format!("joint {}", j + 1),
            y_desc: "τ (N·m)".into(),
            curves: vec![
                series(tr, "applied".into(), color(0), |k| {
                    tr.value(k, Column::Torque, j)
                }),
                series(tr, "model (on-the-fly)".into(), color(3), |k| {
                    tr.value(k, Column::ModelTorque, j)
                }),
            ],
            note: None,
        })
        .collect();
    written.extend(draw_panels(
        &dir.join("torque.svg"),
        &format!("Applied torque vs on-the-fly model prediction — {tag}"),
        &torque,
    )?);

    if result.friction_estimate.is_some() {
        let mut panels = Vec::new();
        for (c, col, name, unit) in [
            (0, Column::BetaV, "β_v", "N·m·s/rad"),
            (1, Column::BetaC, "β_c", "N·m"),
        ] {
            let mut curves = Vec::new();
            for j in 0..n {
                curves.push(series(tr, format!("joint {}", j + 1), color(j), |k| {
                    tr.value(k, col, j)
                }));
                let truth = result.friction_true[j][c];
                let (t0, t1) = (tr.time(0), tr.time(tr.len().saturating_sub(1)));
                let base = color(j);
                curves.push(Series {
                    label: String::new(),
                    color: RGBColor(base.0 / 2 + 110, base.1 / 2 + 110, base.2 / 2 + 110),
                    points: vec![(t0, truth), (t1, truth)],
                });
            }
            panels.push(Panel {
                caption: format!("{name}: PBAFC estimate vs the plant's true value"),
                y_desc: format!("{name} ({unit})"),
                curves,
                note: Some("pale: true value".into()),
            });
        }
        written.extend(draw_panels(
            &dir.join("friction.svg"),
            &format!("Friction estimate — {tag}"),
            &panels,
        )?);
    }
    Ok(written)
}

/// The tracking error of `r`'s joint `j`, mrad, against time.
fn error_series(r: &ExperimentResult, j: usize, label: String, c: RGBColor) -> Option<Series> {
    let tr = r.trace.as_ref()?;
    Some(series(tr, label, c, |k| {
        1e3 * (tr.value(k, Column::DesiredQ, j) - tr.value(k, Column::Q, j))
    }))
}

/// The composite of the paper's Fig. 7: per joint the tracking error of PB and of PBAFC (both
/// from zero friction), then PBAFC's β̂_v and β̂_c against the plant's true values. Written to
/// `path` as SVG and PNG (returns both paths); needs both runs' traces.
pub fn write_fig7(
    path: &Path,
    pb: &ExperimentResult,
    pbafc: &ExperimentResult,
) -> anyhow::Result<[PathBuf; 2]> {
    let (Some(_), Some(tr)) = (pb.trace.as_ref(), pbafc.trace.as_ref()) else {
        bail!("Fig. 7 composite: the runs have no trace");
    };
    let n = tr.dof();
    let mut panels: Vec<Panel> = (0..n)
        .map(|j| Panel {
            caption: format!("joint {}: tracking error", j + 1),
            y_desc: "e (mrad)".into(),
            curves: [
                error_series(pb, j, "PB".into(), RGBColor(120, 120, 120)),
                error_series(pbafc, j, "PBAFC".into(), color(0)),
            ]
            .into_iter()
            .flatten()
            .collect(),
            note: None,
        })
        .collect();
    for (c, col, name, unit) in [
        (0, Column::BetaV, "β_v", "N·m·s/rad"),
        (1, Column::BetaC, "β_c", "N·m"),
    ] {
        let mut curves = Vec::new();
        for j in 0..n {
            curves.push(series(tr, format!("joint {}", j + 1), color(j), |k| {
                tr.value(k, col, j)
            }));
            let truth = pbafc.friction_true[j][c];
            let base = color(j);
            curves.push(Series {
                label: String::new(),
                color: RGBColor(base.0 / 2 + 110, base.1 / 2 + 110, base.2 / 2 + 110),
                points: vec![
                    (tr.time(0), truth),
                    (tr.time(tr.len().saturating_sub(1)), truth),
                ],
            });
        }
        panels.push(Panel {
            caption: format!("{name}: PBAFC estimate from zero vs the plant's true value"),
            y_desc: format!("{name} ({unit})"),
            curves,
            note: Some("pale: true value".into()),
        });
    }
    draw_panels(
        path,
        &format!(
            "Fig. 7 — PB vs PBAFC from zero friction, assembly {}",
            pbafc.assembly
        ),
        &panels,
    )
}

/// The composite of the paper's Fig. 8: one panel per assembly (in the order of `runs`), the
/// norm of the tracking error over the joints, ‖q_d − q‖ in mrad, of each controller. Written to
/// `path` as SVG and PNG (returns both paths); needs the runs' traces.
pub fn write_fig8(path: &Path, runs: &[ExperimentResult]) -> anyhow::Result<[PathBuf; 2]> {
    let mut assemblies: Vec<&str> = Vec::new();
    for r in runs {
        if !assemblies.contains(&r.assembly.as_str()) {
            assemblies.push(&r.assembly);
        }
    }
    let mut panels = Vec::new();
    for a in assemblies {
        let mut curves = Vec::new();
        for (i, r) in runs.iter().filter(|r| r.assembly == a).enumerate() {
            let Some(tr) = r.trace.as_ref() else {
                bail!("Fig. 8 composite: run {a}/{} has no trace", r.controller);
            };
            curves.push(series(tr, r.controller.to_uppercase(), color(i), |k| {
                let s: f64 = (0..tr.dof())
                    .map(|j| (tr.value(k, Column::DesiredQ, j) - tr.value(k, Column::Q, j)).powi(2))
                    .sum();
                1e3 * s.sqrt()
            }));
        }
        panels.push(Panel {
            caption: format!("assembly {a}: error norm over the joints"),
            y_desc: "‖e‖ (mrad)".into(),
            curves,
            note: None,
        });
    }
    draw_panels(
        path,
        "Fig. 8 — the same gains on every assembly (no retuning)",
        &panels,
    )
}
