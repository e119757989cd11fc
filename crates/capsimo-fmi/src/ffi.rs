//! The C interface of FMI 2.0 co-simulation: types, the callback struct, the
//! table of fmi2 functions loaded from an FMU's shared library, and the
//! per-instance log sink that the C logger shim (csrc/logger.c) reports to.

use std::collections::VecDeque;
use std::ffi::{c_char, c_int, c_uint, c_void, CStr};
use std::path::Path;
use std::sync::{Arc, Mutex};

pub type Fmi2Component = *mut c_void;
pub type Fmi2ComponentEnvironment = *mut c_void;
pub type Fmi2FmuState = *mut c_void;
pub type Fmi2ValueReference = c_uint;
pub type Fmi2Real = f64;
pub type Fmi2Integer = c_int;
pub type Fmi2Boolean = c_int;
pub type Fmi2Status = c_int;
pub type Fmi2Type = c_int;
pub type Fmi2String = *const c_char;
pub type Fmi2Byte = c_char;

pub const FMI2_TRUE: Fmi2Boolean = 1;
pub const FMI2_FALSE: Fmi2Boolean = 0;
pub const FMI2_OK: Fmi2Status = 0;
pub const FMI2_WARNING: Fmi2Status = 1;
pub const FMI2_DISCARD: Fmi2Status = 2;
pub const FMI2_ERROR: Fmi2Status = 3;
pub const FMI2_FATAL: Fmi2Status = 4;
pub const FMI2_PENDING: Fmi2Status = 5;
pub const FMI2_MODEL_EXCHANGE: Fmi2Type = 0;
/// fmi2StatusKind values (fmi2DoStepStatus = 0, fmi2PendingStatus = 1).
pub const FMI2_LAST_SUCCESSFUL_TIME: c_int = 2;
pub const FMI2_TERMINATED: c_int = 3;
pub const FMI2_CO_SIMULATION: Fmi2Type = 1;

/// Name of an fmi2Status value, for messages.
pub fn status_name(s: Fmi2Status) -> &'static str {
    match s {
        FMI2_OK => "fmi2OK",
        FMI2_WARNING => "fmi2Warning",
        FMI2_DISCARD => "fmi2Discard",
        FMI2_ERROR => "fmi2Error",
        FMI2_FATAL => "fmi2Fatal",
        FMI2_PENDING => "fmi2Pending",
        _ => "an invalid fmi2Status",
    }
}

/// fmi2CallbackLogger: C-variadic, printf-style.
pub type Fmi2CallbackLogger =
    unsafe extern "C" fn(Fmi2ComponentEnvironment, Fmi2String, Fmi2Status, Fmi2String, Fmi2String, ...);
pub type Fmi2CallbackAllocateMemory = unsafe extern "C" fn(usize, usize) -> *mut c_void;
pub type Fmi2CallbackFreeMemory = unsafe extern "C" fn(*mut c_void);
pub type Fmi2StepFinished = unsafe extern "C" fn(Fmi2ComponentEnvironment, Fmi2Status);

/// fmi2CallbackFunctions, laid out as in fmi2FunctionTypes.h.
#[repr(C)]
pub struct Fmi2CallbackFunctions {
    pub logger: Option<Fmi2CallbackLogger>,
    pub allocate_memory: Option<Fmi2CallbackAllocateMemory>,
    pub free_memory: Option<Fmi2CallbackFreeMemory>,
    pub step_finished: Option<Fmi2StepFinished>,
    pub component_environment: Fmi2ComponentEnvironment,
}

extern "C" {
    /// The C shim's logger (csrc/logger.c): formats and forwards to `capsimo_fmi_log_message`.
    pub fn capsimo_fmi_logger(
        env: Fmi2ComponentEnvironment,
        instance: Fmi2String,
        status: Fmi2Status,
        category: Fmi2String,
        fmt: Fmi2String,
        ...
    );
    pub fn capsimo_fmi_calloc(n: usize, size: usize) -> *mut c_void;
    pub fn capsimo_fmi_free(p: *mut c_void);
}

