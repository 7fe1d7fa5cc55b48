//! The closed loop of the attitude (3.1) / pose (4.1) law linearised at
//! synchronisation, and its H∞ norm: a lower bound on every valid L2 gain κ.
//!
//! Per follower i (parent j, docs/gains.md §7) with `a_i = sk(R̄_ij)∨`
//! (attitude, m = 3) or `a_i = e_c` (pose, m = 6) and `e_i` the rotation
//! part (attitude) or all of `e_e` (pose), from `ġ_c = −(Ad(g_d⁻¹) V_wi)^ g_c
//! + g_c û` and `ġ_e = g_e V̂_wj − û g_e` at `g_c = g_e = I`:
//!
//! ```text
//! ȧ_i = −(k_ci + k_ei) a_i + k_ei e_i
//! ė_i =  k_ei a_i − k_ei e_i + V_j,   V_j = k_cj M_j a_j  (j a follower), d (j the leader)
//! ```
//!
//! with `M_j = Ad(g_dj)` (pose) or `I` (attitude), disturbance `d = V_w1`
//! (pose) or `ω_w1` (attitude) and output the whole state (the attitude
//! law's `p_e` obeys `ṗ_e = −k_e p_e` and is not excited by d). A valid κ
//! bounds the response to arbitrarily small d from x(0) = 0, where the loop
//! is this linear system, so `κ ≥ ‖G‖∞`. Every value this module reports is
//! σ_max(G(jω)) at some ω, hence ≤ ‖G‖∞ ≤ κ whatever the sweep misses.

use crate::gains::{Analysed, Network};
use crate::se3::hat;
use nalgebra::DMatrix;

/// `ẋ = A x + B d`, output `x` (C = I, D = 0).
#[derive(Clone, Debug, PartialEq)]
pub struct Linearised {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    /// Dimension of the disturbance (3 attitude, 6 pose); each follower has
    /// `2m` states `[a_i; e_i]`, in follower order.
    pub m: usize,
}

/// The H∞ peak: `gain = σ_max(G(jω))` at `omega`, reached by the input
/// direction `dir_re + j dir_im` (unit norm): `d(t) = Re((dir_re + j dir_im) e^{jωt})`.
#[derive(Clone, Debug, PartialEq)]
pub struct Peak {
    pub gain: f64,
    pub omega: f64,
    pub dir_re: Vec<f64>,
    pub dir_im: Vec<f64>,
}

pub fn linearise(net: &Network) -> Linearised {
    let m = match net.law {
        Analysed::Attitude => 3,
        Analysed::Pose => 6,
    };
    let nf = net.nodes.len();
    let n = 2 * m * nf;
    let mut a = DMatrix::zeros(n, n);
    let mut b = DMatrix::zeros(n, m);
    for (i, node) in net.nodes.iter().enumerate() {
        let (kc, ke) = (node.gains.k_c, node.gains.k_e);
        let (ra, re) = (2 * m * i, 2 * m * i + m);
        for k in 0..m {
            a[(ra + k, ra + k)] = -(kc + ke);
            a[(ra + k, re + k)] = ke;
            a[(re + k, ra + k)] = ke;
            a[(re + k, re + k)] = -ke;
        }
        match node.parent {
            None => {
                for k in 0..m {
                    b[(re + k, k)] = 1.0;
                }
            }
            Some(p) => {
                // What i's observer sees of its parent: V_wj = k_cj Ad(g_dj) e_cj (4.1a).
                let pn = &net.nodes[p];
                let mut mj = DMatrix::<f64>::identity(m, m);
                if m == 6 {
                    mj.view_mut((0, 3), (3, 3)).copy_from(&hat(&pn.bias));
                }
                let cp = 2 * m * p;
                a.view_mut((re, cp), (m, m)).copy_from(&(mj * pn.gains.k_c));
            }
        }
    }
    Linearised { a, b, m }
}

impl Linearised {
    pub fn states(&self) -> usize {
        self.a.nrows()
    }

