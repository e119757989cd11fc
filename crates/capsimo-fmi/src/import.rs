//! FMU import: open an FMU (extract, parse, load its linux64 binary), make
//! co-simulation instances that implement `capsimo::model::DynamicModel`, and a
//! `ModelFactory` that respects `canBeInstantiatedOnlyOncePerProcess`.

use crate::description::{CoSimulation, FmiCausality, ModelDescription, VarType, Variability, Variable};
use crate::ffi::{self, Api, Fmi2CallbackFunctions, Fmi2Component, Fmi2FmuState, Fmi2Status, LogCallback, LogSink};
use crate::{FmiError, Result};
use capsimo::model::{
    Causality, DynamicModel, InterfaceSpec, ModelError, ModelFactory, ModelIdentity, ModelResult, SavedState,
    SignalInfo,
};
use sha2::{Digest, Sha256};
use std::ffi::{c_void, CString};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;

/// The FMI platform folder of the binaries this build can load.
pub const PLATFORM: &str = if cfg!(all(target_os = "linux", target_arch = "x86_64")) {
    "linux64"
} else if cfg!(all(target_os = "linux", target_arch = "x86")) {
    "linux32"
} else {
    "unsupported"
};

struct Shared {
    /// The .fmu file as the user named it.
    path: PathBuf,
    md: ModelDescription,
    cs: CoSimulation,
    api: Api,
    resource_uri: CString,
    guid: CString,
    fingerprint: String,
    live: AtomicUsize,
    /// Signal i is variable `signal_vars[i]` of `md.variables`.
    signal_vars: Vec<usize>,
    signals: Vec<SignalInfo>,
    // Last: the extracted files go after the library is unloaded.
    _dir: Unpacked,
}

/// Prefix of the folders FMUs are unpacked into (in the temporary directory).
pub const UNPACK_PREFIX: &str = "capsimo-fmu-";

/// Where an FMU was unpacked; removed on drop either way.
enum Unpacked {
    Temp(tempfile::TempDir),
    Given(RemoveOnDrop),
}

impl Unpacked {
    fn path(&self) -> &Path {
        match self {
            Unpacked::Temp(d) => d.path(),
            Unpacked::Given(d) => &d.0,
        }
    }
}

/// A folder removed (with its contents) when this is dropped.
pub struct RemoveOnDrop(pub PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// An opened FMU: extracted, described, its shared library loaded. Cheap to
/// clone (shared); instances keep it alive.
#[derive(Clone)]
pub struct Fmu {
    shared: Arc<Shared>,
}

impl std::fmt::Debug for Fmu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Fmu({})", self.shared.path.display())
    }
}

/// How to make an instance.
#[derive(Clone, Default)]
pub struct InstanceOptions {
    /// Instance name passed to fmi2Instantiate (default: the model name).
    pub name: Option<String>,
    /// Start values by variable name, applied before initialization at every reset.
    pub starts: Vec<(String, f64)>,
    /// fmi2Instantiate's loggingOn (debug logging of the FMU).
    pub logging_on: bool,
    /// Where log messages go; None prints warnings and worse to stderr.
    pub log: Option<LogCallback>,
    /// fmi2SetupExperiment's tolerance, if any.
    pub tolerance: Option<f64>,
    /// fmi2SetupExperiment's stop time, if any [s].
    pub stop_time_s: Option<f64>,
    /// fmi2SetupExperiment's start time [s] (default 0): the first
    /// communication point. `DynamicModel::time` counts from it.
    pub start_time_s: Option<f64>,
}

impl Fmu {
    /// Open `path`: extract it to a temporary directory, parse
    /// modelDescription.xml, check the co-simulation interface and load
    /// `binaries/linux64/<modelIdentifier>.so`.
    pub fn open(path: impl AsRef<Path>) -> Result<Fmu> {
        let dir = tempfile::Builder::new()
            .prefix(UNPACK_PREFIX)
            .tempdir()
            .map_err(|e| FmiError::io(std::env::temp_dir(), e))?;
        Self::open_unpacked(path.as_ref(), Unpacked::Temp(dir))
    }

    /// Like [`Fmu::open`], extracting into `dir` (an existing, empty folder
    /// chosen by the caller, e.g. the parent of a worker process, which
    /// removes it should this process crash). The folder is removed when the
    /// last handle on the FMU is dropped, or here on failure.
    pub fn open_into(path: impl AsRef<Path>, dir: PathBuf) -> Result<Fmu> {
        Self::open_unpacked(path.as_ref(), Unpacked::Given(RemoveOnDrop(dir)))
    }