/// One message an FMU logged.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRecord {
    pub fmu: String,
    pub instance: String,
    /// fmi2Status name of the message (`fmi2OK`, `fmi2Warning`, ...).
    pub status: &'static str,
    pub category: String,
    pub message: String,
}

/// Receives every message of an instance; must not block for long.
pub type LogCallback = Arc<dyn Fn(&LogRecord) + Send + Sync>;

/// How many recent messages an instance keeps for error reports.
const RECENT: usize = 8;

/// Where one instance's log messages go: the user's callback (or stderr for
/// warnings and worse), and a short ring of recent messages quoted in errors.
pub struct LogSink {
    pub fmu: String,
    pub instance: String,
    pub callback: Option<LogCallback>,
    recent: Mutex<VecDeque<String>>,
}

impl LogSink {
    pub fn new(fmu: &str, instance: &str, callback: Option<LogCallback>) -> Self {
        LogSink {
            fmu: fmu.to_string(),
            instance: instance.to_string(),
            callback,
            recent: Mutex::new(VecDeque::new()),
        }
    }

    fn record(&self, status: Fmi2Status, category: &str, message: &str) {
        let rec = LogRecord {
            fmu: self.fmu.clone(),
            instance: self.instance.clone(),
            status: status_name(status),
            category: category.to_string(),
            message: message.to_string(),
        };
        {
            let mut q = self.recent.lock().unwrap_or_else(|p| p.into_inner());
            if q.len() == RECENT {
                q.pop_front();
            }
            q.push_back(format!("[{}] {}", rec.status, rec.message));
        }
        match &self.callback {
            Some(cb) => cb(&rec),
            // Discard, Error and Fatal reach the caller inside the error they cause.
            None if status == FMI2_WARNING => {
                eprintln!(
                    "FMU '{}' instance '{}' {} [{}]: {}",
                    rec.fmu, rec.instance, rec.status, rec.category, rec.message
                )
            }
            None => {}
        }
    }

    /// The recent messages, oldest first, and forget them.
    pub fn take_recent(&self) -> Vec<String> {
        let mut q = self.recent.lock().unwrap_or_else(|p| p.into_inner());
        q.drain(..).collect()
    }
}

/// Called by the C shim with the formatted message.
#[no_mangle]
pub extern "C" fn capsimo_fmi_log_message(
    env: *mut c_void,
    instance: *const c_char,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
) {
    let text = |p: *const c_char| {
        if p.is_null() {
            String::new()
        } else {
            // SAFETY: the FMI standard passes NUL-terminated strings to the
            // logger; the shim passes its own NUL-terminated buffer as message.
            unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
        }
    };
    let (category, message) = (text(category), text(message));
    if env.is_null() {
        // Some FMUs pass NULL instead of the environment we gave them.
        eprintln!("FMU instance '{}' {}: {}", text(instance), status_name(status), message);
        return;
    }
    // SAFETY: the only non-null environment we hand to an FMU is a pointer to
    // the LogSink boxed in its FmuInstance, which outlives fmi2FreeInstance.
    let sink = unsafe { &*(env as *const LogSink) };
    sink.record(status, &category, &message);
}

/// The callback struct an instance passes to fmi2Instantiate; boxed by the caller so its address is stable.
pub fn callbacks_for(sink: &LogSink) -> Fmi2CallbackFunctions {
    Fmi2CallbackFunctions {
        logger: Some(capsimo_fmi_logger),
        allocate_memory: Some(capsimo_fmi_calloc),
        free_memory: Some(capsimo_fmi_free),
        step_finished: None,
        component_environment: sink as *const LogSink as *mut c_void,
    }
}

type FnInstantiate = unsafe extern "C" fn(
    Fmi2String,
    Fmi2Type,
    Fmi2String,
    Fmi2String,
    *const Fmi2CallbackFunctions,
    Fmi2Boolean,
    Fmi2Boolean,
) -> Fmi2Component;
type FnFree = unsafe extern "C" fn(Fmi2Component);
type FnSetup =
    unsafe extern "C" fn(Fmi2Component, Fmi2Boolean, Fmi2Real, Fmi2Real, Fmi2Boolean, Fmi2Real) -> Fmi2Status;
