//! The visync coordinator as a library: each subcommand of the `visync`
//! binary lives in its own module and only wires the pure core
//! (`visync-core`) to files, terminals and processes.

pub mod bench;
pub mod campaign;
pub mod cancel;
pub mod faults;
pub mod fmu;
#[cfg(test)]
mod fuzz;
pub mod gains;
pub use visync_files as input;
pub mod plots;
pub mod record;
pub mod router;
pub mod run;
pub mod secure;
pub mod spawn;
pub mod spawn_faults;
pub mod spawn_losses;