    fn open_unpacked(path: &Path, dir: Unpacked) -> Result<Fmu> {
        let path = path.to_path_buf();
        let bytes = std::fs::read(&path).map_err(|e| FmiError::io(&path, e))?;
        crate::archive::extract(&path, dir.path())?;
        let md_path = dir.path().join("modelDescription.xml");
        let text = match std::fs::read_to_string(&md_path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(FmiError::NotAnFmu {
                    path,
                    message: "the archive has no modelDescription.xml at its root".into(),
                })
            }
            Err(e) => return Err(FmiError::io(&path, e)),
        };
        let md = ModelDescription::parse(&text, &path)?;
        let fmu_name = md.model_name.clone();
        let cs = md.co_simulation.clone().ok_or_else(|| FmiError::Unsupported {
            fmu: fmu_name.clone(),
            message: if md.has_model_exchange {
                "only a Model Exchange interface; capsimo imports Co-Simulation FMUs".into()
            } else {
                "no <CoSimulation> element in modelDescription.xml".into()
            },
        })?;
        if cs.needs_execution_tool {
            return Err(FmiError::Unsupported {
                fmu: fmu_name,
                message: "needsExecutionTool=\"true\": the FMU is a tool coupling that needs its own tool".into(),
            });
        }
        let lib = dir
            .path()
            .join("binaries")
            .join(PLATFORM)
            .join(format!("{}.so", cs.model_identifier));
        if !lib.is_file() {
            let have: Vec<String> = std::fs::read_dir(dir.path().join("binaries"))
                .map(|rd| {
                    rd.filter_map(|e| e.ok())
                        .map(|e| e.file_name().to_string_lossy().into_owned())
                        .collect()
                })
                .unwrap_or_default();
            return Err(FmiError::Unsupported {
                fmu: fmu_name,
                message: format!(
                    "no binary for this platform: binaries/{PLATFORM}/{}.so is missing (the FMU has binaries for: {})",
                    cs.model_identifier,
                    if have.is_empty() {
                        "none".to_string()
                    } else {
                        have.join(", ")
                    }
                ),
            });
        }
        let api = Api::load(&lib).map_err(|message| FmiError::Load {
            fmu: fmu_name.clone(),
            library: PathBuf::from(format!("binaries/{PLATFORM}/{}.so", cs.model_identifier)),
            message,
        })?;
        let resource_uri = file_uri(&dir.path().join("resources"));
        let resource_uri = CString::new(resource_uri).map_err(|_| FmiError::Unsupported {
            fmu: fmu_name.clone(),
            message: "temporary directory path contains a NUL byte".into(),
        })?;
        let guid = CString::new(md.guid.clone()).map_err(|_| FmiError::Description {
            path: path.clone(),
            message: "guid contains a NUL byte".into(),
        })?;
        let fingerprint = fingerprint_of(&bytes);
        let (signals, signal_vars) = signals_of(&md);
        Ok(Fmu {
            shared: Arc::new(Shared {
                path,
                md,
                cs,
                api,
                resource_uri,
                guid,
                fingerprint,
                live: AtomicUsize::new(0),
                signal_vars,
                signals,
                _dir: dir,
            }),
        })
    }

    /// The parsed model description.
    pub fn description(&self) -> &ModelDescription {
        &self.shared.md
    }

    /// The co-simulation capabilities.
    pub fn co_simulation(&self) -> &CoSimulation {
        &self.shared.cs
    }

    /// The .fmu file this was opened from.
    pub fn path(&self) -> &Path {
        &self.shared.path
    }

    /// Version string the binary reports (fmi2GetVersion).
    pub fn binary_version(&self) -> &str {
        &self.shared.api.version
    }

    /// What the binary's fmi2GetTypesPlatform returns (empty if it lacks the function).
    pub fn types_platform(&self) -> &str {
        &self.shared.api.types_platform
    }

    /// The folder the FMU is unpacked into (removed when the last handle goes).
    pub fn unpacked_dir(&self) -> &Path {
        self.shared._dir.path()
    }

    /// The signals every instance exposes: every variable except strings and
    /// the independent variable, integers and booleans as reals.
    pub fn signals(&self) -> &[SignalInfo] {
        &self.shared.signals
    }

    /// The spec of an FMU exported by capsimo (generationTool `capsimo ...`):
    /// every role whose key is a variable of a suitable causality. None for
    /// other FMUs, which need a signal map.
    pub fn default_spec(&self) -> Option<InterfaceSpec> {
        if !self.shared.md.generation_tool.starts_with("capsimo") {
            return None;
        }
        let roles: Vec<capsimo::model::Role> = capsimo::model::Role::ALL
            .iter()
            .copied()
            .filter(|r| {
                self.shared
                    .signals
                    .iter()
                    .any(|s| s.name == r.key() && r.accepts(s.causality))
            })
            .collect();
        Some(InterfaceSpec::identity(&roles))
    }

    /// Identity of instances made with `starts`: the start values change
    /// behaviour, so they are part of the fingerprint (map caches key on it).
    pub fn identity_with(&self, starts: &[(String, f64)]) -> ModelIdentity {
        identity_for(&self.shared.md.model_name, &self.shared.fingerprint, starts)
    }

    /// Identity of the FMU: model name and a SHA-256 of the .fmu file.
    pub fn identity(&self) -> ModelIdentity {
        ModelIdentity {
            name: self.shared.md.model_name.clone(),
            fingerprint: self.shared.fingerprint.clone(),
        }
    }

    /// Instantiate, set up and initialize one co-simulation instance at t = 0.
    pub fn instantiate(&self, opts: &InstanceOptions) -> Result<FmuInstance> {
        self.instantiate_with_guid(opts, None)
    }

    /// Like [`Fmu::instantiate`] but passing `guid` instead of the description's
    /// (to check that an FMU rejects a GUID that is not its own).
    pub fn instantiate_with_guid(&self, opts: &InstanceOptions, guid: Option<&str>) -> Result<FmuInstance> {
        let sh = &self.shared;
        let fmu = sh.md.model_name.clone();
        let mut starts = Vec::new();
        for (name, value) in &opts.starts {
            let sig = sh
                .signals
                .iter()
                .position(|s| &s.name == name)
                .ok_or_else(|| FmiError::UnknownVariable {
                    fmu: fmu.clone(),
                    name: name.clone(),
                })?;
            let var = &sh.md.variables[sh.signal_vars[sig]];
            if var.variability == Variability::Constant || var.causality == FmiCausality::CalculatedParameter {
                return Err(FmiError::Variable {
                    fmu: fmu.clone(),
                    name: name.clone(),
                    message: format!(
                        "is {} {}; it cannot be given a start value",
                        var.variability.as_str(),
                        var.causality.as_str()
                    ),
                });
            }
            check_start(var, *value).map_err(|message| FmiError::Variable {
                fmu: fmu.clone(),
                name: name.clone(),
                message,
            })?;
            starts.push((sig, *value));
        }
        let t0 = opts.start_time_s.unwrap_or(0.0);
        if !t0.is_finite() {
            return Err(FmiError::Input {
                origin: "instance options".into(),
                message: format!("start time {t0} s is not finite"),
            });
        }
        if sh.cs.can_be_instantiated_only_once_per_process && sh.live.load(Ordering::SeqCst) > 0 {
            return Err(FmiError::Unsupported {
                fmu,
                message: "canBeInstantiatedOnlyOncePerProcess=\"true\" and an instance already exists \
                          (use the out-of-process worker for parallel instances)"
                    .into(),
            });
        }
        let instance_name = opts.name.clone().unwrap_or_else(|| fmu.clone());
        let c_name = CString::new(instance_name.clone()).map_err(|_| FmiError::Input {
            origin: "instance options".into(),
            message: "instance name contains a NUL byte".into(),
        })?;
        let c_guid = match guid {
            Some(g) => CString::new(g).map_err(|_| FmiError::Input {
                origin: "instance options".into(),
                message: "GUID contains a NUL byte".into(),
            })?,
            None => sh.guid.clone(),
        };
        let sink = Box::new(LogSink::new(&fmu, &instance_name, opts.log.clone()));
        let callbacks = Box::new(ffi::callbacks_for(&sink));
        // SAFETY: all strings are NUL-terminated and live across the call;
        // `callbacks` and the sink it points to are boxed and owned by the
        // instance we return, so they outlive the component.
        let comp = unsafe {
            (sh.api.instantiate)(
                c_name.as_ptr(),
                ffi::FMI2_CO_SIMULATION,
                c_guid.as_ptr(),
                sh.resource_uri.as_ptr(),
                &*callbacks,
                ffi::FMI2_FALSE,
                if opts.logging_on {
                    ffi::FMI2_TRUE
                } else {
                    ffi::FMI2_FALSE
                },
            )
        };
        if comp.is_null() {
            return Err(FmiError::Call {
                fmu,
                function: "fmi2Instantiate",
                status: "NULL (instantiation failed)",
                time_s: 0.0,
                log: sink.take_recent(),
            });
        }
        sh.live.fetch_add(1, Ordering::SeqCst);
        static NEXT_UID: AtomicU64 = AtomicU64::new(1);
        let mut inst = FmuInstance {
            identity: self.identity_with(&opts.starts),
            fmu: self.clone(),
            comp,
            mode: Mode::Instantiated,
            starts,
            tolerance: opts.tolerance,
            stop_time_s: opts.stop_time_s,
            t0,
            t_base: t0,
            h: 0.0,
            k: 0,
            time: t0,
            terminated: None,
            fresh: false,
            since_init: Vec::new(),
            uid: NEXT_UID.fetch_add(1, Ordering::Relaxed),
            slots: Vec::new(),
            _c_name: c_name,
            _callbacks: callbacks,
            sink,
        };
        inst.initialize()?;
        Ok(inst)
    }
}