type FnPlain = unsafe extern "C" fn(Fmi2Component) -> Fmi2Status;
type FnGetReal = unsafe extern "C" fn(Fmi2Component, *const Fmi2ValueReference, usize, *mut Fmi2Real) -> Fmi2Status;
type FnSetReal = unsafe extern "C" fn(Fmi2Component, *const Fmi2ValueReference, usize, *const Fmi2Real) -> Fmi2Status;
type FnGetInt = unsafe extern "C" fn(Fmi2Component, *const Fmi2ValueReference, usize, *mut Fmi2Integer) -> Fmi2Status;
type FnSetInt = unsafe extern "C" fn(Fmi2Component, *const Fmi2ValueReference, usize, *const Fmi2Integer) -> Fmi2Status;
type FnDoStep = unsafe extern "C" fn(Fmi2Component, Fmi2Real, Fmi2Real, Fmi2Boolean) -> Fmi2Status;
type FnGetState = unsafe extern "C" fn(Fmi2Component, *mut Fmi2FmuState) -> Fmi2Status;
type FnSetState = unsafe extern "C" fn(Fmi2Component, Fmi2FmuState) -> Fmi2Status;
type FnStateSize = unsafe extern "C" fn(Fmi2Component, Fmi2FmuState, *mut usize) -> Fmi2Status;
type FnSerialize = unsafe extern "C" fn(Fmi2Component, Fmi2FmuState, *mut Fmi2Byte, usize) -> Fmi2Status;
type FnDeserialize = unsafe extern "C" fn(Fmi2Component, *const Fmi2Byte, usize, *mut Fmi2FmuState) -> Fmi2Status;
type FnVersion = unsafe extern "C" fn() -> Fmi2String;
type FnRealStatus = unsafe extern "C" fn(Fmi2Component, c_int, *mut Fmi2Real) -> Fmi2Status;
type FnBooleanStatus = unsafe extern "C" fn(Fmi2Component, c_int, *mut Fmi2Boolean) -> Fmi2Status;

/// The fmi2 functions of one loaded shared library. The library stays loaded
/// as long as this table exists, so the pointers stay valid.
pub struct Api {
    pub instantiate: FnInstantiate,
    pub free_instance: FnFree,
    pub setup_experiment: FnSetup,
    pub enter_initialization_mode: FnPlain,
    pub exit_initialization_mode: FnPlain,
    pub terminate: FnPlain,
    pub reset: FnPlain,
    pub get_real: FnGetReal,
    pub set_real: FnSetReal,
    pub get_integer: FnGetInt,
    pub set_integer: FnSetInt,
    pub get_boolean: FnGetInt,
    pub set_boolean: FnSetInt,
    pub do_step: FnDoStep,
    pub get_fmu_state: Option<FnGetState>,
    pub set_fmu_state: Option<FnSetState>,
    pub free_fmu_state: Option<FnGetState>,
    pub serialized_fmu_state_size: Option<FnStateSize>,
    pub serialize_fmu_state: Option<FnSerialize>,
    pub deserialize_fmu_state: Option<FnDeserialize>,
    /// fmi2GetRealStatus / fmi2GetBooleanStatus: asked after fmi2Discard
    /// (fmi2LastSuccessfulTime, fmi2Terminated).
    pub get_real_status: Option<FnRealStatus>,
    pub get_boolean_status: Option<FnBooleanStatus>,
    pub version: String,
    /// What fmi2GetTypesPlatform returns ("default" for FMI 2.0), empty if the library lacks it.
    pub types_platform: String,
    _library: libloading::Library,
}

