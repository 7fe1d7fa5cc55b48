//! The exported FMI 2.0 Co-Simulation C API. Every entry point checks its
//! pointers, checks the call against the instance's state, runs inside
//! `catch_unwind` (a panic becomes `fmi2Error`, never an abort across the
//! C boundary) and reports failures through the environment's logger.

#![allow(non_snake_case)]
#![allow(clippy::missing_safety_doc)]

use crate::instance::{allowed, is_allowed, Fail, Fsm, Instance, Res, Snapshot, Status};
use crate::vars::VarType;
use fmi_sys::fmi2::*;
use std::collections::BTreeMap;
use std::ffi::{c_char, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};

const OK: fmi2Status = fmi2Status_fmi2OK;
const WARNING: fmi2Status = fmi2Status_fmi2Warning;
const DISCARD: fmi2Status = fmi2Status_fmi2Discard;
const ERROR: fmi2Status = fmi2Status_fmi2Error;

/// Live instances by handle. An `fmi2Component` is an opaque handle from
/// a counter, never an address, and never reused: a freed (use after free,
/// double free) or made-up component is not found and is refused instead
/// of crashing the master.
static INSTANCES: Mutex<BTreeMap<usize, Arc<Mutex<Component>>>> = Mutex::new(BTreeMap::new());
/// Live FMU states by handle (same scheme): the owning instance's handle
/// and the snapshot. Freed with their instance.
static STATES: Mutex<BTreeMap<usize, (usize, Arc<Snapshot>)>> = Mutex::new(BTreeMap::new());
static NEXT_HANDLE: AtomicUsize = AtomicUsize::new(1);

fn new_handle() -> usize {
    // Aligned like a pointer and never 0 (a null component means failure).
    NEXT_HANDLE.fetch_add(1, Ordering::Relaxed) << 4
}

/// The registries hold handles and shared boxes only, so a panic elsewhere
/// cannot leave them inconsistent: a poisoned lock is still usable.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn component(c: fmi2Component) -> Option<Arc<Mutex<Component>>> {
    lock(&INSTANCES).get(&(c as usize)).cloned()
}

/// The snapshot behind a state handle, if instance `c` owns it.
fn state_of(c: fmi2Component, s: fmi2FMUstate) -> Res<Arc<Snapshot>> {
    if s.is_null() {
        return Err(null("FMUstate"));
    }
    match lock(&STATES).get(&(s as usize)) {
        Some((owner, snap)) if *owner == c as usize => Ok(snap.clone()),
        _ => Err(Fail::Rejected(format!(
            "FMUstate {s:p} is not a live state of this instance (freed, of another instance, or never returned by this FMU)"
        ))),
    }
}

/// Store `snap` in `*slot`: a new state, or overwrite the one there (it
/// must be this instance's, FMI 2.0 §2.1.8).
unsafe fn put_state(c: fmi2Component, slot: *mut fmi2FMUstate, snap: Snapshot) -> Res {
    if slot.is_null() {
        return Err(null("FMUstate"));
    }
    // SAFETY: a non-null slot is the master's fmi2FMUstate variable.
    let cur = unsafe { *slot };
    if cur.is_null() {
        let h = new_handle();
        lock(&STATES).insert(h, (c as usize, Arc::new(snap)));
        unsafe { *slot = h as fmi2FMUstate };
    } else {
        state_of(c, cur)?;
        lock(&STATES).insert(cur as usize, (c as usize, Arc::new(snap)));
    }
    Ok(())
}

/// What `fmi2Component` points to.
pub struct Component {
    pub inst: Instance,
    cb: fmi2CallbackFunctions,
}

// SAFETY: the callback struct's pointers (the environment's logger and its
// opaque `componentEnvironment`) are only handed back to the environment;
// FMI 2.0 lets a master call an instance from any thread, one call at a time.
unsafe impl Send for Component {}

fn status_code(s: Status) -> fmi2Status {
    match s {
        Status::Ok => OK,
        Status::Warning => WARNING,
        Status::Discard => DISCARD,
        Status::Error => ERROR,
    }
}

/// Pass one message to the logger callback. The message is the format
/// string (with `%` doubled), so loggers that format and loggers that do
/// not both show it verbatim.
fn log_raw(cb: &fmi2CallbackFunctions, name: &CStr, status: Status, category: &str, msg: &str) {
    if let Some(logger) = cb.logger {
        let m = CString::new(msg.replace('%', "%%").replace('\0', " ")).unwrap_or_default();
        let cat = CString::new(category).unwrap_or_default();
        // SAFETY: the logger is the environment's callback, called with
        // valid NUL-terminated strings that outlive the call.
        unsafe {
            logger(
                cb.componentEnvironment,
                name.as_ptr(),
                status_code(status),
                cat.as_ptr(),
                m.as_ptr(),
            )
        }
    }
}

