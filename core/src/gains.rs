//! Certified L2-gain analysis of the attitude (3.1) and pose (4.1) laws:
//! the gain conditions (3.9)/(3.17) and (4.9)/(4.16) per body, and the
//! smallest κ (‖x‖_L2 ≤ κ ‖leader velocity‖_L2 + δ) this module can certify.
//!
//! The derivation (docs/gains.md) follows the proofs of Theorems 3 and 6:
//! a weighted storage `U = Σ_i w_i U_i` (one edge per follower, Assumption
//! 1), Young's inequality on every cross term with a free parameter, and a
//! 2×2 condition per body. The thesis' own choice (`w_i = q_i/ε`, unit
//! Young parameters) is one point of that family; we report it too, both
//! as printed and with the `q_i` the printed (3.17)/(4.16) drop for `V_p`.
//! A reported κ is always evaluated on an explicit certificate whose
//! conditions are re-checked here: the optimiser only proposes.

use crate::law::{Gains, LawKind};
use crate::scenario::Model;
use crate::se3::{hat, Mat6, Vec3};

/// Which law is analysed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Analysed {
    /// (3.1): disturbance ω_w1, state x_a = [sk(R̄_ij)∨; e_e].
    Attitude,
    /// (4.1): disturbance V_w1, state x_p = [e_c; e_e].
    Pose,
}

/// One follower as the analysis sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    pub id: u32,
    /// 0-based follower index of the body it sees; `None` = the leader.
    pub parent: Option<usize>,
    pub gains: Gains,
    /// `μ_i = λ_max(Ad(g_dij)ᵀ Ad(g_dij))` of its own edge (1 for attitude):
    /// `‖V_wi‖ ≤ k_c √μ_i ‖e_c‖` is what its followers see of it.
    pub mu: f64,
    /// `d_ij` of its edge (zero for attitude): `V_wi = k_c Ad(g_dij) e_c`.
    pub bias: Vec3,
}

/// A network of followers (tree under Assumption 1).
#[derive(Clone, Debug, PartialEq)]
pub struct Network {
    pub law: Analysed,
    pub nodes: Vec<Node>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct GainError(pub String);

/// `λ_max(Ad_(I,d)ᵀ Ad_(I,d)) = (2 + δ² + δ√(δ²+4))/2`, δ = ‖d‖.
pub fn bias_mu(d: &Vec3) -> f64 {
    let mut a = Mat6::identity();
    a.fixed_view_mut::<3, 3>(0, 3).copy_from(&hat(d));
    let m = a.transpose() * a;
    // Non-finite or non-converging: an infinite norm fails every condition.
    crate::se3::symmetric_eigenvalues(m).map_or(f64::INFINITY, |ev| ev.max())
}

impl Network {
    /// Extract the analysed network from a validated scenario.
    pub fn from_model(model: &Model) -> Result<Network, GainError> {
        let law = match model.law {
            LawKind::Attitude { .. } => Analysed::Attitude,
            // Theorem 6 is about (4.1): the leader's velocity V_w1 is the
            // disturbance and synchronisation an equilibrium of the error
            // system. With V_d ≠ 0 the loop is (4.6): as printed it has no
            // equilibrium at synchronisation (bias ‖V_d‖/k_e), and with the
            // feed-forward the error dynamics gain terms in ad(V_d) that
            // (4.11) does not have. Certifying (4.1) for it would certify
            // a different loop than the one that runs.
            LawKind::Pose { v_d, feedforward } if v_d != crate::se3::Vec6::zeros() => {
                return Err(GainError(format!(
                    "law.v_d = [{}]: the gain analysis covers the pose law (4.1) with V_d = 0 \
                     (Theorem 6, disturbance V_w1); this scenario runs (4.6) {}, whose error \
                     system is not the one (4.11) bounds, so no κ is certified for it",
                    v_d.iter().map(|x| format!("{x}")).collect::<Vec<_>>().join(", "),
                    if feedforward {
                        "with the V_d feed-forward (extra ad(V_d) terms in the error dynamics)"
                    } else {
                        "as printed (no equilibrium at synchronisation: a bias ‖V_d‖/k_e remains)"
                    }
                )))
            }
            LawKind::Pose { .. } => Analysed::Pose,
            other => {
                return Err(GainError(format!(
                    "gain analysis covers the attitude (3.1) and pose (4.1) laws; this scenario runs `{}`",
                    other.name()
                )))
            }
        };
        if model.avoidance.is_some() {
            return Err(GainError(
                "law.avoidance: the potentials (5.20)-(5.22) change the error system; \
                 the gain analysis covers (3.1)/(4.1) without them"
                    .into(),
            ));
        }
        if model.edges_of(0).next().is_some() {
            return Err(GainError(format!(
                "body {} (the leader) sees a body: the gain analysis needs Assumption 1 (N_1 = ∅)",
                model.bodies[0].id
            )));
        }
        let mut nodes = vec![];
        for i in 1..model.bodies.len() {
            let mut edges = model.edges_of(i);
            let (_, e) = edges
                .next()
                .ok_or_else(|| GainError(format!("body {} sees no body", model.bodies[i].id)))?;
            if edges.next().is_some() {
                return Err(GainError(format!(
                    "body {} sees more than one body: the gain analysis needs Assumption 1 (|N_i| = 1)",
                    model.bodies[i].id
                )));
            }
            let gains = model.bodies[i]
                .gains
                .ok_or_else(|| GainError(format!("body {} has no gains", model.bodies[i].id)))?;
            let bias = match law {
                Analysed::Attitude => Vec3::zeros(),
                Analysed::Pose => e.bias,
            };
            nodes.push(Node {
                id: model.bodies[i].id,
                parent: (e.target != 0).then(|| e.target - 1),
                gains,
                mu: match law {
                    Analysed::Attitude => 1.0,
                    Analysed::Pose => bias_mu(&bias),
                },
                bias,
            });
        }
        Ok(Network { law, nodes })
    }

