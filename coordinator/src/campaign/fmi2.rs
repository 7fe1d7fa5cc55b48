//! A minimal FMI 2.0 Co-Simulation importer: the C ABI declared by hand
//! (no bindgen, so `visync` builds without libclang), the shared library
//! opened with `libloading`, and a safe [`Slave`] over one instance.
//! Sections cited are those of the FMI 2.0 standard (2014, "FMI for Model
//! Exchange and Co-Simulation 2.0"). Only what a campaign master calls is
//! declared.

use anyhow::{bail, Context};
use libloading::Library;
use std::ffi::{c_char, c_int, c_uint, c_void, CStr, CString};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

// ---------------------------------------------------- §2.1.2 platform types

type Fmi2Component = *mut c_void;
type Fmi2ComponentEnvironment = *mut c_void;
type Fmi2String = *const c_char;
type Fmi2Boolean = c_int;
type Fmi2Real = f64;
type Fmi2ValueReference = c_uint;
/// `fmi2Status` (§2.1.3): fmi2OK = 0, fmi2Warning, fmi2Discard, fmi2Error,
/// fmi2Fatal, fmi2Pending.
type Fmi2Status = c_int;
/// `fmi2Type` (§2.1.5): fmi2ModelExchange = 0, fmi2CoSimulation = 1.
const FMI2_CO_SIMULATION: c_int = 1;
const FMI2_TRUE: Fmi2Boolean = 1;
const FMI2_FALSE: Fmi2Boolean = 0;

fn status_name(s: Fmi2Status) -> String {
    match s {
        0 => "fmi2OK".into(),
        1 => "fmi2Warning".into(),
        2 => "fmi2Discard".into(),
        3 => "fmi2Error".into(),
        4 => "fmi2Fatal".into(),
        5 => "fmi2Pending".into(),
        n => format!("status {n}"),
    }
}

// ------------------------------------------------ §2.1.5 callback functions

/// `fmi2CallbackLogger` is variadic in the standard (`message` is a printf
/// format). Stable Rust cannot define a variadic function, so the logger is
/// declared with the five named parameters only: on the C ABIs of the
/// platforms FMI names (x86-64 System V and Windows, AArch64) the named
/// parameters of a variadic call are passed exactly as in a non-variadic
/// one, and this logger never reads the variable part (visync's FMU passes
/// the message preformatted, with `%` doubled).
type Fmi2CallbackLogger =
    unsafe extern "C" fn(Fmi2ComponentEnvironment, Fmi2String, Fmi2Status, Fmi2String, Fmi2String);
type Fmi2CallbackAllocateMemory = unsafe extern "C" fn(usize, usize) -> *mut c_void;
type Fmi2CallbackFreeMemory = unsafe extern "C" fn(*mut c_void);
type Fmi2StepFinished = unsafe extern "C" fn(Fmi2ComponentEnvironment, Fmi2Status);

/// `fmi2CallbackFunctions` (§2.1.5), field order as in `fmi2FunctionTypes.h`.
#[repr(C)]
struct Fmi2CallbackFunctions {
    logger: Fmi2CallbackLogger,
    allocate_memory: Fmi2CallbackAllocateMemory,
    free_memory: Fmi2CallbackFreeMemory,
    /// Only for asynchronous `fmi2DoStep` (§4.2.2); never used here.
    step_finished: Option<Fmi2StepFinished>,
    component_environment: Fmi2ComponentEnvironment,
}

// ------------------------------------------- the functions called (§2.1, §4.2)