impl Component {
    fn log(&self, status: Status, category: &str, msg: &str) {
        if self.inst.wants(category) {
            log_raw(&self.cb, &self.inst.name, status, category, msg);
        }
    }

    fn report(&mut self, func: &str, fail: Fail) -> fmi2Status {
        match fail {
            Fail::Rejected(m) => {
                self.log(Status::Error, "logStatusError", &format!("{func}: {m}"));
                ERROR
            }
            Fail::Failed(m) => {
                self.inst.s.fsm = Fsm::Error;
                self.log(Status::Error, "logStatusError", &format!("{func}: {m}"));
                ERROR
            }
            Fail::Discard(m) | Fail::Stopped(m) => {
                self.log(Status::Discard, "logStatusDiscard", &format!("{func}: {m}"));
                DISCARD
            }
        }
    }
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown".into())
}

/// The common frame of every instance function.
unsafe fn with(
    c: fmi2Component,
    func: &str,
    states: u8,
    f: impl FnOnce(&mut Component) -> Res,
) -> fmi2Status {
    let Some(cell) = component(c) else {
        return ERROR;
    };
    // A call from inside a callback of a call on the same instance (or two
    // threads at once, which FMI 2.0 forbids) is refused, not a deadlock.
    let mut guard = match cell.try_lock() {
        Ok(g) => g,
        // A panic is caught inside the frame; the instance stays usable.
        Err(TryLockError::Poisoned(p)) => p.into_inner(),
        Err(TryLockError::WouldBlock) => return ERROR,
    };
    let comp: &mut Component = &mut guard;
    let r = catch_unwind(AssertUnwindSafe(|| {
        comp.log(Status::Ok, "logCalls", func);
        let fsm = comp.inst.s.fsm;
        if !is_allowed(fsm, states) {
            return Err(Fail::Rejected(format!(
                "illegal call sequence: not allowed in state {fsm:?}"
            )));
        }
        f(comp)
    }));
    match r {
        Ok(Ok(())) => OK,
        Ok(Err(fail)) => comp.report(func, fail),
        Err(p) => {
            comp.inst.s.fsm = Fsm::Error;
            let m = format!("{func}: internal error: {}", panic_message(&*p));
            comp.log(Status::Error, "logStatusError", &m);
            ERROR
        }
    }
}

fn null(what: &str) -> Fail {
    Fail::Rejected(format!("{what} is a null pointer"))
}

/// `(vr, n)` as a slice; a null array is allowed only when n = 0.
unsafe fn slice<'a, T>(p: *const T, n: usize, what: &str) -> Res<&'a [T]> {
    if n == 0 {
        return Ok(&[]);
    }
    if p.is_null() {
        return Err(null(what));
    }
    // SAFETY: the caller passes an array of n elements (FMI contract).
    Ok(unsafe { std::slice::from_raw_parts(p, n) })
}

unsafe fn slice_mut<'a, T>(p: *mut T, n: usize, what: &str) -> Res<&'a mut [T]> {
    if n == 0 {
        return Ok(&mut []);
    }
    if p.is_null() {
        return Err(null(what));
    }
    // SAFETY: as `slice`.
    Ok(unsafe { std::slice::from_raw_parts_mut(p, n) })
}

unsafe fn string(p: fmi2String) -> Option<String> {
    if p.is_null() {
        None
    } else {
        // SAFETY: a non-null fmi2String is NUL-terminated (FMI contract).
        Some(unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
    }
}

/// `file:///a/b%20c` (or `file:/a/b`, `file://localhost/a/b`, a plain
/// absolute path) → `/a/b c`.
pub fn resource_dir(uri: &str) -> Option<PathBuf> {
    let rest = if let Some(r) = uri.strip_prefix("file://") {
        r.strip_prefix("localhost").unwrap_or(r)
    } else if let Some(r) = uri.strip_prefix("file:") {
        r
    } else {
        uri
    };
    if !rest.starts_with('/') {
        return None;
    }
    let bytes = rest.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            if let Some(b) = bytes
                .get(i + 1..i + 3)
                .and_then(|h| std::str::from_utf8(h).ok())
                .and_then(|h| u8::from_str_radix(h, 16).ok())
            {
                out.push(b);
                i += 3;
                continue;
            }
        }
        out.push(bytes[i]);
        i += 1;
    }
    Some(PathBuf::from(String::from_utf8_lossy(&out).into_owned()))
}

