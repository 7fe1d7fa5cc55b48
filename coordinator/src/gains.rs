//! `visync gains`: the gain conditions (3.9)/(3.17), (4.9)/(4.16) per body,
//! their margins and the smallest certified L2 gain κ (docs/gains.md).

use std::path::PathBuf;
use visync_core::gains::{
    analyse, synthesize, Analysed, Analysis, Certificate, Condition, Network,
};
use visync_core::linearised::{kappa_lower, Peak};

#[derive(clap::Args)]
pub struct GainsArgs {
    /// Scenario file (TOML) running the attitude or the pose law.
    pub scenario: PathBuf,
    /// ε (ε_a) of Theorems 3/6: enters the thesis-form conditions.
    #[arg(long, default_value_t = 0.5)]
    pub epsilon: f64,
    /// Machine-readable output (the certified value is `kappa`).
    #[arg(long)]
    pub json: bool,
    /// Propose gains that certify `--target-kappa`.
    #[arg(long, requires = "target_kappa")]
    pub synthesize: bool,
    /// κ the synthesised gains must certify.
    #[arg(long)]
    pub target_kappa: Option<f64>,
}

fn cond_json(c: &Condition) -> serde_json::Value {
    serde_json::json!({
        "equation": c.equation, "condition": c.text, "lhs": c.lhs, "rhs": c.rhs,
        "margin": c.margin(), "holds": c.holds(),
    })
}

fn cert_json(c: &Certificate) -> serde_json::Value {
    serde_json::json!({ "w": c.w, "alpha": c.alpha, "beta": c.beta })
}

fn violations_json(a: &Analysis) -> Vec<serde_json::Value> {
    a.thesis
        .violations()
        .iter()
        .map(|(i, c)| {
            serde_json::json!({
                "body": a.network.nodes[*i].id, "equation": c.equation, "condition": c.text,
                "margin": c.margin(),
            })
        })
        .collect()
}

fn peak_json(p: &Option<Peak>) -> serde_json::Value {
    match p {
        Some(p) => serde_json::json!({
            "omega_rad_s": p.omega, "direction_re": p.dir_re, "direction_im": p.dir_im,
        }),
        None => serde_json::Value::Null,
    }
}

fn report_json(a: &Analysis, lower: &Option<Peak>) -> serde_json::Value {
    let net = &a.network;
    let certified = a
        .certificate
        .as_ref()
        .map(|c| visync_core::gains::certificate_conditions(net, c));
    let bodies: Vec<serde_json::Value> = net
        .nodes
        .iter()
        .enumerate()
        .map(|(i, n)| {
            serde_json::json!({
                "id": n.id,
                "sees": n.parent.map_or(1, |p| net.nodes[p].id),
                "sets": net.classes(i),
                "q": net.q(i),
                "k_c": n.gains.k_c, "k_e": n.gains.k_e, "mu": n.mu,
                "thesis_conditions": a.thesis.conditions[i].iter().map(cond_json).collect::<Vec<_>>(),
                "kappa_i_min": a.thesis.kappa_i[i],
                "certified_conditions": certified.as_ref().map(|c| c[i].iter().map(cond_json).collect::<Vec<_>>()),
            })
        })
        .collect();
    serde_json::json!({
        "law": match net.law { Analysed::Attitude => "attitude", Analysed::Pose => "pose" },
        "epsilon": a.epsilon,
        "bodies": bodies,
        // The three figures: the thesis' own conditions (null where they
        // fail, with why), our best certificate, and the H∞ norm of the
        // linearised loop that no valid certificate can be below.
        "kappa_thesis": a.thesis.kappa_printed,
        "kappa_thesis_violations": violations_json(a),
        "kappa_thesis_with_q": a.thesis.kappa_corrected,
        "kappa": a.kappa,
        "kappa_lower": lower.as_ref().map(|p| p.gain),
        "kappa_lower_peak": peak_json(lower),
        "certificate": a.certificate.as_ref().map(cert_json),
    })
}

fn fmt_opt(x: Option<f64>) -> String {
    x.map_or("none".into(), |k| format!("{:.4}", (k * 1e4).ceil() / 1e4))
}

