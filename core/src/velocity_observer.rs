//! The leader's linear velocity model (5.1)–(5.2) and its observer (5.3c–d).
//!
//! `v_w1(t) = c + Σ_l a_l sin(w_l t) + b_l cos(w_l t)` with known `w_l` is the
//! output of `ẋ_v = A_v x_v, v = C_v x_v`, `x_v = [z_0; z_1..z_l; ż_1..ż_l]`.
//! The observer `x̄̇_v = A_v x̄_v + B_v u_v`, `B_v = C_vᵀ`, is passive
//! (Lemma 10). With the input held over a step it is integrated exactly:
//! `z_0` is an integrator and every `(z_l, ż_l)` an undamped oscillator.

use crate::se3::Vec3;

/// At most this many distinct frequencies (keeps [`Frequencies`] `Copy`).
pub const MAX_FREQUENCIES: usize = 8;

/// The known angular frequencies `w_l` (rad/s) of (5.1).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)] // FMU state serialisation
pub struct Frequencies {
    w: [f64; MAX_FREQUENCIES],
    len: usize,
}

impl Frequencies {
    /// `None` if there are more than [`MAX_FREQUENCIES`] or one is not positive and finite.
    pub fn new(ws: &[f64]) -> Option<Self> {
        if ws.len() > MAX_FREQUENCIES || ws.iter().any(|w| !(w.is_finite() && *w > 0.0)) {
            return None;
        }
        let mut w = [0.0; MAX_FREQUENCIES];
        w[..ws.len()].copy_from_slice(ws);
        Some(Frequencies { w, len: ws.len() })
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.w[..self.len]
    }
}

/// Observer state `x̄_v` of one body: `z_0`, then `(z_l, ż_l)` per frequency.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)] // FMU state serialisation
pub struct VelocityObserver {
    freqs: Frequencies,
    z0: Vec3,
    z: Vec<Vec3>,
    zdot: Vec<Vec3>,
}

impl VelocityObserver {
    /// `x̄_v(0) = 0`: nothing is known about the leader's velocity.
    pub fn new(freqs: Frequencies) -> Self {
        let l = freqs.as_slice().len();
        VelocityObserver {
            freqs,
            z0: Vec3::zeros(),
            z: vec![Vec3::zeros(); l],
            zdot: vec![Vec3::zeros(); l],
        }
    }

    /// The frequencies `w_l` it was built for.
    pub fn frequencies(&self) -> Frequencies {
        self.freqs
    }

    /// Heap bytes of its state and the heap blocks they are in.
    pub(crate) fn heap_bytes(&self) -> (usize, usize) {
        let b = (self.z.capacity() + self.zdot.capacity()) * std::mem::size_of::<Vec3>();
        (b, usize::from(self.z.capacity() > 0) * 2)
    }

    /// `v̄ = C_v x̄_v = z_0 + Σ_l z_l` (5.2b).
    pub fn estimate(&self) -> Vec3 {
        self.z.iter().fold(self.z0, |s, z| s + z)
    }

    /// One step of `x̄̇_v = A_v x̄_v + B_v u` with `u` held over `h` (exact).
    pub fn advance(&mut self, u: &Vec3, h: f64) {
        self.z0 += u * h;
        for ((z, zd), w) in self
            .z
            .iter_mut()
            .zip(&mut self.zdot)
            .zip(self.freqs.as_slice())
        {
            // ż = ζ + u, ζ̇ = −w² z: Φ = [[c, s/w], [−w s, c]], Γ = [s/w; c − 1].
            let (s, c) = (w * h).sin_cos();
            let z_new = *z * c + *zd * (s / w) + u * (s / w);
            let zd_new = *z * (-w * s) + *zd * c + u * (c - 1.0);
            *z = z_new;
            *zd = zd_new;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_oscillator_keeps_the_lemma_10_storage() {
        // With u = 0, S_v = ½(|z_0|² + Σ |z_l|² + |ż_l|²/w_l²) is conserved.
        let f = Frequencies::new(&[2.0, 0.5]).unwrap();
        let mut o = VelocityObserver::new(f);
        o.z[0] = Vec3::new(1.0, 0.0, 0.0);
        o.zdot[1] = Vec3::new(0.0, 0.3, 0.0);
        let s = |o: &VelocityObserver| {
            o.z0.norm_squared()
                + o.z
                    .iter()
                    .zip(&o.zdot)
                    .zip(f.as_slice())
                    .map(|((z, zd), w)| z.norm_squared() + zd.norm_squared() / (w * w))
                    .sum::<f64>()
        };
        let s0 = s(&o);
        for _ in 0..10_000 {
            o.advance(&Vec3::zeros(), 1e-3);
        }
        assert!((s(&o) - s0).abs() < 1e-12, "{} vs {}", s(&o), s0);
    }

    #[test]
    fn held_input_matches_the_continuous_solution() {
        // z(0) = 0, ż-state 0, u constant: z(t) = u sin(wt)/w.
        let f = Frequencies::new(&[3.0]).unwrap();
        let mut o = VelocityObserver::new(f);
        let u = Vec3::new(0.2, -0.1, 0.5);
        for _ in 0..700 {
            o.advance(&u, 1e-3);
        }
        let t = 0.7;
        let expect = u * (3.0f64 * t).sin() / 3.0;
        assert!((o.z[0] - expect).norm() < 1e-12);
        assert!((o.z0 - u * t).norm() < 1e-12);
    }

    #[test]
    fn rejects_bad_frequencies() {
        assert!(Frequencies::new(&[0.0]).is_none());
        assert!(Frequencies::new(&[1.0; MAX_FREQUENCIES + 1]).is_none());
    }
}