    fn children(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        (0..self.nodes.len()).filter(move |&k| self.nodes[k].parent == Some(i))
    }

    /// `q_i`: number of bodies in V_q reachable downstream from i (1 for V_q).
    pub fn q(&self, i: usize) -> u32 {
        let kids: Vec<usize> = self.children(i).collect();
        if kids.is_empty() {
            1
        } else {
            kids.iter().map(|&k| self.q(k)).sum()
        }
    }

    pub fn in_vp(&self, i: usize) -> bool {
        self.nodes[i].parent.is_none()
    }

    pub fn in_vq(&self, i: usize) -> bool {
        self.children(i).next().is_none()
    }

    /// Set names of body i: "V_p", "V_q", "V_r" (V_p and V_q may overlap).
    pub fn classes(&self, i: usize) -> Vec<&'static str> {
        let mut c = vec![];
        if self.in_vp(i) {
            c.push("V_p");
        }
        if self.in_vq(i) {
            c.push("V_q");
        }
        if c.is_empty() {
            c.push("V_r");
        }
        c
    }
}

/// One inequality `lhs > rhs` with its margin `lhs − rhs`.
#[derive(Clone, Debug, PartialEq)]
pub struct Condition {
    pub equation: &'static str,
    pub text: String,
    pub lhs: f64,
    pub rhs: f64,
}

impl Condition {
    pub fn margin(&self) -> f64 {
        self.lhs - self.rhs
    }
    pub fn holds(&self) -> bool {
        self.lhs > self.rhs
    }
}

/// The weights and Young parameters of one certificate.
#[derive(Clone, Debug, PartialEq)]
pub struct Certificate {
    /// `w_i` of the storage `U = Σ w_i U_i` (normalised: U̇ ≤ κ²‖d‖² − ‖x‖²).
    pub w: Vec<f64>,
    /// Young parameter `α_i` of the cross term with the parent (unused in V_p).
    pub alpha: Vec<f64>,
    /// Young parameter `β_i` of the disturbance term (V_p only).
    pub beta: Vec<f64>,
}

