//! Plants: the true rigid-body motion. Only the simulator (the "physics")
//! holds plants; controllers never see them.

use crate::dynamics::Dynamics;
use crate::se3::{exp_se3, Pose, Vec6};

/// A rigid body: kinematic `ġ = g V̂` (2.2), or Newton–Euler (5.12) whose
/// input is the wrench `F` and whose state includes the body velocity.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
pub struct Plant {
    pose: Pose,
    /// Boxed: 136 bytes a kinematic body (most of them) would carry through
    /// every step's pass over the plants (BENCHMARKS.md, session 8).
    dynamics: Option<Box<(Dynamics, Vec6)>>,
}

impl Plant {
    /// Kinematic plant: [`Plant::advance`] takes the body velocity.
    pub fn new(pose: Pose) -> Self {
        Plant {
            pose,
            dynamics: None,
        }
    }

    /// Newton–Euler plant with initial body velocity `v`:
    /// [`Plant::advance`] takes the wrench `F = [f; τ]`.
    pub fn newton_euler(pose: Pose, dynamics: Dynamics, v: Vec6) -> Self {
        Plant {
            pose,
            dynamics: Some(Box::new((dynamics, v))),
        }
    }

    /// Heap bytes of its Newton–Euler state (0 for a kinematic plant).
    pub fn heap_bytes(&self) -> usize {
        self.dynamics
            .as_ref()
            .map_or(0, |_| std::mem::size_of::<(Dynamics, Vec6)>())
    }

    pub fn pose(&self) -> &Pose {
        &self.pose
    }

    /// Body velocity of a Newton–Euler plant (the body's proprioceptive
    /// measurement); `None` for kinematic plants.
    pub fn velocity(&self) -> Option<Vec6> {
        self.dynamics.as_ref().map(|dv| dv.1)
    }

    /// The same body (its mass and inertia, if any) in another state: pose
    /// and, for a Newton–Euler plant, body velocity (`None` keeps it). A
    /// restarted agent process gets its body's physical state back this way.
    pub fn with_state(&self, pose: Pose, velocity: Option<Vec6>) -> Plant {
        Plant {
            pose,
            dynamics: self
                .dynamics
                .as_ref()
                .map(|dv| Box::new((dv.0, velocity.unwrap_or(dv.1)))),
        }
    }

    /// design.md §5 step 4. Kinematic: `g(k+1) = g(k) exp(h V)^`. Newton–Euler:
    /// `g(k+1) = g(k) exp(h V(k))^` (the velocity the observers used, held
    /// over the step), then `V(k+1) = V(k) + h M⁻¹ (F − C(ω(k)) V(k))`.
    pub fn advance(&mut self, input: &Vec6, h: f64) {
        let xi = self.begin_advance(input, h);
        self.pose = self.pose.compose(&exp_se3(&xi));
    }

    /// [`Self::advance`] with the pose updated outside, in lane groups
    /// ([`crate::lanes::MotionBatch`], bit-identical): steps a Newton–Euler
    /// velocity and returns the twist `ξ` of `g(k+1) = g(k) exp(ξ)^`
    /// (`h V` or `h V(k)`), for [`Self::set_pose`].
    pub fn begin_advance(&mut self, input: &Vec6, h: f64) -> Vec6 {
        match self.dynamics.as_deref_mut() {
            None => input * h,
            Some((d, v)) => {
                let xi = *v * h;
                *v = d.velocity_step(v, input, h);
                xi
            }
        }
    }

    /// The pose advanced outside (see [`Self::begin_advance`]).
    pub fn set_pose(&mut self, g: Pose) {
        self.pose = g;
    }
}