    /// `σ_max(G(jω))` and its right singular vector (re, im), unit norm.
    /// Solved in real arithmetic: `(jω − A)(X_r + jX_i) = B`.
    pub fn gain_at(&self, omega: f64) -> Option<(f64, Vec<f64>, Vec<f64>)> {
        let n = self.states();
        let m = self.m;
        let mut big = DMatrix::zeros(2 * n, 2 * n);
        big.view_mut((0, 0), (n, n)).copy_from(&(-&self.a));
        big.view_mut((n, n), (n, n)).copy_from(&(-&self.a));
        for k in 0..n {
            big[(k, n + k)] = -omega;
            big[(n + k, k)] = omega;
        }
        let mut rhs = DMatrix::zeros(2 * n, m);
        rhs.view_mut((0, 0), (n, m)).copy_from(&self.b);
        let x = big.lu().solve(&rhs)?;
        let xr = x.rows(0, n);
        let xi = x.rows(n, n);
        // GᴴG = P + jQ, embedded as the real symmetric [[P, −Q], [Q, P]]
        // (same eigenvalues, each twice).
        let p = xr.transpose() * xr + xi.transpose() * xi;
        let q = xr.transpose() * xi - xi.transpose() * xr;
        let mut s = DMatrix::zeros(2 * m, 2 * m);
        s.view_mut((0, 0), (m, m)).copy_from(&p);
        s.view_mut((m, m), (m, m)).copy_from(&p);
        s.view_mut((0, m), (m, m)).copy_from(&(-&q));
        s.view_mut((m, 0), (m, m)).copy_from(&q);
        let eig = s.symmetric_eigen();
        let (k, lmax) = eig
            .eigenvalues
            .iter()
            .copied()
            .enumerate()
            .max_by(|x, y| x.1.total_cmp(&y.1))?;
        if !lmax.is_finite() {
            return None;
        }
        let v = eig.eigenvectors.column(k);
        let (mut re, mut im): (Vec<f64>, Vec<f64>) = (
            (0..m).map(|r| v[r]).collect(),
            (0..m).map(|r| v[m + r]).collect(),
        );
        if omega == 0.0 {
            // G(0) is real: its eigenvalues are doubled in the embedding and
            // any complex multiple of a real vector comes back; keep a real one.
            let n2 = |x: &[f64]| x.iter().map(|a| a * a).sum::<f64>();
            if n2(&im) > n2(&re) {
                re = im;
            }
            im = vec![0.0; m];
        }
        let norm = re.iter().chain(&im).map(|a| a * a).sum::<f64>().sqrt();
        re.iter_mut().chain(im.iter_mut()).for_each(|a| *a /= norm);
        Some((lmax.max(0.0).sqrt(), re, im))
    }

    /// `‖G‖∞`: a log-spaced sweep (with ω = 0) over six decades around the
    /// gains' time scales, each local maximum refined by golden-section
    /// search in log ω. `None` for an empty network.
    pub fn hinf(&self, gains_scale: (f64, f64)) -> Option<Peak> {
        if self.states() == 0 {
            return None;
        }
        let (lo, hi) = gains_scale;
        let (l0, l1) = ((lo * 1e-3).log10(), (hi * 1e3).log10());
        const N: usize = 300;
        let mut omegas = vec![0.0];
        omegas.extend((0..N).map(|k| 10f64.powf(l0 + (l1 - l0) * k as f64 / (N - 1) as f64)));
        let vals: Vec<f64> = omegas
            .iter()
            .map(|&w| self.gain_at(w).map_or(f64::NEG_INFINITY, |g| g.0))
            .collect();
        let mut best: Option<(f64, f64)> = None;
        let mut consider = |w: f64, g: f64| {
            if g.is_finite() && best.is_none_or(|(bg, _)| g > bg) {
                best = Some((g, w));
            }
        };
        for (k, (&w, &g)) in omegas.iter().zip(&vals).enumerate() {
            consider(w, g);
            let left = if k == 0 {
                f64::NEG_INFINITY
            } else {
                vals[k - 1]
            };
            let right = vals.get(k + 1).copied().unwrap_or(f64::NEG_INFINITY);
            if g >= left && g >= right && k + 1 < omegas.len() {
                let (a, b) = (omegas[k.saturating_sub(1)], omegas[k + 1]);
                let (wg, gg) = self.golden(a, b, k == 0 || a == 0.0);
                consider(wg, gg);
            }
        }
        let (_, omega) = best?;
        let (gain, dir_re, dir_im) = self.gain_at(omega)?;
        Some(Peak {
            gain,
            omega,
            dir_re,
            dir_im,
        })
    }

    /// Golden-section maximisation of σ_max on [a, b] (in log ω unless the
    /// bracket starts at ω = 0). Returns the best (ω, gain) evaluated.
    fn golden(&self, a: f64, b: f64, linear: bool) -> (f64, f64) {
        let to_w = |x: f64| if linear { x } else { x.exp() };
        let (mut lo, mut hi) = if linear { (a, b) } else { (a.ln(), b.ln()) };
        let f = |x: f64| self.gain_at(to_w(x)).map_or(f64::NEG_INFINITY, |g| g.0);
        let r = (5f64.sqrt() - 1.0) / 2.0;
        let mut x1 = hi - r * (hi - lo);
        let mut x2 = lo + r * (hi - lo);
        let (mut f1, mut f2) = (f(x1), f(x2));
        for _ in 0..80 {
            if f1 < f2 {
                lo = x1;
                x1 = x2;
                f1 = f2;
                x2 = lo + r * (hi - lo);
                f2 = f(x2);
            } else {
                hi = x2;
                x2 = x1;
                f2 = f1;
                x1 = hi - r * (hi - lo);
                f1 = f(x1);
            }
            if (hi - lo).abs() < 1e-12 * (1.0 + lo.abs()) {
                break;
            }
        }
        if f1 >= f2 {
            (to_w(x1), f1)
        } else {
            (to_w(x2), f2)
        }
    }