/// Identity of an FMU instance: the model name, and the file's SHA-256 alone
/// without start values, or a SHA-256 of it and the start values (in the
/// order given) with them.
pub fn identity_for(model_name: &str, file_fingerprint: &str, starts: &[(String, f64)]) -> ModelIdentity {
    let fingerprint = if starts.is_empty() {
        file_fingerprint.to_string()
    } else {
        let mut h = Sha256::new();
        h.update(file_fingerprint.as_bytes());
        for (n, v) in starts {
            h.update(format!("\n{n}={v:?}").as_bytes());
        }
        hex(&h.finalize())
    };
    ModelIdentity {
        name: model_name.to_string(),
        fingerprint,
    }
}

/// SHA-256 (hex) of an FMU file's bytes: the fingerprint of its identity.
pub fn fingerprint_of(fmu_bytes: &[u8]) -> String {
    let mut h = Sha256::new();
    h.update(fmu_bytes);
    hex(&h.finalize())
}

/// The signals of a model description (every variable except strings and the
/// independent variable) and, for each, the index of its variable.
pub fn signals_of(md: &ModelDescription) -> (Vec<SignalInfo>, Vec<usize>) {
    let mut signal_vars = Vec::new();
    let mut signals = Vec::new();
    for (i, v) in md.variables.iter().enumerate() {
        if v.var_type == VarType::String || v.causality == FmiCausality::Independent {
            continue;
        }
        signal_vars.push(i);
        signals.push(signal_of(v));
    }
    (signals, signal_vars)
}

/// Read only modelDescription.xml of an FMU, without extracting or loading its binary.
pub fn read_description(path: &Path) -> Result<ModelDescription> {
    use std::io::Read;
    let file = std::fs::File::open(path).map_err(|e| FmiError::io(path, e))?;
    let not_fmu = |message: String| FmiError::NotAnFmu {
        path: path.to_path_buf(),
        message,
    };
    let mut zip = zip::ZipArchive::new(file).map_err(|e| not_fmu(format!("not a zip archive ({e})")))?;
    let mut entry = zip
        .by_name("modelDescription.xml")
        .map_err(|_| not_fmu("the archive has no modelDescription.xml at its root".into()))?;
    let mut text = String::new();
    entry
        .read_to_string(&mut text)
        .map_err(|e| not_fmu(format!("modelDescription.xml unreadable ({e})")))?;
    ModelDescription::parse(&text, path)
}

