//! `visync roa`: the region of attraction of one edge's observer, measured
//! (the thesis' open problem, §6.2). The scenario is run from a grid of
//! initial estimation errors `ḡ(0) = ḡ_true · (exp(θ ξ̂), r n)` of one edge
//! — rotation angle θ about sampled axes ξ × position offset r along
//! sampled directions n — for each reconstruction, as one generated
//! campaign (same planner, same engine, same `--jobs`): a case converges
//! when its campaign expectations hold (no divergence, every edge's final
//! errors below the tolerances).

use super::engine::{self, CaseResult};
use super::plan;
use super::spec::{CampaignFile, CaseSpec, EventKind, EventSpec, ExpectKind, ExpectSpec};
use crate::plots::ensure_font;
use anyhow::Context;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct RoaArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// The edge whose estimate starts off: `OBSERVER,TARGET` body ids.
    #[arg(long, value_parser = parse_edge)]
    pub edge: [u32; 2],
    /// Initial rotation errors θ (degrees, below 180).
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0])]
    pub angles: Vec<f64>,
    /// Initial position errors r (m).
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 0.5, 1.0, 2.0, 3.0, 4.0])]
    pub distances: Vec<f64>,
    /// Reconstructions compared (`image`, `pose_fit`, `oracle`).
    #[arg(long, value_delimiter = ',', default_values_t = ["image".to_string(), "pose_fit".to_string()])]
    pub reconstruction: Vec<String>,
    /// Sampled axes/directions per cell.
    #[arg(long, default_value_t = 8)]
    pub directions: usize,
    /// "Converged": every edge's final position error below this (m)...
    #[arg(long, default_value_t = 0.01)]
    pub position_tol: f64,
    /// ... and its final rotation error below this (degrees).
    #[arg(long, default_value_t = 1.0)]
    pub rotation_tol_deg: f64,
    /// Output directory (default `out/roa/<scenario name>/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Cases run at the same time (default: the number of CPUs).
    #[arg(long)]
    pub jobs: Option<usize>,
}

fn parse_edge(s: &str) -> Result<[u32; 2], String> {
    let v: Vec<&str> = s.split(',').map(str::trim).collect();
    match v.as_slice() {
        [a, b] => Ok([
            a.parse().map_err(|_| format!("`{a}` is not a body id"))?,
            b.parse().map_err(|_| format!("`{b}` is not a body id"))?,
        ]),
        _ => Err(format!("`{s}`: give OBSERVER,TARGET, e.g. 2,1")),
    }
}

/// `n` unit vectors spread over the sphere (Fibonacci lattice, rotated by
/// `twist` rad about z so that the axes and the directions of one sample
/// differ): deterministic, so a grid is reproducible bit for bit.
fn sphere(n: usize, twist: f64) -> Vec<[f64; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|k| {
            let z = 1.0 - (2.0 * k as f64 + 1.0) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let a = golden * k as f64 + twist;
            [r * a.cos(), r * a.sin(), z]
        })
        .collect()
}

#[derive(Debug, Clone, Serialize)]
struct Cell {
    reconstruction: String,
    angle_deg: f64,
    distance_m: f64,
    runs: usize,
    converged: usize,
    fraction: f64,
    /// ψ = ½ r² + (1 − cos θ) of the initial error (the thesis' energy of ḡ⁻¹g).
    psi: f64,
}

#[derive(Debug, Clone, Serialize)]
struct Radii {
    reconstruction: String,
    /// Largest θ with r = 0 such that every cell up to it always converges,
    /// and the next grid angle, which does not (`null`: the grid's end).
    rotation_deg: Option<f64>,
    rotation_fails_deg: Option<f64>,
    /// Largest r with θ = 0 likewise.
    position_m: Option<f64>,
    position_fails_m: Option<f64>,
    /// The largest ψ-ball (ψ < psi) containing only always-converging
    /// cells: the smallest ψ of a cell that does not always converge
    /// (`null` when every cell converges: the ball exceeds the grid).
    psi: Option<f64>,
    /// The same ball as a pure rotation angle and a pure position offset.
    psi_rotation_deg: Option<f64>,
    psi_position_m: Option<f64>,
}

/// `∈ [ok, fails)` for a radius between grid values, `≥ ok` beyond the grid.
fn interval(ok: Option<f64>, fails: Option<f64>, unit: &str) -> String {
    match (ok, fails) {
        (Some(a), Some(b)) => format!("∈ [{a}, {b}){unit}"),
        (Some(a), None) => format!("≥ {a}{unit}"),
        (None, Some(b)) => format!("< {b}{unit}"),
        (None, None) => "n/a".into(),
    }
}

fn psi(theta: f64, r: f64) -> f64 {
    0.5 * r * r + (1.0 - theta.cos())
}

