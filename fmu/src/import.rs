//! FMI 2.0 Co-Simulation import (feature `import`), beside the exporter so
//! both use the one declaration of the C ABI in the workspace: `fmi-sys`'s
//! (its `Fmi2Binding` opens the library with `libloading`). A master finds
//! everything in the standard's metadata: [`ModelDescription`] reads the
//! GUID, the `modelIdentifier`, the default experiment and the value
//! reference of every variable by name from `modelDescription.xml`
//! (quick-xml), and [`Ssd`] the components and connections of an SSP's
//! `SystemStructure.ssd`; nothing is taken from the exporter's tables.
//! Sections cited are those of the FMI 2.0 standard (2014).

use fmi_sys::fmi2::*;
use quick_xml::events::{BytesStart, Event};
use std::collections::BTreeMap;
use std::ffi::{c_char, c_void, CStr, CString};
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// An import failure; the message names the file and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportError(pub String);

impl fmt::Display for ImportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ImportError {}

pub type Result<T> = std::result::Result<T, ImportError>;

fn fail<T>(m: impl Into<String>) -> Result<T> {
    Err(ImportError(m.into()))
}

// ------------------------------------------------------------ XML metadata

/// The type element of a `ScalarVariable` (§2.2.7).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VarKind {
    Real,
    Integer,
    Boolean,
    String,
    Enumeration,
}

impl VarKind {
    fn of(tag: &str) -> Option<VarKind> {
        Some(match tag {
            "Real" => VarKind::Real,
            "Integer" => VarKind::Integer,
            "Boolean" => VarKind::Boolean,
            "String" => VarKind::String,
            "Enumeration" => VarKind::Enumeration,
            _ => return None,
        })
    }
}

/// One `ScalarVariable`.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub value_reference: u32,
    pub kind: VarKind,
    /// `causality` (default "local", §2.2.7).
    pub causality: String,
}

/// What a Co-Simulation master needs from `modelDescription.xml`.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDescription {
    /// The file, for messages.
    pub label: String,
    pub guid: String,
    /// `CoSimulation/@modelIdentifier`.
    pub model_identifier: String,
    pub start_time: Option<f64>,
    pub stop_time: Option<f64>,
    pub step_size: Option<f64>,
    pub variables: BTreeMap<String, Variable>,
}

/// Attributes of one element as (name, value), values unescaped.
fn attributes(e: &BytesStart, label: &str) -> Result<BTreeMap<String, String>> {
    let mut out = BTreeMap::new();
    for a in e.attributes() {
        let a = a.map_err(|x| ImportError(format!("{label}: malformed attribute: {x}")))?;
        let key = a.key.as_ref().to_string();
        let v = a
            .normalized_value(quick_xml::XmlVersion::Implicit1_0)
            .map_err(|x| ImportError(format!("{label}: attribute {key}: {x}")))?;
        out.insert(key, v.into_owned());
    }
    Ok(out)
}

fn number(label: &str, what: &str, v: Option<&String>) -> Result<Option<f64>> {
    match v {
        None => Ok(None),
        Some(s) => match s.trim().parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(Some(x)),
            _ => fail(format!("{label}: {what} = {s:?}: not a finite number")),
        },
    }
}

