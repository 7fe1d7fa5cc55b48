//! The generic FMI 2.0 Co-Simulation layer: one instance's state machine
//! (with the standard's allowed-call set per function), variable access
//! checked against the variable table, FMU states, logging. Safe Rust; the
//! C entry points in [`crate::api`] only translate pointers.

use crate::model::DynModel;
use crate::vars::{Causality, Table, VarType};
use crate::xml::LOG_CATEGORIES;
use serde::{Deserialize, Serialize};
use sha2::Digest;
use std::ffi::CString;

/// Instance states of FMI 2.0 CS (§4.2.4); `stepInProgress`/`stepCanceled`
/// never occur (no asynchronous steps).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Fsm {
    Instantiated,
    InitializationMode,
    StepComplete,
    StepFailed,
    Terminated,
    Error,
}

impl Fsm {
    const fn bit(self) -> u8 {
        1 << self as u8
    }
}

/// Allowed-state sets of the standard's calling sequence table.
pub mod allowed {
    use super::Fsm::*;
    pub const ANY: u8 = 0xff;
    pub const DEBUG_LOGGING: u8 = Instantiated.bit()
        | InitializationMode.bit()
        | StepComplete.bit()
        | StepFailed.bit()
        | Terminated.bit()
        | Error.bit();
    pub const FREE_RESET: u8 = DEBUG_LOGGING;
    pub const SETUP: u8 = Instantiated.bit();
    pub const ENTER_INIT: u8 = Instantiated.bit();
    pub const EXIT_INIT: u8 = InitializationMode.bit();
    pub const TERMINATE: u8 = StepComplete.bit() | StepFailed.bit();
    pub const GET: u8 = InitializationMode.bit()
        | StepComplete.bit()
        | StepFailed.bit()
        | Terminated.bit()
        | Error.bit();
    pub const SET: u8 = Instantiated.bit() | InitializationMode.bit() | StepComplete.bit();
    pub const FMU_STATE: u8 = DEBUG_LOGGING;
    pub const DO_STEP: u8 = StepComplete.bit();
    pub const STATUS: u8 = StepComplete.bit() | StepFailed.bit() | Terminated.bit();
    pub const INPUT_DERIVATIVES: u8 =
        Instantiated.bit() | InitializationMode.bit() | StepComplete.bit();
    pub const OUTPUT_DERIVATIVES: u8 =
        StepComplete.bit() | StepFailed.bit() | Terminated.bit() | Error.bit();
}

pub fn is_allowed(state: Fsm, set: u8) -> bool {
    state.bit() & set != 0
}

/// Why a call failed.
#[derive(Debug)]
pub enum Fail {
    /// `fmi2Error`; the call was rejected before it changed anything, the
    /// instance keeps its state (illegal sequence, bad argument or value).
    Rejected(String),
    /// `fmi2Error`; a computation failed: the instance enters `Error`
    /// (recover with `fmi2Reset` or `fmi2SetFMUstate`).
    Failed(String),
    /// `fmi2Discard`: a value or step was not accepted; still usable.
    Discard(String),
    /// `fmi2Discard`: the model cannot go on (a network diverged): the
    /// instance enters StepFailed and reports fmi2Terminated.
    Stopped(String),
}

pub type Res<T = ()> = Result<T, Fail>;

fn rejected<T>(m: impl Into<String>) -> Res<T> {
    Err(Fail::Rejected(m.into()))
}

/// Everything `fmi2GetFMUstate` captures (and `fmi2Reset` restores from the
/// instantiation-time copy).
#[derive(Clone)]
pub struct Snapshot {
    pub fsm: Fsm,
    pub time: f64,
    pub vals: Vec<f64>,
    pub model: Box<dyn DynModel>,
    pub terminated: bool,
}

/// The layer's part of a serialised snapshot (the model's bytes follow).
#[derive(Serialize, Deserialize)]
struct SnapshotHead {
    fsm: Fsm,
    time: f64,
    vals: Vec<f64>,
    terminated: bool,
    model: Vec<u8>,
}

/// Message sink: the environment's logger callback, wrapped by the API.
pub trait Log {
    fn log(&self, status: Status, category: &str, message: &str);
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    Ok,
    Warning,
    Discard,
    Error,
}