fn signal_of(v: &Variable) -> SignalInfo {
    let causality = match (v.causality, v.variability) {
        (_, Variability::Constant) => Causality::Local,
        (FmiCausality::Input, _) => Causality::Input,
        (FmiCausality::Output, _) => Causality::Output,
        (FmiCausality::Parameter, _) => Causality::Parameter,
        _ => Causality::Local,
    };
    let mut s = SignalInfo::new(&v.name, causality, &v.unit, &v.description);
    s.start = v.start;
    s
}

/// Whether `value` fits the variable's type (integers integral and in range, booleans 0 or 1).
fn check_value(v: &Variable, value: f64) -> std::result::Result<(), String> {
    match v.var_type {
        VarType::Real if value.is_finite() => Ok(()),
        VarType::Real => Err(format!("value {value} is not finite")),
        VarType::Integer | VarType::Enumeration => {
            if value.fract() == 0.0 && value >= i32::MIN as f64 && value <= i32::MAX as f64 {
                Ok(())
            } else {
                Err(format!(
                    "is {}, value {value} is not a 32-bit integer",
                    v.var_type.as_str()
                ))
            }
        }
        VarType::Boolean if value == 0.0 || value == 1.0 => Ok(()),
        VarType::Boolean => Err(format!("is Boolean, value {value} is neither 0 nor 1")),
        VarType::String => Err("is a String".into()),
    }
}

/// [`check_value`] plus the variable's `min` and `max`: what a start value must meet.
pub(crate) fn check_start(v: &Variable, value: f64) -> std::result::Result<(), String> {
    check_value(v, value)?;
    if let Some(min) = v.min {
        if value < min {
            return Err(format!("start value {value} is below its min = {min}"));
        }
    }
    if let Some(max) = v.max {
        if value > max {
            return Err(format!("start value {value} is above its max = {max}"));
        }
    }
    Ok(())
}

/// `file://` URI of a directory, percent-encoding what RFC 3986 does not allow in a path.
pub fn file_uri(dir: &Path) -> String {
    let mut s = String::from("file://");
    for b in dir.to_string_lossy().bytes() {
        if b.is_ascii_alphanumeric() || b"/-._~".contains(&b) {
            s.push(b as char);
        } else {
            s.push_str(&format!("%{b:02X}"));
        }
    }
    s
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Instantiated,
    Stepping,
    /// After fmi2Error: only fmi2Reset and fmi2FreeInstance are allowed.
    Failed,
    /// After fmi2Fatal: no call at all is allowed, not even fmi2FreeInstance.
    Fatal,
    /// The FMU ended the simulation itself (fmi2Discard with fmi2Terminated):
    /// values can be read, only reset() goes on.
    Terminated,
}

/// How one communication step ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepEnd {
    /// The FMU reached the next communication point.
    Done,
    /// The FMU ended the simulation itself at its last successful time.
    Terminated { at_s: f64 },
}

/// A snapshot of an instance: serialized bytes where the FMU can serialize,
/// otherwise a slot of FMU states held by the instance that made it.
struct Snapshot {
    uid: u64,
    guid: String,
    data: SnapshotData,
    t_base: f64,
    h: f64,
    k: u64,
    time: f64,
}

enum SnapshotData {
    Bytes(Vec<u8>),
    Slot(usize),
}

/// One co-simulation instance of an FMU, a [`DynamicModel`].
///
/// Signals are the FMU's variables (see [`Fmu::signals`]). `set` of an input
/// or tunable parameter calls fmi2SetReal/Integer/Boolean at once; `set` of a
/// fixed parameter is kept and applied before initialization at the next
/// [`DynamicModel::reset`] (FMI forbids changing it while stepping).
/// A fixed parameter set before the first step after a (re)initialization
/// re-initializes the FMU with it at once (the inputs set since are applied
/// again), so it acts like a built-in model's parameter set after `reset`.
///
/// `step(dt)` passes exactly `dt` as the communication step size, at
/// communication points t_base + k·dt with k counted, never accumulated (a new
/// step size starts a new base at the current time); [`FmuInstance::step_to`]
/// steps to a given communication point, as an FMI master such as FMPy does.
pub struct FmuInstance {
    identity: ModelIdentity,
    fmu: Fmu,
    comp: Fmi2Component,
    mode: Mode,
    /// (signal, value) applied before initialization.
    starts: Vec<(usize, f64)>,
    tolerance: Option<f64>,
    stop_time_s: Option<f64>,
    /// The start time of fmi2SetupExperiment [s].
    t0: f64,
    t_base: f64,
    h: f64,
    k: u64,
    /// The current communication point (absolute FMU time) [s].
    time: f64,
    /// Last successful time of an FMU that ended the simulation itself.
    terminated: Option<f64>,
    /// No step since the last initialization.
    fresh: bool,
    /// Inputs written since the last initialization (while `fresh`).
    since_init: Vec<(usize, f64)>,
    uid: u64,
    /// FMU states of a non-serializable FMU, freed with the instance.
    slots: Vec<Fmi2FmuState>,
    _c_name: CString,
    _callbacks: Box<Fmi2CallbackFunctions>,
    sink: Box<LogSink>,
}

// SAFETY: an FMI 2.0 component may be used from any thread as long as calls
// on it do not overlap; `FmuInstance` is not `Sync` and every call takes it
// by `&`/`&mut`, so calls on one instance are never concurrent. The log sink
// is behind a Mutex for FMUs that log from their own threads.
unsafe impl Send for FmuInstance {}