impl ModelDescription {
    /// Parse `modelDescription.xml` (`label` names it in errors).
    pub fn parse(xml: &str, label: &str) -> Result<ModelDescription> {
        let mut r = quick_xml::Reader::from_str(xml);
        let mut md = ModelDescription {
            label: label.to_string(),
            guid: String::new(),
            model_identifier: String::new(),
            start_time: None,
            stop_time: None,
            step_size: None,
            variables: BTreeMap::new(),
        };
        let mut root = false;
        // The ScalarVariable being read: name, value reference, causality, kind.
        let mut open: Option<(String, u32, String, Option<VarKind>)> = None;
        loop {
            let ev = r.read_event().map_err(|e| {
                ImportError(format!(
                    "{label}: not well-formed XML at byte {}: {e}",
                    r.error_position()
                ))
            })?;
            let (e, empty) = match &ev {
                Event::Start(e) => (e, false),
                Event::Empty(e) => (e, true),
                Event::End(e) if e.name().as_ref() == "ScalarVariable" => {
                    md.close(open.take())?;
                    continue;
                }
                Event::Eof => break,
                _ => continue,
            };
            match e.name().as_ref() {
                "fmiModelDescription" => {
                    let a = attributes(e, label)?;
                    match a.get("fmiVersion").map(String::as_str) {
                        Some("2.0") => {}
                        v => {
                            return fail(format!(
                                "{label}: fmiModelDescription/@fmiVersion = {v:?}: only FMI 2.0 can be imported"
                            ))
                        }
                    }
                    md.guid = a.get("guid").cloned().unwrap_or_default();
                    root = true;
                }
                "CoSimulation" => {
                    let a = attributes(e, label)?;
                    md.model_identifier = a.get("modelIdentifier").cloned().unwrap_or_default();
                }
                "DefaultExperiment" => {
                    let a = attributes(e, label)?;
                    md.start_time =
                        number(label, "DefaultExperiment/@startTime", a.get("startTime"))?;
                    md.stop_time = number(label, "DefaultExperiment/@stopTime", a.get("stopTime"))?;
                    md.step_size = number(label, "DefaultExperiment/@stepSize", a.get("stepSize"))?;
                }
                "ScalarVariable" => {
                    let a = attributes(e, label)?;
                    let name = a.get("name").cloned().unwrap_or_default();
                    let vr = a.get("valueReference").map(|s| s.parse::<u32>());
                    let Some(Ok(vr)) = vr else {
                        return fail(format!(
                            "{label}: ScalarVariable {name:?}: valueReference = {:?}: not an unsigned integer",
                            a.get("valueReference")
                        ));
                    };
                    let causality = a
                        .get("causality")
                        .cloned()
                        .unwrap_or_else(|| "local".into());
                    let sv = (name, vr, causality, None);
                    if empty {
                        md.close(Some(sv))?;
                    } else {
                        open = Some(sv);
                    }
                }
                tag => {
                    if let (Some(sv), Some(k)) = (open.as_mut(), VarKind::of(tag)) {
                        sv.3.get_or_insert(k);
                    }
                }
            }
        }
        if !root {
            return fail(format!("{label}: no fmiModelDescription element"));
        }
        if md.guid.is_empty() {
            return fail(format!("{label}: fmiModelDescription has no guid"));
        }
        if md.model_identifier.is_empty() {
            return fail(format!(
                "{label}: no CoSimulation element with a modelIdentifier (not a Co-Simulation FMU)"
            ));
        }
        Ok(md)
    }

    fn close(&mut self, sv: Option<(String, u32, String, Option<VarKind>)>) -> Result<()> {
        let Some((name, value_reference, causality, kind)) = sv else {
            return Ok(());
        };
        let Some(kind) = kind else {
            return fail(format!(
                "{}: ScalarVariable {name:?} has no type element (Real, Integer, Boolean, String, Enumeration)",
                self.label
            ));
        };
        let v = Variable {
            value_reference,
            kind,
            causality,
        };
        if self.variables.insert(name.clone(), v).is_some() {
            return fail(format!(
                "{}: ScalarVariable {name:?} is declared twice",
                self.label
            ));
        }
        Ok(())
    }

    /// The value reference of variable `name`, which must be of `kind`.
    pub fn vr(&self, name: &str, kind: VarKind) -> Result<u32> {
        match self.variables.get(name) {
            Some(v) if v.kind == kind => Ok(v.value_reference),
            Some(v) => fail(format!(
                "{}: variable {name:?} is {:?}, expected {kind:?}",
                self.label, v.kind
            )),
            None => fail(format!(
                "{}: modelDescription.xml has no variable {name:?}",
                self.label
            )),
        }
    }

    /// [`ModelDescription::vr`] of every name.
    pub fn vrs<S: AsRef<str>>(
        &self,
        names: impl IntoIterator<Item = S>,
        kind: VarKind,
    ) -> Result<Vec<u32>> {
        names
            .into_iter()
            .map(|n| self.vr(n.as_ref(), kind))
            .collect()
    }
}

/// One `ssd:Connection`: `start_element.start_connector` →
/// `end_element.end_connector` (SSP 1.0 §5.3.6).
#[derive(Debug, Clone, PartialEq)]
pub struct Connection {
    pub start_element: String,
    pub start_connector: String,
    pub end_element: String,
    pub end_connector: String,
}

