//! visync-core: the pure control core of visync.
//!
//! Passivity-based visual feedback pose synchronisation (Ibuki, 2013): SE(3)
//! toolkit, camera models, error reconstruction, visual motion observers,
//! synchronisation laws, and the sampled-data simulator whose single step
//! function every front end (in-process, distributed agents, FMU) runs.
//! No I/O, no async, no global state.

pub mod aggregate;
pub mod camera;
pub mod dynamics;
pub mod events;
pub mod exact_sum;
pub mod features;
pub mod gains;
pub mod ids;
pub mod lanes;
pub mod law;
pub mod linearised;
pub mod metrics;
pub mod motion;
pub mod noise;
pub mod numbering;
pub mod plant;
pub mod pool;
pub mod potentials;
pub mod reconstruction;
pub mod scenario;
pub mod se3;
pub mod sim;
pub mod strict;
pub mod summary;
pub mod tree;
pub mod velocity_observer;
pub mod visibility;

pub use scenario::{Model, ScenarioError};
pub use sim::{SimError, Simulation};
pub use summary::Summary;