/// Per-body terms of a certificate: `a_i, b_i` of the 2×2 condition
/// `[[a, −k_e], [−k_e, b]] > 0`.
fn body_terms(net: &Network, c: &Certificate, i: usize) -> (f64, f64) {
    let n = &net.nodes[i];
    let (kc, ke) = (n.gains.k_c, n.gains.k_e);
    let inv = 1.0 / c.w[i];
    let load: f64 = net
        .children(i)
        .map(|k| c.w[k] * kc * n.mu / (2.0 * c.alpha[k] * c.w[i]))
        .sum();
    let a = kc + ke - inv - load;
    let b = match n.parent {
        None => ke - inv - c.beta[i] / 2.0,
        Some(p) => ke - inv - net.nodes[p].gains.k_c * c.alpha[i] / 2.0,
    };
    (a, b)
}

/// The conditions of a certificate, per body (docs/gains.md, (G3)).
pub fn certificate_conditions(net: &Network, c: &Certificate) -> Vec<Vec<Condition>> {
    (0..net.nodes.len())
        .map(|i| {
            let ke = net.nodes[i].gains.k_e;
            let (a, b) = body_terms(net, c, i);
            vec![
                Condition {
                    equation: "(G3a)",
                    text: "a_i > 0".into(),
                    lhs: a,
                    rhs: 0.0,
                },
                Condition {
                    equation: "(G3b)",
                    text: "b_i > 0".into(),
                    lhs: b,
                    rhs: 0.0,
                },
                Condition {
                    equation: "(G3c)",
                    text: "a_i b_i > k_e²".into(),
                    lhs: a * b,
                    rhs: ke * ke,
                },
            ]
        })
        .collect()
}

/// κ of a certificate if all its conditions hold strictly, else `None`.
pub fn certificate_kappa(net: &Network, c: &Certificate) -> Option<f64> {
    kappa_with_margin(net, c, 0.0)
}

/// As [`certificate_kappa`], requiring every margin to exceed `rel` times
/// its right-hand side (or `rel` for `… > 0`): the optimiser searches with
/// `rel > 0` so its certificates stay strictly inside, robust to rounding
/// (and to the exact rescaling of the synthesis).
fn kappa_with_margin(net: &Network, c: &Certificate, rel: f64) -> Option<f64> {
    let ok = certificate_conditions(net, c)
        .iter()
        .flatten()
        .all(|k| k.lhs.is_finite() && k.margin() > rel * k.rhs.abs().max(1.0));
    if !ok {
        return None;
    }
    let k2: f64 = (0..net.nodes.len())
        .filter(|&i| net.in_vp(i))
        .map(|i| c.w[i] / (2.0 * c.beta[i]))
        .sum();
    (k2.is_finite() && ok).then(|| k2.sqrt())
}

/// Given `w, α`, the best `β_i` of every V_p body (a hair inside the bound).
fn best_betas(net: &Network, c: &mut Certificate) {
    for i in 0..net.nodes.len() {
        if net.in_vp(i) {
            c.beta[i] = 1.0;
            let ke = net.nodes[i].gains.k_e;
            let (a, _) = body_terms(net, c, i);
            let slack = ke - 1.0 / c.w[i] - ke * ke / a;
            c.beta[i] = if a > 0.0 && slack > 0.0 {
                2.0 * slack * (1.0 - 1e-6)
            } else {
                f64::NAN
            };
        }
    }
}

/// Smallest per-body normalised margin (feasibility measure for phase 1).
fn worst_margin(net: &Network, c: &Certificate) -> f64 {
    let mut m = f64::INFINITY;
    for i in 0..net.nodes.len() {
        let n = &net.nodes[i];
        let ke = n.gains.k_e;
        let (a, _) = body_terms(net, c, i);
        let scale = n.gains.k_c + ke;
        let a_n = a / scale;
        let slack = if a > 0.0 {
            ke - 1.0 / c.w[i] - ke * ke / a
        } else {
            a / scale - 1.0
        };
        let need = match n.parent {
            None => 0.0,
            Some(p) => net.nodes[p].gains.k_c * c.alpha[i] / 2.0,
        };
        m = m.min(a_n).min((slack - need) / ke);
    }
    if m.is_nan() {
        f64::NEG_INFINITY
    } else {
        m
    }
}