/// What a master needs from an SSP's `SystemStructure.ssd`: the
/// components (name, source inside the archive) and the connections.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Ssd {
    pub components: Vec<(String, String)>,
    pub connections: Vec<Connection>,
    pub stop_time: Option<f64>,
}

impl Ssd {
    pub fn parse(xml: &str, label: &str) -> Result<Ssd> {
        let mut r = quick_xml::Reader::from_str(xml);
        let mut ssd = Ssd::default();
        let mut root = false;
        loop {
            let ev = r.read_event().map_err(|e| {
                ImportError(format!(
                    "{label}: not well-formed XML at byte {}: {e}",
                    r.error_position()
                ))
            })?;
            let e = match &ev {
                Event::Start(e) | Event::Empty(e) => e,
                Event::Eof => break,
                _ => continue,
            };
            // Namespace prefixes vary between tools: match local names.
            match e.local_name().as_ref() {
                "SystemStructureDescription" => root = true,
                "Component" => {
                    let a = attributes(e, label)?;
                    let (Some(n), Some(s)) = (a.get("name"), a.get("source")) else {
                        return fail(format!("{label}: a Component without name or source"));
                    };
                    ssd.components.push((n.clone(), s.clone()));
                }
                "Connection" => {
                    let a = attributes(e, label)?;
                    let get = |k: &str| {
                        a.get(k).cloned().ok_or_else(|| {
                            ImportError(format!("{label}: a Connection without {k}"))
                        })
                    };
                    ssd.connections.push(Connection {
                        start_element: get("startElement")?,
                        start_connector: get("startConnector")?,
                        end_element: get("endElement")?,
                        end_connector: get("endConnector")?,
                    });
                }
                "DefaultExperiment" => {
                    let a = attributes(e, label)?;
                    ssd.stop_time =
                        number(label, "DefaultExperiment/@stopTime", a.get("stopTime"))?;
                }
                _ => {}
            }
        }
        if !root {
            return fail(format!("{label}: no SystemStructureDescription element"));
        }
        Ok(ssd)
    }
}

/// Extract the zip archive `file` (an `.fmu` or `.ssp`) into `dir`
/// (emptied first).
pub fn unzip(file: &Path, dir: &Path) -> Result<()> {
    let _ = std::fs::remove_dir_all(dir);
    let f = std::fs::File::open(file)
        .map_err(|e| ImportError(format!("cannot open {}: {e}", file.display())))?;
    zip::ZipArchive::new(f)
        .and_then(|mut z| z.extract(dir))
        .map_err(|e| {
            ImportError(format!(
                "cannot unzip {} into {}: {e}",
                file.display(),
                dir.display()
            ))
        })
}

/// Unzip the FMU `file` into `dir` and read its `modelDescription.xml`.
pub fn unpack(file: &Path, dir: &Path) -> Result<ModelDescription> {
    unzip(file, dir)?;
    let md = dir.join("modelDescription.xml");
    let xml = std::fs::read_to_string(&md)
        .map_err(|e| ImportError(format!("{}: no modelDescription.xml: {e}", file.display())))?;
    ModelDescription::parse(&xml, &format!("{}: modelDescription.xml", file.display()))
}

// ------------------------------------------------------------------ the ABI

// bindgen names the C enum's constants as C does.
#[allow(non_upper_case_globals)]
fn status_name(s: fmi2Status) -> String {
    match s {
        fmi2Status_fmi2OK => "fmi2OK".into(),
        fmi2Status_fmi2Warning => "fmi2Warning".into(),
        fmi2Status_fmi2Discard => "fmi2Discard".into(),
        fmi2Status_fmi2Error => "fmi2Error".into(),
        fmi2Status_fmi2Fatal => "fmi2Fatal".into(),
        fmi2Status_fmi2Pending => "fmi2Pending".into(),
        n => format!("status {n}"),
    }
}

/// Log lines an instance keeps for error messages (the latest).
const KEPT_MESSAGES: usize = 8;

/// Where the logger callback puts messages (`componentEnvironment`).
struct LogSink {
    lines: Mutex<Vec<String>>,
}

