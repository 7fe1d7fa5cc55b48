//! PNG figures like the thesis' (plotters): trajectories, per-edge
//! rotation-angle error, per-edge position error, ‖x‖ over time.

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use visync_core::Model;

/// Time series sampled along a run.
#[derive(Debug, Clone, Default)]
pub struct Series {
    pub time: Vec<f64>,
    /// `positions[body][sample]`.
    pub positions: Vec<Vec<[f64; 3]>>,
    /// `rotation_error[edge][sample]` (rad).
    pub rotation_error: Vec<Vec<f64>>,
    pub position_error: Vec<Vec<f64>>,
    pub x_norm: Vec<f64>,
}

impl Series {
    pub fn new(model: &Model) -> Series {
        Series {
            positions: vec![vec![]; model.bodies.len()],
            rotation_error: vec![vec![]; model.edges.len()],
            position_error: vec![vec![]; model.edges.len()],
            ..Series::default()
        }
    }

    pub fn push(&mut self, s: &crate::record::Snapshot) {
        self.time.push(s.time);
        for (b, g) in s.poses.iter().enumerate() {
            self.positions[b].push([g.p.x, g.p.y, g.p.z]);
        }
        for (e, sample) in s.edges.iter().enumerate() {
            self.rotation_error[e].push(sample.rotation_error);
            self.position_error[e].push(sample.position_error);
        }
        self.x_norm.push(s.x_norm);
    }
}

const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// plotters' ab_glyph backend needs a registered font; we take a system one
/// once per process (fonts-dejavu-core on Debian).
pub(crate) fn ensure_font() -> anyhow::Result<()> {
    use std::sync::OnceLock;
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        for p in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                return plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                    .map_err(|_| format!("cannot load font {p}"));
            }
        }
        Err(format!(
            "no TrueType font found (looked in {FONT_PATHS:?}); install fonts-dejavu-core"
        ))
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

pub(crate) fn palette(k: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(214, 39, 40),
        RGBColor(31, 119, 180),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    C[k % C.len()]
}

pub(crate) fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

type Curves<'a> = Vec<(String, &'a [f64])>;

/// Draw a `w`×`h` figure on an RGB buffer and write it as PNG with the
/// `png` crate: plotters' own file encoder would build the `image` crate
/// (with JPEG and BMP codecs) for nothing.
pub(crate) fn png_figure(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let mut rgb = vec![0u8; 3 * w as usize * h as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        draw(&root)?;
        root.present()?;
    }
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    // Per-row filter choice, as plotters' encoder (`image`) did: the files
    // are byte for byte the same, a third of the size without it.
    enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    enc.write_header()?.write_image_data(&rgb)?;
    Ok(())
}

fn time_plot(
    path: &Path,
    title: &str,
    ylabel: &str,
    t: &[f64],
    curves: Curves,
    scale: f64,
) -> anyhow::Result<()> {
    png_figure(path, (900, 560), |root| {
        root.fill(&WHITE)?;
        let t_end = t.last().copied().unwrap_or(1.0).max(1e-9);
        let (_, hi) = range(curves.iter().flat_map(|(_, v)| v.iter().map(|x| x * scale)));
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 24))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_end, 0.0..hi.max(1e-9))?;
        chart
            .configure_mesh()
            .x_desc("time [s]")
            .y_desc(ylabel)
            .label_style(("sans-serif", 15))
            .draw()?;
        for (k, (name, v)) in curves.iter().enumerate() {
            let c = palette(k);
            chart
                .draw_series(LineSeries::new(
                    t.iter().zip(v.iter()).map(|(a, b)| (*a, b * scale)),
                    c.stroke_width(2),
                ))?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()?;
        Ok(())
    })
}

fn trajectories(path: &Path, model: &Model, s: &Series) -> anyhow::Result<()> {
    png_figure(path, (900, 800), |root| {
        root.fill(&WHITE)?;
        let all = || s.positions.iter().flat_map(|b| b.iter());
        let (x0, x1) = range(all().map(|p| p[0]));
        let (y0, y1) = range(all().map(|p| p[1]));
        let (z0, z1) = range(all().map(|p| p[2]));
        let mut chart = ChartBuilder::on(root)
            .caption(format!("{}: trajectories", model.name), ("sans-serif", 24))
            .margin(20)
            .build_cartesian_3d(x0..x1, z0..z1, y0..y1)?;
        chart.with_projection(|mut p| {
            p.pitch = 0.45;
            p.yaw = 0.6;
            p.scale = 0.85;
            p.into_matrix()
        });
        chart
            .configure_axes()
            .label_style(("sans-serif", 13))
            .max_light_lines(3)
            .draw()?;
        for (b, pts) in s.positions.iter().enumerate() {
            let c = palette(b);
            chart
                .draw_series(LineSeries::new(
                    pts.iter().map(|p| (p[0], p[2], p[1])),
                    c.stroke_width(2),
                ))?
                .label(format!("body {}", model.bodies[b].id))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            if let (Some(first), Some(last)) = (pts.first(), pts.last()) {
                chart.draw_series([Circle::new(
                    (first[0], first[2], first[1]),
                    4,
                    c.stroke_width(2),
                )])?;
                chart.draw_series([Circle::new((last[0], last[2], last[1]), 5, c.filled())])?;
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()?;
        root.draw(&Text::new(
            "axes: x, z (vertical), y; o start, ● end",
            (20, 770),
            ("sans-serif", 14),
        ))?;
        Ok(())
    })
}

/// Write the run's figures into `dir`; returns the files written.
pub fn write_all(dir: &Path, model: &Model, s: &Series) -> anyhow::Result<Vec<PathBuf>> {
    ensure_font()?;
    let mut out = vec![];
    let edge_name = |e: usize| {
        let ed = &model.edges[e];
        format!(
            "{} sees {}",
            model.bodies[ed.observer].id, model.bodies[ed.target].id
        )
    };
    let p = dir.join("trajectories.png");
    trajectories(&p, model, s).context("trajectories.png")?;
    out.push(p);
    let p = dir.join("rotation_error.png");
    let curves = (0..model.edges.len())
        .map(|e| (edge_name(e), s.rotation_error[e].as_slice()))
        .collect();
    time_plot(
        &p,
        "rotation error θ_ij per edge",
        "angle [deg]",
        &s.time,
        curves,
        180.0 / std::f64::consts::PI,
    )
    .context("rotation_error.png")?;
    out.push(p);
    if !model.law.is_attitude() {
        let p = dir.join("position_error.png");
        let curves = (0..model.edges.len())
            .map(|e| (edge_name(e), s.position_error[e].as_slice()))
            .collect();
        time_plot(
            &p,
            "position error ‖p_ij − d_ij‖ per edge",
            "error [m]",
            &s.time,
            curves,
            1.0,
        )
        .context("position_error.png")?;
        out.push(p);
    }
    let p = dir.join("x_norm.png");
    time_plot(
        &p,
        "‖x‖ over time",
        "‖x‖",
        &s.time,
        vec![("‖x‖".into(), s.x_norm.as_slice())],
        1.0,
    )
    .context("x_norm.png")?;
    out.push(p);
    Ok(out)
}
