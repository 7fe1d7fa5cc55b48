//! visync-fmu: FMI 2.0 Co-Simulation export of the visync control core.
//!
//! Structured like the Modelica Reference FMUs: one generic FMI layer
//! ([`instance`]: state machine, variable access, FMU states, logging;
//! [`api`]: the C entry points; [`model`]: the [`model::FmuModel`] trait and
//! the registry GUID → model) and one file per model over the core
//! ([`agent`]: `VisyncAgent`, one body's observer and law; [`network`]: a
//! scenario's whole closed loop; [`body`]: one body of a scenario, wired to
//! the others by the visibility graph). The variable tables ([`vars`]) are
//! the single source of `modelDescription.xml` ([`xml`]) and of the
//! runtime checks. The C types come from `fmi-sys`, for the exporter and the importer
//! ([`import`], feature `import`) alike.

pub mod agent;
#[cfg(feature = "ffi")]
pub mod api;
pub mod body;
#[cfg(feature = "import")]
pub mod import;
pub mod instance;
pub mod model;
pub mod network;
pub mod package;
pub mod ssp;
pub mod vars;
pub mod xml;

pub use agent::description as agent_description;
pub use network::description as network_description;