fn check(args: &RoaArgs) -> anyhow::Result<()> {
    let bad = |what: &str, v: f64| anyhow::anyhow!("--{what} {v}: must be finite and ≥ 0");
    for &a in &args.angles {
        if !(a.is_finite() && (0.0..180.0).contains(&a)) {
            anyhow::bail!("--angles {a}: must be in [0, 180) degrees");
        }
    }
    for &d in &args.distances {
        if !(d.is_finite() && d >= 0.0) {
            return Err(bad("distances", d));
        }
    }
    if args.angles.is_empty() || args.distances.is_empty() || args.reconstruction.is_empty() {
        anyhow::bail!("--angles, --distances and --reconstruction need at least one value each");
    }
    if args.directions == 0 {
        anyhow::bail!("--directions must be at least 1");
    }
    for r in &args.reconstruction {
        if !matches!(r.as_str(), "image" | "pose_fit" | "oracle") {
            anyhow::bail!("--reconstruction {r}: one of image, pose_fit, oracle");
        }
    }
    if !(args.position_tol > 0.0 && args.rotation_tol_deg > 0.0) {
        anyhow::bail!("--position-tol and --rotation-tol-deg must be positive");
    }
    Ok(())
}

fn case_name(recon: &str, a: f64, d: f64, k: usize) -> String {
    format!("{recon}_a{a}_d{d}_k{k}")
}

/// The generated campaign: observers start at the truth, then the edge's
/// estimate is displaced at step 0; expectations are the convergence test.
fn campaign(args: &RoaArgs, scenario: &Path, name: &str) -> CampaignFile {
    let axes = sphere(args.directions, 0.0);
    let dirs = sphere(args.directions, 1.0);
    let expect = |kind: ExpectKind, max: Option<f64>| ExpectSpec {
        kind,
        edge: None,
        min: None,
        max,
        approx: None,
        rel_tol: None,
        kappa: None,
        value: None,
        sha256: None,
    };
    let mut set = toml::Table::new();
    set.insert(
        "simulation.observer_start".into(),
        toml::Value::String("truth".into()),
    );
    let mut cases = vec![];
    for recon in &args.reconstruction {
        for &a in &args.angles {
            for &d in &args.distances {
                for k in 0..args.directions {
                    let th = a.to_radians();
                    let (ax, n) = (axes[k], dirs[k]);
                    let offset = [
                        d * n[0],
                        d * n[1],
                        d * n[2],
                        th * ax[0],
                        th * ax[1],
                        th * ax[2],
                    ];
                    let mut cs = toml::Table::new();
                    cs.insert(
                        "simulation.reconstruction".into(),
                        toml::Value::String(recon.clone()),
                    );
                    cases.push(CaseSpec {
                        name: case_name(recon, a, d, k),
                        description: String::new(),
                        scenario: None,
                        backend: None,
                        processes: None,
                        set: cs,
                        matrix: toml::Table::new(),
                        zip: toml::Table::new(),
                        seeds: None,
                        events: vec![EventSpec {
                            kind: Some(EventKind::EstimateError),
                            action: None,
                            at: None,
                            step: Some(0),
                            velocity: None,
                            edge: Some(args.edge),
                            std: None,
                            body: None,
                            offset: Some(offset),
                        }],
                        expect: vec![],
                    });
                }
            }
        }
    }
    CampaignFile {
        name: name.to_string(),
        description: format!("region of attraction of edge {:?}", args.edge),
        scenario: Some(scenario.display().to_string()),
        backend: None,
        processes: None,
        record_every_step: false,
        samples: Some(10),
        figures: false,
        set,
        expect: vec![
            expect(ExpectKind::NoDivergence, None),
            expect(ExpectKind::FinalPositionError, Some(args.position_tol)),
            expect(ExpectKind::FinalRotationError, Some(args.rotation_tol_deg)),
        ],
        cases,
        compare: vec![],
    }
}

fn cells(args: &RoaArgs, results: &[CaseResult]) -> Vec<Cell> {
    let mut out = vec![];
    let mut it = results.iter();
    for recon in &args.reconstruction {
        for &a in &args.angles {
            for &d in &args.distances {
                let ok = (0..args.directions)
                    .filter(|_| it.next().is_some_and(CaseResult::passed))
                    .count();
                out.push(Cell {
                    reconstruction: recon.clone(),
                    angle_deg: a,
                    distance_m: d,
                    runs: args.directions,
                    converged: ok,
                    fraction: ok as f64 / args.directions as f64,
                    psi: psi(a.to_radians(), d),
                });
            }
        }
    }
    out
}