impl FmuInstance {
    fn name(&self) -> &str {
        &self.fmu.shared.md.model_name
    }

    fn call_error(&self, function: &'static str, status: Fmi2Status) -> FmiError {
        FmiError::Call {
            fmu: self.name().to_string(),
            function,
            status: ffi::status_name(status),
            time_s: self.time,
            log: self.sink.take_recent(),
        }
    }

    /// Turn a status into Ok or an error; Warning is logged (by the FMU) and passes.
    fn check(&mut self, function: &'static str, status: Fmi2Status) -> Result<()> {
        match status {
            ffi::FMI2_OK | ffi::FMI2_WARNING => Ok(()),
            ffi::FMI2_DISCARD => Err(self.call_error(function, status)),
            ffi::FMI2_FATAL => {
                self.mode = Mode::Fatal;
                Err(self.call_error(function, status))
            }
            _ => {
                self.mode = Mode::Failed;
                Err(self.call_error(function, status))
            }
        }
    }

    fn usable(&self) -> Result<()> {
        match self.mode {
            Mode::Failed => Err(FmiError::Poisoned {
                fmu: self.name().to_string(),
                status: "fmi2Error",
                hint: "only reset() is allowed",
            }),
            Mode::Fatal => Err(FmiError::Poisoned {
                fmu: self.name().to_string(),
                status: "fmi2Fatal",
                hint: "no further call is allowed; open the FMU again",
            }),
            _ => Ok(()),
        }
    }

    /// Like `usable`, and refuses an FMU that ended the simulation (for steps and sets).
    fn running(&self) -> Result<()> {
        self.usable()?;
        match self.terminated {
            Some(t) => Err(FmiError::Terminated {
                fmu: self.name().to_string(),
                time_s: t,
                log: Vec::new(),
            }),
            None => Ok(()),
        }
    }

    /// The last successful time, if the FMU says it ended the simulation
    /// (asked after fmi2Discard, as FMPy does: fmi2GetBooleanStatus(fmi2Terminated),
    /// then fmi2GetRealStatus(fmi2LastSuccessfulTime)).
    fn ended_itself(&self, t_step: f64) -> Option<f64> {
        let api = &self.fmu.shared.api;
        let get_bool = api.get_boolean_status?;
        let mut terminated = ffi::FMI2_FALSE;
        // SAFETY: `comp` is live; one fmi2Boolean out on the stack.
        let st = unsafe { get_bool(self.comp, ffi::FMI2_TERMINATED, &mut terminated) };
        if !matches!(st, ffi::FMI2_OK | ffi::FMI2_WARNING) || terminated == ffi::FMI2_FALSE {
            return None;
        }
        let mut last = f64::NAN;
        let st = match api.get_real_status {
            // SAFETY: as above, one fmi2Real out.
            Some(get_real) => unsafe { get_real(self.comp, ffi::FMI2_LAST_SUCCESSFUL_TIME, &mut last) },
            None => ffi::FMI2_ERROR,
        };
        // Without a usable last successful time, nothing of the step counts.
        Some(if matches!(st, ffi::FMI2_OK | ffi::FMI2_WARNING) && last.is_finite() {
            last
        } else {
            t_step
        })
    }

    /// One fmi2DoStep(t, h); a Discard of an FMU that ended the simulation
    /// itself gives `StepEnd::Terminated` (and the Terminated mode).
    fn call_do_step(&mut self, t: f64, h: f64) -> Result<StepEnd> {
        let no_prior = if self.fmu.shared.cs.can_get_and_set_fmu_state {
            ffi::FMI2_FALSE
        } else {
            ffi::FMI2_TRUE
        };
        self.fresh = false;
        self.since_init.clear();
        // SAFETY: `comp` is live and in Step mode (checked by the callers).
        let st = unsafe { (self.fmu.shared.api.do_step)(self.comp, t, h, no_prior) };
        if st == ffi::FMI2_DISCARD {
            if let Some(at_s) = self.ended_itself(t) {
                self.mode = Mode::Terminated;
                self.terminated = Some(at_s);
                self.time = at_s;
                return Ok(StepEnd::Terminated { at_s });
            }
        }
        self.check("fmi2DoStep", st)?;
        Ok(StepEnd::Done)
    }

    /// Step from the current communication point to `t_next_s` (absolute FMU
    /// time): one fmi2DoStep(t, t_next − t), as an FMI master on a time grid
    /// does. The time then is exactly `t_next_s`.
    pub fn step_to(&mut self, t_next_s: f64) -> Result<StepEnd> {
        self.running()?;
        let t = self.time;
        let h = t_next_s - t;
        if !(h.is_finite() && h > 0.0) {
            return Err(FmiError::Input {
                origin: format!("FMU '{}'", self.name()),
                message: format!("next communication point {t_next_s} s is not after the current one {t} s"),
            });
        }
        let end = self.call_do_step(t, h)?;
        match end {
            StepEnd::Done => self.time = t_next_s,
            // An end the FMU chose is no error: its messages about it are not kept for one.
            StepEnd::Terminated { .. } => drop(self.sink.take_recent()),
        }
        // A later step(dt) starts a new base here.
        self.t_base = self.time;
        self.h = 0.0;
        self.k = 0;
        Ok(end)
    }

    /// The current communication point (absolute FMU time, from the start time) [s].
    pub fn now_s(&self) -> f64 {
        self.time
    }

    /// Where the FMU ended the simulation itself, if it did (until the next reset).
    pub fn terminated_at(&self) -> Option<f64> {
        self.terminated
    }

