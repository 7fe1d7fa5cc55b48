//! What the generic FMI layer needs from a model, and the registry that
//! maps a GUID to one. A new model is one file: its variable table, a type
//! implementing [`FmuModel`], and a [`Kind`] entry in [`REGISTRY`].

use crate::instance::{Fail, Res};
use crate::vars::Table;
use serde::{de::DeserializeOwned, Serialize};
use std::path::Path;

/// One FMU model over the core. Values live in the layer's `vals` (indexed
/// by value reference, see [`crate::vars`]); the model reads its
/// parameters and inputs there and writes its outputs there.
pub trait FmuModel: Clone + Serialize + DeserializeOwned + Send + Sync + 'static {
    /// `fmi2SetupExperiment`: refuse a start time the model cannot take.
    fn setup(&mut self, _start: f64) -> Res {
        Ok(())
    }
    /// `fmi2ExitInitializationMode`: read and validate the parameters.
    fn initialize(&mut self, _vals: &[f64]) -> Res {
        Ok(())
    }
    /// The outputs at the current communication point (the layer calls it
    /// lazily, when outputs are read after a step or a set).
    fn outputs(&mut self, vals: &mut [f64]);
    /// `fmi2DoStep(t, h)` with the inputs in `vals`. `Fail::Discard`: the
    /// step was not taken and the model kept its state; `Fail::Stopped`:
    /// the model cannot go on (terminated).
    fn step(&mut self, vals: &[f64], t: f64, h: f64) -> Res;
    /// The model's own time after a step, when it keeps one (else t + h).
    fn time(&self) -> Option<f64> {
        None
    }
}

/// The object-safe face of an [`FmuModel`], so the layer names no model.
pub trait DynModel: Send + Sync {
    fn clone_box(&self) -> Box<dyn DynModel>;
    /// The model's state as bytes (postcard: f64 as their 8 bytes).
    fn encode(&self) -> Result<Vec<u8>, String>;
    /// A model of the same type from [`DynModel::encode`]'s bytes.
    fn decode(&self, bytes: &[u8]) -> Result<Box<dyn DynModel>, String>;
    fn setup(&mut self, start: f64) -> Res;
    fn initialize(&mut self, vals: &[f64]) -> Res;
    fn outputs(&mut self, vals: &mut [f64]);
    fn step(&mut self, vals: &[f64], t: f64, h: f64) -> Res;
    fn time(&self) -> Option<f64>;
}

impl<M: FmuModel> DynModel for M {
    fn clone_box(&self) -> Box<dyn DynModel> {
        Box::new(self.clone())
    }
    fn encode(&self) -> Result<Vec<u8>, String> {
        postcard::to_stdvec(self).map_err(|e| e.to_string())
    }
    fn decode(&self, bytes: &[u8]) -> Result<Box<dyn DynModel>, String> {
        let (m, rest): (M, _) = postcard::take_from_bytes(bytes).map_err(|e| e.to_string())?;
        if !rest.is_empty() {
            return Err(format!("{} trailing bytes", rest.len()));
        }
        Ok(Box::new(m))
    }
    fn setup(&mut self, start: f64) -> Res {
        FmuModel::setup(self, start)
    }
    fn initialize(&mut self, vals: &[f64]) -> Res {
        FmuModel::initialize(self, vals)
    }
    fn outputs(&mut self, vals: &mut [f64]) {
        FmuModel::outputs(self, vals)
    }
    fn step(&mut self, vals: &[f64], t: f64, h: f64) -> Res {
        FmuModel::step(self, vals, t, h)
    }
    fn time(&self) -> Option<f64> {
        FmuModel::time(self)
    }
}

impl Clone for Box<dyn DynModel> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

/// A model ready to instantiate: its variable table and initial state.
pub struct Opened {
    pub table: Table,
    pub model: Box<dyn DynModel>,
}

/// How a kind opens a GUID. `None`: this GUID (with these resources) is
/// not this kind's; `Some(Err)`: it is, but cannot be opened (the message
/// says why).
pub type OpenFn = fn(guid: &str, resources: Option<&Path>) -> Option<Result<Opened, String>>;

/// One entry of the registry.
pub struct Kind {
    pub name: &'static str,
    pub open: OpenFn,
}

/// Every model this library exports. Kinds that read resources come after
/// the agent, which needs none; the body kind is told from the network
/// kind by its `resources/body.txt`.
pub const REGISTRY: &[Kind] = &[crate::agent::KIND, crate::body::KIND, crate::network::KIND];

/// `fmi2Instantiate`'s model lookup: the first kind that claims the GUID.
pub fn open(guid: &str, resources: Option<&Path>) -> Result<Opened, String> {
    for k in REGISTRY {
        if let Some(r) = (k.open)(guid, resources) {
            return r.map_err(|m| format!("{} FMU: {m}", k.name));
        }
    }
    Err(format!(
        "GUID {guid} is not VisyncAgent's ({}) and no resource location with a scenario was given (models: {})",
        crate::agent_description().1,
        REGISTRY.iter().map(|k| k.name).collect::<Vec<_>>().join(", ")
    ))
}

/// Read a scenario resource (network and body FMUs).
pub fn read_scenario(dir: &Path) -> Result<visync_core::Model, String> {
    let path = dir.join(crate::network::SCENARIO_RESOURCE);
    // A master may hand us a tampered resource directory: the same checks
    // as `visync run` (regular file, size cap, UTF-8).
    let text = visync_files::read_text(&path).map_err(|e| format!("embedded scenario: {e}"))?;
    visync_core::Model::from_toml(&text, &path.display().to_string())
        .map_err(|e| format!("embedded scenario: {e}"))
}

/// `Fail::Rejected` with a message.
pub fn rejected<T>(m: impl Into<String>) -> Res<T> {
    Err(Fail::Rejected(m.into()))
}