fn print_text(a: &Analysis, lower: &Option<Peak>, name: &str) {
    let net = &a.network;
    let law = match net.law {
        Analysed::Attitude => "attitude (3.1): disturbance ω_w1, conditions (3.9)/(3.17)",
        Analysed::Pose => "pose (4.1): disturbance V_w1, conditions (4.9)/(4.16)",
    };
    println!("{name}: {law}, ε = {}", a.epsilon);
    let certified = a
        .certificate
        .as_ref()
        .map(|c| visync_core::gains::certificate_conditions(net, c));
    for (i, n) in net.nodes.iter().enumerate() {
        println!(
            "body {} sees {} [{}] q = {}  k_c = {}  k_e = {}  μ = {:.4}",
            n.id,
            n.parent.map_or(1, |p| net.nodes[p].id),
            net.classes(i).join(", "),
            net.q(i),
            n.gains.k_c,
            n.gains.k_e,
            n.mu
        );
        for c in &a.thesis.conditions[i] {
            println!(
                "  {} {:<70} margin {:>+10.4} {}",
                c.equation,
                c.text,
                c.margin(),
                if c.holds() { "ok" } else { "VIOLATED" }
            );
        }
        if let Some(k) = a.thesis.kappa_i[i] {
            println!("  κ_i > {:.4} (infimum)", k);
        }
        if let Some(cs) = &certified {
            let m = cs[i]
                .iter()
                .map(|c| c.margin())
                .fold(f64::INFINITY, f64::min);
            println!("  certificate (G3): smallest margin {m:+.4}");
        }
    }
    println!(
        "κ thesis form as printed: {}   with q_i: {}",
        fmt_opt(a.thesis.kappa_printed),
        fmt_opt(a.thesis.kappa_corrected)
    );
    for (i, c) in a.thesis.violations() {
        println!(
            "  thesis form fails: body {} {} {} (margin {:+.4})",
            net.nodes[i].id,
            c.equation,
            c.text,
            c.margin()
        );
    }
    println!("certified κ: {}", fmt_opt(a.kappa));
    // Rounded down: it is a lower bound.
    match lower {
        Some(p) => println!(
            "κ_lower (H∞ norm of the loop linearised at synchronisation): {:.4} at ω = {:.4} rad/s",
            (p.gain * 1e4).floor() / 1e4,
            p.omega
        ),
        None => println!("κ_lower: none"),
    }
}

pub fn main(args: GainsArgs) -> anyhow::Result<std::process::ExitCode> {
    if !(args.epsilon.is_finite() && args.epsilon > 0.0) {
        anyhow::bail!("--epsilon = {}: must be a positive number", args.epsilon);
    }
    let model = crate::run::load_model(&args.scenario)?;
    let net = Network::from_model(&model)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.scenario.display()))?;
    let analysis = analyse(&net, args.epsilon);
    let lower = kappa_lower(&net);
    let mut out = report_json(&analysis, &lower);
    if args.synthesize {
        let target = args.target_kappa.unwrap_or(f64::NAN);
        if !(target.is_finite() && target > 0.0) {
            anyhow::bail!("--target-kappa = {target}: must be a positive number");
        }
        let (n2, c2, k2) = synthesize(&net, args.epsilon, target)
            .ok_or_else(|| anyhow::anyhow!("no certificate found to scale from"))?;
        let gains: Vec<serde_json::Value> = n2
            .nodes
            .iter()
            .map(|n| serde_json::json!({ "id": n.id, "k_c": n.gains.k_c, "k_e": n.gains.k_e }))
            .collect();
        if args.json {
            out["synthesis"] = serde_json::json!({
                "target_kappa": target, "kappa": k2, "gains": gains, "certificate": cert_json(&c2),
            });
        } else {
            print_text(&analysis, &lower, &model.name);
            println!(
                "\nproposed gains certifying κ = {:.4} ≤ {target}:",
                (k2 * 1e4).ceil() / 1e4
            );
            for n in &n2.nodes {
                println!(
                    "  body {}: gains = {{ k_c = {:.6}, k_e = {:.6} }}",
                    n.id, n.gains.k_c, n.gains.k_e
                );
            }
            return Ok(std::process::ExitCode::SUCCESS);
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print_text(&analysis, &lower, &model.name);
    }
    Ok(std::process::ExitCode::SUCCESS)
}
