//! The C interfaces of FMI 2.0 and FMI 3.0 (co-simulation and model
//! exchange): types, the callback struct, the tables of fmi2/fmi3 functions
//! loaded from an FMU's shared library, and the per-instance log sink that
//! the C logger shim (csrc/logger.c, FMI 2.0's variadic logger) and the FMI
//! 3.0 log callback report to.

use crate::description::FmiVersion;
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

/// Name of an fmi3Status value, for messages.
pub fn status_name3(s: Fmi2Status) -> &'static str {
    match s {
        FMI2_OK => "fmi3OK",
        FMI2_WARNING => "fmi3Warning",
        FMI2_DISCARD => "fmi3Discard",
        FMI2_ERROR => "fmi3Error",
        FMI2_FATAL => "fmi3Fatal",
        _ => "an invalid fmi3Status",
    }
}

/// Name of a status value of FMI `version`, for messages.
pub fn status_name_of(version: FmiVersion, s: Fmi2Status) -> &'static str {
    match version {
        FmiVersion::V2 => status_name(s),
        FmiVersion::V3 => status_name3(s),
    }
}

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
    /// Status name of the message (`fmi2OK`, `fmi3Warning`, ...).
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
    pub version: FmiVersion,
    recent: Mutex<VecDeque<String>>,
}

impl LogSink {
    pub fn new(fmu: &str, instance: &str, callback: Option<LogCallback>) -> Self {
        Self::for_version(FmiVersion::V2, fmu, instance, callback)
    }

    /// A sink whose messages carry FMI `version`'s status names.
    pub fn for_version(version: FmiVersion, fmu: &str, instance: &str, callback: Option<LogCallback>) -> Self {
        LogSink {
            fmu: fmu.to_string(),
            instance: instance.to_string(),
            callback,
            version,
            recent: Mutex::new(VecDeque::new()),
        }
    }

