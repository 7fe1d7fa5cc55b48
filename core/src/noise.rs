//! Pixel noise that every front end reproduces without shared state: a
//! counter-based generator keyed by (seed, step, observer, target, component),
//! so an agent process can add exactly the noise `visync run` adds.

/// SplitMix64 finaliser: a bijective 64-bit mixer.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn key(seed: u64, step: u64, observer: u32, target: u32, component: u32) -> u64 {
    let mut h = mix(seed);
    h = mix(h ^ step);
    h = mix(h ^ ((observer as u64) << 32 | target as u64));
    mix(h ^ component as u64)
}

/// Uniform in (0, 1].
fn unit(bits: u64) -> f64 {
    ((bits >> 11) + 1) as f64 / (1u64 << 53) as f64
}

/// A standard normal sample for one image component (Box–Muller).
pub fn gaussian(seed: u64, step: u64, observer: u32, target: u32, component: u32) -> f64 {
    let k = key(seed, step, observer, target, component);
    let u1 = unit(k);
    let u2 = unit(mix(k));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_are_standard_normal_and_reproducible() {
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|k| gaussian(7, k, 2, 1, 3)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
        assert_eq!(gaussian(7, 5, 2, 1, 3), gaussian(7, 5, 2, 1, 3));
        assert_ne!(gaussian(7, 5, 2, 1, 3), gaussian(8, 5, 2, 1, 3));
        assert_ne!(gaussian(7, 5, 2, 1, 3), gaussian(7, 5, 1, 2, 3));
    }
}