/// Magic at the head of a serialised state, then its format version
/// (5: the controller's avoidance boxed, its observer velocity derived,
/// its slices boxed and `planar` among its observers, the metric record
/// without `Option`s; 4: the metrics keep each edge's latest error as `(sin θ, cos θ)`
/// before its `atan2`; 3: the core's structs lay out what a step reads
/// first, the plant's Newton–Euler state boxed; an older state is
/// refused, not misread).
const STATE_MAGIC: &[u8; 8] = b"VSYNCFMS";
const STATE_VERSION: u32 = 5;
/// Bytes of the SHA-256 that closes a serialised state.
const STATE_CHECKSUM: usize = 32;

pub struct Instance {
    pub name: CString,
    pub guid: String,
    pub table: Table,
    pub logging_on: bool,
    pub categories: [bool; LOG_CATEGORIES.len()],
    pub s: Snapshot,
    initial: Snapshot,
    /// `stopTime` of `fmi2SetupExperiment` when defined: no step beyond it.
    stop_time: Option<f64>,
    /// Outputs are a pure function of the state: computed when read, not
    /// on every step (keeps `fmi2DoStep` at the cost of the core's step).
    outputs_stale: bool,
}

impl Instance {
    /// `fmi2Instantiate` after the pointer checks. `resources` is the
    /// resource directory (network FMUs read their scenario there).
    pub fn new(
        name: CString,
        guid: &str,
        resources: Option<std::path::PathBuf>,
        logging_on: bool,
    ) -> Result<Instance, String> {
        let crate::model::Opened { table, model } = crate::model::open(guid, resources.as_deref())?;
        let vals = table.start_values();
        let s = Snapshot {
            fsm: Fsm::Instantiated,
            time: 0.0,
            vals,
            model,
            terminated: false,
        };
        let mut inst = Instance {
            name,
            guid: guid.to_string(),
            table,
            logging_on,
            categories: [true; LOG_CATEGORIES.len()],
            initial: s.clone(),
            s,
            stop_time: None,
            outputs_stale: true,
        };
        inst.refresh_outputs();
        inst.initial = inst.s.clone();
        Ok(inst)
    }

    /// Whether a message of this category passes the debug-logging filter.
    /// Errors and discards are always reported.
    pub fn wants(&self, category: &str) -> bool {
        match LOG_CATEGORIES.iter().position(|(c, _)| *c == category) {
            Some(i) if i == 2 || i == 3 => true,
            Some(i) => self.logging_on && self.categories[i],
            None => self.logging_on,
        }
    }

    pub fn set_debug_logging(&mut self, on: bool, categories: &[String]) -> Res {
        let mut idx = vec![];
        for c in categories {
            match LOG_CATEGORIES.iter().position(|(n, _)| n == c) {
                Some(i) => idx.push(i),
                None => {
                    return rejected(format!(
                        "unknown log category '{c}' (known: {})",
                        LOG_CATEGORIES
                            .iter()
                            .map(|(n, _)| *n)
                            .collect::<Vec<_>>()
                            .join(", ")
                    ))
                }
            }
        }
        self.logging_on = on;
        if idx.is_empty() {
            self.categories = [on; LOG_CATEGORIES.len()];
        } else {
            for i in idx {
                self.categories[i] = on;
            }
        }
        Ok(())
    }

    fn refresh_outputs(&mut self) {
        self.outputs_stale = false;
        let s = &mut self.s;
        s.model.outputs(&mut s.vals);
    }

    pub fn setup_experiment(&mut self, start: f64, stop: Option<f64>) -> Res {
        if !start.is_finite() {
            return rejected(format!("startTime = {start}: must be finite"));
        }
        if let Some(stop) = stop {
            if !(stop.is_finite() && stop >= start) {
                return rejected(format!(
                    "stopTime = {stop}: must be finite and not before startTime = {start}"
                ));
            }
        }
        self.s.model.setup(start)?;
        self.s.time = start;
        self.stop_time = stop;
        Ok(())
    }

    pub fn enter_initialization_mode(&mut self) -> Res {
        self.s.fsm = Fsm::InitializationMode;
        Ok(())
    }