// ------------------------------------------------------------ the entry points

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instanceName: fmi2String,
    fmuType: fmi2Type,
    fmuGUID: fmi2String,
    fmuResourceLocation: fmi2String,
    functions: *const fmi2CallbackFunctions,
    _visible: fmi2Boolean,
    loggingOn: fmi2Boolean,
) -> fmi2Component {
    if functions.is_null() {
        return std::ptr::null_mut();
    }
    // SAFETY: non-null, points to the environment's callback struct.
    let cb = unsafe { *functions };
    let r = catch_unwind(AssertUnwindSafe(|| {
        let name = unsafe { string(instanceName) };
        let cname = CString::new(name.clone().unwrap_or_default()).unwrap_or_default();
        let fail = |m: String| {
            log_raw(
                &cb,
                &cname,
                Status::Error,
                "logStatusError",
                &format!("fmi2Instantiate: {m}"),
            );
            std::ptr::null_mut()
        };
        if name.is_none() {
            return fail("instanceName is a null pointer".into());
        }
        if cb.logger.is_none() {
            return std::ptr::null_mut();
        }
        if fmuType != fmi2Type_fmi2CoSimulation {
            return fail(format!(
                "fmuType = {fmuType}: this FMU supports Co-Simulation only"
            ));
        }
        let Some(guid) = (unsafe { string(fmuGUID) }) else {
            return fail("fmuGUID is a null pointer".into());
        };
        let res = unsafe { string(fmuResourceLocation) }.and_then(|u| resource_dir(&u));
        match Instance::new(cname.clone(), &guid, res, loggingOn != 0) {
            Ok(inst) => {
                let comp = Component { inst, cb };
                comp.log(
                    Status::Ok,
                    "logEvents",
                    &format!("fmi2Instantiate: GUID {guid}"),
                );
                let h = new_handle();
                lock(&INSTANCES).insert(h, Arc::new(Mutex::new(comp)));
                h as fmi2Component
            }
            Err(m) => fail(m),
        }
    }));
    r.unwrap_or(std::ptr::null_mut())
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeInstance(c: fmi2Component) {
    // Unknown handles (freed twice, made up) are ignored: there is no
    // status to report and no logger to tell.
    let Some(comp) = lock(&INSTANCES).remove(&(c as usize)) else {
        return;
    };
    lock(&STATES).retain(|_, (owner, _)| *owner != c as usize);
    let _ = catch_unwind(AssertUnwindSafe(|| drop(comp)));
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: fmi2Component,
    loggingOn: fmi2Boolean,
    nCategories: usize,
    categories: *const fmi2String,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2SetDebugLogging", allowed::DEBUG_LOGGING, |comp| {
            let cats = slice(categories, nCategories, "categories")?;
            let mut names = vec![];
            for &p in cats {
                names.push(string(p).ok_or_else(|| null("a category"))?);
            }
            comp.inst.set_debug_logging(loggingOn != 0, &names)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetupExperiment(
    c: fmi2Component,
    _toleranceDefined: fmi2Boolean,
    _tolerance: fmi2Real,
    startTime: fmi2Real,
    stopTimeDefined: fmi2Boolean,
    stopTime: fmi2Real,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2SetupExperiment", allowed::SETUP, |comp| {
            comp.inst
                .setup_experiment(startTime, (stopTimeDefined != 0).then_some(stopTime))
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterInitializationMode(c: fmi2Component) -> fmi2Status {
    unsafe {
        with(
            c,
            "fmi2EnterInitializationMode",
            allowed::ENTER_INIT,
            |comp| comp.inst.enter_initialization_mode(),
        )
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2ExitInitializationMode(c: fmi2Component) -> fmi2Status {
    unsafe {
        with(
            c,
            "fmi2ExitInitializationMode",
            allowed::EXIT_INIT,
            |comp| comp.inst.exit_initialization_mode(),
        )
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Terminate(c: fmi2Component) -> fmi2Status {
    unsafe {
        with(c, "fmi2Terminate", allowed::TERMINATE, |comp| {
            comp.inst.terminate()
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Reset(c: fmi2Component) -> fmi2Status {
    unsafe {
        with(c, "fmi2Reset", allowed::FREE_RESET, |comp| {
            comp.inst.reset()
        })
    }
}

unsafe fn get_values<T: Copy>(
    c: fmi2Component,
    func: &str,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut T,
    ty: VarType,
    conv: impl Fn(f64) -> T,
) -> fmi2Status {
    unsafe {
        with(c, func, allowed::GET, |comp| {
            let vrs = slice(vr, nvr, "vr")?;
            let out = slice_mut(value, nvr, "value")?;
            let mut tmp = vec![0.0; nvr];
            comp.inst.get(vrs, ty, &mut tmp)?;
            for (o, x) in out.iter_mut().zip(tmp) {
                *o = conv(x);
            }
            Ok(())
        })
    }
}

unsafe fn set_values<T: Copy>(
    c: fmi2Component,
    func: &str,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const T,
    ty: VarType,
    conv: impl Fn(T) -> f64,
) -> fmi2Status {
    unsafe {
        with(c, func, allowed::SET, |comp| {
            let vrs = slice(vr, nvr, "vr")?;
            let vals: Vec<f64> = slice(value, nvr, "value")?
                .iter()
                .map(|&v| conv(v))
                .collect();
            comp.inst.set(vrs, ty, &vals)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Real,
) -> fmi2Status {
    unsafe { get_values(c, "fmi2GetReal", vr, nvr, value, VarType::Real, |x| x) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetInteger(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Integer,
) -> fmi2Status {
    unsafe {
        get_values(c, "fmi2GetInteger", vr, nvr, value, VarType::Integer, |x| {
            x as fmi2Integer
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBoolean(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    unsafe {
        get_values(c, "fmi2GetBoolean", vr, nvr, value, VarType::Boolean, |x| {
            (x != 0.0) as fmi2Boolean
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetString(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2String,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2GetString", allowed::GET, |_| {
            slice(vr, nvr, "vr")?;
            slice_mut(value, nvr, "value")?;
            if nvr > 0 {
                return Err(Fail::Rejected("this FMU has no String variables".into()));
            }
            Ok(())
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Real,
) -> fmi2Status {
    unsafe { set_values(c, "fmi2SetReal", vr, nvr, value, VarType::Real, |x| x) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetInteger(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Integer,
) -> fmi2Status {
    unsafe {
        set_values(c, "fmi2SetInteger", vr, nvr, value, VarType::Integer, |x| {
            x as f64
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetBoolean(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Boolean,
) -> fmi2Status {
    unsafe {
        set_values(c, "fmi2SetBoolean", vr, nvr, value, VarType::Boolean, |x| {
            (x != 0) as u8 as f64
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetString(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2String,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2SetString", allowed::SET, |_| {
            slice(vr, nvr, "vr")?;
            slice(value, nvr, "value")?;
            if nvr > 0 {
                return Err(Fail::Rejected("this FMU has no String variables".into()));
            }
            Ok(())
        })
    }
}

// ---------------------------------------------------------------- FMU states

#[no_mangle]
pub unsafe extern "C" fn fmi2GetFMUstate(
    c: fmi2Component,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2GetFMUstate", allowed::FMU_STATE, |comp| {
            put_state(c, FMUstate, comp.inst.snapshot())
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetFMUstate(c: fmi2Component, FMUstate: fmi2FMUstate) -> fmi2Status {
    unsafe {
        with(c, "fmi2SetFMUstate", allowed::FMU_STATE, |comp| {
            let s = state_of(c, FMUstate)?;
            comp.inst.restore(&s)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeFMUstate(
    c: fmi2Component,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2FreeFMUstate", allowed::FMU_STATE, |_| {
            if FMUstate.is_null() {
                return Err(null("FMUstate"));
            }
            let s = *FMUstate;
            if s.is_null() {
                return Ok(());
            }
            state_of(c, s)?;
            lock(&STATES).remove(&(s as usize));
            *FMUstate = std::ptr::null_mut();
            Ok(())
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializedFMUstateSize(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    size: *mut usize,
) -> fmi2Status {
    unsafe {
        with(
            c,
            "fmi2SerializedFMUstateSize",
            allowed::FMU_STATE,
            |comp| {
                if size.is_null() {
                    return Err(null("size"));
                }
                let bytes = comp.inst.serialize(&*state_of(c, FMUstate)?)?;
                *size = bytes.len();
                Ok(())
            },
        )
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializeFMUstate(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    serializedState: *mut fmi2Byte,
    size: usize,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2SerializeFMUstate", allowed::FMU_STATE, |comp| {
            let bytes = comp.inst.serialize(&*state_of(c, FMUstate)?)?;
            if bytes.len() != size {
                return Err(Fail::Rejected(format!(
                    "size = {size}, but the serialised state has {} bytes (fmi2SerializedFMUstateSize)",
                    bytes.len()
                )));
            }
            let out = slice_mut(serializedState as *mut u8, size, "serializedState")?;
            out.copy_from_slice(&bytes);
            Ok(())
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DeSerializeFMUstate(
    c: fmi2Component,
    serializedState: *const fmi2Byte,
    size: usize,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2DeSerializeFMUstate", allowed::FMU_STATE, |comp| {
            let bytes = slice(serializedState as *const u8, size, "serializedState")?;
            let snap = comp.inst.deserialize(bytes)?;
            put_state(c, FMUstate, snap)
        })
    }
}

// ------------------------------------------------------------ not provided

#[no_mangle]
pub unsafe extern "C" fn fmi2GetDirectionalDerivative(
    c: fmi2Component,
    _vUnknown_ref: *const fmi2ValueReference,
    _nUnknown: usize,
    _vKnown_ref: *const fmi2ValueReference,
    _nKnown: usize,
    _dvKnown: *const fmi2Real,
    _dvUnknown: *mut fmi2Real,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2GetDirectionalDerivative", allowed::GET, |_| {
            Err(Fail::Rejected(
                "not provided (providesDirectionalDerivative = false)".into(),
            ))
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetRealInputDerivatives(
    c: fmi2Component,
    _vr: *const fmi2ValueReference,
    _nvr: usize,
    _order: *const fmi2Integer,
    _value: *const fmi2Real,
) -> fmi2Status {
    unsafe {
        with(
            c,
            "fmi2SetRealInputDerivatives",
            allowed::INPUT_DERIVATIVES,
            |_| {
                Err(Fail::Rejected(
                    "inputs are held over a step (canInterpolateInputs = false)".into(),
                ))
            },
        )
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealOutputDerivatives(
    c: fmi2Component,
    _vr: *const fmi2ValueReference,
    _nvr: usize,
    _order: *const fmi2Integer,
    _value: *mut fmi2Real,
) -> fmi2Status {
    unsafe {
        with(
            c,
            "fmi2GetRealOutputDerivatives",
            allowed::OUTPUT_DERIVATIVES,
            |_| Err(Fail::Rejected("maxOutputDerivativeOrder = 0".into())),
        )
    }
}

// ------------------------------------------------------------ stepping

#[no_mangle]
pub unsafe extern "C" fn fmi2DoStep(
    c: fmi2Component,
    currentCommunicationPoint: fmi2Real,
    communicationStepSize: fmi2Real,
    _noSetFMUStatePriorToCurrentPoint: fmi2Boolean,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2DoStep", allowed::DO_STEP, |comp| {
            comp.inst
                .do_step(currentCommunicationPoint, communicationStepSize)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2CancelStep(c: fmi2Component) -> fmi2Status {
    unsafe {
        with(c, "fmi2CancelStep", allowed::ANY, |_| {
            Err(Fail::Rejected(
                "illegal call sequence: steps are synchronous, none is in progress".into(),
            ))
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Status,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2GetStatus", allowed::STATUS, |_| {
            if value.is_null() {
                return Err(null("value"));
            }
            Err(Fail::Discard(format!(
                "status kind {s} is not available (steps are synchronous)"
            )))
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Real,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2GetRealStatus", allowed::STATUS, |comp| {
            if value.is_null() {
                return Err(null("value"));
            }
            if s != fmi2StatusKind_fmi2LastSuccessfulTime {
                return Err(Fail::Discard(format!(
                    "status kind {s} is not a Real status"
                )));
            }
            *value = comp.inst.s.time;
            Ok(())
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetIntegerStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Integer,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2GetIntegerStatus", allowed::STATUS, |_| {
            if value.is_null() {
                return Err(null("value"));
            }
            Err(Fail::Discard(format!(
                "status kind {s} has no Integer value"
            )))
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBooleanStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2GetBooleanStatus", allowed::STATUS, |comp| {
            if value.is_null() {
                return Err(null("value"));
            }
            if s != fmi2StatusKind_fmi2Terminated {
                return Err(Fail::Discard(format!(
                    "status kind {s} is not a Boolean status"
                )));
            }
            *value = comp.inst.s.terminated as fmi2Boolean;
            Ok(())
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetStringStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2String,
) -> fmi2Status {
    unsafe {
        with(c, "fmi2GetStringStatus", allowed::STATUS, |_| {
            if value.is_null() {
                return Err(null("value"));
            }
            Err(Fail::Discard(format!(
                "status kind {s} is not available (steps are synchronous)"
            )))
        })
    }
}

// Every entry point has the type `fmi-sys` declares for it, the one the
// importer (`import.rs`) calls through: a signature that drifts from the
// standard's headers does not compile.
const _: () = {
    let _: fmi2GetTypesPlatformTYPE = Some(fmi2GetTypesPlatform);
    let _: fmi2GetVersionTYPE = Some(fmi2GetVersion);
    let _: fmi2InstantiateTYPE = Some(fmi2Instantiate);
    let _: fmi2FreeInstanceTYPE = Some(fmi2FreeInstance);
    let _: fmi2SetDebugLoggingTYPE = Some(fmi2SetDebugLogging);
    let _: fmi2SetupExperimentTYPE = Some(fmi2SetupExperiment);
    let _: fmi2EnterInitializationModeTYPE = Some(fmi2EnterInitializationMode);
    let _: fmi2ExitInitializationModeTYPE = Some(fmi2ExitInitializationMode);
    let _: fmi2TerminateTYPE = Some(fmi2Terminate);
    let _: fmi2ResetTYPE = Some(fmi2Reset);
    let _: fmi2GetRealTYPE = Some(fmi2GetReal);
    let _: fmi2GetIntegerTYPE = Some(fmi2GetInteger);
    let _: fmi2GetBooleanTYPE = Some(fmi2GetBoolean);
    let _: fmi2GetStringTYPE = Some(fmi2GetString);
    let _: fmi2SetRealTYPE = Some(fmi2SetReal);
    let _: fmi2SetIntegerTYPE = Some(fmi2SetInteger);
    let _: fmi2SetBooleanTYPE = Some(fmi2SetBoolean);
    let _: fmi2SetStringTYPE = Some(fmi2SetString);
    let _: fmi2GetFMUstateTYPE = Some(fmi2GetFMUstate);
    let _: fmi2SetFMUstateTYPE = Some(fmi2SetFMUstate);
    let _: fmi2FreeFMUstateTYPE = Some(fmi2FreeFMUstate);
    let _: fmi2SerializedFMUstateSizeTYPE = Some(fmi2SerializedFMUstateSize);
    let _: fmi2SerializeFMUstateTYPE = Some(fmi2SerializeFMUstate);
    let _: fmi2DeSerializeFMUstateTYPE = Some(fmi2DeSerializeFMUstate);
    let _: fmi2GetDirectionalDerivativeTYPE = Some(fmi2GetDirectionalDerivative);
    let _: fmi2SetRealInputDerivativesTYPE = Some(fmi2SetRealInputDerivatives);
    let _: fmi2GetRealOutputDerivativesTYPE = Some(fmi2GetRealOutputDerivatives);
    let _: fmi2DoStepTYPE = Some(fmi2DoStep);
    let _: fmi2CancelStepTYPE = Some(fmi2CancelStep);
    let _: fmi2GetStatusTYPE = Some(fmi2GetStatus);
    let _: fmi2GetRealStatusTYPE = Some(fmi2GetRealStatus);
    let _: fmi2GetIntegerStatusTYPE = Some(fmi2GetIntegerStatus);
    let _: fmi2GetBooleanStatusTYPE = Some(fmi2GetBooleanStatus);
    let _: fmi2GetStringStatusTYPE = Some(fmi2GetStringStatus);
};

#[cfg(test)]
mod tests {
    use super::resource_dir;
    use std::path::PathBuf;

    #[test]
    fn resource_locations_become_paths() {
        let p = |s: &str| resource_dir(s);
        assert_eq!(
            p("file:///tmp/a%20b/resources"),
            Some(PathBuf::from("/tmp/a b/resources"))
        );
        assert_eq!(p("file:/tmp/x"), Some(PathBuf::from("/tmp/x")));
        assert_eq!(p("file://localhost/tmp/x"), Some(PathBuf::from("/tmp/x")));
        assert_eq!(p("/tmp/x%2"), Some(PathBuf::from("/tmp/x%2")));
        assert_eq!(p("relative/path"), None);
    }
}