/// Largest grid value `v` along one axis (the other at its smallest grid
/// value) such that every cell up to `v` always converges.
/// Also the first grid value beyond it that does not (`None`: none fails).
fn axis_radius(
    cells: &[&Cell],
    key: impl Fn(&Cell) -> f64,
    on_axis: impl Fn(&Cell) -> bool,
) -> (Option<f64>, Option<f64>) {
    let mut line: Vec<&&Cell> = cells.iter().filter(|c| on_axis(c)).collect();
    line.sort_by(|a, b| key(a).total_cmp(&key(b)));
    let mut best = None;
    for c in line {
        if c.converged < c.runs {
            return (best, Some(key(c)));
        }
        best = Some(key(c));
    }
    (best, None)
}

fn radii(args: &RoaArgs, cells: &[Cell]) -> Vec<Radii> {
    let a0 = args.angles.iter().copied().fold(f64::INFINITY, f64::min);
    let d0 = args.distances.iter().copied().fold(f64::INFINITY, f64::min);
    args.reconstruction
        .iter()
        .map(|recon| {
            let mine: Vec<&Cell> = cells
                .iter()
                .filter(|c| &c.reconstruction == recon)
                .collect();
            let psi = mine
                .iter()
                .filter(|c| c.converged < c.runs)
                .map(|c| c.psi)
                .fold(None, |m: Option<f64>, p| Some(m.map_or(p, |m| m.min(p))));
            let (rotation_deg, rotation_fails_deg) =
                axis_radius(&mine, |c| c.angle_deg, |c| c.distance_m == d0);
            let (position_m, position_fails_m) =
                axis_radius(&mine, |c| c.distance_m, |c| c.angle_deg == a0);
            Radii {
                reconstruction: recon.clone(),
                rotation_deg,
                rotation_fails_deg,
                position_m,
                position_fails_m,
                psi,
                psi_rotation_deg: psi.map(|p| (1.0 - p).clamp(-1.0, 1.0).acos().to_degrees()),
                psi_position_m: psi.map(|p| (2.0 * p).sqrt()),
            }
        })
        .collect()
}

fn figure(
    path: &Path,
    args: &RoaArgs,
    cells: &[Cell],
    radii: &[Radii],
    title: &str,
) -> anyhow::Result<()> {
    ensure_font()?;
    let n = args.reconstruction.len();
    crate::plots::png_figure(path, (560 * n as u32, 560), |root| {
        root.fill(&WHITE)?;
        let root = root.titled(title, ("sans-serif", 22))?;
        let panels = root.split_evenly((1, n));
        let (na, nd) = (args.angles.len(), args.distances.len());
        for ((panel, recon), r) in panels.iter().zip(&args.reconstruction).zip(radii) {
            let caption = format!(
                "{recon}: θ* {}, r* {}",
                interval(r.rotation_deg, r.rotation_fails_deg, "°"),
                interval(r.position_m, r.position_fails_m, " m"),
            );
            let mut chart = ChartBuilder::on(panel)
                .caption(caption, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(60)
                .build_cartesian_2d(
                    (0..nd as i32 - 1).into_segmented(),
                    (0..na as i32 - 1).into_segmented(),
                )?;
            let label = |v: &SegmentValue<i32>, values: &[f64]| match v {
                SegmentValue::CenterOf(i) => values
                    .get(*i as usize)
                    .map_or(String::new(), |x| format!("{x}")),
                _ => String::new(),
            };
            chart
                .configure_mesh()
                .disable_mesh()
                .x_labels(nd + 1)
                .y_labels(na + 1)
                .x_label_formatter(&|v| label(v, &args.distances))
                .y_label_formatter(&|v| label(v, &args.angles))
                .x_desc("initial position error r [m]")
                .y_desc("initial rotation error θ [deg]")
                .label_style(("sans-serif", 14))
                .draw()?;
            for c in cells.iter().filter(|c| &c.reconstruction == recon) {
                let i = args
                    .distances
                    .iter()
                    .position(|&d| d == c.distance_m)
                    .unwrap_or(0) as i32;
                let j = args
                    .angles
                    .iter()
                    .position(|&a| a == c.angle_deg)
                    .unwrap_or(0) as i32;
                // Red (never) → amber → green (always).
                let f = c.fraction;
                let colour = if f >= 1.0 {
                    RGBColor(40, 160, 60)
                } else if f <= 0.0 {
                    RGBColor(200, 50, 45)
                } else {
                    RGBColor(230, (120.0 + 60.0 * f) as u8, 40)
                };
                chart.draw_series(std::iter::once(Rectangle::new(
                    [
                        (SegmentValue::Exact(i), SegmentValue::Exact(j)),
                        (SegmentValue::Exact(i + 1), SegmentValue::Exact(j + 1)),
                    ],
                    colour.filled(),
                )))?;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [
                        (SegmentValue::Exact(i), SegmentValue::Exact(j)),
                        (SegmentValue::Exact(i + 1), SegmentValue::Exact(j + 1)),
                    ],
                    WHITE.stroke_width(2),
                )))?;
                chart.draw_series(std::iter::once(Text::new(
                    format!("{}/{}", c.converged, c.runs),
                    (SegmentValue::CenterOf(i), SegmentValue::CenterOf(j)),
                    ("sans-serif", 15)
                        .into_font()
                        .color(&WHITE)
                        .pos(Pos::new(HPos::Center, VPos::Center)),
                )))?;
            }
        }
        Ok(())
    })
}