    pub fn exit_initialization_mode(&mut self) -> Res {
        let s = &mut self.s;
        s.model.initialize(&s.vals)?;
        self.refresh_outputs();
        self.s.fsm = Fsm::StepComplete;
        Ok(())
    }

    pub fn terminate(&mut self) -> Res {
        self.s.fsm = Fsm::Terminated;
        Ok(())
    }

    pub fn reset(&mut self) -> Res {
        self.s = self.initial.clone();
        self.stop_time = None;
        self.outputs_stale = true;
        Ok(())
    }

    fn check_vr(&self, vr: u32, ty: VarType) -> Res<usize> {
        match self.table.vars.get(vr as usize) {
            None => rejected(format!(
                "unknown value reference {vr} (this FMU has 0..{})",
                self.table.vars.len()
            )),
            Some(v) if v.ty != ty => rejected(format!(
                "value reference {vr} ({}) is a {}, not a {}",
                v.name,
                v.ty.xml(),
                ty.xml()
            )),
            Some(_) => Ok(vr as usize),
        }
    }

    pub fn get(&mut self, vrs: &[u32], ty: VarType, out: &mut [f64]) -> Res {
        if self.outputs_stale || self.s.fsm == Fsm::InitializationMode {
            self.refresh_outputs();
        }
        for (k, &vr) in vrs.iter().enumerate() {
            let i = self.check_vr(vr, ty)?;
            out[k] = self.s.vals[i];
        }
        Ok(())
    }

    /// Set values: all are checked before any is applied (a rejected call
    /// changes nothing).
    pub fn set(&mut self, vrs: &[u32], ty: VarType, values: &[f64]) -> Res {
        let fsm = self.s.fsm;
        for (&vr, &x) in vrs.iter().zip(values) {
            let i = self.check_vr(vr, ty)?;
            let v = &self.table.vars[i];
            match v.causality {
                Causality::Output => {
                    return rejected(format!("{} is an output: it cannot be set", v.name))
                }
                Causality::Parameter if fsm == Fsm::StepComplete => {
                    return rejected(format!(
                    "{} is a fixed parameter: it can be set only before fmi2ExitInitializationMode",
                    v.name
                ))
                }
                _ => {}
            }
            if let Err(m) = v.check(x) {
                return Err(if v.causality == Causality::Input && !x.is_finite() {
                    Fail::Discard(format!("{m}; the input keeps its previous value"))
                } else {
                    Fail::Rejected(m)
                });
            }
        }
        for (&vr, &x) in vrs.iter().zip(values) {
            self.s.vals[vr as usize] = x;
        }
        // Network outputs depend on the inputs (direct feed-through of the
        // fault inputs into the step they preview).
        self.outputs_stale = true;
        Ok(())
    }

    /// `fmi2DoStep(t, h)`: the layer checks the time and the stop time, the
    /// model takes the step.
    pub fn do_step(&mut self, t: f64, h: f64) -> Res {
        if !(t.is_finite() && h > 0.0 && (t + h).is_finite()) {
            return rejected(format!(
                "currentCommunicationPoint = {t}, communicationStepSize = {h}: need finite t, h > 0 and a finite t + h"
            ));
        }
        let now = self.s.time;
        if (t - now).abs() > 1e-9 * now.abs().max(1.0) {
            return rejected(format!(
                "currentCommunicationPoint = {t}, but the FMU is at t = {now}"
            ));
        }
        if let Some(stop) = self.stop_time {
            if t + h - stop > 1e-9 * stop.abs().max(1.0) {
                return rejected(format!(
                    "communicationStepSize = {h} from t = {t} goes beyond stopTime = {stop} of fmi2SetupExperiment"
                ));
            }
        }
        self.outputs_stale = true;
        let s = &mut self.s;
        let r = s.model.step(&s.vals, t, h);
        match r {
            Ok(()) => {
                s.time = s.model.time().unwrap_or(t + h);
                Ok(())
            }
            Err(Fail::Stopped(m)) => {
                s.time = s.model.time().unwrap_or(t);
                s.fsm = Fsm::StepFailed;
                s.terminated = true;
                Err(Fail::Stopped(m))
            }
            Err(f) => Err(f),
        }
    }

