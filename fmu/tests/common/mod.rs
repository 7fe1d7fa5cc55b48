//! A minimal FMI 2.0 master over this crate's exported C entry points (the
//! code a master reaches through `dlopen`), for the hardening and fuzz tests.
//! Log lines are collected per instance name.

#![allow(dead_code)]

use fmi_sys::fmi2::*;
use std::ffi::CString;
use std::path::Path;
use std::sync::{Mutex, Once};
use visync_fmu::api::*;

pub const OK: fmi2Status = fmi2Status_fmi2OK;
pub const DISCARD: fmi2Status = fmi2Status_fmi2Discard;
pub const ERROR: fmi2Status = fmi2Status_fmi2Error;

/// `(instance name, message)` of every log line (fmi-sys' C logger formats
/// the variadic message and forwards it to the `log` crate).
static LINES: Mutex<Vec<(String, String)>> = Mutex::new(Vec::new());

struct Collect;

impl log::Log for Collect {
    fn enabled(&self, _: &log::Metadata) -> bool {
        true
    }
    fn log(&self, r: &log::Record) {
        let mut l = LINES.lock().unwrap_or_else(|e| e.into_inner());
        // Bounded: a fuzz run logs a lot; keep the recent lines only.
        if l.len() > 100_000 {
            l.drain(..50_000);
        }
        l.push((r.target().to_string(), r.args().to_string()));
    }
    fn flush(&self) {}
}

static INIT: Once = Once::new();

pub fn callbacks() -> fmi2CallbackFunctions {
    INIT.call_once(|| {
        let _ = log::set_logger(&Collect);
        log::set_max_level(log::LevelFilter::Trace);
    });
    fmi2CallbackFunctions {
        logger: Some(fmi_sys::fmi2::logger::callback_logger_handler),
        allocateMemory: None,
        freeMemory: None,
        stepFinished: None,
        componentEnvironment: std::ptr::null_mut(),
    }
}

/// Log lines of instance `name` so far.
pub fn lines(name: &str) -> Vec<String> {
    LINES
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .filter(|(n, _)| n == name)
        .map(|(_, m)| m.clone())
        .collect()
}

pub fn ch4_text() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/ch4_pose.toml"))
        .expect("scenario")
}

/// A resource directory holding `scenario.toml` for network FMUs.
pub fn network_resources(text: &str) -> (tempfile::TempDir, String) {
    let dir = tempfile::tempdir().expect("tmp");
    std::fs::write(
        dir.path().join(visync_fmu::network::SCENARIO_RESOURCE),
        text,
    )
    .expect("write");
    let uri = format!("file://{}", dir.path().display());
    (dir, uri)
}

/// `fmi2Instantiate` with a GUID and an optional resource location.
pub fn instantiate(name: &str, guid: &str, resources: Option<&str>) -> fmi2Component {
    let cb = Box::leak(Box::new(callbacks()));
    let (n, g) = (CString::new(name).unwrap(), CString::new(guid).unwrap());
    let r = resources.map(|r| CString::new(r).unwrap());
    unsafe {
        fmi2Instantiate(
            n.as_ptr(),
            fmi2Type_fmi2CoSimulation,
            g.as_ptr(),
            r.as_ref().map_or(std::ptr::null(), |r| r.as_ptr()),
            cb,
            0,
            0,
        )
    }
}

pub fn agent(name: &str) -> fmi2Component {
    let c = instantiate(name, &visync_fmu::agent_description().1, None);
    assert!(!c.is_null(), "instantiate agent");
    c
}

/// A ch4_pose network instance (keep the directory alive while it runs).
pub fn network(name: &str) -> (fmi2Component, tempfile::TempDir) {
    let text = ch4_text();
    let model = visync_core::Model::from_toml(&text, "ch4_pose.toml").expect("valid");
    let (dir, uri) = network_resources(&text);
    let c = instantiate(name, &visync_fmu::network_description(&model).1, Some(&uri));
    assert!(!c.is_null(), "instantiate network");
    (c, dir)
}

/// Setup (optional stop time), enter and exit initialisation.
pub fn initialise(c: fmi2Component, stop: Option<f64>) {
    unsafe {
        assert_eq!(
            fmi2SetupExperiment(c, 0, 0.0, 0.0, stop.is_some() as i32, stop.unwrap_or(0.0)),
            OK
        );
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), OK);
    }
}

pub fn get_reals(c: fmi2Component, vrs: &[u32]) -> (fmi2Status, Vec<f64>) {
    let mut v = vec![0.0; vrs.len()];
    let s = unsafe { fmi2GetReal(c, vrs.as_ptr(), vrs.len(), v.as_mut_ptr()) };
    (s, v)
}

pub fn set_reals(c: fmi2Component, vrs: &[u32], vals: &[f64]) -> fmi2Status {
    unsafe { fmi2SetReal(c, vrs.as_ptr(), vrs.len(), vals.as_ptr()) }
}

pub fn time(c: fmi2Component) -> f64 {
    let mut t = f64::NAN;
    assert_eq!(
        unsafe { fmi2GetRealStatus(c, fmi2StatusKind_fmi2LastSuccessfulTime, &mut t) },
        OK
    );
    t
}

pub fn get_state(c: fmi2Component) -> (fmi2Status, fmi2FMUstate) {
    let mut s: fmi2FMUstate = std::ptr::null_mut();
    let st = unsafe { fmi2GetFMUstate(c, &mut s) };
    (st, s)
}

pub fn serialize(c: fmi2Component, s: fmi2FMUstate) -> Vec<u8> {
    let mut n = 0usize;
    assert_eq!(unsafe { fmi2SerializedFMUstateSize(c, s, &mut n) }, OK);
    let mut b = vec![0u8; n];
    assert_eq!(
        unsafe { fmi2SerializeFMUstate(c, s, b.as_mut_ptr() as *mut fmi2Byte, n) },
        OK
    );
    b
}

pub fn deserialize(c: fmi2Component, b: &[u8]) -> (fmi2Status, fmi2FMUstate) {
    let mut s: fmi2FMUstate = std::ptr::null_mut();
    let st = unsafe { fmi2DeSerializeFMUstate(c, b.as_ptr() as *const fmi2Byte, b.len(), &mut s) };
    (st, s)
}
