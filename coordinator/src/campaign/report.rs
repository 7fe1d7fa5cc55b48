//! `report.md`: the results table, the expectations that do not hold, the
//! comparisons, and sweep plots (a metric against each swept numeric field,
//! one curve per value of the other swept fields, mean over Monte Carlo seeds).

use super::engine::{metric, CaseResult, CompareResult};
use super::expect::{num, Status};
use super::plan::Plan;
use super::spec::CompareMetric;
use crate::plots::{ensure_font, palette, range};
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

fn status(r: &CaseResult) -> &'static str {
    if r.error.is_some() {
        "ERROR"
    } else if r.passed() {
        "pass"
    } else {
        "FAIL"
    }
}

fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

pub fn write(
    plan: &Plan,
    results: &[CaseResult],
    compares: &[CompareResult],
    out: &Path,
) -> anyhow::Result<String> {
    let passed = results.iter().filter(|r| r.passed()).count();
    let mut md = format!("# Campaign `{}`\n\n", plan.name);
    if !plan.description.is_empty() {
        md.push_str(&format!("{}\n\n", plan.description.trim()));
    }
    md.push_str(&format!(
        "File `{}`. {passed} of {} cases pass; {} of {} comparisons hold.\n\n",
        plan.file,
        results.len(),
        compares
            .iter()
            .filter(|c| c.verdict.status == Status::Pass)
            .count(),
        compares.len()
    ));
    md.push_str(
        "| case | backend | result | ‖x‖_L2 | final ‖x‖ | max θ settle [s] | max p settle [s] \
         | max final ‖p−d‖ [m] | min distance [m] | sha256 |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        let (l2, fin, rs, ps, fp, md_, sha) = match &r.summary {
            Some(s) => {
                let f = |m| metric(s, m).map_or("—".to_string(), num);
                let pose = !s.law.contains("attitude");
                let pf = |m| if pose { f(m) } else { "—".to_string() };
                (
                    num(s.l2_error_norm),
                    num(s.final_error_norm),
                    f(CompareMetric::MaxRotationSettleS),
                    pf(CompareMetric::MaxPositionSettleS),
                    pf(CompareMetric::MaxFinalPositionErrorM),
                    num(s.min_edge_distance_m),
                    format!(
                        "`{}`",
                        &s.final_state_sha256[..12.min(s.final_state_sha256.len())]
                    ),
                )
            }
            None => Default::default(),
        };
        md.push_str(&format!(
            "| [{}]({}/summary.json) | {} | {} | {l2} | {fin} | {rs} | {ps} | {fp} | {md_} | {sha} |\n",
            cell(&r.name),
            r.dir,
            r.backend,
            status(r)
        ));
    }
    let described: Vec<&super::plan::Case> = {
        let mut seen = vec![];
        plan.cases
            .iter()
            .filter(|c| !c.description.is_empty())
            .filter(|c| {
                let new = !seen.contains(&c.group);
                seen.push(c.group.clone());
                new
            })
            .collect()
    };
    if !described.is_empty() {
        md.push_str(
            "
## Cases

",
        );
        for c in described {
            md.push_str(&format!(
                "- **{}**: {}
",
                c.group,
                c.description.trim()
            ));
        }
    }
    let bad: Vec<&CaseResult> = results.iter().filter(|r| !r.passed()).collect();
    if !bad.is_empty() {
        md.push_str(
            "\n## Failures\n\n| case | expectation | expected | actual |\n|---|---|---|---|\n",
        );
        for r in bad {
            if let Some(e) = &r.error {
                md.push_str(&format!(
                    "| {} | (run) | runs to the end | {} |\n",
                    cell(&r.name),
                    cell(e)
                ));
            }
            for v in r.verdicts.iter().filter(|v| v.status != Status::Pass) {
                md.push_str(&format!(
                    "| {} | {} `{}` | {} | {} |\n",
                    cell(&r.name),
                    cell(&v.expectation),
                    v.source,
                    cell(&v.expected),
                    cell(&v.actual)
                ));
            }
        }
    }
    if !compares.is_empty() {
        md.push_str(
            "\n## Comparisons\n\n| comparison | expected | actual | result |\n|---|---|---|---|\n",
        );
        for c in compares {
            md.push_str(&format!(
                "| {} | {} | {} | {} |\n",
                cell(&c.name),
                cell(&c.verdict.expected),
                cell(&c.verdict.actual),
                if c.verdict.status == Status::Pass {
                    "pass"
                } else {
                    "FAIL"
                }
            ));
        }
    }
    let figures = sweep_plots(plan, results, &out.join("plots"));
    match figures {
        Ok(figs) if !figs.is_empty() => {
            md.push_str("\n## Sweeps\n\n");
            for (title, file) in figs {
                md.push_str(&format!("![{title}](plots/{file})\n\n"));
            }
        }
        Ok(_) => {}
        Err(e) => md.push_str(&format!("\n(sweep plots not written: {e:#})\n")),
    }
    Ok(md)
}