/// §2.1.5
type Fmi2Instantiate = unsafe extern "C" fn(
    Fmi2String,                   // instanceName
    c_int,                        // fmuType
    Fmi2String,                   // fmuGUID
    Fmi2String,                   // fmuResourceLocation
    *const Fmi2CallbackFunctions, // functions
    Fmi2Boolean,                  // visible
    Fmi2Boolean,                  // loggingOn
) -> Fmi2Component;
/// §2.1.5
type Fmi2FreeInstance = unsafe extern "C" fn(Fmi2Component);
/// §2.1.6: (c, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime)
type Fmi2SetupExperiment = unsafe extern "C" fn(
    Fmi2Component,
    Fmi2Boolean,
    Fmi2Real,
    Fmi2Real,
    Fmi2Boolean,
    Fmi2Real,
) -> Fmi2Status;
/// §2.1.6: fmi2EnterInitializationMode, fmi2ExitInitializationMode, fmi2Terminate
type Fmi2Simple = unsafe extern "C" fn(Fmi2Component) -> Fmi2Status;
/// §2.1.7: (c, vr[], nvr, value[])
type Fmi2GetReal = unsafe extern "C" fn(
    Fmi2Component,
    *const Fmi2ValueReference,
    usize,
    *mut Fmi2Real,
) -> Fmi2Status;
type Fmi2SetReal = unsafe extern "C" fn(
    Fmi2Component,
    *const Fmi2ValueReference,
    usize,
    *const Fmi2Real,
) -> Fmi2Status;
type Fmi2GetBoolean = unsafe extern "C" fn(
    Fmi2Component,
    *const Fmi2ValueReference,
    usize,
    *mut Fmi2Boolean,
) -> Fmi2Status;
type Fmi2SetBoolean = unsafe extern "C" fn(
    Fmi2Component,
    *const Fmi2ValueReference,
    usize,
    *const Fmi2Boolean,
) -> Fmi2Status;
/// §4.2.2: (c, currentCommunicationPoint, communicationStepSize,
/// noSetFMUStatePriorToCurrentPoint)
type Fmi2DoStep =
    unsafe extern "C" fn(Fmi2Component, Fmi2Real, Fmi2Real, Fmi2Boolean) -> Fmi2Status;

/// The entry points, copied out of the library (valid while it is loaded).
struct Functions {
    instantiate: Fmi2Instantiate,
    free_instance: Fmi2FreeInstance,
    setup_experiment: Fmi2SetupExperiment,
    enter_initialization_mode: Fmi2Simple,
    exit_initialization_mode: Fmi2Simple,
    terminate: Fmi2Simple,
    get_real: Fmi2GetReal,
    set_real: Fmi2SetReal,
    get_boolean: Fmi2GetBoolean,
    set_boolean: Fmi2SetBoolean,
    do_step: Fmi2DoStep,
}

/// Messages the FMU logged (the last few), for error reports.
struct LogSink {
    lines: Mutex<Vec<String>>,
}

const KEPT_MESSAGES: usize = 8;

/// The logger handed to the FMU. It must not unwind into C: everything is
/// inside `catch_unwind`, and a poisoned lock only loses the message.
unsafe extern "C" fn logger(
    env: Fmi2ComponentEnvironment,
    _instance: Fmi2String,
    status: Fmi2Status,
    category: Fmi2String,
    message: Fmi2String,
) {
    let _ = std::panic::catch_unwind(|| {
        let text = |p: Fmi2String| {
            if p.is_null() {
                String::new()
            } else {
                // SAFETY: a non-null fmi2String is NUL-terminated and valid
                // for the duration of the call (§2.1.5).
                unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
            }
        };
        if env.is_null() {
            return;
        }
        // SAFETY: `env` is the `LogSink` boxed in the `Slave`, which outlives
        // the instance (freed first in `Drop`).
        let sink = unsafe { &*(env as *const LogSink) };
        let line = format!(
            "[{}] {}: {}",
            status_name(status),
            text(category),
            // The message is a printf format: a literal `%` arrives doubled.
            text(message).replace("%%", "%")
        );
        if let Ok(mut lines) = sink.lines.lock() {
            if lines.len() == KEPT_MESSAGES {
                lines.remove(0);
            }
            lines.push(line);
        }
    });
}

/// `file://` URI of an absolute directory, percent-encoded (§2.1.5: the
/// resource location is a URI, RFC 3986).
pub fn file_uri(dir: &Path) -> anyhow::Result<String> {
    let abs = std::path::absolute(dir)
        .with_context(|| format!("cannot make {} absolute", dir.display()))?;
    let Some(s) = abs.to_str() else {
        bail!("{} is not valid UTF-8", abs.display());
    };
    let mut uri = String::from("file://");
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"/-._~".contains(&b) {
            uri.push(b as char);
        } else {
            uri.push_str(&format!("%{b:02X}"));
        }
    }
    Ok(uri)
}

/// One instantiated Co-Simulation FMU. Dropping it frees the instance,
/// then unloads the library.
pub struct Slave {
    component: Fmi2Component,
    f: Functions,
    /// Read by the logger through `componentEnvironment`.
    sink: Box<LogSink>,
    /// The FMU may keep the pointer to its callbacks (§2.1.5): they live here.
    _callbacks: Box<Fmi2CallbackFunctions>,
    /// The `.fmu` file, for messages.
    fmu: String,
    // Last: unloaded after the instance is freed.
    _lib: Library,
}