    pub fn snapshot(&self) -> Snapshot {
        self.s.clone()
    }

    pub fn restore(&mut self, s: &Snapshot) -> Res {
        // The registry gives each instance its own states; a state of
        // another instance of the same FMU has the same shape.
        if s.vals.len() != self.s.vals.len() {
            return rejected("the FMU state belongs to another FMU");
        }
        self.s = s.clone();
        self.outputs_stale = true;
        Ok(())
    }

    /// Serialised state: magic, format version, GUID, the snapshot's
    /// length and the snapshot (postcard: f64 as their 8 bytes, so a round
    /// trip is exact), closed by the SHA-256 of everything before it.
    pub fn serialize(&self, s: &Snapshot) -> Res<Vec<u8>> {
        let mut out = STATE_MAGIC.to_vec();
        out.extend_from_slice(&STATE_VERSION.to_le_bytes());
        let g = self.guid.as_bytes();
        out.extend_from_slice(&(g.len() as u32).to_le_bytes());
        out.extend_from_slice(g);
        let fail = |e: String| Fail::Rejected(format!("serialise: {e}"));
        let head = SnapshotHead {
            fsm: s.fsm,
            time: s.time,
            vals: s.vals.clone(),
            terminated: s.terminated,
            model: s.model.encode().map_err(fail)?,
        };
        let body = postcard::to_stdvec(&head).map_err(|e| fail(e.to_string()))?;
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(&body);
        let sum = sha2::Sha256::digest(&out);
        out.extend_from_slice(&sum);
        Ok(out)
    }

    /// The inverse of [`Instance::serialize`]: every field is checked, so a
    /// truncated, extended or altered state is refused, never half-read.
    pub fn deserialize(&self, bytes: &[u8]) -> Res<Snapshot> {
        let bad = |m: &str| Fail::Rejected(format!("not a serialised state of this FMU: {m}"));
        let mut r = Reader(bytes);
        if r.take(8).ok_or_else(|| bad("too short"))? != STATE_MAGIC {
            return Err(bad("bad magic"));
        }
        let version = r.u32().ok_or_else(|| bad("too short"))?;
        if version != STATE_VERSION {
            return Err(bad(&format!(
                "format version {version} (this FMU writes {STATE_VERSION})"
            )));
        }
        let n = r.u32().ok_or_else(|| bad("too short"))? as usize;
        let g = r.take(n).ok_or_else(|| bad("truncated GUID"))?;
        if g != self.guid.as_bytes() {
            return Err(bad(&format!(
                "GUID {} (this FMU: {})",
                String::from_utf8_lossy(&g[..g.len().min(80)]),
                self.guid
            )));
        }
        let len = r.u64().ok_or_else(|| bad("too short"))?;
        let expect = ((bytes.len() - r.0.len()) as u64)
            .checked_add(len)
            .and_then(|n| n.checked_add(STATE_CHECKSUM as u64));
        if expect != Some(bytes.len() as u64) {
            return Err(bad(&format!(
                "{} bytes, the header announces a snapshot of {len}",
                bytes.len()
            )));
        }
        let (signed, sum) = bytes.split_at(bytes.len() - STATE_CHECKSUM);
        if sha2::Sha256::digest(signed).as_slice() != sum {
            return Err(bad("checksum mismatch (the state was altered)"));
        }
        let body = &signed[signed.len() - len as usize..];
        let (h, rest): (SnapshotHead, _) =
            postcard::take_from_bytes(body).map_err(|e| bad(&format!("{e}")))?;
        if !rest.is_empty() {
            return Err(bad("trailing bytes in the snapshot"));
        }
        if h.vals.len() != self.s.vals.len() {
            return Err(bad("another model"));
        }
        let model = self
            .s
            .model
            .decode(&h.model)
            .map_err(|e| bad(&format!("model state: {e}")))?;
        Ok(Snapshot {
            fsm: h.fsm,
            time: h.time,
            vals: h.vals,
            model,
            terminated: h.terminated,
        })
    }
}

/// A cursor over a serialised state.
struct Reader<'a>(&'a [u8]);

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.0.len() < n {
            return None;
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Some(a)
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
}