    /// setupExperiment, start values, enter/exit initialization; time 0.
    fn initialize(&mut self) -> Result<()> {
        let shared = Arc::clone(&self.fmu.shared);
        let api = &shared.api;
        let (tol_def, tol) = match self.tolerance {
            Some(t) => (ffi::FMI2_TRUE, t),
            None => (ffi::FMI2_FALSE, 0.0),
        };
        let (stop_def, stop) = match self.stop_time_s {
            Some(t) => (ffi::FMI2_TRUE, t),
            None => (ffi::FMI2_FALSE, 0.0),
        };
        // SAFETY: `comp` is a live component in the Instantiated state.
        let st = unsafe { (api.setup_experiment)(self.comp, tol_def, tol, self.t0, stop_def, stop) };
        self.check("fmi2SetupExperiment", st)?;
        let starts = self.starts.clone();
        for (sig, value) in starts {
            self.write(sig, value)?;
        }
        // SAFETY: as above.
        let st = unsafe { (api.enter_initialization_mode)(self.comp) };
        self.check("fmi2EnterInitializationMode", st)?;
        // SAFETY: as above, now in Initialization mode.
        let st = unsafe { (api.exit_initialization_mode)(self.comp) };
        self.check("fmi2ExitInitializationMode", st)?;
        self.mode = Mode::Stepping;
        self.t_base = self.t0;
        self.h = 0.0;
        self.k = 0;
        self.time = self.t0;
        self.terminated = None;
        self.fresh = true;
        self.since_init.clear();
        Ok(())
    }

    fn write(&mut self, sig: usize, value: f64) -> Result<()> {
        let sh = &self.fmu.shared;
        let var = &sh.md.variables[sh.signal_vars[sig]];
        let vr = var.value_reference;
        if let Err(message) = check_value(var, value) {
            return Err(FmiError::Variable {
                fmu: self.name().to_string(),
                name: var.name.clone(),
                message,
            });
        }
        let api = &sh.api;
        // SAFETY: one value reference and one value, both on the stack and
        // valid for the call; `comp` is live (checked by the callers' mode).
        let (function, st) = unsafe {
            match var.var_type {
                VarType::Real => ("fmi2SetReal", (api.set_real)(self.comp, &vr, 1, &value)),
                VarType::Integer | VarType::Enumeration => {
                    let iv = value as i32;
                    ("fmi2SetInteger", (api.set_integer)(self.comp, &vr, 1, &iv))
                }
                VarType::Boolean => {
                    let bv = if value != 0.0 { ffi::FMI2_TRUE } else { ffi::FMI2_FALSE };
                    ("fmi2SetBoolean", (api.set_boolean)(self.comp, &vr, 1, &bv))
                }
                VarType::String => return Ok(()),
            }
        };
        self.check(function, st)
    }

    /// Set a variable by name (convenience for tools; hot loops use `set` by index).
    pub fn set_by_name(&mut self, name: &str, value: f64) -> Result<()> {
        let i = self.signal_index(name).ok_or_else(|| FmiError::UnknownVariable {
            fmu: self.name().to_string(),
            name: name.to_string(),
        })?;
        self.set(i, value).map_err(|e| FmiError::Variable {
            fmu: self.name().to_string(),
            name: name.to_string(),
            message: e.0,
        })
    }

    fn read(&self, sig: usize) -> Result<f64> {
        self.usable()?;
        let sh = &self.fmu.shared;
        let var = &sh.md.variables[sh.signal_vars[sig]];
        let vr = var.value_reference;
        let api = &sh.api;
        // SAFETY: one value reference in, one value out, both on the stack;
        // `comp` is live (mode checked above).
        let (function, st, value) = unsafe {
            match var.var_type {
                VarType::Real => {
                    let mut v = 0.0;
                    let st = (api.get_real)(self.comp, &vr, 1, &mut v);
                    ("fmi2GetReal", st, v)
                }
                VarType::Integer | VarType::Enumeration => {
                    let mut v = 0;
                    let st = (api.get_integer)(self.comp, &vr, 1, &mut v);
                    ("fmi2GetInteger", st, v as f64)
                }
                VarType::Boolean => {
                    let mut v = 0;
                    let st = (api.get_boolean)(self.comp, &vr, 1, &mut v);
                    ("fmi2GetBoolean", st, if v != 0 { 1.0 } else { 0.0 })
                }
                VarType::String => ("fmi2GetString", ffi::FMI2_ERROR, f64::NAN),
            }
        };
        match st {
            ffi::FMI2_OK | ffi::FMI2_WARNING => Ok(value),
            _ => Err(self.call_error(function, st)),
        }
    }