impl Slave {
    /// Load `binaries/<platform>/<model_identifier>.so` from the unzipped
    /// FMU `dir` and `fmi2Instantiate` it as Co-Simulation with logging on.
    /// `fmu` names the `.fmu` file in errors.
    pub fn instantiate(
        dir: &Path,
        model_identifier: &str,
        guid: &str,
        instance_name: &str,
        fmu: &Path,
    ) -> anyhow::Result<Slave> {
        let label = fmu.display().to_string();
        let so: PathBuf = dir
            .join("binaries")
            .join(visync_fmu::package::platform())
            .join(format!(
                "{model_identifier}{}",
                std::env::consts::DLL_SUFFIX
            ));
        if !so.is_file() {
            bail!(
                "{label}: no binary {} for this platform in the FMU",
                so.display()
            );
        }
        // SAFETY: loading runs the library's initialisers; visync's own FMU
        // library has none beyond the Rust runtime's.
        let lib = unsafe { Library::new(&so) }
            .with_context(|| format!("{label}: cannot load {}", so.display()))?;
        let f = load_functions(&lib, &label)?;
        let sink = Box::new(LogSink {
            lines: Mutex::new(vec![]),
        });
        let callbacks = Box::new(Fmi2CallbackFunctions {
            logger,
            allocate_memory: libc::calloc,
            free_memory: libc::free,
            step_finished: None,
            component_environment: &*sink as *const LogSink as *mut c_void,
        });
        let cstr = |s: &str, what: &str| {
            CString::new(s).with_context(|| format!("{label}: {what} contains a NUL byte"))
        };
        let name = cstr(instance_name, "the instance name")?;
        let guid_c = cstr(guid, "the GUID")?;
        let resources = cstr(&file_uri(&dir.join("resources"))?, "the resource path")?;
        // SAFETY: every pointer is a valid NUL-terminated string or the
        // callbacks struct, all alive for the call (and the callbacks for
        // the instance's life: they are kept in the `Slave`).
        let component = unsafe {
            (f.instantiate)(
                name.as_ptr(),
                FMI2_CO_SIMULATION,
                guid_c.as_ptr(),
                resources.as_ptr(),
                &*callbacks,
                FMI2_FALSE,
                FMI2_TRUE,
            )
        };
        let slave = Slave {
            component,
            f,
            sink,
            _callbacks: callbacks,
            fmu: label,
            _lib: lib,
        };
        if slave.component.is_null() {
            bail!("{}: fmi2Instantiate failed{}", slave.fmu, slave.messages());
        }
        Ok(slave)
    }

    /// The FMU's last log messages, as a suffix for an error.
    fn messages(&self) -> String {
        let lines = self
            .sink
            .lines
            .lock()
            .map(|l| l.clone())
            .unwrap_or_default();
        if lines.is_empty() {
            String::new()
        } else {
            format!(" (FMU log: {})", lines.join(" | "))
        }
    }

    /// fmi2OK and fmi2Warning pass; anything else is an error naming the
    /// FMU file and the function.
    fn check(&self, function: &str, status: Fmi2Status) -> anyhow::Result<()> {
        if status == 0 || status == 1 {
            return Ok(());
        }
        bail!(
            "{}: {function} returned {}{}",
            self.fmu,
            status_name(status),
            self.messages()
        )
    }

    pub fn setup_experiment(&mut self, start: f64, stop: Option<f64>) -> anyhow::Result<()> {
        // SAFETY: `component` is a live instance of this library.
        let s = unsafe {
            (self.f.setup_experiment)(
                self.component,
                FMI2_FALSE,
                0.0,
                start,
                stop.is_some() as Fmi2Boolean,
                stop.unwrap_or(0.0),
            )
        };
        self.check("fmi2SetupExperiment", s)
    }

    pub fn enter_initialization_mode(&mut self) -> anyhow::Result<()> {
        // SAFETY: as in `setup_experiment`.
        let s = unsafe { (self.f.enter_initialization_mode)(self.component) };
        self.check("fmi2EnterInitializationMode", s)
    }