pub fn main(args: RoaArgs) -> anyhow::Result<ExitCode> {
    check(&args)?;
    let scenario = std::fs::canonicalize(&args.scenario)
        .with_context(|| format!("cannot read {}", args.scenario.display()))?;
    let model = crate::run::load_model(&scenario)?;
    let name = format!("roa_{}", model.name);
    let spec = campaign(&args, &scenario, &name);
    let dir = scenario.parent().unwrap_or(Path::new("."));
    let plan = plan::plan(&spec, &scenario.display().to_string(), dir)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join("roa").join(&model.name));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let jobs = args
        .jobs
        .unwrap_or_else(|| {
            std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
        })
        .max(1);
    // Ctrl-C stops the sweep within one step of every running case; the
    // cases' recordings are closed and no region is claimed from a part.
    let stop = crate::cancel::on_ctrl_c();
    let t0 = std::time::Instant::now();
    let results = engine::run_all(&plan, &out.join("cases"), jobs, &stop);
    if stop.load(std::sync::atomic::Ordering::Relaxed) {
        eprintln!(
            "interrupted: no region of attraction from a partial sweep (the cases run so far are in {})",
            out.join("cases").display()
        );
        return Ok(ExitCode::from(crate::cancel::INTERRUPTED));
    }
    if let Some(r) = results.iter().find(|r| r.error.is_some()) {
        anyhow::bail!(
            "case {} did not run: {}",
            r.name,
            r.error.as_deref().unwrap_or("")
        );
    }
    let cells = cells(&args, &results);
    let radii = radii(&args, &cells);
    let edge = format!("{}→{}", args.edge[0], args.edge[1]);
    let json = serde_json::json!({
        "scenario": model.name,
        "edge": args.edge,
        "initial_error": "ḡ(0) = ḡ_true · (exp(θ ξ^), r n): θ about sampled axes ξ, r along sampled directions n (Fibonacci lattices)",
        "converged_when": {
            "diverged": false,
            "final_position_error_m_below": args.position_tol,
            "final_rotation_error_deg_below": args.rotation_tol_deg,
            "edges": "every edge",
        },
        "angles_deg": args.angles,
        "distances_m": args.distances,
        "directions": args.directions,
        "reconstructions": args.reconstruction,
        "cells": cells,
        "radii": radii,
        "runs": results.len(),
        "wall_time_s": t0.elapsed().as_secs_f64(),
    });
    std::fs::write(out.join("roa.json"), serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("cannot write {}", out.join("roa.json").display()))?;
    let title = format!(
        "{}: region of attraction of edge {edge} (converged runs / sampled directions)",
        model.name
    );
    figure(&out.join("roa.png"), &args, &cells, &radii, &title)?;
    println!(
        "{} edge {edge}: {} runs in {:.1} s",
        model.name,
        results.len(),
        t0.elapsed().as_secs_f64()
    );
    for r in &radii {
        println!(
            "  {:<9} rotation radius {} (r = 0), position radius {} (θ = 0), ψ-ball {}",
            r.reconstruction,
            interval(r.rotation_deg, r.rotation_fails_deg, "°"),
            interval(r.position_m, r.position_fails_m, " m"),
            r.psi.map_or("beyond the grid".into(), |p| format!(
                "ψ < {p:.4} (θ {:.1}° or r {:.2} m)",
                r.psi_rotation_deg.unwrap_or(0.0),
                r.psi_position_m.unwrap_or(0.0)
            )),
        );
    }
    println!("  output: {}", out.display());
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_points_are_unit_and_spread() {
        let p = sphere(8, 0.0);
        for v in &p {
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            assert!((n - 1.0).abs() < 1e-12);
        }
        // Spread: the mean of a well-spread set is near the origin.
        let m: f64 = (0..3)
            .map(|c| p.iter().map(|v| v[c]).sum::<f64>() / 8.0)
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt();
        assert!(m < 0.2, "mean {m}");
    }

    #[test]
    fn edges_parse_and_bad_ones_say_why() {
        assert_eq!(parse_edge("2,1"), Ok([2, 1]));
        assert!(parse_edge("2").unwrap_err().contains("OBSERVER,TARGET"));
        assert!(parse_edge("2,x").unwrap_err().contains("not a body id"));
    }
}