/// The logger with the five named parameters of `fmi2CallbackLogger`.
/// The standard's logger is variadic (`message` is a printf format) and
/// stable Rust cannot define a variadic function; on the C ABIs FMI names
/// (x86-64 System V and Windows, AArch64) the named parameters of a
/// variadic call are passed exactly as in a non-variadic one, and this
/// logger never reads the variable part (visync's FMU passes the message
/// preformatted, with `%` doubled).
unsafe extern "C" fn logger(
    env: fmi2ComponentEnvironment,
    _instance: fmi2String,
    status: fmi2Status,
    category: fmi2String,
    message: fmi2String,
) {
    // Never unwind into the FMU.
    let _ = std::panic::catch_unwind(|| {
        if env.is_null() {
            return;
        }
        let text = |s: *const c_char| {
            if s.is_null() {
                String::new()
            } else {
                // SAFETY: the FMU passes NUL-terminated strings valid for the call.
                unsafe { CStr::from_ptr(s) }.to_string_lossy().into_owned()
            }
        };
        // SAFETY: `env` is the `LogSink` this importer registered, boxed in
        // the `Slave`, which outlives the instance (freed first in `Drop`).
        let sink = unsafe { &*(env as *const LogSink) };
        let line = format!(
            "[{}] {}: {}",
            status_name(status),
            text(category),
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

type NamedLogger =
    unsafe extern "C" fn(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String);

/// `file://` URI of an absolute directory, percent-encoded (§2.1.5: the
/// resource location is a URI, RFC 3986).
pub fn file_uri(dir: &Path) -> Result<String> {
    let abs = std::path::absolute(dir)
        .map_err(|e| ImportError(format!("cannot make {} absolute: {e}", dir.display())))?;
    let Some(s) = abs.to_str() else {
        return fail(format!("{} is not valid UTF-8", abs.display()));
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
    component: fmi2Component,
    /// Read by the logger through `componentEnvironment`.
    sink: Box<LogSink>,
    /// The FMU may keep the pointer to its callbacks (§2.1.5): they live here.
    _callbacks: Box<fmi2CallbackFunctions>,
    /// The `.fmu` file, for messages.
    fmu: String,
    // Last: unloaded after the instance is freed.
    lib: Fmi2Binding,
}

// SAFETY: the instance is only called through `&mut self`, one call at a
// time, which FMI 2.0 allows from any thread.
unsafe impl Send for Slave {}

/// The entry points a Co-Simulation master calls; checked at load so a
/// later call cannot meet a missing symbol.
const REQUIRED: [&str; 11] = [
    "fmi2Instantiate",
    "fmi2FreeInstance",
    "fmi2SetupExperiment",
    "fmi2EnterInitializationMode",
    "fmi2ExitInitializationMode",
    "fmi2Terminate",
    "fmi2GetReal",
    "fmi2SetReal",
    "fmi2GetBoolean",
    "fmi2SetBoolean",
    "fmi2DoStep",
];

fn missing(b: &Fmi2Binding) -> Option<&'static str> {
    let ok = [
        b.fmi2Instantiate.is_ok(),
        b.fmi2FreeInstance.is_ok(),
        b.fmi2SetupExperiment.is_ok(),
        b.fmi2EnterInitializationMode.is_ok(),
        b.fmi2ExitInitializationMode.is_ok(),
        b.fmi2Terminate.is_ok(),
        b.fmi2GetReal.is_ok(),
        b.fmi2SetReal.is_ok(),
        b.fmi2GetBoolean.is_ok(),
        b.fmi2SetBoolean.is_ok(),
        b.fmi2DoStep.is_ok(),
    ];
    REQUIRED.iter().zip(ok).find(|(_, ok)| !ok).map(|(n, _)| *n)
}

impl Slave {
    /// Instantiate the unzipped FMU `dir` as its description says (GUID,
    /// `modelIdentifier`).
    pub fn open(dir: &Path, md: &ModelDescription, instance_name: &str) -> Result<Slave> {
        let label = md.label.trim_end_matches(": modelDescription.xml");
        Slave::instantiate(
            dir,
            &md.model_identifier,
            &md.guid,
            instance_name,
            Path::new(label),
        )
    }

    /// Load `binaries/<platform>/<model_identifier>.so` from the unzipped
    /// FMU `dir` and `fmi2Instantiate` it as Co-Simulation with logging on.
    /// `fmu` names the `.fmu` file in errors.
    pub fn instantiate(
        dir: &Path,
        model_identifier: &str,
        guid: &str,
        instance_name: &str,
        fmu: &Path,
    ) -> Result<Slave> {
        let label = fmu.display().to_string();
        let so: PathBuf = dir
            .join("binaries")
            .join(crate::package::platform())
            .join(format!(
                "{model_identifier}{}",
                std::env::consts::DLL_SUFFIX
            ));
        if !so.is_file() {
            return fail(format!(
                "{label}: no binary {} for this platform in the FMU",
                so.display()
            ));
        }
        // SAFETY: loading runs the library's initialisers; the symbols are
        // typed by fmi-sys from the standard's headers.
        let lib = unsafe { Fmi2Binding::new(&so) }
            .map_err(|e| ImportError(format!("{label}: cannot load {}: {e}", so.display())))?;
        if let Some(name) = missing(&lib) {
            return fail(format!(
                "{label}: the FMU library has no {name}; it was not built with the FMI API: \
                 run `cargo build --release -p visync-fmu`"
            ));
        }
        let sink = Box::new(LogSink {
            lines: Mutex::new(vec![]),
        });
        // SAFETY: see `logger`: only the named parameters are read.
        let log = unsafe {
            std::mem::transmute::<
                NamedLogger,
                unsafe extern "C" fn(
                    fmi2ComponentEnvironment,
                    fmi2String,
                    fmi2Status,
                    fmi2String,
                    fmi2String,
                    ...
                ),
            >(logger)
        };
        let callbacks = Box::new(fmi2CallbackFunctions {
            logger: Some(log),
            allocateMemory: Some(libc::calloc),
            freeMemory: Some(libc::free),
            stepFinished: None,
            componentEnvironment: &*sink as *const LogSink as *mut c_void,
        });
        let cstr = |s: &str, what: &str| {
            CString::new(s).map_err(|_| ImportError(format!("{label}: {what} contains a NUL byte")))
        };
        let name = cstr(instance_name, "the instance name")?;
        let guid_c = cstr(guid, "the GUID")?;
        let resources = cstr(&file_uri(&dir.join("resources"))?, "the resource path")?;
        // SAFETY: every pointer is a valid NUL-terminated string or the
        // callbacks struct, all alive for the call (the callbacks for the
        // instance's life: they are kept in the `Slave`).
        let component = unsafe {
            lib.fmi2Instantiate(
                name.as_ptr(),
                fmi2Type_fmi2CoSimulation,
                guid_c.as_ptr(),
                resources.as_ptr(),
                &*callbacks,
                fmi2False as fmi2Boolean,
                fmi2True as fmi2Boolean,
            )
        };
        let slave = Slave {
            component,
            sink,
            _callbacks: callbacks,
            fmu: label,
            lib,
        };
        if slave.component.is_null() {
            return fail(format!(
                "{}: fmi2Instantiate failed{}",
                slave.fmu,
                slave.messages()
            ));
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
    fn check(&self, function: &str, status: fmi2Status) -> Result<()> {
        if status == fmi2Status_fmi2OK || status == fmi2Status_fmi2Warning {
            return Ok(());
        }
        fail(format!(
            "{}: {function} returned {}{}",
            self.fmu,
            status_name(status),
            self.messages()
        ))
    }

    fn lengths(what: &str, vrs: usize, vals: usize) -> Result<()> {
        if vrs != vals {
            return fail(format!("{what}: {vrs} value references, {vals} values"));
        }
        Ok(())
    }

    pub fn setup_experiment(&mut self, start: f64, stop: Option<f64>) -> Result<()> {
        // SAFETY: `component` is a live instance of this library.
        let s = unsafe {
            self.lib.fmi2SetupExperiment(
                self.component,
                fmi2False as fmi2Boolean,
                0.0,
                start,
                stop.is_some() as fmi2Boolean,
                stop.unwrap_or(0.0),
            )
        };
        self.check("fmi2SetupExperiment", s)
    }

    pub fn enter_initialization_mode(&mut self) -> Result<()> {
        // SAFETY: as in `setup_experiment`.
        let s = unsafe { self.lib.fmi2EnterInitializationMode(self.component) };
        self.check("fmi2EnterInitializationMode", s)
    }

    pub fn exit_initialization_mode(&mut self) -> Result<()> {
        // SAFETY: as in `setup_experiment`.
        let s = unsafe { self.lib.fmi2ExitInitializationMode(self.component) };
        self.check("fmi2ExitInitializationMode", s)
    }

    pub fn terminate(&mut self) -> Result<()> {
        // SAFETY: as in `setup_experiment`.
        let s = unsafe { self.lib.fmi2Terminate(self.component) };
        self.check("fmi2Terminate", s)
    }

    pub fn do_step(&mut self, t: f64, h: f64) -> Result<()> {
        // SAFETY: as in `setup_experiment`.
        let s = unsafe {
            self.lib
                .fmi2DoStep(self.component, t, h, fmi2True as fmi2Boolean)
        };
        self.check(&format!("fmi2DoStep(t = {t}, h = {h})"), s)
    }

    pub fn get_real(&mut self, vrs: &[u32], out: &mut [f64]) -> Result<()> {
        Self::lengths("fmi2GetReal", vrs.len(), out.len())?;
        // SAFETY: both arrays hold `vrs.len()` elements.
        let s = unsafe {
            self.lib
                .fmi2GetReal(self.component, vrs.as_ptr(), vrs.len(), out.as_mut_ptr())
        };
        self.check("fmi2GetReal", s)
    }

    pub fn set_real(&mut self, vrs: &[u32], values: &[f64]) -> Result<()> {
        Self::lengths("fmi2SetReal", vrs.len(), values.len())?;
        // SAFETY: both arrays hold `vrs.len()` elements.
        let s = unsafe {
            self.lib
                .fmi2SetReal(self.component, vrs.as_ptr(), vrs.len(), values.as_ptr())
        };
        self.check("fmi2SetReal", s)
    }

    /// `fmi2SetInteger`; not in `REQUIRED` (the campaign masters set no
    /// integers), so its absence is an error here, not at load.
    pub fn set_integer(&mut self, vrs: &[u32], values: &[i32]) -> Result<()> {
        Self::lengths("fmi2SetInteger", vrs.len(), values.len())?;
        if self.lib.fmi2SetInteger.is_err() {
            return fail(format!(
                "{}: the FMU library has no fmi2SetInteger",
                self.fmu
            ));
        }
        // SAFETY: both arrays hold `vrs.len()` elements; the symbol exists.
        let s = unsafe {
            self.lib
                .fmi2SetInteger(self.component, vrs.as_ptr(), vrs.len(), values.as_ptr())
        };
        self.check("fmi2SetInteger", s)
    }

    pub fn get_boolean(&mut self, vrs: &[u32], out: &mut [bool]) -> Result<()> {
        Self::lengths("fmi2GetBoolean", vrs.len(), out.len())?;
        let mut raw: Vec<fmi2Boolean> = vec![0; vrs.len()];
        // SAFETY: both arrays hold `vrs.len()` elements.
        let s = unsafe {
            self.lib
                .fmi2GetBoolean(self.component, vrs.as_ptr(), vrs.len(), raw.as_mut_ptr())
        };
        self.check("fmi2GetBoolean", s)?;
        for (o, r) in out.iter_mut().zip(raw) {
            *o = r != 0;
        }
        Ok(())
    }

    pub fn set_boolean(&mut self, vrs: &[u32], values: &[bool]) -> Result<()> {
        Self::lengths("fmi2SetBoolean", vrs.len(), values.len())?;
        let raw: Vec<fmi2Boolean> = values.iter().map(|&b| b as fmi2Boolean).collect();
        // SAFETY: both arrays hold `vrs.len()` elements.
        let s = unsafe {
            self.lib
                .fmi2SetBoolean(self.component, vrs.as_ptr(), vrs.len(), raw.as_ptr())
        };
        self.check("fmi2SetBoolean", s)
    }
}

impl Drop for Slave {
    fn drop(&mut self) {
        if !self.component.is_null() {
            // SAFETY: a live instance, freed once; the library is still
            // loaded (fields drop after this).
            unsafe { self.lib.fmi2FreeInstance(self.component) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MD: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{1-2}">
  <CoSimulation modelIdentifier="m_id"/>
  <DefaultExperiment startTime="0.0" stopTime="5.0" stepSize="0.001"/>
  <ModelVariables>
    <ScalarVariable name="body2.p[1]" valueReference="7" causality="output"><Real/></ScalarVariable>
    <ScalarVariable name="edge[1].dropped" valueReference="3" causality="input">
      <Boolean start="false"/>
    </ScalarVariable>
    <ScalarVariable name="a&amp;b" valueReference="9"><Integer/></ScalarVariable>
  </ModelVariables>
</fmiModelDescription>"#;

    #[test]
    fn value_references_come_from_the_description_by_name() {
        let md = ModelDescription::parse(MD, "x.fmu").unwrap();
        assert_eq!(md.guid, "{1-2}");
        assert_eq!(md.model_identifier, "m_id");
        assert_eq!(
            (md.start_time, md.stop_time, md.step_size),
            (Some(0.0), Some(5.0), Some(0.001))
        );
        assert_eq!(md.vr("body2.p[1]", VarKind::Real), Ok(7));
        assert_eq!(md.vr("edge[1].dropped", VarKind::Boolean), Ok(3));
        assert_eq!(md.vr("a&b", VarKind::Integer), Ok(9));
        assert_eq!(md.variables["body2.p[1]"].causality, "output");
        assert_eq!(md.variables["a&b"].causality, "local");
        let e = md.vr("body9.p[1]", VarKind::Real).unwrap_err().0;
        assert_eq!(
            e,
            "x.fmu: modelDescription.xml has no variable \"body9.p[1]\""
        );
        let e = md.vr("body2.p[1]", VarKind::Boolean).unwrap_err().0;
        assert!(e.contains("is Real, expected Boolean"), "{e}");
    }

    #[test]
    fn malformed_descriptions_are_refused_naming_the_file_and_field() {
        let e = |xml: &str| ModelDescription::parse(xml, "f.xml").unwrap_err().0;
        assert!(e(&MD.replace("2.0\"", "3.0\"")).contains("@fmiVersion = Some(\"3.0\")"));
        assert!(
            e(&MD.replace(r#"valueReference="7""#, r#"valueReference="-1""#))
                .contains("\"body2.p[1]\": valueReference = Some(\"-1\")")
        );
        let twice =
            r#"<ScalarVariable name="body2.p[1]" valueReference="8"><Real/></ScalarVariable>"#;
        assert!(
            e(&MD.replace("</ModelVariables>", &format!("{twice}</ModelVariables>")))
                .contains("declared twice")
        );
        assert!(
            e(&MD.replace("<CoSimulation modelIdentifier=\"m_id\"/>", ""))
                .contains("not a Co-Simulation FMU")
        );
        assert!(e(&MD.replace("stopTime=\"5.0\"", "stopTime=\"inf\"")).contains("stopTime"));
        assert!(e(&MD.replace("<Real/>", "")).contains("has no type element"));
        assert!(e(&MD[..200]).starts_with("f.xml: "));
    }

    #[test]
    fn ssd_components_and_connections_are_read_by_local_name() {
        let x = r#"<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" name="s">
  <ssd:System name="s"><ssd:Elements>
    <ssd:Component name="body1" source="resources/body1.fmu"/>
    <ssd:Component name="body2" source="resources/body2.fmu"><ssd:Connectors/></ssd:Component>
  </ssd:Elements><ssd:Connections>
    <ssd:Connection startElement="body1" startConnector="p[1]" endElement="body2" endConnector="target[1].p[1]"/>
  </ssd:Connections></ssd:System>
  <ssd:DefaultExperiment startTime="0.0" stopTime="5.0"/>
</ssd:SystemStructureDescription>"#;
        let s = Ssd::parse(x, "s.ssd").unwrap();
        assert_eq!(s.components.len(), 2);
        assert_eq!(
            s.components[1],
            ("body2".into(), "resources/body2.fmu".into())
        );
        assert_eq!(s.connections[0].end_connector, "target[1].p[1]");
        assert_eq!(s.stop_time, Some(5.0));
        let e = Ssd::parse("<a/>", "s.ssd").unwrap_err().0;
        assert_eq!(e, "s.ssd: no SystemStructureDescription element");
    }

    #[test]
    fn resource_uris_are_percent_encoded() {
        let u = file_uri(Path::new("/tmp/a b/c[k=1,seed=2]/resources")).unwrap();
        assert_eq!(u, "file:///tmp/a%20b/c%5Bk%3D1%2Cseed%3D2%5D/resources");
    }
}