    pub fn exit_initialization_mode(&mut self) -> anyhow::Result<()> {
        // SAFETY: as in `setup_experiment`.
        let s = unsafe { (self.f.exit_initialization_mode)(self.component) };
        self.check("fmi2ExitInitializationMode", s)
    }

    pub fn terminate(&mut self) -> anyhow::Result<()> {
        // SAFETY: as in `setup_experiment`.
        let s = unsafe { (self.f.terminate)(self.component) };
        self.check("fmi2Terminate", s)
    }

    pub fn do_step(&mut self, t: f64, h: f64) -> anyhow::Result<()> {
        // SAFETY: as in `setup_experiment`.
        let s = unsafe { (self.f.do_step)(self.component, t, h, FMI2_TRUE) };
        self.check(&format!("fmi2DoStep(t = {t}, h = {h})"), s)
    }

    pub fn get_real(&mut self, vrs: &[u32], out: &mut [f64]) -> anyhow::Result<()> {
        if vrs.len() != out.len() {
            bail!(
                "fmi2GetReal: {} value references, {} values",
                vrs.len(),
                out.len()
            );
        }
        // SAFETY: both arrays hold `vrs.len()` elements.
        let s =
            unsafe { (self.f.get_real)(self.component, vrs.as_ptr(), vrs.len(), out.as_mut_ptr()) };
        self.check("fmi2GetReal", s)
    }

    pub fn set_real(&mut self, vrs: &[u32], values: &[f64]) -> anyhow::Result<()> {
        if vrs.len() != values.len() {
            bail!(
                "fmi2SetReal: {} value references, {} values",
                vrs.len(),
                values.len()
            );
        }
        // SAFETY: both arrays hold `vrs.len()` elements.
        let s =
            unsafe { (self.f.set_real)(self.component, vrs.as_ptr(), vrs.len(), values.as_ptr()) };
        self.check("fmi2SetReal", s)
    }

    pub fn get_boolean(&mut self, vrs: &[u32], out: &mut [bool]) -> anyhow::Result<()> {
        if vrs.len() != out.len() {
            bail!(
                "fmi2GetBoolean: {} value references, {} values",
                vrs.len(),
                out.len()
            );
        }
        let mut raw = vec![FMI2_FALSE; vrs.len()];
        // SAFETY: both arrays hold `vrs.len()` elements.
        let s = unsafe {
            (self.f.get_boolean)(self.component, vrs.as_ptr(), vrs.len(), raw.as_mut_ptr())
        };
        self.check("fmi2GetBoolean", s)?;
        for (o, r) in out.iter_mut().zip(raw) {
            *o = r != FMI2_FALSE;
        }
        Ok(())
    }

    pub fn set_boolean(&mut self, vrs: &[u32], values: &[bool]) -> anyhow::Result<()> {
        if vrs.len() != values.len() {
            bail!(
                "fmi2SetBoolean: {} value references, {} values",
                vrs.len(),
                values.len()
            );
        }
        let raw: Vec<Fmi2Boolean> = values.iter().map(|&b| b as Fmi2Boolean).collect();
        // SAFETY: both arrays hold `vrs.len()` elements.
        let s =
            unsafe { (self.f.set_boolean)(self.component, vrs.as_ptr(), vrs.len(), raw.as_ptr()) };
        self.check("fmi2SetBoolean", s)
    }
}

impl Drop for Slave {
    fn drop(&mut self) {
        if !self.component.is_null() {
            // SAFETY: a live instance, freed once; the library is still loaded
            // (fields drop after this).
            unsafe { (self.f.free_instance)(self.component) };
        }
    }
}

