//! visync-fmu: FMI 2.0 Co-Simulation export of the visync control core.
//!
//! Structured like the Modelica Reference FMUs: one generic FMI layer
//! ([`instance`]: state machine, variable access, FMU states, logging; and
//! [`api`]: the C entry points) and one small adapter per model over the
//! core ([`agent`]: `VisyncAgent`, one body's observer and law; [`network`]:
//! a scenario's whole closed loop). The variable tables ([`vars`]) are the
//! single source of `modelDescription.xml` ([`xml`]) and of the runtime
//! checks. The C types come from `fmi-sys`.

pub mod agent;
#[cfg(feature = "ffi")]
pub mod api;
pub mod instance;
pub mod network;
pub mod package;
pub mod vars;
pub mod xml;

pub use instance::{agent_description, network_description};