    fn record(&self, status: Fmi2Status, category: &str, message: &str) {
        let rec = LogRecord {
            fmu: self.fmu.clone(),
            instance: self.instance.clone(),
            status: status_name_of(self.version, status),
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

/// fmi3LogMessageCallback: FMI 3.0's logger is not variadic, so it is
/// defined here; the instance environment is the instance's LogSink.
pub extern "C" fn capsimo_fmi3_log_message(
    env: *mut c_void,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
) {
    capsimo_fmi_log_message(env, std::ptr::null(), status, category, message)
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

/// Which interface of an FMU is loaded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interface {
    CoSimulation,
    ModelExchange,
}

impl Interface {
    pub fn as_str(self) -> &'static str {
        match self {
            Interface::CoSimulation => "Co-Simulation",
            Interface::ModelExchange => "Model Exchange",
        }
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
pub(crate) type FnPlain = unsafe extern "C" fn(Fmi2Component) -> Fmi2Status;
type FnGetReal = unsafe extern "C" fn(Fmi2Component, *const Fmi2ValueReference, usize, *mut Fmi2Real) -> Fmi2Status;
type FnSetReal = unsafe extern "C" fn(Fmi2Component, *const Fmi2ValueReference, usize, *const Fmi2Real) -> Fmi2Status;
type FnGetInt = unsafe extern "C" fn(Fmi2Component, *const Fmi2ValueReference, usize, *mut Fmi2Integer) -> Fmi2Status;
type FnSetInt = unsafe extern "C" fn(Fmi2Component, *const Fmi2ValueReference, usize, *const Fmi2Integer) -> Fmi2Status;
type FnDoStep = unsafe extern "C" fn(Fmi2Component, Fmi2Real, Fmi2Real, Fmi2Boolean) -> Fmi2Status;
pub(crate) type FnGetState = unsafe extern "C" fn(Fmi2Component, *mut Fmi2FmuState) -> Fmi2Status;
pub(crate) type FnSetState = unsafe extern "C" fn(Fmi2Component, Fmi2FmuState) -> Fmi2Status;
pub(crate) type FnStateSize = unsafe extern "C" fn(Fmi2Component, Fmi2FmuState, *mut usize) -> Fmi2Status;
pub(crate) type FnSerialize = unsafe extern "C" fn(Fmi2Component, Fmi2FmuState, *mut Fmi2Byte, usize) -> Fmi2Status;
pub(crate) type FnDeserialize =
    unsafe extern "C" fn(Fmi2Component, *const Fmi2Byte, usize, *mut Fmi2FmuState) -> Fmi2Status;
type FnVersion = unsafe extern "C" fn() -> Fmi2String;
type FnRealStatus = unsafe extern "C" fn(Fmi2Component, c_int, *mut Fmi2Real) -> Fmi2Status;
type FnBooleanStatus = unsafe extern "C" fn(Fmi2Component, c_int, *mut Fmi2Boolean) -> Fmi2Status;
/// fmi2NewDiscreteStates / the FMI 2.0 event info struct.
type FnNewDiscreteStates = unsafe extern "C" fn(Fmi2Component, *mut Fmi2EventInfo) -> Fmi2Status;
type FnCompletedIntegratorStep =
    unsafe extern "C" fn(Fmi2Component, Fmi2Boolean, *mut Fmi2Boolean, *mut Fmi2Boolean) -> Fmi2Status;
pub(crate) type FnSetTime = unsafe extern "C" fn(Fmi2Component, f64) -> Fmi2Status;
pub(crate) type FnSetVector = unsafe extern "C" fn(Fmi2Component, *const f64, usize) -> Fmi2Status;
pub(crate) type FnGetVector = unsafe extern "C" fn(Fmi2Component, *mut f64, usize) -> Fmi2Status;

/// fmi2EventInfo, laid out as in fmi2FunctionTypes.h (8-byte packing: five
/// ints, padding, a double).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct Fmi2EventInfo {
    pub new_discrete_states_needed: Fmi2Boolean,
    pub terminate_simulation: Fmi2Boolean,
    pub nominals_of_continuous_states_changed: Fmi2Boolean,
    pub values_of_continuous_states_changed: Fmi2Boolean,
    pub next_event_time_defined: Fmi2Boolean,
    pub next_event_time: Fmi2Real,
}

/// The fmi2 Model Exchange functions.
pub struct Me2 {
    pub enter_event_mode: FnPlain,
    pub new_discrete_states: FnNewDiscreteStates,
    pub enter_continuous_time_mode: FnPlain,
    pub completed_integrator_step: FnCompletedIntegratorStep,
    pub set_time: FnSetTime,
    pub set_continuous_states: FnSetVector,
    pub get_derivatives: FnGetVector,
    pub get_event_indicators: FnGetVector,
    pub get_continuous_states: FnGetVector,
    pub get_nominals_of_continuous_states: FnGetVector,
}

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
    /// fmi2DoStep (co-simulation; a dummy that returns fmi2Error for Model Exchange).
    pub do_step: FnDoStep,
    /// The Model Exchange functions, when that interface is loaded.
    pub me: Option<Me2>,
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

unsafe extern "C" fn no_do_step(_: Fmi2Component, _: Fmi2Real, _: Fmi2Real, _: Fmi2Boolean) -> Fmi2Status {
    FMI2_ERROR
}

/// Open a shared library with RTLD_NOW (unresolved symbols of a broken FMU
/// fail here, not mid-run) and RTLD_LOCAL.
fn open_library(library: &Path) -> std::result::Result<libloading::Library, String> {
    let flags = libloading::os::unix::RTLD_NOW | libloading::os::unix::RTLD_LOCAL;
    // SAFETY: loading a library runs its initialisers; an FMU's shared
    // library is code the user chose to run, and we load it exactly once
    // per opened FMU from the directory we extracted it to.
    let lib = unsafe { libloading::os::unix::Library::open(Some(library), flags) }.map_err(|e| e.to_string())?;
    Ok(lib.into())
}

/// A static C string returned by a function without arguments (fmi2GetVersion, ...).
fn static_text(f: FnVersion) -> String {
    // SAFETY: the function takes no argument and returns a static
    // NUL-terminated string (or NULL), as the FMI headers declare.
    let p = unsafe { f() };
    if p.is_null() {
        String::new()
    } else {
        // SAFETY: a non-null result is a static NUL-terminated string.
        unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
    }
}

macro_rules! sym {
    ($lib:expr, $name:expr, $ty:ty) => {{
        let name: &str = $name;
        let mut z = name.as_bytes().to_vec();
        z.push(0);
        // SAFETY: the symbol's type is the one the FMI function-type headers
        // declare for this name; the copied function pointer is only used
        // while the table that owns the library keeps it loaded.
        match unsafe { $lib.get::<$ty>(&z) } {
            Ok(s) => Ok(*s),
            Err(_) => Err(format!("the library does not define {name}")),
        }
    }};
}

impl Api {
    /// Load `library` and look up the fmi2 functions of `interface`.
    /// Errors are plain text; the caller adds the FMU's name.
    pub fn load(library: &Path, interface: Interface) -> std::result::Result<Api, String> {
        let lib = open_library(library)?;
        let version = static_text(sym!(lib, "fmi2GetVersion", FnVersion)?);
        if !version.starts_with("2.") {
            return Err(format!("fmi2GetVersion returned '{version}', expected 2.x"));
        }
        let types_platform = sym!(lib, "fmi2GetTypesPlatform", FnVersion)
            .map(static_text)
            .unwrap_or_default();
        let (do_step, me) = match interface {
            Interface::CoSimulation => (sym!(lib, "fmi2DoStep", FnDoStep)?, None),
            Interface::ModelExchange => (
                no_do_step as FnDoStep,
                Some(Me2 {
                    enter_event_mode: sym!(lib, "fmi2EnterEventMode", FnPlain)?,
                    new_discrete_states: sym!(lib, "fmi2NewDiscreteStates", FnNewDiscreteStates)?,
                    enter_continuous_time_mode: sym!(lib, "fmi2EnterContinuousTimeMode", FnPlain)?,
                    completed_integrator_step: sym!(lib, "fmi2CompletedIntegratorStep", FnCompletedIntegratorStep)?,
                    set_time: sym!(lib, "fmi2SetTime", FnSetTime)?,
                    set_continuous_states: sym!(lib, "fmi2SetContinuousStates", FnSetVector)?,
                    get_derivatives: sym!(lib, "fmi2GetDerivatives", FnGetVector)?,
                    get_event_indicators: sym!(lib, "fmi2GetEventIndicators", FnGetVector)?,
                    get_continuous_states: sym!(lib, "fmi2GetContinuousStates", FnGetVector)?,
                    get_nominals_of_continuous_states: sym!(lib, "fmi2GetNominalsOfContinuousStates", FnGetVector)?,
                }),
            ),
        };
        Ok(Api {
            instantiate: sym!(lib, "fmi2Instantiate", FnInstantiate)?,
            free_instance: sym!(lib, "fmi2FreeInstance", FnFree)?,
            setup_experiment: sym!(lib, "fmi2SetupExperiment", FnSetup)?,
            enter_initialization_mode: sym!(lib, "fmi2EnterInitializationMode", FnPlain)?,
            exit_initialization_mode: sym!(lib, "fmi2ExitInitializationMode", FnPlain)?,
            terminate: sym!(lib, "fmi2Terminate", FnPlain)?,
            reset: sym!(lib, "fmi2Reset", FnPlain)?,
            get_real: sym!(lib, "fmi2GetReal", FnGetReal)?,
            set_real: sym!(lib, "fmi2SetReal", FnSetReal)?,
            get_integer: sym!(lib, "fmi2GetInteger", FnGetInt)?,
            set_integer: sym!(lib, "fmi2SetInteger", FnSetInt)?,
            get_boolean: sym!(lib, "fmi2GetBoolean", FnGetInt)?,
            set_boolean: sym!(lib, "fmi2SetBoolean", FnSetInt)?,
            do_step,
            me,
            get_fmu_state: sym!(lib, "fmi2GetFMUstate", FnGetState).ok(),
            set_fmu_state: sym!(lib, "fmi2SetFMUstate", FnSetState).ok(),
            free_fmu_state: sym!(lib, "fmi2FreeFMUstate", FnGetState).ok(),
            serialized_fmu_state_size: sym!(lib, "fmi2SerializedFMUstateSize", FnStateSize).ok(),
            serialize_fmu_state: sym!(lib, "fmi2SerializeFMUstate", FnSerialize).ok(),
            deserialize_fmu_state: sym!(lib, "fmi2DeSerializeFMUstate", FnDeserialize).ok(),
            get_real_status: sym!(lib, "fmi2GetRealStatus", FnRealStatus).ok(),
            get_boolean_status: sym!(lib, "fmi2GetBooleanStatus", FnBooleanStatus).ok(),
            version,
            types_platform,
            _library: lib,
        })
    }
}

// ---------------------------------------------------------------- FMI 3.0

pub type Fmi3Instance = *mut c_void;
pub type Fmi3Status = c_int;
/// fmi3LogMessageCallback (not variadic).
pub type Fmi3LogMessage = extern "C" fn(*mut c_void, Fmi3Status, *const c_char, *const c_char);
/// fmi3IntermediateUpdateCallback; capsimo passes none.
pub type Fmi3IntermediateUpdate = unsafe extern "C" fn(*mut c_void, f64, bool, bool, bool, bool, *mut bool, *mut f64);

type Fn3InstantiateMe = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_char,
    bool,
    bool,
    *mut c_void,
    Option<Fmi3LogMessage>,
) -> Fmi3Instance;
type Fn3InstantiateCs = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_char,
    bool,
    bool,
    bool,
    bool,
    *const u32,
    usize,
    *mut c_void,
    Option<Fmi3LogMessage>,
    Option<Fmi3IntermediateUpdate>,
) -> Fmi3Instance;
type Fn3Free = unsafe extern "C" fn(Fmi3Instance);
type Fn3EnterInit = unsafe extern "C" fn(Fmi3Instance, bool, f64, f64, bool, f64) -> Fmi3Status;
pub(crate) type Fn3Get<T> = unsafe extern "C" fn(Fmi3Instance, *const u32, usize, *mut T, usize) -> Fmi3Status;
pub(crate) type Fn3Set<T> = unsafe extern "C" fn(Fmi3Instance, *const u32, usize, *const T, usize) -> Fmi3Status;
type Fn3DoStep =
    unsafe extern "C" fn(Fmi3Instance, f64, f64, bool, *mut bool, *mut bool, *mut bool, *mut f64) -> Fmi3Status;
type Fn3UpdateDiscreteStates =
    unsafe extern "C" fn(Fmi3Instance, *mut bool, *mut bool, *mut bool, *mut bool, *mut bool, *mut f64) -> Fmi3Status;
type Fn3CompletedIntegratorStep = unsafe extern "C" fn(Fmi3Instance, bool, *mut bool, *mut bool) -> Fmi3Status;
type Fn3Count = unsafe extern "C" fn(Fmi3Instance, *mut usize) -> Fmi3Status;

/// The fmi3 Model Exchange functions.
pub struct Me3 {
    pub enter_continuous_time_mode: FnPlain,
    pub completed_integrator_step: Fn3CompletedIntegratorStep,
    pub set_time: FnSetTime,
    pub set_continuous_states: FnSetVector,
    pub get_continuous_state_derivatives: FnGetVector,
    pub get_event_indicators: FnGetVector,
    pub get_continuous_states: FnGetVector,
    pub get_nominals_of_continuous_states: FnGetVector,
    pub get_number_of_event_indicators: Fn3Count,
    pub get_number_of_continuous_states: Fn3Count,
}

/// The fmi3 functions of one loaded shared library (the library stays loaded with the table).
pub struct Api3 {
    pub instantiate_cs: Option<Fn3InstantiateCs>,
    pub instantiate_me: Option<Fn3InstantiateMe>,
    pub free_instance: Fn3Free,
    pub enter_initialization_mode: Fn3EnterInit,
    pub exit_initialization_mode: FnPlain,
    pub enter_event_mode: FnPlain,
    pub terminate: FnPlain,
    pub reset: FnPlain,
    pub get_float64: Fn3Get<f64>,
    pub set_float64: Fn3Set<f64>,
    pub get_float32: Fn3Get<f32>,
    pub set_float32: Fn3Set<f32>,
    pub get_int8: Fn3Get<i8>,
    pub set_int8: Fn3Set<i8>,
    pub get_uint8: Fn3Get<u8>,
    pub set_uint8: Fn3Set<u8>,
    pub get_int16: Fn3Get<i16>,
    pub set_int16: Fn3Set<i16>,
    pub get_uint16: Fn3Get<u16>,
    pub set_uint16: Fn3Set<u16>,
    pub get_int32: Fn3Get<i32>,
    pub set_int32: Fn3Set<i32>,
    pub get_uint32: Fn3Get<u32>,
    pub set_uint32: Fn3Set<u32>,
    pub get_int64: Fn3Get<i64>,
    pub set_int64: Fn3Set<i64>,
    pub get_uint64: Fn3Get<u64>,
    pub set_uint64: Fn3Set<u64>,
    pub get_boolean: Fn3Get<bool>,
    pub set_boolean: Fn3Set<bool>,
    pub update_discrete_states: Fn3UpdateDiscreteStates,
    /// Co-simulation.
    pub do_step: Option<Fn3DoStep>,
    pub enter_step_mode: Option<FnPlain>,
    /// Model exchange.
    pub me: Option<Me3>,
    pub get_fmu_state: Option<FnGetState>,
    pub set_fmu_state: Option<FnSetState>,
    pub free_fmu_state: Option<FnGetState>,
    pub serialized_fmu_state_size: Option<FnStateSize>,
    pub serialize_fmu_state: Option<FnSerialize>,
    pub deserialize_fmu_state: Option<FnDeserialize>,
    pub version: String,
    _library: libloading::Library,
}

impl Api3 {
    /// Load `library` and look up the fmi3 functions of `interface`.
    pub fn load(library: &Path, interface: Interface) -> std::result::Result<Api3, String> {
        let lib = open_library(library)?;
        let version = static_text(sym!(lib, "fmi3GetVersion", FnVersion)?);
        if !version.starts_with("3.") {
            return Err(format!("fmi3GetVersion returned '{version}', expected 3.x"));
        }
        let (instantiate_cs, instantiate_me, do_step, enter_step_mode, me) = match interface {
            Interface::CoSimulation => (
                Some(sym!(lib, "fmi3InstantiateCoSimulation", Fn3InstantiateCs)?),
                None,
                Some(sym!(lib, "fmi3DoStep", Fn3DoStep)?),
                Some(sym!(lib, "fmi3EnterStepMode", FnPlain)?),
                None,
            ),
            Interface::ModelExchange => (
                None,
                Some(sym!(lib, "fmi3InstantiateModelExchange", Fn3InstantiateMe)?),
                None,
                None,
                Some(Me3 {
                    enter_continuous_time_mode: sym!(lib, "fmi3EnterContinuousTimeMode", FnPlain)?,
                    completed_integrator_step: sym!(lib, "fmi3CompletedIntegratorStep", Fn3CompletedIntegratorStep)?,
                    set_time: sym!(lib, "fmi3SetTime", FnSetTime)?,
                    set_continuous_states: sym!(lib, "fmi3SetContinuousStates", FnSetVector)?,
                    get_continuous_state_derivatives: sym!(lib, "fmi3GetContinuousStateDerivatives", FnGetVector)?,
                    get_event_indicators: sym!(lib, "fmi3GetEventIndicators", FnGetVector)?,
                    get_continuous_states: sym!(lib, "fmi3GetContinuousStates", FnGetVector)?,
                    get_nominals_of_continuous_states: sym!(lib, "fmi3GetNominalsOfContinuousStates", FnGetVector)?,
                    get_number_of_event_indicators: sym!(lib, "fmi3GetNumberOfEventIndicators", Fn3Count)?,
                    get_number_of_continuous_states: sym!(lib, "fmi3GetNumberOfContinuousStates", Fn3Count)?,
                }),
            ),
        };
        Ok(Api3 {
            instantiate_cs,
            instantiate_me,
            free_instance: sym!(lib, "fmi3FreeInstance", Fn3Free)?,
            enter_initialization_mode: sym!(lib, "fmi3EnterInitializationMode", Fn3EnterInit)?,
            exit_initialization_mode: sym!(lib, "fmi3ExitInitializationMode", FnPlain)?,
            enter_event_mode: sym!(lib, "fmi3EnterEventMode", FnPlain)?,
            terminate: sym!(lib, "fmi3Terminate", FnPlain)?,
            reset: sym!(lib, "fmi3Reset", FnPlain)?,
            get_float64: sym!(lib, "fmi3GetFloat64", Fn3Get<f64>)?,
            set_float64: sym!(lib, "fmi3SetFloat64", Fn3Set<f64>)?,
            get_float32: sym!(lib, "fmi3GetFloat32", Fn3Get<f32>)?,
            set_float32: sym!(lib, "fmi3SetFloat32", Fn3Set<f32>)?,
            get_int8: sym!(lib, "fmi3GetInt8", Fn3Get<i8>)?,
            set_int8: sym!(lib, "fmi3SetInt8", Fn3Set<i8>)?,
            get_uint8: sym!(lib, "fmi3GetUInt8", Fn3Get<u8>)?,
            set_uint8: sym!(lib, "fmi3SetUInt8", Fn3Set<u8>)?,
            get_int16: sym!(lib, "fmi3GetInt16", Fn3Get<i16>)?,
            set_int16: sym!(lib, "fmi3SetInt16", Fn3Set<i16>)?,
            get_uint16: sym!(lib, "fmi3GetUInt16", Fn3Get<u16>)?,
            set_uint16: sym!(lib, "fmi3SetUInt16", Fn3Set<u16>)?,
            get_int32: sym!(lib, "fmi3GetInt32", Fn3Get<i32>)?,
            set_int32: sym!(lib, "fmi3SetInt32", Fn3Set<i32>)?,
            get_uint32: sym!(lib, "fmi3GetUInt32", Fn3Get<u32>)?,
            set_uint32: sym!(lib, "fmi3SetUInt32", Fn3Set<u32>)?,
            get_int64: sym!(lib, "fmi3GetInt64", Fn3Get<i64>)?,
            set_int64: sym!(lib, "fmi3SetInt64", Fn3Set<i64>)?,
            get_uint64: sym!(lib, "fmi3GetUInt64", Fn3Get<u64>)?,
            set_uint64: sym!(lib, "fmi3SetUInt64", Fn3Set<u64>)?,
            get_boolean: sym!(lib, "fmi3GetBoolean", Fn3Get<bool>)?,
            set_boolean: sym!(lib, "fmi3SetBoolean", Fn3Set<bool>)?,
            update_discrete_states: sym!(lib, "fmi3UpdateDiscreteStates", Fn3UpdateDiscreteStates)?,
            do_step,
            enter_step_mode,
            me,
            get_fmu_state: sym!(lib, "fmi3GetFMUState", FnGetState).ok(),
            set_fmu_state: sym!(lib, "fmi3SetFMUState", FnSetState).ok(),
            free_fmu_state: sym!(lib, "fmi3FreeFMUState", FnGetState).ok(),
            serialized_fmu_state_size: sym!(lib, "fmi3SerializedFMUStateSize", FnStateSize).ok(),
            serialize_fmu_state: sym!(lib, "fmi3SerializeFMUState", FnSerialize).ok(),
            deserialize_fmu_state: sym!(lib, "fmi3DeserializeFMUState", FnDeserialize).ok(),
            version,
            _library: lib,
        })
    }
}
