//! The fmi2 co-simulation entry points of an exported FMU (feature `slave`,
//! turned on only by the cdylib crate capsimo-fmu): a `DynamicModel` named by
//! `resources/capsimo-model.toml` behind the FMI 2.0 C interface. Value
//! reference i is signal i; every variable is a Real.

use crate::export::{ModelResource, MODEL_FILE};
use crate::ffi::{
    Fmi2Boolean, Fmi2Byte, Fmi2CallbackFunctions, Fmi2CallbackLogger, Fmi2Component, Fmi2ComponentEnvironment,
    Fmi2FmuState, Fmi2Integer, Fmi2Real, Fmi2Status, Fmi2String, Fmi2Type, Fmi2ValueReference, FMI2_CO_SIMULATION,
    FMI2_DISCARD, FMI2_ERROR, FMI2_OK,
};
use capsimo::model::{Causality, DynamicModel, SavedState};
use std::ffi::{CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Mode {
    Instantiated,
    Initialization,
    Stepping,
    Terminated,
    /// After a failed step or call: only reset and free are allowed.
    Failed,
}

/// The importer's logger: FMI 2.0's variadic one or FMI 3.0's.
#[derive(Clone, Copy)]
pub(crate) enum Logger {
    V2(Option<Fmi2CallbackLogger>),
    V3(Option<crate::ffi::Fmi3LogMessage>),
}

pub(crate) struct Slave {
    pub(crate) model: Box<dyn DynamicModel>,
    pub(crate) instance: CString,
    pub(crate) logger: Logger,
    pub(crate) env: Fmi2ComponentEnvironment,
    pub(crate) logging_on: bool,
    pub(crate) mode: Mode,
    /// FMU time of model time 0 (the setup's startTime).
    pub(crate) start_time_s: f64,
    /// Values set before initialization ended, re-applied after the model's reset.
    pub(crate) pending: Vec<(usize, f64)>,
}

pub(crate) struct Snapshot {
    pub(crate) saved: SavedState,
    pub(crate) mode: Mode,
    pub(crate) start_time_s: f64,
}

pub(crate) type CallResult = Result<Fmi2Status, (Fmi2Status, String)>;

impl Slave {
    pub(crate) fn log(&self, status: Fmi2Status, category: &str, message: &str) {
        match self.logger {
            Logger::V2(l) => log_to(l, self.env, &self.instance, status, category, message),
            Logger::V3(l) => log3_to(l, self.env, status, category, message),
        }
    }

    pub(crate) fn now_s(&self) -> f64 {
        self.start_time_s + self.model.time()
    }

    pub(crate) fn signal(&self, vr: Fmi2ValueReference) -> Result<usize, (Fmi2Status, String)> {
        let i = vr as usize;
        if i < self.model.signals().len() {
            Ok(i)
        } else {
            Err((FMI2_ERROR, format!("unknown value reference {vr}")))
        }
    }

    pub(crate) fn set_real(&mut self, vr: Fmi2ValueReference, value: f64) -> CallResult {
        let i = self.signal(vr)?;
        let info = &self.model.signals()[i];
        if !info.causality.settable() {
            return Err((
                FMI2_ERROR,
                format!("variable '{}' is {} and cannot be set", info.name, info.causality),
            ));
        }
        match self.mode {
            Mode::Instantiated | Mode::Initialization => {
                self.pending.retain(|(s, _)| *s != i);
                self.pending.push((i, value));
            }
            Mode::Stepping if info.causality == Causality::Parameter => {
                return Err((
                    FMI2_ERROR,
                    format!("parameter '{}' is fixed: set it before initialization", info.name),
                ));
            }
            Mode::Stepping => {}
            Mode::Terminated | Mode::Failed => return Err((FMI2_ERROR, "fmi2SetReal not allowed now".into())),
        }
        let name = info.name.clone();
        self.model
            .set(i, value)
            .map_err(|e| (FMI2_ERROR, format!("set '{name}' = {value}: {}", e.0)))?;
        Ok(FMI2_OK)
    }
}

/// Send one message to the importer's logger, if it gave one.
fn log_to(
    logger: Option<Fmi2CallbackLogger>,
    env: Fmi2ComponentEnvironment,
    instance: &CStr,
    status: Fmi2Status,
    category: &str,
    message: &str,
) {
    let Some(logger) = logger else { return };
    let cat = CString::new(category.replace('\0', " ")).unwrap_or_default();
    let msg = CString::new(message.replace('\0', " ")).unwrap_or_default();
    // SAFETY: the importer's logger is printf-like; we pass the format "%s"
    // with one NUL-terminated string, and the environment it gave us.
    unsafe {
        logger(
            env,
            instance.as_ptr(),
            status,
            cat.as_ptr(),
            c"%s".as_ptr(),
            msg.as_ptr(),
        )
    };
}

/// Send one message to an FMI 3.0 importer's logger, if it gave one.
fn log3_to(
    logger: Option<crate::ffi::Fmi3LogMessage>,
    env: Fmi2ComponentEnvironment,
    status: Fmi2Status,
    category: &str,
    message: &str,
) {
    let Some(logger) = logger else { return };
    let cat = CString::new(category.replace('\0', " ")).unwrap_or_default();
    let msg = CString::new(message.replace('\0', " ")).unwrap_or_default();
    logger(env, status, cat.as_ptr(), msg.as_ptr());
}

/// Run `f` on the slave behind `c`, catching panics; errors are logged and returned as their status.
pub(crate) fn with_slave(c: Fmi2Component, function: &str, f: impl FnOnce(&mut Slave) -> CallResult) -> Fmi2Status {
    if c.is_null() {
        return FMI2_ERROR;
    }
    // SAFETY: a non-null component is one we made in fmi2Instantiate with
    // Box::into_raw and not yet freed (the FMI calling rules); calls on one
    // component do not overlap.
    let slave = unsafe { &mut *(c as *mut Slave) };
    match catch_unwind(AssertUnwindSafe(|| f(slave))) {
        Ok(Ok(st)) => st,
        Ok(Err((st, msg))) => {
            if st >= FMI2_ERROR {
                slave.mode = Mode::Failed;
            }
            slave.log(st, "logStatusError", &format!("{function}: {msg}"));
            st
        }
        Err(_) => {
            slave.mode = Mode::Failed;
            slave.log(FMI2_ERROR, "logStatusError", &format!("{function}: the model panicked"));
            FMI2_ERROR
        }
    }
}

/// A slice from an FMI array argument (NULL allowed when n is 0).
///
/// # Safety
/// `p` must point to `n` valid elements when `n > 0`.
pub(crate) unsafe fn slice<'a, T>(p: *const T, n: usize) -> Result<&'a [T], (Fmi2Status, String)> {
    if n == 0 {
        Ok(&[])
    } else if p.is_null() {
        Err((FMI2_ERROR, "NULL array".into()))
    } else {
        // SAFETY: the caller guarantees `n` valid elements at `p`.
        Ok(unsafe { std::slice::from_raw_parts(p, n) })
    }
}

/// A mutable slice from an FMI array argument.
///
/// # Safety
/// `p` must point to `n` writable elements when `n > 0`.
pub(crate) unsafe fn slice_mut<'a, T>(p: *mut T, n: usize) -> Result<&'a mut [T], (Fmi2Status, String)> {
    if n == 0 {
        Ok(&mut [])
    } else if p.is_null() {
        Err((FMI2_ERROR, "NULL array".into()))
    } else {
        // SAFETY: the caller guarantees `n` writable elements at `p`.
        Ok(unsafe { std::slice::from_raw_parts_mut(p, n) })
    }
}

/// Directory of a `file:` resource URI (percent-decoded).
fn resource_dir(uri: &str) -> Option<PathBuf> {
    let rest = uri
        .strip_prefix("file://localhost")
        .or_else(|| uri.strip_prefix("file://"));
    let rest = rest.or_else(|| uri.strip_prefix("file:"))?;
    let bytes = rest.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' && i + 2 < bytes.len() {
            let h = std::str::from_utf8(&bytes[i + 1..i + 3]).ok()?;
            out.push(u8::from_str_radix(h, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    Some(PathBuf::from(String::from_utf8(out).ok()?))
}

/// Read the resources and make the model; errors are messages for the logger.
fn build_model(resource_uri: &str, guid: &str) -> Result<Box<dyn DynamicModel>, String> {
    let dir =
        resource_dir(resource_uri).ok_or_else(|| format!("fmuResourceLocation '{resource_uri}' is not a file: URI"))?;
    build_model_in(&dir, guid, crate::FmiVersion::V2)
}

/// Make the model from the resources folder `dir` (FMI 3.0 passes it as a path).
///
/// The GUID (instantiation token) is checked twice: against the one the
/// exporter wrote into `resources/` (description and resources belong
/// together), and against the GUID this binary computes for the model it has
/// just built (description and *binary* belong together). The second check
/// catches an FMU packaged with a shared library from another build of
/// capsimo, whose signals differ from those the description lists: it would
/// otherwise run with shifted value references and report nonsense.
pub(crate) fn build_model_in(
    dir: &std::path::Path,
    guid: &str,
    version: crate::FmiVersion,
) -> Result<Box<dyn DynamicModel>, String> {
    let path = dir.join(MODEL_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let res: ModelResource = toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    if res.guid != guid {
        return Err(format!(
            "GUID mismatch: the importer passed {guid}, this FMU is {} (modelDescription.xml and binary disagree)",
            res.guid
        ));
    }
    let vehicle = match &res.vehicle {
        Some(f) => {
            let p = dir.join(f);
            Some(std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?)
        }
        None => None,
    };
    let origin = res
        .vehicle
        .as_ref()
        .map(|f| dir.join(f).display().to_string())
        .unwrap_or_else(|| path.display().to_string());
    let model = crate::models::resolve(&res.model, vehicle.as_deref(), &origin).map_err(|e| e.to_string())?;
    let own = crate::export::guid_for(&res.model, model.as_ref(), vehicle.as_deref(), version);
    if own != guid {
        return Err(format!(
            "this FMU's binary builds {} as {own}, but its modelDescription.xml describes {guid}: the FMU was \
             packaged with a shared library from another build of capsimo (capsimo {}); export it again with \
             the libcapsimo_fmu.so of the capsimo that writes the description",
            res.model,
            env!("CARGO_PKG_VERSION")
        ));
    }
    Ok(model)
}

pub(crate) fn text(p: Fmi2String) -> String {
    if p.is_null() {
        String::new()
    } else {
        // SAFETY: FMI strings passed to us are NUL-terminated.
        unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
    }
}

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> Fmi2String {
    c"default".as_ptr()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> Fmi2String {
    c"2.0".as_ptr()
}

/// # Safety
/// FMI calling rules: `functions` points to a valid callback struct; strings are NUL-terminated.
#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instance_name: Fmi2String,
    fmu_type: Fmi2Type,
    fmu_guid: Fmi2String,
    fmu_resource_location: Fmi2String,
    functions: *const Fmi2CallbackFunctions,
    _visible: Fmi2Boolean,
    logging_on: Fmi2Boolean,
) -> Fmi2Component {
    let (logger, env) = if functions.is_null() {
        (None, std::ptr::null_mut())
    } else {
        // SAFETY: the importer passes a valid callback struct; we copy what we need.
        let f = unsafe { &*functions };
        (f.logger, f.component_environment)
    };
    let name = text(instance_name);
    let result = catch_unwind(|| {
        if fmu_type != FMI2_CO_SIMULATION {
            return Err("this FMU supports Co-Simulation only".to_string());
        }
        build_model(&text(fmu_resource_location), &text(fmu_guid))
    });
    let instance = CString::new(name.replace('\0', " ")).unwrap_or_default();
    let fail = |msg: &str| {
        log_to(
            logger,
            env,
            &instance,
            FMI2_ERROR,
            "logStatusError",
            &format!("fmi2Instantiate: {msg}"),
        );
        std::ptr::null_mut()
    };
    match result {
        Ok(Ok(model)) => {
            let slave = Slave {
                model,
                instance: instance.clone(),
                logger: Logger::V2(logger),
                env,
                logging_on: logging_on != 0,
                mode: Mode::Instantiated,
                start_time_s: 0.0,
                pending: Vec::new(),
            };
            if slave.logging_on {
                slave.log(FMI2_OK, "logAll", "instantiated");
            }
            Box::into_raw(Box::new(slave)) as Fmi2Component
        }
        Ok(Err(msg)) => fail(&msg),
        Err(_) => fail("the model panicked"),
    }
}

/// # Safety
/// `c` is a component from fmi2Instantiate, freed once.
#[no_mangle]
pub unsafe extern "C" fn fmi2FreeInstance(c: Fmi2Component) {
    if !c.is_null() {
        // SAFETY: `c` came from Box::into_raw in fmi2Instantiate and is freed once.
        drop(unsafe { Box::from_raw(c as *mut Slave) });
    }
}

/// # Safety
/// `categories` holds `n` strings.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: Fmi2Component,
    logging_on: Fmi2Boolean,
    _n: usize,
    _categories: *const Fmi2String,
) -> Fmi2Status {
    with_slave(c, "fmi2SetDebugLogging", |s| {
        s.logging_on = logging_on != 0;
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2SetupExperiment(
    c: Fmi2Component,
    _tolerance_defined: Fmi2Boolean,
    _tolerance: Fmi2Real,
    start_time: Fmi2Real,
    _stop_time_defined: Fmi2Boolean,
    _stop_time: Fmi2Real,
) -> Fmi2Status {
    with_slave(c, "fmi2SetupExperiment", |s| {
        if s.mode != Mode::Instantiated {
            return Err((FMI2_ERROR, "only allowed before initialization".into()));
        }
        if !start_time.is_finite() {
            return Err((FMI2_ERROR, format!("startTime {start_time} is not finite")));
        }
        s.start_time_s = start_time;
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2EnterInitializationMode(c: Fmi2Component) -> Fmi2Status {
    with_slave(c, "fmi2EnterInitializationMode", |s| {
        if s.mode != Mode::Instantiated {
            return Err((FMI2_ERROR, "not in the Instantiated state".into()));
        }
        s.mode = Mode::Initialization;
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2ExitInitializationMode(c: Fmi2Component) -> Fmi2Status {
    with_slave(c, "fmi2ExitInitializationMode", |s| {
        if s.mode != Mode::Initialization {
            return Err((FMI2_ERROR, "not in Initialization mode".into()));
        }
        s.model.reset().map_err(|e| (FMI2_ERROR, format!("reset: {}", e.0)))?;
        // Parameters first: a model may read them when inputs arrive.
        let mut pending = std::mem::take(&mut s.pending);
        pending.sort_by_key(|(i, _)| s.model.signals()[*i].causality != Causality::Parameter);
        for (i, v) in &pending {
            let name = s.model.signals()[*i].name.clone();
            s.model
                .set(*i, *v)
                .map_err(|e| (FMI2_ERROR, format!("set '{name}' = {v}: {}", e.0)))?;
        }
        s.mode = Mode::Stepping;
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2Terminate(c: Fmi2Component) -> Fmi2Status {
    with_slave(c, "fmi2Terminate", |s| {
        s.mode = Mode::Terminated;
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2Reset(c: Fmi2Component) -> Fmi2Status {
    with_slave(c, "fmi2Reset", |s| {
        s.model.reset().map_err(|e| (FMI2_ERROR, format!("reset: {}", e.0)))?;
        s.pending.clear();
        s.start_time_s = 0.0;
        s.mode = Mode::Instantiated;
        Ok(FMI2_OK)
    })
}

/// # Safety
/// `vr` and `value` hold `nvr` elements.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(
    c: Fmi2Component,
    vr: *const Fmi2ValueReference,
    nvr: usize,
    value: *mut Fmi2Real,
) -> Fmi2Status {
    with_slave(c, "fmi2GetReal", |s| {
        // SAFETY: FMI guarantees `nvr` elements in both arrays.
        let (vr, out) = unsafe { (slice(vr, nvr)?, slice_mut(value, nvr)?) };
        for (r, o) in vr.iter().zip(out.iter_mut()) {
            let i = s.signal(*r)?;
            *o = s
                .model
                .get(i)
                .map_err(|e| (FMI2_ERROR, format!("get '{}': {}", s.model.signals()[i].name, e.0)))?;
        }
        Ok(FMI2_OK)
    })
}

/// # Safety
/// `vr` and `value` hold `nvr` elements.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(
    c: Fmi2Component,
    vr: *const Fmi2ValueReference,
    nvr: usize,
    value: *const Fmi2Real,
) -> Fmi2Status {
    with_slave(c, "fmi2SetReal", |s| {
        // SAFETY: FMI guarantees `nvr` elements in both arrays.
        let (vr, vals) = unsafe { (slice(vr, nvr)?, slice(value, nvr)?) };
        for (r, v) in vr.iter().zip(vals) {
            s.set_real(*r, *v)?;
        }
        Ok(FMI2_OK)
    })
}

pub(crate) fn no_variables(c: Fmi2Component, function: &str, nvr: usize, kind: &str) -> Fmi2Status {
    with_slave(c, function, |_| {
        if nvr == 0 {
            Ok(FMI2_OK)
        } else {
            Err((FMI2_ERROR, format!("this FMU has no {kind} variables")))
        }
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetInteger(
    c: Fmi2Component,
    _vr: *const Fmi2ValueReference,
    nvr: usize,
    _v: *mut Fmi2Integer,
) -> Fmi2Status {
    no_variables(c, "fmi2GetInteger", nvr, "Integer")
}

#[no_mangle]
pub extern "C" fn fmi2SetInteger(
    c: Fmi2Component,
    _vr: *const Fmi2ValueReference,
    nvr: usize,
    _v: *const Fmi2Integer,
) -> Fmi2Status {
    no_variables(c, "fmi2SetInteger", nvr, "Integer")
}

#[no_mangle]
pub extern "C" fn fmi2GetBoolean(
    c: Fmi2Component,
    _vr: *const Fmi2ValueReference,
    nvr: usize,
    _v: *mut Fmi2Boolean,
) -> Fmi2Status {
    no_variables(c, "fmi2GetBoolean", nvr, "Boolean")
}

#[no_mangle]
pub extern "C" fn fmi2SetBoolean(
    c: Fmi2Component,
    _vr: *const Fmi2ValueReference,
    nvr: usize,
    _v: *const Fmi2Boolean,
) -> Fmi2Status {
    no_variables(c, "fmi2SetBoolean", nvr, "Boolean")
}

#[no_mangle]
pub extern "C" fn fmi2GetString(
    c: Fmi2Component,
    _vr: *const Fmi2ValueReference,
    nvr: usize,
    _v: *mut Fmi2String,
) -> Fmi2Status {
    no_variables(c, "fmi2GetString", nvr, "String")
}

#[no_mangle]
pub extern "C" fn fmi2SetString(
    c: Fmi2Component,
    _vr: *const Fmi2ValueReference,
    nvr: usize,
    _v: *const Fmi2String,
) -> Fmi2Status {
    no_variables(c, "fmi2SetString", nvr, "String")
}

/// # Safety
/// `state` points to a state slot (NULL or a state we made).
#[no_mangle]
pub unsafe extern "C" fn fmi2GetFMUstate(c: Fmi2Component, state: *mut Fmi2FmuState) -> Fmi2Status {
    with_slave(c, "fmi2GetFMUstate", |s| {
        if state.is_null() {
            return Err((FMI2_ERROR, "NULL state pointer".into()));
        }
        let saved = s
            .model
            .save_state()
            .map_err(|e| (FMI2_ERROR, format!("save_state: {}", e.0)))?;
        let snap = Snapshot {
            saved,
            mode: s.mode,
            start_time_s: s.start_time_s,
        };
        // SAFETY: `state` is a valid slot; a non-NULL value in it is a
        // Snapshot we boxed earlier, which FMI lets us overwrite.
        unsafe {
            let old = *state;
            if !old.is_null() {
                drop(Box::from_raw(old as *mut Snapshot));
            }
            *state = Box::into_raw(Box::new(snap)) as Fmi2FmuState;
        }
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2SetFMUstate(c: Fmi2Component, state: Fmi2FmuState) -> Fmi2Status {
    with_slave(c, "fmi2SetFMUstate", |s| {
        if state.is_null() {
            return Err((FMI2_ERROR, "NULL state".into()));
        }
        // SAFETY: a non-NULL state handed back to us is a Snapshot from fmi2GetFMUstate.
        let snap = unsafe { &*(state as *const Snapshot) };
        s.model
            .restore_state(&snap.saved)
            .map_err(|e| (FMI2_ERROR, format!("restore_state: {}", e.0)))?;
        s.mode = snap.mode;
        s.start_time_s = snap.start_time_s;
        Ok(FMI2_OK)
    })
}

/// # Safety
/// `state` points to a state slot holding NULL or a state we made.
#[no_mangle]
pub unsafe extern "C" fn fmi2FreeFMUstate(c: Fmi2Component, state: *mut Fmi2FmuState) -> Fmi2Status {
    with_slave(c, "fmi2FreeFMUstate", |_| {
        if !state.is_null() {
            // SAFETY: the slot holds NULL or a Snapshot we boxed; it is freed once and cleared.
            unsafe {
                let p = *state;
                if !p.is_null() {
                    drop(Box::from_raw(p as *mut Snapshot));
                }
                *state = std::ptr::null_mut();
            }
        }
        Ok(FMI2_OK)
    })
}

pub(crate) fn unsupported(c: Fmi2Component, function: &str, what: &str) -> Fmi2Status {
    with_slave(c, function, |_| Err((FMI2_ERROR, format!("not supported: {what}"))))
}

#[no_mangle]
pub extern "C" fn fmi2SerializedFMUstateSize(c: Fmi2Component, _s: Fmi2FmuState, _n: *mut usize) -> Fmi2Status {
    unsupported(c, "fmi2SerializedFMUstateSize", "canSerializeFMUstate is false")
}

#[no_mangle]
pub extern "C" fn fmi2SerializeFMUstate(
    c: Fmi2Component,
    _s: Fmi2FmuState,
    _b: *mut Fmi2Byte,
    _n: usize,
) -> Fmi2Status {
    unsupported(c, "fmi2SerializeFMUstate", "canSerializeFMUstate is false")
}

#[no_mangle]
pub extern "C" fn fmi2DeSerializeFMUstate(
    c: Fmi2Component,
    _b: *const Fmi2Byte,
    _n: usize,
    _s: *mut Fmi2FmuState,
) -> Fmi2Status {
    unsupported(c, "fmi2DeSerializeFMUstate", "canSerializeFMUstate is false")
}

#[no_mangle]
pub extern "C" fn fmi2GetDirectionalDerivative(
    c: Fmi2Component,
    _a: *const Fmi2ValueReference,
    _na: usize,
    _b: *const Fmi2ValueReference,
    _nb: usize,
    _dv: *const Fmi2Real,
    _out: *mut Fmi2Real,
) -> Fmi2Status {
    unsupported(
        c,
        "fmi2GetDirectionalDerivative",
        "providesDirectionalDerivative is false",
    )
}

#[no_mangle]
pub extern "C" fn fmi2SetRealInputDerivatives(
    c: Fmi2Component,
    _vr: *const Fmi2ValueReference,
    _n: usize,
    _order: *const Fmi2Integer,
    _v: *const Fmi2Real,
) -> Fmi2Status {
    unsupported(c, "fmi2SetRealInputDerivatives", "canInterpolateInputs is false")
}

#[no_mangle]
pub extern "C" fn fmi2GetRealOutputDerivatives(
    c: Fmi2Component,
    _vr: *const Fmi2ValueReference,
    _n: usize,
    _order: *const Fmi2Integer,
    _v: *mut Fmi2Real,
) -> Fmi2Status {
    unsupported(c, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder is 0")
}

#[no_mangle]
pub extern "C" fn fmi2DoStep(
    c: Fmi2Component,
    current_communication_point: Fmi2Real,
    communication_step_size: Fmi2Real,
    _no_set_prior: Fmi2Boolean,
) -> Fmi2Status {
    with_slave(c, "fmi2DoStep", |s| {
        let t = current_communication_point;
        let h = communication_step_size;
        if s.mode != Mode::Stepping {
            return Err((FMI2_ERROR, format!("at t = {t} s: not in Step mode")));
        }
        if !(h.is_finite() && h > 0.0) {
            return Err((FMI2_ERROR, format!("at t = {t} s: step size {h} must be positive")));
        }
        let now = s.now_s();
        if (t - now).abs() > 1e-9 * (1.0 + now.abs()) + 1e-6 * h {
            return Err((
                FMI2_ERROR,
                format!("communication point {t} s does not match the FMU time {now} s"),
            ));
        }
        s.model
            .step(h)
            .map_err(|e| (FMI2_ERROR, format!("step at t = {t} s over {h} s: {}", e.0)))?;
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2CancelStep(c: Fmi2Component) -> Fmi2Status {
    unsupported(c, "fmi2CancelStep", "doStep never returns fmi2Pending")
}

fn status_query(c: Fmi2Component, function: &str) -> Fmi2Status {
    with_slave(c, function, |_| {
        Err((FMI2_DISCARD, "no asynchronous step is pending".into()))
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetStatus(c: Fmi2Component, _k: i32, _v: *mut i32) -> Fmi2Status {
    status_query(c, "fmi2GetStatus")
}

#[no_mangle]
pub extern "C" fn fmi2GetRealStatus(c: Fmi2Component, _k: i32, _v: *mut Fmi2Real) -> Fmi2Status {
    status_query(c, "fmi2GetRealStatus")
}

#[no_mangle]
pub extern "C" fn fmi2GetIntegerStatus(c: Fmi2Component, _k: i32, _v: *mut Fmi2Integer) -> Fmi2Status {
    status_query(c, "fmi2GetIntegerStatus")
}

#[no_mangle]
pub extern "C" fn fmi2GetBooleanStatus(c: Fmi2Component, _k: i32, _v: *mut Fmi2Boolean) -> Fmi2Status {
    status_query(c, "fmi2GetBooleanStatus")
}

#[no_mangle]
pub extern "C" fn fmi2GetStringStatus(c: Fmi2Component, _k: i32, _v: *mut Fmi2String) -> Fmi2Status {
    status_query(c, "fmi2GetStringStatus")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A description/resources pair whose GUID is not the one this binary
    /// computes for the model (an FMU packaged with a stale library) is
    /// refused at instantiation; the matching GUID is accepted.
    #[test]
    fn a_binary_from_another_build_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let write = |guid: &str| {
            let res = crate::export::ModelResource {
                model: "test:first-order".into(),
                guid: guid.into(),
                vehicle: None,
            };
            std::fs::write(dir.path().join(MODEL_FILE), toml::to_string(&res).unwrap()).unwrap();
        };
        let stale = "{00000000-1111-2222-3333-444444444444}";
        write(stale);
        let e = build_model_in(dir.path(), stale, crate::FmiVersion::V2).err().unwrap();
        assert!(e.contains("another build of capsimo") && e.contains(stale), "{e}");
        let model = crate::models::resolve("test:first-order", None, "test").unwrap();
        for version in [crate::FmiVersion::V2, crate::FmiVersion::V3] {
            let own = crate::export::guid_for("test:first-order", model.as_ref(), None, version);
            write(&own);
            assert!(build_model_in(dir.path(), &own, version).is_ok(), "{version:?}");
        }
    }

    #[test]
    fn resource_uris_decode_to_the_directory() {
        let dir = std::path::Path::new("/tmp/a dir/ü%x/resources");
        let uri = crate::import::file_uri(dir);
        assert!(uri.starts_with("file:///tmp/a%20dir/"), "{uri}");
        assert_eq!(resource_dir(&uri).unwrap(), dir);
        assert_eq!(resource_dir("file:/x/y").unwrap(), PathBuf::from("/x/y"));
        assert_eq!(resource_dir("file://localhost/x").unwrap(), PathBuf::from("/x"));
        assert!(resource_dir("http://x/y").is_none());
    }
}
