//! Plants: the true rigid-body motion. Only the simulator (the "physics")
//! holds plants; controllers never see them.

use crate::se3::{exp_se3, Pose, Vec6};

/// Kinematic rigid body `ġ = g V̂` (2.2), integrated exactly over a step
/// with the input held (SPEC §5 step 4).
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plant {
    pose: Pose,
}

impl Plant {
    pub fn new(pose: Pose) -> Self {
        Plant { pose }
    }

    pub fn pose(&self) -> &Pose {
        &self.pose
    }

    /// `g(k+1) = g(k) exp(h V)^`.
    pub fn advance(&mut self, body_velocity: &Vec6, h: f64) {
        self.pose = self.pose.compose(&exp_se3(&(body_velocity * h)));
    }
}