    /// Run fmi2DoStep from the current communication point over `h`.
    fn do_step(&mut self, dt_s: f64) -> Result<()> {
        self.running()?;
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(FmiError::Input {
                origin: format!("FMU '{}'", self.name()),
                message: format!("step size {dt_s} s must be finite and positive"),
            });
        }
        if dt_s.to_bits() != self.h.to_bits() {
            self.t_base = self.time;
            self.h = dt_s;
            self.k = 0;
        }
        let t = self.t_base + self.k as f64 * self.h;
        if let StepEnd::Terminated { at_s } = self.call_do_step(t, self.h)? {
            return Err(FmiError::Terminated {
                fmu: self.name().to_string(),
                time_s: at_s,
                log: self.sink.take_recent(),
            });
        }
        self.k += 1;
        self.time = self.t_base + self.k as f64 * self.h;
        Ok(())
    }

    fn reset_fmu(&mut self) -> Result<()> {
        if self.mode == Mode::Fatal {
            self.usable()?;
        }
        // SAFETY: `comp` is live and not after fmi2Fatal.
        let st = unsafe { (self.fmu.shared.api.reset)(self.comp) };
        self.check("fmi2Reset", st)?;
        self.mode = Mode::Instantiated;
        self.initialize()
    }

    fn save(&mut self) -> Result<Snapshot> {
        self.usable()?;
        let sh = &self.fmu.shared;
        let unsupported = |what: &str| FmiError::Unsupported {
            fmu: sh.md.model_name.clone(),
            message: what.to_string(),
        };
        if !sh.cs.can_get_and_set_fmu_state {
            return Err(unsupported(
                "canGetAndSetFMUstate is false: the FMU cannot save its state",
            ));
        }
        let get = sh
            .api
            .get_fmu_state
            .ok_or_else(|| unsupported("the library lacks fmi2GetFMUstate"))?;
        let mut state: Fmi2FmuState = std::ptr::null_mut();
        // SAFETY: `comp` is live; a NULL state asks the FMU for a new one.
        let st = unsafe { get(self.comp, &mut state) };
        self.check("fmi2GetFMUstate", st)?;
        let sh = &self.fmu.shared;
        let data = match (
            sh.cs.can_serialize_fmu_state,
            sh.api.serialized_fmu_state_size,
            sh.api.serialize_fmu_state,
            sh.api.free_fmu_state,
        ) {
            (true, Some(size_fn), Some(ser), Some(free)) => {
                let mut size = 0usize;
                // SAFETY: `state` was just made by this component.
                let st = unsafe { size_fn(self.comp, state, &mut size) };
                let mut bytes = vec![0u8; size];
                let st2 = if st == ffi::FMI2_OK || st == ffi::FMI2_WARNING {
                    // SAFETY: `bytes` has exactly `size` bytes, as the FMU asked.
                    unsafe { ser(self.comp, state, bytes.as_mut_ptr() as *mut ffi::Fmi2Byte, size) }
                } else {
                    st
                };
                // SAFETY: `state` belongs to this component and is not used after.
                unsafe { free(self.comp, &mut state) };
                self.check("fmi2SerializedFMUstateSize", st)?;
                self.check("fmi2SerializeFMUstate", st2)?;
                SnapshotData::Bytes(bytes)
            }
            _ => {
                self.slots.push(state);
                SnapshotData::Slot(self.slots.len() - 1)
            }
        };
        Ok(Snapshot {
            uid: self.uid,
            guid: self.fmu.shared.md.guid.clone(),
            data,
            t_base: self.t_base,
            h: self.h,
            k: self.k,
            time: self.time,
        })
    }

    fn restore(&mut self, snap: &Snapshot) -> Result<()> {
        if self.mode == Mode::Fatal {
            self.usable()?;
        }
        let sh = &self.fmu.shared;
        let other = |m: &str| FmiError::Unsupported {
            fmu: sh.md.model_name.clone(),
            message: m.to_string(),
        };
        if snap.guid != sh.md.guid {
            return Err(other("the saved state was made by a different FMU"));
        }
        let set = sh
            .api
            .set_fmu_state
            .ok_or_else(|| other("the library lacks fmi2SetFMUstate"))?;
        match &snap.data {
            SnapshotData::Bytes(bytes) => {
                let de = sh
                    .api
                    .deserialize_fmu_state
                    .ok_or_else(|| other("the library lacks fmi2DeSerializeFMUstate"))?;
                let free = sh
                    .api
                    .free_fmu_state
                    .ok_or_else(|| other("the library lacks fmi2FreeFMUstate"))?;
                let mut state: Fmi2FmuState = std::ptr::null_mut();
                // SAFETY: `bytes` came from fmi2SerializeFMUstate of the same FMU (GUID checked).
                let st = unsafe {
                    de(
                        self.comp,
                        bytes.as_ptr() as *const ffi::Fmi2Byte,
                        bytes.len(),
                        &mut state,
                    )
                };
                self.check("fmi2DeSerializeFMUstate", st)?;
                // SAFETY: `state` was just made by this component.
                let st = unsafe { set(self.comp, state) };
                // SAFETY: `state` is ours and not used after.
                unsafe { free(self.comp, &mut state) };
                self.check("fmi2SetFMUstate", st)?;
            }
            SnapshotData::Slot(i) => {
                if snap.uid != self.uid {
                    return Err(other(
                        "the FMU cannot serialize its state, so a saved state can only be restored by the instance that saved it",
                    ));
                }
                let state = *self
                    .slots
                    .get(*i)
                    .ok_or_else(|| other("saved-state slot out of range"))?;
                // SAFETY: `state` was made by this very component and is still owned by it.
                let st = unsafe { set(self.comp, state) };
                self.check("fmi2SetFMUstate", st)?;
            }
        }
        self.mode = Mode::Stepping;
        self.terminated = None;
        self.fresh = false;
        self.since_init.clear();
        self.t_base = snap.t_base;
        self.h = snap.h;
        self.k = snap.k;
        self.time = snap.time;
        Ok(())
    }
}

fn model_err(e: FmiError) -> ModelError {
    ModelError::new(e.to_string())
}

impl DynamicModel for FmuInstance {
    fn identity(&self) -> ModelIdentity {
        self.identity.clone()
    }

    fn signals(&self) -> &[SignalInfo] {
        &self.fmu.shared.signals
    }

    /// FMUs exported by capsimo name their variables after the roles, so they
    /// bind every role whose key is a variable of a suitable causality; any
    /// other FMU needs a signal map.
    fn default_spec(&self) -> Option<InterfaceSpec> {
        self.fmu.default_spec()
    }

