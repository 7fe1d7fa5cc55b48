//! Leader motion profiles: piecewise segments, each of the six body-velocity
//! components a constant plus `a sin(w t) + b cos(w t)` terms.

use crate::se3::Vec6;

/// One harmonic term `a sin(w t) + b cos(w t)`.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Harmonic {
    pub a: f64,
    pub b: f64,
    pub w: f64,
}

/// One velocity component.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Signal {
    pub c: f64,
    pub terms: Vec<Harmonic>,
}

impl Signal {
    pub fn constant(c: f64) -> Self {
        Signal { c, terms: vec![] }
    }

    pub fn at(&self, t: f64) -> f64 {
        let mut x = self.c;
        for h in &self.terms {
            x += h.a * (h.w * t).sin() + h.b * (h.w * t).cos();
        }
        x
    }
}

/// A segment active from `start` until the next segment's start.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
pub struct Segment {
    pub start: f64,
    pub velocity: [Signal; 6],
}

/// The leader's body velocity `V_w1(t)`; zero before the first segment.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq, Default)]
pub struct MotionProfile {
    pub segments: Vec<Segment>,
}

impl MotionProfile {
    pub fn constant(v: Vec6) -> Self {
        MotionProfile {
            segments: vec![Segment {
                start: 0.0,
                velocity: std::array::from_fn(|k| Signal::constant(v[k])),
            }],
        }
    }

    pub fn at(&self, t: f64) -> Vec6 {
        match self.segments.iter().rev().find(|s| t >= s.start) {
            Some(seg) => Vec6::from_fn(|k, _| seg.velocity[k].at(t)),
            None => Vec6::zeros(),
        }
    }

    /// Distinct angular frequencies of the harmonic terms (the `w_l` the
    /// linear velocity observer (5.1) is built on).
    pub fn frequencies(&self) -> Vec<f64> {
        let mut ws: Vec<f64> = vec![];
        for s in &self.segments {
            for c in &s.velocity {
                for h in &c.terms {
                    if !ws.contains(&h.w) {
                        ws.push(h.w);
                    }
                }
            }
        }
        ws
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_switch_at_their_start_times() {
        let mk = |start: f64, wy: f64| Segment {
            start,
            velocity: std::array::from_fn(|k| Signal::constant(if k == 4 { wy } else { 0.0 })),
        };
        let p = MotionProfile {
            segments: vec![mk(0.0, 0.1), mk(5.0, -0.1), mk(10.0, 0.0)],
        };
        assert_eq!(p.at(4.999)[4], 0.1);
        assert_eq!(p.at(5.0)[4], -0.1);
        assert_eq!(p.at(12.0)[4], 0.0);
    }

    #[test]
    fn harmonic_terms_evaluate() {
        let s = Signal {
            c: 0.1,
            terms: vec![Harmonic {
                a: 0.1,
                b: 0.5,
                w: 2.0,
            }],
        };
        let t = 0.7;
        assert!((s.at(t) - (0.1 + 0.1 * (2.0 * t).sin() + 0.5 * (2.0 * t).cos())).abs() < 1e-15);
    }
}