fn load_functions(lib: &Library, label: &str) -> anyhow::Result<Functions> {
    /// Copy one entry point out of the library.
    ///
    /// SAFETY (of the callers): `T` must be the function's type as declared
    /// by the FMI 2.0 headers, which the type aliases above transcribe.
    unsafe fn sym<T: Copy>(lib: &Library, name: &str, label: &str) -> anyhow::Result<T> {
        let cname = format!("{name}\0");
        // SAFETY: guaranteed by the caller (the symbol's type).
        match unsafe { lib.get::<T>(cname.as_bytes()) } {
            Ok(s) => Ok(*s),
            Err(e) => bail!(
                "{label}: the FMU library has no {name} ({e}); it was not built with the FMI \
                 API: run `cargo build --release -p visync-fmu`"
            ),
        }
    }
    // SAFETY: each alias is the standard's signature of that name.
    unsafe {
        Ok(Functions {
            instantiate: sym(lib, "fmi2Instantiate", label)?,
            free_instance: sym(lib, "fmi2FreeInstance", label)?,
            setup_experiment: sym(lib, "fmi2SetupExperiment", label)?,
            enter_initialization_mode: sym(lib, "fmi2EnterInitializationMode", label)?,
            exit_initialization_mode: sym(lib, "fmi2ExitInitializationMode", label)?,
            terminate: sym(lib, "fmi2Terminate", label)?,
            get_real: sym(lib, "fmi2GetReal", label)?,
            set_real: sym(lib, "fmi2SetReal", label)?,
            get_boolean: sym(lib, "fmi2GetBoolean", label)?,
            set_boolean: sym(lib, "fmi2SetBoolean", label)?,
            do_step: sym(lib, "fmi2DoStep", label)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use visync_core::Model;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("visync-fmi2-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("binaries").join(visync_fmu::package::platform())).unwrap();
        d
    }

    fn err(r: anyhow::Result<Slave>) -> String {
        format!("{:#}", r.err().expect("an error"))
    }

    #[test]
    #[cfg(all(target_os = "linux", target_arch = "x86_64"))] // borrows the system libm
    fn a_missing_or_foreign_library_names_the_fmu_and_the_fix() {
        let d = tmp("foreign");
        let fmu = Path::new("/cases/x/net.fmu");
        let e = err(Slave::instantiate(&d, "net", "{g}", "i", fmu));
        assert!(e.contains("/cases/x/net.fmu: no binary"), "{e}");
        // A real shared library without the FMI entry points.
        let so = d
            .join("binaries")
            .join(visync_fmu::package::platform())
            .join("net.so");
        std::fs::copy("/lib/x86_64-linux-gnu/libm.so.6", &so).unwrap();
        let e = err(Slave::instantiate(&d, "net", "{g}", "i", fmu));
        assert!(
            e.contains("/cases/x/net.fmu: the FMU library has no fmi2Instantiate"),
            "{e}"
        );
        assert!(e.contains("cargo build --release -p visync-fmu"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn non_ok_statuses_name_the_function_and_carry_the_fmu_log() {
        let lib = std::env::current_exe()
            .unwrap()
            .parent()
            .and_then(Path::parent)
            .unwrap()
            .join("libvisync_fmu.so");
        assert!(
            lib.is_file(),
            "{}: run `cargo build --release -p visync-fmu`",
            lib.display()
        );
        let text = include_str!("../../../models/ch4_pose.toml");
        let model = Model::from_toml(text, "ch4_pose.toml").unwrap();
        let d = tmp("status");
        let fmu = d.join("ch4_pose.fmu");
        let guid = crate::fmu::write_network(&model, text.as_bytes(), Some(lib), &fmu).unwrap();
        let dir = d.join("unzipped");
        zip::ZipArchive::new(std::fs::File::open(&fmu).unwrap())
            .unwrap()
            .extract(&dir)
            .unwrap();
        let e = err(Slave::instantiate(&dir, "ch4_pose", "{0-1-2}", "i", &fmu));
        assert!(e.contains("ch4_pose.fmu: fmi2Instantiate failed"), "{e}");
        assert!(e.contains("GUID mismatch"), "{e}");
        let mut s = Slave::instantiate(&dir, "ch4_pose", &guid, "i", &fmu).unwrap();
        s.setup_experiment(0.0, None).unwrap();
        s.enter_initialization_mode().unwrap();
        s.exit_initialization_mode().unwrap();
        let e = format!("{:#}", s.do_step(1.0, 1e-3).unwrap_err());
        assert!(
            e.contains("ch4_pose.fmu: fmi2DoStep(t = 1, h = 0.001) returned fmi2Error"),
            "{e}"
        );
        assert!(e.contains("the FMU is at t = 0"), "{e}");
        s.do_step(0.0, 1e-3).unwrap();
        drop(s);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn resource_uris_are_percent_encoded() {
        let u = file_uri(Path::new("/tmp/a b/c[k=1,seed=2]/resources")).unwrap();
        assert_eq!(u, "file:///tmp/a%20b/c%5Bk%3D1%2Cseed%3D2%5D/resources");
    }
}