fn unpack(net: &Network, z: &[f64]) -> Certificate {
    let m = net.nodes.len();
    let mut c = Certificate {
        w: z[..m].iter().map(|x| x.clamp(-60.0, 60.0).exp()).collect(),
        alpha: z[m..].iter().map(|x| x.clamp(-60.0, 60.0).exp()).collect(),
        beta: vec![1.0; m],
    };
    best_betas(net, &mut c);
    c
}

/// Nelder–Mead minimisation (deterministic), returns the best point.
fn nelder_mead(f: &dyn Fn(&[f64]) -> f64, x0: &[f64], step: f64, iters: usize) -> Vec<f64> {
    let n = x0.len();
    let mut pts: Vec<Vec<f64>> = vec![x0.to_vec()];
    for k in 0..n {
        let mut p = x0.to_vec();
        p[k] += step;
        pts.push(p);
    }
    let mut vals: Vec<f64> = pts.iter().map(|p| f(p)).collect();
    for _ in 0..iters {
        let mut idx: Vec<usize> = (0..=n).collect();
        idx.sort_by(|&a, &b| {
            vals[a]
                .partial_cmp(&vals[b])
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        pts = idx.iter().map(|&i| pts[i].clone()).collect();
        vals = idx.iter().map(|&i| vals[i]).collect();
        let spread = (vals[n] - vals[0]).abs();
        if spread.is_finite() && spread < 1e-14 * (1.0 + vals[0].abs()) {
            break;
        }
        let cen: Vec<f64> = (0..n)
            .map(|k| pts[..n].iter().map(|p| p[k]).sum::<f64>() / n as f64)
            .collect();
        let along =
            |t: f64| -> Vec<f64> { (0..n).map(|k| cen[k] + t * (pts[n][k] - cen[k])).collect() };
        let xr = along(-1.0);
        let fr = f(&xr);
        if fr < vals[0] {
            let xe = along(-2.0);
            let fe = f(&xe);
            if fe < fr {
                pts[n] = xe;
                vals[n] = fe;
            } else {
                pts[n] = xr;
                vals[n] = fr;
            }
        } else if fr < vals[n - 1] {
            pts[n] = xr;
            vals[n] = fr;
        } else {
            let xc = along(0.5);
            let fc = f(&xc);
            if fc < vals[n] {
                pts[n] = xc;
                vals[n] = fc;
            } else {
                for i in 1..=n {
                    pts[i] = (0..n)
                        .map(|k| pts[0][k] + 0.5 * (pts[i][k] - pts[0][k]))
                        .collect();
                    vals[i] = f(&pts[i]);
                }
            }
        }
    }
    let best = (0..=n)
        .min_by(|&a, &b| {
            vals[a]
                .partial_cmp(&vals[b])
                .unwrap_or(std::cmp::Ordering::Equal)
        })
        .unwrap_or(0);
    pts[best].clone()
}

/// The thesis' certificate: `w_i = q_i/ε`, unit Young parameters.
pub fn thesis_certificate(net: &Network, epsilon: f64) -> Certificate {
    let m = net.nodes.len();
    let mut c = Certificate {
        w: (0..m).map(|i| net.q(i) as f64 / epsilon).collect(),
        alpha: vec![1.0; m],
        beta: vec![1.0; m],
    };
    best_betas(net, &mut c);
    c
}

fn depth(net: &Network, i: usize) -> usize {
    let mut d = 0;
    let mut j = i;
    while let Some(p) = net.nodes[j].parent {
        d += 1;
        j = p;
    }
    d
}

/// A feasible-by-construction guess, leaves first: each parent's weight
/// makes its followers' load a quarter of `k_c + k_e`, each follower's Young
/// parameter uses half its slack.
fn constructive_start(net: &Network) -> Vec<f64> {
    let m = net.nodes.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(depth(net, i)));
    let mut c = Certificate {
        w: vec![1.0; m],
        alpha: vec![1.0; m],
        beta: vec![1.0; m],
    };
    for &i in &order {
        let n = &net.nodes[i];
        let (kc, ke) = (n.gains.k_c, n.gains.k_e);
        let pull: f64 = net
            .children(i)
            .map(|k| c.w[k] * kc * n.mu / (2.0 * c.alpha[k]))
            .sum();
        c.w[i] = (10.0 / kc.min(ke)).max(pull / (0.25 * (kc + ke)));
        let (a, _) = body_terms(net, &c, i);
        if let Some(p) = n.parent {
            let slack = ke - 1.0 / c.w[i] - ke * ke / a;
            let kcp = net.nodes[p].gains.k_c;
            c.alpha[i] = if a > 0.0 && slack > 0.0 {
                slack / kcp
            } else {
                1e-3
            };
        }
    }
    c.w.iter().chain(&c.alpha).map(|x| x.ln()).collect()
}

/// Search the certificate family for the smallest κ (None: none found).
pub fn optimise(net: &Network, epsilon: f64) -> Option<(f64, Certificate)> {
    let m = net.nodes.len();
    if m == 0 {
        return None;
    }
    let k2 = |z: &[f64]| -> f64 {
        match kappa_with_margin(net, &unpack(net, z), 1e-10) {
            Some(k) => k * k,
            None => f64::INFINITY,
        }
    };
    let feas = |z: &[f64]| -> f64 { -worst_margin(net, &unpack(net, z)) };
    let th = thesis_certificate(net, epsilon);
    let mut starts: Vec<Vec<f64>> = vec![];
    let z_th: Vec<f64> = th.w.iter().chain(&th.alpha).map(|x| x.ln()).collect();
    starts.push(z_th.clone());
    // Phase 1: find a feasible point from a few deterministic starts.
    for s in [0.0, 2.0, 4.0] {
        let mut z0 = z_th.clone();
        for (k, x) in z0.iter_mut().enumerate().take(m) {
            // Deeper bodies weigh less: their cross terms load their parents.
            let depth = {
                let mut d = 0;
                let mut j = k;
                while let Some(p) = net.nodes[j].parent {
                    d += 1;
                    j = p;
                }
                d
            };
            *x = s - 2.0 * depth as f64;
        }
        let z1 = nelder_mead(&feas, &z0, 1.0, 4000);
        starts.push(z1);
    }
    starts.push(constructive_start(net));
    let mut best: Option<(f64, Certificate)> = None;
    for z in starts {
        if !k2(&z).is_finite() {
            continue;
        }
        // Restarted Nelder–Mead with shrinking initial simplices.
        let mut zb = z;
        for step in [1.0, 0.5, 0.5, 0.2, 0.2, 0.05, 0.05, 0.01] {
            zb = nelder_mead(&k2, &zb, step, 20_000);
        }
        let c = unpack(net, &zb);
        if let Some(k) = certificate_kappa(net, &c) {
            if best.as_ref().is_none_or(|(b, _)| k < *b) {
                best = Some((k, c));
            }
        }
    }
    best
}

/// The thesis' per-body conditions, decoded (docs/gains.md (T1)–(T3)).
#[derive(Clone, Debug, PartialEq)]
pub struct ThesisForm {
    /// Per body: (3.9)/(4.9) then (3.17)/(4.16) conditions.
    pub conditions: Vec<Vec<Condition>>,
    /// Infimum of κ_i for V_p bodies (`None` if its condition fails).
    pub kappa_i: Vec<Option<f64>>,
    /// `√(Σ κ_i/(2ε))` as printed (Theorems 3/6), if every condition holds.
    pub kappa_printed: Option<f64>,
    /// `√(Σ q_i κ_i/(2ε))`: the same conditions with the q_i the printed
    /// proof drops for V_p bodies; a certified value.
    pub kappa_corrected: Option<f64>,
}

pub fn thesis_form(net: &Network, eps: f64) -> ThesisForm {
    let (iss, l2) = match net.law {
        Analysed::Attitude => ("(3.9)", "(3.17)"),
        Analysed::Pose => ("(4.9)", "(4.16)"),
    };
    let mut conditions = vec![];
    let mut kappa_i = vec![];
    for (i, n) in net.nodes.iter().enumerate() {
        let (kc, ke) = (n.gains.k_c, n.gains.k_e);
        let mut c = vec![
            Condition {
                equation: iss,
                text: "k_c + k_e > ε".into(),
                lhs: kc + ke,
                rhs: eps,
            },
            Condition {
                equation: iss,
                text: "ε'_max = k_e (k_c − ε)/(k_c + k_e − ε) > ε".into(),
                lhs: ke * (kc - eps) / (kc + ke - eps),
                rhs: eps,
            },
        ];
        // As printed, every V_p and V_r body carries its followers' load
        // (½k_c for attitude, k_c λ_max(D_ij) = k_c μ_i/2 for pose).
        let load = if net.in_vp(i) || !net.in_vq(i) {
            kc * n.mu / 2.0
        } else {
            0.0
        };
        let a = kc + ke - eps - load;
        match n.parent {
            None => {
                let slack = ke - eps - ke * ke / a;
                c.push(Condition {
                    equation: l2,
                    text: "V_p: k_e − ε − k_e²/(k_c + k_e − ε − load) > 1/(2κ_i) > 0".into(),
                    lhs: if a > 0.0 { slack } else { f64::NEG_INFINITY },
                    rhs: 0.0,
                });
                kappa_i.push((a > 0.0 && slack > 0.0).then(|| 1.0 / (2.0 * slack)));
            }
            Some(p) => {
                let kcj = net.nodes[p].gains.k_c;
                c.push(Condition {
                    equation: l2,
                    text: "k_cj < 2(k_e − ε)".into(),
                    lhs: 2.0 * (ke - eps),
                    rhs: kcj,
                });
                c.push(Condition {
                    equation: l2,
                    text: "(k_c + k_e − ε − load)(k_e − ε − k_cj/2) > k_e²".into(),
                    lhs: a * (ke - eps - kcj / 2.0),
                    rhs: ke * ke,
                });
                kappa_i.push(None);
            }
        }
        conditions.push(c);
    }
    let all_hold = conditions.iter().flatten().all(|c| c.holds())
        && (0..net.nodes.len()).all(|i| !net.in_vp(i) || kappa_i[i].is_some());
    let sum = |weighted: bool| -> f64 {
        (0..net.nodes.len())
            .filter_map(|i| kappa_i[i].map(|k| if weighted { k * net.q(i) as f64 } else { k }))
            .sum::<f64>()
    };
    ThesisForm {
        kappa_printed: all_hold.then(|| (sum(false) / (2.0 * eps)).sqrt()),
        kappa_corrected: all_hold.then(|| (sum(true) / (2.0 * eps)).sqrt()),
        conditions,
        kappa_i,
    }
}

impl ThesisForm {
    /// The conditions that fail, as `(follower index, condition)`: why
    /// `kappa_printed` is `None` (a V_p body without a finite κ_i shows as
    /// its failing (3.17)/(4.16) line).
    pub fn violations(&self) -> Vec<(usize, &Condition)> {
        self.conditions
            .iter()
            .enumerate()
            .flat_map(|(i, cs)| cs.iter().filter(|c| !c.holds()).map(move |c| (i, c)))
            .collect()
    }
}

/// `U_i(0)` per follower: the thesis' storage of its edge at t = 0,
/// `φ(R̄_ij) + ψ(g_e)` (3.3) for attitude, `ψ(g_c) + ψ(g_e)` (4.4) for pose,
/// from the scenario's initial poses and its observer start (the estimates
/// the simulator starts from, `g_e = ḡ⁻¹ g_sj`).
pub fn initial_storage(model: &Model, net: &Network) -> Result<Vec<f64>, GainError> {
    use crate::se3::{phi, psi, Pose};
    let sim = crate::sim::Simulation::new(model.clone())
        .map_err(|e| GainError(format!("initial state: {e}")))?;
    let poses: Vec<&Pose> = sim.poses().collect();
    let mut out = vec![];
    for i in 1..model.bodies.len() {
        let (_, ed) = model
            .edges_of(i)
            .next()
            .ok_or_else(|| GainError(format!("body {} sees no body", model.bodies[i].id)))?;
        let ctl = sim.controller(i);
        let est = ctl.estimates()[0];
        let truth = crate::features::relative_sensor_pose(
            &model.bodies[i].camera,
            poses[i],
            poses[ed.target],
        );
        let u_e = psi(&est.inv_compose(&truth));
        let body_est = ctl.sensor_pose().compose(&est);
        let u_c = match net.law {
            Analysed::Attitude => phi(&body_est.r),
            Analysed::Pose => psi(&Pose::translation(ed.bias).inv_compose(&body_est)),
        };
        out.push(u_c + u_e);
    }
    Ok(out)
}

/// One certificate's pair `(κ, U(0) = Σ w_i U_i(0))`: by the dissipation
/// inequality `U̇ ≤ κ²‖d‖² − ‖x‖²`, along the trajectory from that initial
/// state `‖x‖²_L2 ≤ κ²‖d‖²_L2 + U(0) − U(T) ≤ κ²‖d‖²_L2 + U(0)`.
#[derive(Clone, Debug, PartialEq)]
pub struct StorageBound {
    pub kappa: f64,
    pub storage: f64,
}

impl StorageBound {
    /// `√(κ²‖d‖²_L2 + U(0))`.
    pub fn bound(&self, d_l2: f64) -> f64 {
        (self.kappa * self.kappa * d_l2 * d_l2 + self.storage).sqrt()
    }
}

/// The bounds of the certificates `analyse` considers (the optimised one and
/// the thesis' `w_i = q_i/ε` when valid): each holds, so the smallest
/// `bound(‖d‖)` of the list is the one to check against.
pub fn storage_bounds(analysis: &Analysis, u0: &[f64]) -> Vec<StorageBound> {
    let net = &analysis.network;
    let mut certs: Vec<Certificate> = analysis.certificate.iter().cloned().collect();
    certs.push(thesis_certificate(net, analysis.epsilon));
    certs
        .iter()
        .filter_map(|c| {
            let kappa = certificate_kappa(net, c)?;
            let storage = c.w.iter().zip(u0).map(|(w, u)| w * u).sum();
            Some(StorageBound { kappa, storage })
        })
        .collect()
}

/// Everything `visync gains` reports.
#[derive(Clone, Debug, PartialEq)]
pub struct Analysis {
    pub network: Network,
    pub epsilon: f64,
    pub thesis: ThesisForm,
    /// The certified κ: the smallest over the thesis certificate (with q_i)
    /// and the optimised one; `None` if no certificate was found.
    pub kappa: Option<f64>,
    pub certificate: Option<Certificate>,
}

pub fn analyse(net: &Network, epsilon: f64) -> Analysis {
    let thesis = thesis_form(net, epsilon);
    let th_cert = thesis_certificate(net, epsilon);
    let mut best = certificate_kappa(net, &th_cert).map(|k| (k, th_cert));
    if let Some((k, c)) = optimise(net, epsilon) {
        if best.as_ref().is_none_or(|(b, _)| k < *b) {
            best = Some((k, c));
        }
    }
    Analysis {
        network: net.clone(),
        epsilon,
        thesis,
        kappa: best.as_ref().map(|(k, _)| *k),
        certificate: best.map(|(_, c)| c),
    }
}

/// Scale every follower's gains by `s`: the certificate scales exactly
/// (w/s, α, sβ) and κ becomes κ/s (docs/gains.md, synthesis).
pub fn scaled(net: &Network, cert: &Certificate, s: f64) -> (Network, Certificate) {
    let mut n2 = net.clone();
    for n in &mut n2.nodes {
        n.gains.k_c *= s;
        n.gains.k_e *= s;
    }
    let c2 = Certificate {
        w: cert.w.iter().map(|w| w / s).collect(),
        alpha: cert.alpha.clone(),
        beta: cert.beta.iter().map(|b| b * s).collect(),
    };
    (n2, c2)
}

/// Propose gains certifying `target`: the scenario's gains scaled (or, with
/// no certificate at them, `k_c = 1, k_e = 3` scaled). Returns the new
/// network, its certificate and its re-checked κ ≤ target.
pub fn synthesize(net: &Network, epsilon: f64, target: f64) -> Option<(Network, Certificate, f64)> {
    if target.is_nan() || target <= 0.0 {
        return None;
    }
    let start = analyse(net, epsilon);
    let (base, cert, k) = match (start.kappa, start.certificate) {
        (Some(k), Some(c)) => (net.clone(), c, k),
        _ => {
            let mut b = net.clone();
            for n in &mut b.nodes {
                n.gains = Gains { k_c: 1.0, k_e: 3.0 };
            }
            let a = analyse(&b, epsilon);
            (b, a.certificate?, a.kappa?)
        }
    };
    let s = (k / target) * (1.0 + 1e-9);
    let (n2, c2) = scaled(&base, &cert, s);
    let k2 = certificate_kappa(&n2, &c2)?;
    (k2 <= target).then_some((n2, c2, k2))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(kc: &[f64], ke: &[f64], parents: &[Option<usize>], mu: f64, law: Analysed) -> Network {
        Network {
            law,
            nodes: (0..kc.len())
                .map(|i| Node {
                    id: i as u32 + 2,
                    parent: parents[i],
                    gains: Gains {
                        k_c: kc[i],
                        k_e: ke[i],
                    },
                    mu,
                    bias: Vec3::zeros(),
                })
                .collect(),
        }
    }

    #[test]
    fn bias_mu_matches_the_closed_form() {
        let d = Vec3::new(0.0, 0.25, 0.0);
        let x: f64 = 0.25;
        let closed = (2.0 + x * x + x * (x * x + 4.0).sqrt()) / 2.0;
        assert!((bias_mu(&d) - closed).abs() < 1e-12);
        assert!((bias_mu(&Vec3::zeros()) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn q_counts_downstream_leaves() {
        let n = chain(
            &[1.0; 4],
            &[3.0; 4],
            &[None, None, Some(0), Some(0)],
            1.0,
            Analysed::Attitude,
        );
        assert_eq!((n.q(0), n.q(1), n.q(2), n.q(3)), (2, 1, 1, 1));
        assert_eq!(n.classes(1), vec!["V_p", "V_q"]);
    }

    #[test]
    fn scaling_gains_scales_kappa_exactly() {
        let n = chain(
            &[2.73, 4.45, 5.69, 8.38],
            &[3.37, 3.94, 6.65, 7.72],
            &[None, None, Some(0), Some(0)],
            1.0,
            Analysed::Attitude,
        );
        let a = analyse(&n, 0.5);
        let (k, c) = (a.kappa.unwrap(), a.certificate.unwrap());
        let (n2, c2) = scaled(&n, &c, 2.0);
        let k2 = certificate_kappa(&n2, &c2).unwrap();
        assert!((k2 - k / 2.0).abs() < 1e-12 * k);
    }

    #[test]
    fn a_violated_condition_yields_no_certificate() {
        // k_e ≤ ε for the V_p body: b_i ≤ k_e − 1/w_i can still be > 0 for
        // large w, but with k_c = k_e tiny the child's load cannot be carried.
        let n = chain(
            &[50.0, 1.0],
            &[0.01, 0.01],
            &[None, Some(0)],
            1.0,
            Analysed::Attitude,
        );
        let c = thesis_certificate(&n, 0.5);
        assert!(certificate_kappa(&n, &c).is_none());
        assert!(thesis_form(&n, 0.5).kappa_printed.is_none());
    }
}