/// The metrics plotted against a swept field.
fn plotted(pose: bool) -> Vec<(CompareMetric, &'static str)> {
    let mut v = vec![
        (CompareMetric::L2ErrorNorm, "‖x‖_L2"),
        (
            CompareMetric::MaxRotationSettleS,
            "max rotation settle time [s]",
        ),
    ];
    if pose {
        v.push((
            CompareMetric::MaxPositionSettleS,
            "max position settle time [s]",
        ));
        v.push((CompareMetric::MaxFinalPositionErrorM, "max final ‖p−d‖ [m]"));
    }
    v
}

type Curve = BTreeMap<String, Vec<(f64, f64)>>;

fn sweep_plots(
    plan: &Plan,
    results: &[CaseResult],
    dir: &Path,
) -> anyhow::Result<Vec<(String, String)>> {
    let mut figs = vec![];
    let mut groups: Vec<&str> = plan.cases.iter().map(|c| c.group.as_str()).collect();
    groups.dedup();
    for g in groups {
        let members: Vec<usize> = (0..plan.cases.len())
            .filter(|&i| plan.cases[i].group == g && results[i].summary.is_some())
            .collect();
        let Some(&first) = members.first() else {
            continue;
        };
        let params = &plan.cases[first].params;
        let pose = !plan.cases[first].model.law.is_attitude();
        for (k, p) in params.iter().enumerate() {
            if p.path == "noise.seed"
                || members.iter().any(|&i| {
                    plan.cases[i].params[k]
                        .value
                        .as_float()
                        .or(plan.cases[i].params[k].value.as_integer().map(|x| x as f64))
                        .is_none()
                })
            {
                continue;
            }
            for (m, ylabel) in plotted(pose) {
                // Curves keyed by the other non-seed parameters.
                let mut curves: Curve = BTreeMap::new();
                for &i in &members {
                    let c = &plan.cases[i];
                    let x = c.params[k].value.as_float().unwrap_or_else(|| {
                        c.params[k].value.as_integer().unwrap_or_default() as f64
                    });
                    let key: Vec<String> = c
                        .params
                        .iter()
                        .enumerate()
                        .filter(|(j, q)| *j != k && q.shown && q.path != "noise.seed")
                        .map(|(_, q)| format!("{}={}", q.label, q.value))
                        .collect();
                    let y = metric(results[i].summary.as_ref().expect("filtered"), m)
                        .unwrap_or(f64::NAN);
                    curves.entry(key.join(",")).or_default().push((x, y));
                }
                if curves.values().all(|v| v.len() < 2) {
                    continue;
                }
                std::fs::create_dir_all(dir)?;
                let file = format!("{g}_{}_vs_{}.png", m.as_str(), p.label.replace('.', "_"));
                let title = format!("{g}: {ylabel} against {}", p.label);
                plot(&dir.join(&file), &title, &p.label, ylabel, &curves)?;
                figs.push((title, file));
            }
        }
    }
    Ok(figs)
}

fn plot(
    path: &Path,
    title: &str,
    xlabel: &str,
    ylabel: &str,
    curves: &Curve,
) -> anyhow::Result<()> {
    ensure_font()?;
    crate::plots::png_figure(path, (800, 500), |root| {
        root.fill(&WHITE)?;
        let all = || curves.values().flat_map(|v| v.iter());
        let (x0, x1) = range(all().map(|p| p.0));
        let (y0, y1) = range(all().map(|p| p.1));
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0.min(0.0)..y1)?;
        chart
            .configure_mesh()
            .x_desc(xlabel)
            .y_desc(ylabel)
            .label_style(("sans-serif", 14))
            .draw()?;
        for (n, (name, pts)) in curves.iter().enumerate() {
            let c = palette(n);
            // Mean over repeated x (Monte Carlo seeds), every sample as a dot.
            let mut by_x: BTreeMap<u64, (f64, f64, usize)> = BTreeMap::new();
            for &(x, y) in pts.iter().filter(|p| p.1.is_finite()) {
                let e = by_x.entry(x.to_bits()).or_insert((x, 0.0, 0));
                e.1 += y;
                e.2 += 1;
            }
            let mut mean: Vec<(f64, f64)> =
                by_x.values().map(|(x, s, k)| (*x, s / *k as f64)).collect();
            mean.sort_by(|a, b| a.0.total_cmp(&b.0));
            let label = if name.is_empty() {
                "mean".to_string()
            } else {
                name.clone()
            };
            chart
                .draw_series(LineSeries::new(mean, c.stroke_width(2)))?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            chart.draw_series(
                pts.iter()
                    .filter(|p| p.1.is_finite())
                    .map(|&(x, y)| Circle::new((x, y), 3, c.filled())),
            )?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()?;
        Ok(())
    })
}