impl Api {
    /// Load `library` and look up the fmi2 co-simulation functions.
    /// Errors are plain text; the caller adds the FMU's name.
    pub fn load(library: &Path) -> std::result::Result<Api, String> {
        // RTLD_NOW: unresolved symbols of a broken FMU fail here, not mid-run.
        let flags = libloading::os::unix::RTLD_NOW | libloading::os::unix::RTLD_LOCAL;
        // SAFETY: loading a library runs its initialisers; an FMU's shared
        // library is code the user chose to run, and we load it exactly once
        // per opened FMU from the directory we extracted it to.
        let lib = unsafe { libloading::os::unix::Library::open(Some(library), flags) }.map_err(|e| e.to_string())?;
        let lib: libloading::Library = lib.into();

        macro_rules! sym {
            ($name:literal, $ty:ty) => {{
                // SAFETY: the symbol's type is the one fmi2FunctionTypes.h
                // declares for this name; the copied function pointer is only
                // used while `_library` keeps the library loaded.
                match unsafe { lib.get::<$ty>(concat!($name, "\0").as_bytes()) } {
                    Ok(s) => Ok(*s),
                    Err(_) => Err(format!("the library does not define {}", $name)),
                }
            }};
        }
        let get_version: FnVersion = sym!("fmi2GetVersion", FnVersion)?;
        // SAFETY: fmi2GetVersion takes no argument and returns a static NUL-terminated string.
        let vp = unsafe { get_version() };
        let version = if vp.is_null() {
            String::new()
        } else {
            // SAFETY: non-null result of fmi2GetVersion is a static C string.
            unsafe { CStr::from_ptr(vp) }.to_string_lossy().into_owned()
        };
        if !version.starts_with("2.") {
            return Err(format!("fmi2GetVersion returned '{version}', expected 2.x"));
        }
        let types_platform = match sym!("fmi2GetTypesPlatform", FnVersion) {
            Ok(f) => {
                // SAFETY: fmi2GetTypesPlatform takes no argument and returns a static C string.
                let p = unsafe { f() };
                if p.is_null() {
                    String::new()
                } else {
                    // SAFETY: non-null result is a static NUL-terminated string.
                    unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
                }
            }
            Err(_) => String::new(),
        };
        Ok(Api {
            instantiate: sym!("fmi2Instantiate", FnInstantiate)?,
            free_instance: sym!("fmi2FreeInstance", FnFree)?,
            setup_experiment: sym!("fmi2SetupExperiment", FnSetup)?,
            enter_initialization_mode: sym!("fmi2EnterInitializationMode", FnPlain)?,
            exit_initialization_mode: sym!("fmi2ExitInitializationMode", FnPlain)?,
            terminate: sym!("fmi2Terminate", FnPlain)?,
            reset: sym!("fmi2Reset", FnPlain)?,
            get_real: sym!("fmi2GetReal", FnGetReal)?,
            set_real: sym!("fmi2SetReal", FnSetReal)?,
            get_integer: sym!("fmi2GetInteger", FnGetInt)?,
            set_integer: sym!("fmi2SetInteger", FnSetInt)?,
            get_boolean: sym!("fmi2GetBoolean", FnGetInt)?,
            set_boolean: sym!("fmi2SetBoolean", FnSetInt)?,
            do_step: sym!("fmi2DoStep", FnDoStep)?,
            get_fmu_state: sym!("fmi2GetFMUstate", FnGetState).ok(),
            set_fmu_state: sym!("fmi2SetFMUstate", FnSetState).ok(),
            free_fmu_state: sym!("fmi2FreeFMUstate", FnGetState).ok(),
            serialized_fmu_state_size: sym!("fmi2SerializedFMUstateSize", FnStateSize).ok(),
            serialize_fmu_state: sym!("fmi2SerializeFMUstate", FnSerialize).ok(),
            deserialize_fmu_state: sym!("fmi2DeSerializeFMUstate", FnDeserialize).ok(),
            get_real_status: sym!("fmi2GetRealStatus", FnRealStatus).ok(),
            get_boolean_status: sym!("fmi2GetBooleanStatus", FnBooleanStatus).ok(),
            version,
            types_platform,
            _library: lib,
        })
    }
}
