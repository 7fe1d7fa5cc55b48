//! `visync campaign`: scripted test campaigns over scenarios — overrides,
//! sweeps (cartesian, Monte Carlo over seeds), timed events at exact steps,
//! expectations — with `summary.json` + `run.mcap` per case, `junit.xml`,
//! `report.md` and an exit code that is 0 iff every expectation holds.
//! The file format is documented in `models/campaigns/README.md`.

mod backend;
mod engine;
mod events;
mod expect;
#[cfg(unix)]
mod fmu_master;
mod junit;
mod master;
mod overrides;
pub(crate) mod plan;
mod report;
pub mod roa;
pub(crate) mod spec;
#[cfg(unix)]
mod ssp_master;

use anyhow::Context;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

#[derive(clap::Args)]
pub struct CampaignArgs {
    /// Campaign file (TOML).
    pub campaign: PathBuf,
    /// Output directory (default `out/campaigns/<campaign name>/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Cases run at the same time (default: the number of CPUs).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Validate the campaign and list its cases; run nothing.
    #[arg(long)]
    pub list: bool,
}

pub fn main(args: CampaignArgs) -> anyhow::Result<ExitCode> {
    let plan = plan::load(&args.campaign)?;
    if args.list {
        for c in &plan.cases {
            let events: Vec<String> = c
                .events
                .iter()
                .map(|e| format!("{:?}@{}", e.action, e.step))
                .collect();
            let procs = c
                .processes
                .as_ref()
                .map_or(String::new(), |p| format!(" processes={}", p.len()));
            println!(
                "{}  backend={}{procs} scenario={} steps={} h={} expectations={} events=[{}]",
                c.name,
                c.backend.as_str(),
                c.scenario.display(),
                c.model.steps,
                c.model.h,
                c.expects.len(),
                events.join(", ")
            );
        }
        println!(
            "{}: {} cases, {} comparisons: valid",
            plan.file,
            plan.cases.len(),
            plan.compares.len()
        );
        return Ok(ExitCode::SUCCESS);
    }
    if args.jobs == Some(0) {
        anyhow::bail!("--jobs must be at least 1");
    }
    let jobs = args.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    });
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from("out").join("campaigns").join(&plan.name));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let stop = crate::cancel::on_ctrl_c();
    let results = engine::run_all(&plan, &out, jobs, &stop);
    let compares: Vec<engine::CompareResult> = plan
        .compares
        .iter()
        .map(|c| engine::compare(&plan, &results, c))
        .collect();

    let write = |name: &str, text: &str| {
        std::fs::write(out.join(name), text)
            .with_context(|| format!("cannot write {}", out.join(name).display()))
    };
    write("junit.xml", &junit::write(&plan.name, &results, &compares))?;
    write(
        "report.md",
        &report::write(&plan, &results, &compares, &out)?,
    )?;
    write(
        "results.json",
        &serde_json::to_string_pretty(&serde_json::json!({
            "campaign": plan.name,
            "file": plan.file,
            "cases": results,
            "compare": compares,
        }))?,
    )?;

    let mut ok = true;
    for r in &results {
        let mark = if r.passed() { "pass" } else { "FAIL" };
        ok &= r.passed();
        println!("{mark:4}  {}", r.name);
        if let Some(e) = &r.error {
            println!("        error: {e}");
        }
        for v in r
            .verdicts
            .iter()
            .filter(|v| v.status != expect::Status::Pass)
        {
            println!(
                "        {}: expected {}, actual {}",
                v.expectation, v.expected, v.actual
            );
        }
    }
    for c in &compares {
        let pass = c.verdict.status == expect::Status::Pass;
        ok &= pass;
        println!(
            "{:4}  {}: {} ({})",
            if pass { "pass" } else { "FAIL" },
            c.name,
            c.verdict.expected,
            c.verdict.actual
        );
    }
    println!(
        "{} of {} cases pass; report {}",
        results.iter().filter(|r| r.passed()).count(),
        results.len(),
        out.join("report.md").display()
    );
    Ok(if stop.load(Ordering::Relaxed) {
        eprintln!("interrupted: the results cover the cases run so far");
        ExitCode::from(crate::cancel::INTERRUPTED)
    } else if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