    /// Whether the Hamiltonian `[[A, BBᵀ/γ²], [−CᵀC, −Aᵀ]]` has an
    /// eigenvalue on the imaginary axis: for Hurwitz A that is `γ < ‖G‖∞`
    /// (the bounded-real lemma), an independent check of [`Self::hinf`].
    pub fn hamiltonian_has_imaginary_eigenvalue(&self, gamma: f64) -> bool {
        let n = self.states();
        let mut h = DMatrix::zeros(2 * n, 2 * n);
        h.view_mut((0, 0), (n, n)).copy_from(&self.a);
        h.view_mut((0, n), (n, n))
            .copy_from(&(&self.b * self.b.transpose() / (gamma * gamma)));
        h.view_mut((n, 0), (n, n))
            .copy_from(&(-DMatrix::<f64>::identity(n, n)));
        h.view_mut((n, n), (n, n)).copy_from(&(-self.a.transpose()));
        let scale = h.norm();
        // Bounded QR iterations, deflation at 1e-10 relative (f64::EPSILON
        // does not converge on these ⊗ I_3 spectra); no answer counts as
        // "crossing" (the conservative side for a check that γ is above ‖G‖∞).
        match nalgebra::linalg::Schur::try_new(h, 1e-10, 100_000) {
            Some(schur) => schur
                .complex_eigenvalues()
                .iter()
                .any(|l| l.re.abs() <= 1e-9 * scale),
            None => true,
        }
    }
}

/// The gains' time scales `(min k_c k_e/(k_c + 2k_e), max k_c + 2k_e)`:
/// the slowest and fastest modes of a follower's 2×2 block.
pub fn gains_scale(net: &Network) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi: f64 = 0.0;
    for n in &net.nodes {
        let (kc, ke) = (n.gains.k_c, n.gains.k_e);
        lo = lo.min(kc * ke / (kc + 2.0 * ke));
        hi = hi.max(kc + 2.0 * ke);
    }
    (lo, hi)
}

/// `κ_lower = ‖G‖∞` of the network's linearisation (None: empty network or
/// a non-finite response).
pub fn kappa_lower(net: &Network) -> Option<Peak> {
    if net.nodes.is_empty() {
        return None;
    }
    linearise(net).hinf(gains_scale(net))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_first_order_lag_has_unit_peak_at_dc() {
        // 1/(s + 1): ‖G‖∞ = 1 at ω = 0.
        let l = Linearised {
            a: DMatrix::from_element(1, 1, -1.0),
            b: DMatrix::from_element(1, 1, 1.0),
            m: 1,
        };
        let p = l.hinf((1.0, 1.0)).unwrap();
        assert!((p.gain - 1.0).abs() < 1e-12 && p.omega == 0.0);
        assert!((l.gain_at(1.0).unwrap().0 - 0.5f64.sqrt()).abs() < 1e-12);
        assert!(l.hamiltonian_has_imaginary_eigenvalue(0.99));
        assert!(!l.hamiltonian_has_imaginary_eigenvalue(1.01));
    }

    #[test]
    fn a_resonance_peak_is_found_between_grid_points() {
        // 1/(s² + 2ζs + 1), ζ = 0.05: peak 1/(2ζ√(1−ζ²)) at ω = √(1−2ζ²).
        let z: f64 = 0.05;
        let l = Linearised {
            a: DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -1.0, -2.0 * z]),
            b: DMatrix::from_row_slice(2, 1, &[0.0, 1.0]),
            m: 1,
        };
        // Output is the whole state [y; ẏ]: |G|² = (1 + ω²)/|1 − ω² + 2jζω|².
        let p = l.hinf((1.0, 1.0)).unwrap();
        let g2 = |w: f64| (1.0 + w * w) / ((1.0 - w * w).powi(2) + (2.0 * z * w).powi(2));
        // Brute force on a fine grid never beats the reported peak.
        let brute = (0..200_000)
            .map(|k| g2(0.9 + 0.2 * k as f64 / 200_000.0).sqrt())
            .fold(0.0, f64::max);
        assert!(p.gain >= brute * (1.0 - 1e-10), "{} < {brute}", p.gain);
        assert!((p.gain - g2(p.omega).sqrt()).abs() < 1e-9 * p.gain);
    }
}