    fn reset(&mut self) -> ModelResult<()> {
        self.reset_fmu().map_err(model_err)
    }

    fn set(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        self.running().map_err(model_err)?;
        let sh = &self.fmu.shared;
        let info = sh
            .signals
            .get(signal)
            .ok_or_else(|| ModelError::new(format!("signal index {signal} out of range")))?;
        if !info.causality.settable() {
            return Err(ModelError::new(format!(
                "variable '{}' is {} and cannot be set",
                info.name, info.causality
            )));
        }
        let var = &sh.md.variables[sh.signal_vars[signal]];
        if var.causality == FmiCausality::Parameter && var.variability == Variability::Fixed {
            check_start(var, value).map_err(|m| ModelError::new(format!("variable '{}': {m}", var.name)))?;
            match self.starts.iter_mut().find(|(s, _)| *s == signal) {
                Some(entry) => entry.1 = value,
                None => self.starts.push((signal, value)),
            }
            if self.fresh {
                // Still at the initial point: initialize again with the new
                // start value, then give back the inputs set since.
                let inputs = std::mem::take(&mut self.since_init);
                self.reset_fmu().map_err(model_err)?;
                for (s, v) in inputs {
                    self.write(s, v).map_err(model_err)?;
                    self.since_init.push((s, v));
                }
            }
            return Ok(());
        }
        self.write(signal, value).map_err(model_err)?;
        if self.fresh {
            self.since_init.retain(|(s, _)| *s != signal);
            self.since_init.push((signal, value));
        }
        Ok(())
    }

    fn get(&self, signal: usize) -> ModelResult<f64> {
        if signal >= self.fmu.shared.signals.len() {
            return Err(ModelError::new(format!("signal index {signal} out of range")));
        }
        self.read(signal).map_err(model_err)
    }

    fn step(&mut self, dt_s: f64) -> ModelResult<()> {
        self.do_step(dt_s).map_err(model_err)
    }

    fn time(&self) -> f64 {
        self.time - self.t0
    }

    fn terminated(&self) -> Option<f64> {
        self.terminated.map(|t| t - self.t0)
    }

    fn can_save_state(&self) -> bool {
        let sh = &self.fmu.shared;
        sh.cs.can_get_and_set_fmu_state && sh.api.get_fmu_state.is_some() && sh.api.set_fmu_state.is_some()
    }

    fn save_state(&mut self) -> ModelResult<SavedState> {
        let snap = self.save().map_err(model_err)?;
        Ok(SavedState(Box::new(snap)))
    }

    fn restore_state(&mut self, state: &SavedState) -> ModelResult<()> {
        let snap = state
            .0
            .downcast_ref::<Snapshot>()
            .ok_or_else(|| ModelError::new("the saved state was not made by an FMU instance"))?;
        self.restore(snap).map_err(model_err)
    }
}

impl Drop for FmuInstance {
    fn drop(&mut self) {
        if self.mode == Mode::Fatal {
            // fmi2Fatal forbids every further call; the component is leaked.
            self.fmu.shared.live.fetch_sub(1, Ordering::SeqCst);
            return;
        }
        let api = &self.fmu.shared.api;
        if let Some(free) = api.free_fmu_state {
            for state in self.slots.iter_mut() {
                // SAFETY: each slot state was made by this component and is freed once.
                unsafe { free(self.comp, state) };
            }
        }
        if matches!(self.mode, Mode::Stepping | Mode::Terminated) {
            // SAFETY: `comp` is live and initialized (fmi2Terminate is allowed
            // after a step that ended the simulation, too).
            unsafe { (api.terminate)(self.comp) };
        }
        // SAFETY: `comp` came from fmi2Instantiate and is freed exactly once;
        // the callbacks and sink it may use are dropped only after this.
        unsafe { (api.free_instance)(self.comp) };
        self.comp = std::ptr::null_mut::<c_void>();
        self.fmu.shared.live.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Makes instances of one FMU for parallel map generation.
pub struct FmuFactory {
    fmu: Fmu,
    opts: InstanceOptions,
    spec: InterfaceSpec,
    counter: AtomicU64,
}

impl FmuFactory {
    /// A factory of instances made with `opts`, used with `spec` (the signal map).
    /// Every binding of `spec` is checked against the FMU's variables here.
    pub fn new(fmu: Fmu, opts: InstanceOptions, spec: InterfaceSpec) -> Result<Self> {
        if let Some(e) = spec
            .validate(&fmu.description().model_name, fmu.signals())
            .into_iter()
            .next()
        {
            return Err(e.into());
        }
        Ok(FmuFactory {
            fmu,
            opts,
            spec,
            counter: AtomicU64::new(0),
        })
    }
}

impl ModelFactory for FmuFactory {
    fn identity(&self) -> ModelIdentity {
        self.fmu.identity_with(&self.opts.starts)
    }

    fn create(&self) -> ModelResult<Box<dyn DynamicModel>> {
        let mut opts = self.opts.clone();
        let n = self.counter.fetch_add(1, Ordering::Relaxed);
        let base = opts
            .name
            .clone()
            .unwrap_or_else(|| self.fmu.description().model_name.clone());
        opts.name = Some(format!("{base}#{n}"));
        let inst = self.fmu.instantiate(&opts).map_err(model_err)?;
        Ok(Box::new(inst))
    }

    fn spec(&self) -> InterfaceSpec {
        self.spec.clone()
    }

    fn max_instances(&self) -> usize {
        if self.fmu.co_simulation().can_be_instantiated_only_once_per_process {
            1
        } else {
            usize::MAX
        }
    }
}
