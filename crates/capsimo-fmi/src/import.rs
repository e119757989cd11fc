//! FMU import: open an FMU (extract, parse, load its linux64 binary), make
//! co-simulation instances of FMI 2.0 and FMI 3.0 FMUs that implement
//! `capsimo::model::DynamicModel` (Model Exchange instances live in
//! [`crate::me`]), and a `ModelFactory` that respects
//! `canBeInstantiatedOnlyOncePerProcess`.
//!
//! Signals are the FMU's numeric variables: every scalar, and every element
//! of an FMI 3.0 array as `name[i]` (1-based, `name[i,j]` for more
//! dimensions, row-major); strings, binaries, clocks and the independent
//! variable are not signals. Integer and boolean values travel as reals.

use crate::abi::{Abi, Call, SavedFmuState, StepInfo};
use crate::description::{FmiCausality, FmiVersion, ModelDescription, VarType, Variability, Variable};
use crate::ffi::{self, Api, Api3, Fmi2CallbackFunctions, Fmi2FmuState, Interface, LogCallback, LogSink};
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

/// The FMI 2.0 platform folder of the binaries this build can load.
pub const PLATFORM: &str = if cfg!(all(target_os = "linux", target_arch = "x86_64")) {
    "linux64"
} else if cfg!(all(target_os = "linux", target_arch = "x86")) {
    "linux32"
} else {
    "unsupported"
};

/// The FMI 3.0 platform tuple of the binaries this build can load.
pub const PLATFORM3: &str = if cfg!(all(target_os = "linux", target_arch = "x86_64")) {
    "x86_64-linux"
} else if cfg!(all(target_os = "linux", target_arch = "x86")) {
    "x86-linux"
} else if cfg!(all(target_os = "linux", target_arch = "aarch64")) {
    "aarch64-linux"
} else {
    "unsupported"
};

/// The binaries folder of FMI `version` for this platform.
pub fn platform_folder(version: FmiVersion) -> &'static str {
    match version {
        FmiVersion::V2 => PLATFORM,
        FmiVersion::V3 => PLATFORM3,
    }
}

/// The capabilities of the interface an FMU was opened with.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Capabilities {
    pub model_identifier: String,
    pub can_get_and_set_fmu_state: bool,
    pub can_serialize_fmu_state: bool,
    pub can_be_instantiated_only_once_per_process: bool,
    /// Co-simulation: the FMU takes steps of any size.
    pub can_handle_variable_communication_step_size: bool,
    /// Co-simulation, FMI 3.0: Event Mode is supported.
    pub has_event_mode: bool,
    /// Co-simulation, FMI 3.0: fmi3DoStep may return early.
    pub might_return_early_from_do_step: bool,
    /// Model exchange: fmiXCompletedIntegratorStep must be called after each integrator step.
    pub needs_completed_integrator_step: bool,
}

pub(crate) struct Shared {
    /// The .fmu file as the user named it.
    pub(crate) path: PathBuf,
    pub(crate) md: ModelDescription,
    pub(crate) interface: Interface,
    pub(crate) caps: Capabilities,
    pub(crate) abi: Abi,
    /// FMI 2.0: the `file:` URI of `resources/`; FMI 3.0: its path with a trailing slash.
    resource: CString,
    guid: CString,
    fingerprint: String,
    pub(crate) live: AtomicUsize,
    /// Signal i is element `signal_vars[i].1` of variable `signal_vars[i].0`.
    pub(crate) signal_vars: Vec<(usize, usize)>,
    pub(crate) signals: Vec<SignalInfo>,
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
    pub(crate) shared: Arc<Shared>,
}

impl std::fmt::Debug for Fmu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Fmu({})", self.shared.path.display())
    }
}

/// How to make an instance.
#[derive(Clone, Default)]
pub struct InstanceOptions {
    /// Instance name passed to the instantiate function (default: the model name).
    pub name: Option<String>,
    /// Start values by variable (or array element) name, applied before initialization at every reset.
    pub starts: Vec<(String, f64)>,
    /// loggingOn of the instantiate function (debug logging of the FMU).
    pub logging_on: bool,
    /// Where log messages go; None prints warnings and worse to stderr.
    pub log: Option<LogCallback>,
    /// The tolerance of the experiment, if any.
    pub tolerance: Option<f64>,
    /// The stop time of the experiment, if any [s].
    pub stop_time_s: Option<f64>,
    /// The start time [s] (default 0): the first communication point.
    /// `DynamicModel::time` counts from it.
    pub start_time_s: Option<f64>,
    /// FMI 3.0 co-simulation: instantiate with earlyReturnAllowed (FMPy's
    /// `early_return_allowed`); off by default, as in FMPy.
    pub early_return_allowed: bool,
    /// FMI 3.0 co-simulation: instantiate with eventModeUsed and handle the
    /// events the FMU reports (FMPy's `use_event_mode`); off by default.
    pub event_mode_used: bool,
    /// Model exchange: how the continuous states are integrated.
    pub solver: crate::me::SolverOptions,
}

/// Which interface to use and where to unpack, for [`Fmu::open_with`].
#[derive(Debug, Clone, Default)]
pub struct OpenOptions {
    /// The interface (default: Co-Simulation when the FMU has it, else Model Exchange).
    pub interface: Option<Interface>,
    /// An existing, empty folder to extract into (removed with the FMU).
    pub unpack_dir: Option<PathBuf>,
}

/// The interface `wanted` (or the default) of a description, and its capabilities.
pub fn choose_interface(md: &ModelDescription, wanted: Option<Interface>) -> Result<(Interface, Capabilities)> {
    let unsupported = |message: String| FmiError::Unsupported {
        fmu: md.model_name.clone(),
        message,
    };
    let interface = match wanted {
        Some(i) => i,
        None if md.co_simulation.is_some() => Interface::CoSimulation,
        None if md.model_exchange.is_some() => Interface::ModelExchange,
        None => {
            return Err(unsupported(
                "neither a <CoSimulation> nor a <ModelExchange> element in modelDescription.xml".into(),
            ))
        }
    };
    match interface {
        Interface::CoSimulation => {
            let cs = md.co_simulation.as_ref().ok_or_else(|| {
                unsupported(format!(
                    "no <CoSimulation> element in modelDescription.xml{}",
                    if md.model_exchange.is_some() {
                        " (it has a Model Exchange interface)"
                    } else {
                        ""
                    }
                ))
            })?;
            if cs.needs_execution_tool {
                return Err(unsupported(
                    "needsExecutionTool=\"true\": the FMU is a tool coupling that needs its own tool".into(),
                ));
            }
            Ok((
                interface,
                Capabilities {
                    model_identifier: cs.model_identifier.clone(),
                    can_get_and_set_fmu_state: cs.can_get_and_set_fmu_state,
                    can_serialize_fmu_state: cs.can_serialize_fmu_state,
                    can_be_instantiated_only_once_per_process: cs.can_be_instantiated_only_once_per_process,
                    can_handle_variable_communication_step_size: cs.can_handle_variable_communication_step_size,
                    has_event_mode: cs.has_event_mode,
                    might_return_early_from_do_step: cs.might_return_early_from_do_step,
                    needs_completed_integrator_step: false,
                },
            ))
        }
        Interface::ModelExchange => {
            let me = md.model_exchange.as_ref().ok_or_else(|| {
                unsupported(
                    "no <ModelExchange> element in modelDescription.xml (it has a Co-Simulation interface)".into(),
                )
            })?;
            if me.needs_execution_tool {
                return Err(unsupported(
                    "needsExecutionTool=\"true\": the FMU is a tool coupling that needs its own tool".into(),
                ));
            }
            Ok((
                interface,
                Capabilities {
                    model_identifier: me.model_identifier.clone(),
                    can_get_and_set_fmu_state: me.can_get_and_set_fmu_state,
                    can_serialize_fmu_state: me.can_serialize_fmu_state,
                    can_be_instantiated_only_once_per_process: me.can_be_instantiated_only_once_per_process,
                    can_handle_variable_communication_step_size: true,
                    has_event_mode: true,
                    might_return_early_from_do_step: false,
                    needs_completed_integrator_step: me.needs_completed_integrator_step,
                },
            ))
        }
    }
}

/// What keeps capsimo from simulating an FMU that parsed: clocks (FMI 3.0
/// clocked co-simulation needs an importer that activates clocks, which
/// capsimo does not). Names the FMU and the first clock.
pub fn check_simulable(md: &ModelDescription) -> Result<()> {
    if let Some(c) = md.clocks().next() {
        let n = md.clocks().count();
        let clocked: Vec<&str> = md
            .variables
            .iter()
            .filter(|v| v.clocks.contains(&c.value_reference))
            .map(|v| v.name.as_str())
            .take(3)
            .collect();
        return Err(FmiError::Variable {
            fmu: md.model_name.clone(),
            name: c.name.clone(),
            message: format!(
                "is a Clock ({} {}{}){}: the FMU needs an importer that handles clocks (FMI 3.0 clocked \
                 co-simulation or scheduled execution), which capsimo does not; {n} clock(s) in all",
                c.causality.as_str(),
                c.var_type.as_str().to_lowercase(),
                c.interval_variability
                    .as_ref()
                    .map(|i| format!(", intervalVariability {i}"))
                    .unwrap_or_default(),
                if clocked.is_empty() {
                    String::new()
                } else {
                    format!(" ticking {}", clocked.join(", "))
                }
            ),
        });
    }
    Ok(())
}

/// Check that every role of `spec` is bound to a scalar signal: a whole FMI
/// 3.0 array cannot stand for a scalar role (bind one element, `name[i]`).
pub fn check_spec_scalars(md: &ModelDescription, spec: &InterfaceSpec) -> Result<()> {
    for (role, b) in &spec.roles {
        if let Some(v) = md.variable(&b.signal) {
            if v.is_array() {
                return Err(FmiError::Variable {
                    fmu: md.model_name.clone(),
                    name: v.name.clone(),
                    message: format!(
                        "is an array ({}, {} {}) and cannot be bound to the scalar role '{}'; bind one of its \
                         elements, e.g. '{}[1]'",
                        v.type_text(),
                        v.variability.as_str(),
                        v.causality.as_str(),
                        role.key(),
                        v.name
                    ),
                });
            }
        }
    }
    Ok(())
}

impl Fmu {
    /// Open `path` with its default interface (Co-Simulation when it has one):
    /// extract it to a temporary directory, parse modelDescription.xml and load
    /// the binary (`binaries/linux64/<id>.so` for FMI 2.0,
    /// `binaries/x86_64-linux/<id>.so` for FMI 3.0).
    pub fn open(path: impl AsRef<Path>) -> Result<Fmu> {
        Self::open_with(path, &OpenOptions::default())
    }

    /// Like [`Fmu::open`], extracting into `dir` (an existing, empty folder
    /// chosen by the caller, e.g. the parent of a worker process, which
    /// removes it should this process crash). The folder is removed when the
    /// last handle on the FMU is dropped, or here on failure.
    pub fn open_into(path: impl AsRef<Path>, dir: PathBuf) -> Result<Fmu> {
        Self::open_with(
            path,
            &OpenOptions {
                unpack_dir: Some(dir),
                ..Default::default()
            },
        )
    }

    /// Open with the interface and unpack folder of `opts`.
    pub fn open_with(path: impl AsRef<Path>, opts: &OpenOptions) -> Result<Fmu> {
        let dir = match &opts.unpack_dir {
            Some(d) => Unpacked::Given(RemoveOnDrop(d.clone())),
            None => Unpacked::Temp(
                tempfile::Builder::new()
                    .prefix(UNPACK_PREFIX)
                    .tempdir()
                    .map_err(|e| FmiError::io(std::env::temp_dir(), e))?,
            ),
        };
        Self::open_unpacked(path.as_ref(), dir, opts.interface)
    }

    fn open_unpacked(path: &Path, dir: Unpacked, wanted: Option<Interface>) -> Result<Fmu> {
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
        let (interface, caps) = choose_interface(&md, wanted)?;
        let platform = platform_folder(md.version);
        let rel = format!("binaries/{platform}/{}.so", caps.model_identifier);
        let lib = dir.path().join(&rel);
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
                    "no binary for this platform: {rel} is missing (the FMU has binaries for: {})",
                    if have.is_empty() {
                        "none".to_string()
                    } else {
                        have.join(", ")
                    }
                ),
            });
        }
        let load_err = |message: String| FmiError::Load {
            fmu: fmu_name.clone(),
            library: PathBuf::from(&rel),
            message,
        };
        let abi = match md.version {
            FmiVersion::V2 => Abi::V2(Api::load(&lib, interface).map_err(load_err)?),
            FmiVersion::V3 => Abi::V3(Api3::load(&lib, interface).map_err(load_err)?),
        };
        let resources = dir.path().join("resources");
        let resource = match md.version {
            FmiVersion::V2 => file_uri(&resources),
            FmiVersion::V3 => format!("{}/", resources.display()),
        };
        let resource = CString::new(resource).map_err(|_| FmiError::Unsupported {
            fmu: fmu_name.clone(),
            message: "temporary directory path contains a NUL byte".into(),
        })?;
        let guid = CString::new(md.guid.clone()).map_err(|_| FmiError::Description {
            path: path.clone(),
            message: "guid / instantiationToken contains a NUL byte".into(),
        })?;
        let fingerprint = fingerprint_of(&bytes);
        let (signals, signal_vars) = signals_of(&md);
        Ok(Fmu {
            shared: Arc::new(Shared {
                path,
                md,
                interface,
                caps,
                abi,
                resource,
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

    /// The interface this FMU was opened with.
    pub fn interface(&self) -> Interface {
        self.shared.interface
    }

    /// The capabilities of that interface.
    pub fn capabilities(&self) -> &Capabilities {
        &self.shared.caps
    }

    /// The co-simulation capabilities, if the FMU has that interface.
    pub fn co_simulation(&self) -> Option<&crate::description::CoSimulation> {
        self.shared.md.co_simulation.as_ref()
    }

    /// The .fmu file this was opened from.
    pub fn path(&self) -> &Path {
        &self.shared.path
    }

    /// Version string the binary reports (fmi2GetVersion / fmi3GetVersion).
    pub fn binary_version(&self) -> &str {
        self.shared.abi.binary_version()
    }

    /// What the binary's fmi2GetTypesPlatform returns (empty for FMI 3.0 or if the library lacks it).
    pub fn types_platform(&self) -> &str {
        self.shared.abi.types_platform()
    }

    /// The folder the FMU is unpacked into (removed when the last handle goes).
    pub fn unpacked_dir(&self) -> &Path {
        self.shared._dir.path()
    }

    /// The signals every instance exposes (see the module doc).
    pub fn signals(&self) -> &[SignalInfo] {
        &self.shared.signals
    }

    /// The spec of an FMU exported by capsimo (generationTool `capsimo ...`):
    /// every role whose key is a variable of a suitable causality. None for
    /// other FMUs, which need a signal map.
    pub fn default_spec(&self) -> Option<InterfaceSpec> {
        spec_of_capsimo_fmu(&self.shared.md)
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

    /// Instantiate, set up and initialize one co-simulation instance.
    pub fn instantiate(&self, opts: &InstanceOptions) -> Result<FmuInstance> {
        self.instantiate_with_guid(opts, None)
    }

    /// An instance of the interface the FMU was opened with, as a model:
    /// a co-simulation [`FmuInstance`] or a model-exchange [`crate::me::MeInstance`].
    pub fn instantiate_model(&self, opts: &InstanceOptions) -> Result<Box<dyn DynamicModel>> {
        Ok(match self.shared.interface {
            Interface::CoSimulation => Box::new(self.instantiate(opts)?),
            Interface::ModelExchange => Box::new(crate::me::MeInstance::new(self, opts)?),
        })
    }

    /// Like [`Fmu::instantiate`] but passing `guid` instead of the description's
    /// (to check that an FMU rejects a GUID that is not its own).
    pub fn instantiate_with_guid(&self, opts: &InstanceOptions, guid: Option<&str>) -> Result<FmuInstance> {
        if self.shared.interface != Interface::CoSimulation {
            return Err(FmiError::Unsupported {
                fmu: self.shared.md.model_name.clone(),
                message: "opened for Model Exchange; a co-simulation instance needs the Co-Simulation interface".into(),
            });
        }
        let core = Core::new(self, opts, guid)?;
        let t0 = core.t0;
        let mut inst = FmuInstance {
            core,
            t_base: t0,
            h: 0.0,
            k: 0,
            time: t0,
            terminated: None,
            fresh: false,
            since_init: Vec::new(),
            event_pending: false,
            event_mode: opts.event_mode_used,
            early_return: opts.early_return_allowed,
        };
        inst.initialize()?;
        Ok(inst)
    }
}

/// The spec of a description exported by capsimo (see [`Fmu::default_spec`]).
pub fn spec_of_capsimo_fmu(md: &ModelDescription) -> Option<InterfaceSpec> {
    if !md.generation_tool.starts_with("capsimo") {
        return None;
    }
    let (signals, _) = signals_of(md);
    let roles: Vec<capsimo::model::Role> = capsimo::model::Role::ALL
        .iter()
        .copied()
        .filter(|r| signals.iter().any(|s| s.name == r.key() && r.accepts(s.causality)))
        .collect();
    Some(InterfaceSpec::identity(&roles))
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

/// The name of element `k` (row-major) of an array variable: `name[i]`, `name[i,j]`, 1-based.
pub fn element_name(v: &Variable, k: usize) -> String {
    if !v.is_array() {
        return v.name.clone();
    }
    let mut idx = vec![0usize; v.dimensions.len()];
    let mut rest = k;
    for (d, dim) in v.dimensions.iter().enumerate().rev() {
        let n = dim.size.max(1);
        idx[d] = rest % n + 1;
        rest /= n;
    }
    let parts: Vec<String> = idx.iter().map(|i| i.to_string()).collect();
    format!("{}[{}]", v.name, parts.join(","))
}

/// The signals of a model description (see the module doc) and, for each,
/// its variable and element.
pub fn signals_of(md: &ModelDescription) -> (Vec<SignalInfo>, Vec<(usize, usize)>) {
    let mut signal_vars = Vec::new();
    let mut signals = Vec::new();
    for (i, v) in md.variables.iter().enumerate() {
        if !v.var_type.is_numeric() || v.causality == FmiCausality::Independent {
            continue;
        }
        for k in 0..v.size {
            signal_vars.push((i, k));
            let mut s = signal_of(v);
            if v.is_array() {
                s.name = element_name(v, k);
                s.start = v.starts.get(k).copied();
            }
            signals.push(s);
        }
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
pub(crate) fn check_value(v: &Variable, value: f64) -> std::result::Result<(), String> {
    let t = v.var_type;
    if t.is_float() {
        if !value.is_finite() {
            return Err(format!("value {value} is not finite"));
        }
        if t == VarType::Float32 && value.abs() > f64::from(f32::MAX) {
            return Err(format!("value {value} is beyond the range of a Float32"));
        }
        return Ok(());
    }
    if t == VarType::Boolean {
        return if value == 0.0 || value == 1.0 {
            Ok(())
        } else {
            Err(format!("is Boolean, value {value} is neither 0 nor 1"))
        };
    }
    if let Some((lo, hi)) = t.integer_range() {
        return if value.fract() == 0.0 && value >= lo && value <= hi {
            Ok(())
        } else {
            let bits = match t {
                VarType::Integer => "a 32-bit integer".to_string(),
                _ => format!("an {}", t.as_str()),
            };
            Err(format!("is {}, value {value} is not {bits}", t.as_str()))
        };
    }
    Err(format!("is a {}", t.as_str()))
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
pub(crate) enum Mode {
    Instantiated,
    Stepping,
    /// After an Error status: only reset and free are allowed.
    Failed,
    /// After a Fatal status: no call at all is allowed, not even free.
    Fatal,
    /// The FMU ended the simulation itself: values can be read, only reset() goes on.
    Terminated,
}

/// How one communication step ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepEnd {
    /// The FMU reached the next communication point (or, with early return
    /// allowed, an earlier one: see [`crate::simulate::Slave::now_s`]).
    Done,
    /// The FMU ended the simulation itself at its last successful time.
    Terminated { at_s: f64 },
}

/// A snapshot of an instance: serialized bytes where the FMU can serialize,
/// otherwise a slot of FMU states held by the instance that made it.
pub(crate) struct Snapshot {
    pub(crate) uid: u64,
    pub(crate) guid: String,
    pub(crate) data: SnapshotData,
}

pub(crate) enum SnapshotData {
    Bytes(Vec<u8>),
    Slot(usize),
}

/// What co-simulation and model-exchange instances share: the component,
/// its mode, log sink, start values and saved FMU states; value access by
/// signal; save/restore of FMU states; freeing.
pub(crate) struct Core {
    pub(crate) fmu: Fmu,
    pub(crate) comp: *mut c_void,
    pub(crate) mode: Mode,
    /// (signal, value) applied before initialization.
    pub(crate) starts: Vec<(usize, f64)>,
    pub(crate) tolerance: Option<f64>,
    pub(crate) stop_time_s: Option<f64>,
    /// The start time of the experiment [s].
    pub(crate) t0: f64,
    pub(crate) identity: ModelIdentity,
    uid: u64,
    /// FMU states of a non-serializable FMU, freed with the instance.
    slots: Vec<Fmi2FmuState>,
    /// Scratch for array values.
    buf: Vec<f64>,
    _c_name: CString,
    _callbacks: Option<Box<Fmi2CallbackFunctions>>,
    pub(crate) sink: Box<LogSink>,
}

impl Core {
    /// Instantiate (not yet initialized).
    pub(crate) fn new(fmu: &Fmu, opts: &InstanceOptions, guid: Option<&str>) -> Result<Core> {
        let sh = &fmu.shared;
        let name = sh.md.model_name.clone();
        check_simulable(&sh.md)?;
        let mut starts = Vec::new();
        for (sname, value) in &opts.starts {
            let sig = sh
                .signals
                .iter()
                .position(|s| &s.name == sname)
                .ok_or_else(|| FmiError::UnknownVariable {
                    fmu: name.clone(),
                    name: sname.clone(),
                })?;
            let var = &sh.md.variables[sh.signal_vars[sig].0];
            if var.variability == Variability::Constant
                || matches!(
                    var.causality,
                    FmiCausality::CalculatedParameter | FmiCausality::StructuralParameter
                )
            {
                return Err(FmiError::Variable {
                    fmu: name.clone(),
                    name: sname.clone(),
                    message: format!(
                        "is {} {}; it cannot be given a start value",
                        var.variability.as_str(),
                        var.causality.as_str()
                    ),
                });
            }
            check_start(var, *value).map_err(|message| FmiError::Variable {
                fmu: name.clone(),
                name: sname.clone(),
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
        if sh.caps.can_be_instantiated_only_once_per_process && sh.live.load(Ordering::SeqCst) > 0 {
            return Err(FmiError::Unsupported {
                fmu: name,
                message: "canBeInstantiatedOnlyOncePerProcess=\"true\" and an instance already exists \
                          (use the out-of-process worker for parallel instances)"
                    .into(),
            });
        }
        let instance_name = opts.name.clone().unwrap_or_else(|| name.clone());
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
        let version = sh.md.version;
        let sink = Box::new(LogSink::for_version(version, &name, &instance_name, opts.log.clone()));
        let env = &*sink as *const LogSink as *mut c_void;
        let (comp, callbacks, function) = match &sh.abi {
            Abi::V2(api) => {
                let callbacks = Box::new(ffi::callbacks_for(&sink));
                let kind = match sh.interface {
                    Interface::CoSimulation => ffi::FMI2_CO_SIMULATION,
                    Interface::ModelExchange => ffi::FMI2_MODEL_EXCHANGE,
                };
                // SAFETY: all strings are NUL-terminated and live across the
                // call; `callbacks` and the sink it points to are boxed and
                // owned by the instance, so they outlive the component.
                let comp = unsafe {
                    (api.instantiate)(
                        c_name.as_ptr(),
                        kind,
                        c_guid.as_ptr(),
                        sh.resource.as_ptr(),
                        &*callbacks,
                        ffi::FMI2_FALSE,
                        if opts.logging_on {
                            ffi::FMI2_TRUE
                        } else {
                            ffi::FMI2_FALSE
                        },
                    )
                };
                (comp, Some(callbacks), "fmi2Instantiate")
            }
            Abi::V3(api) => match sh.interface {
                Interface::CoSimulation => {
                    let f = api.instantiate_cs.ok_or_else(|| FmiError::Load {
                        fmu: name.clone(),
                        library: PathBuf::new(),
                        message: "the library lacks fmi3InstantiateCoSimulation".into(),
                    })?;
                    // SAFETY: strings NUL-terminated and live across the call;
                    // the environment is the boxed sink owned by the instance;
                    // no intermediate variables are requested (NULL, 0).
                    let comp = unsafe {
                        f(
                            c_name.as_ptr(),
                            c_guid.as_ptr(),
                            sh.resource.as_ptr(),
                            false,
                            opts.logging_on,
                            opts.event_mode_used,
                            opts.early_return_allowed,
                            std::ptr::null(),
                            0,
                            env,
                            Some(ffi::capsimo_fmi3_log_message),
                            None,
                        )
                    };
                    (comp, None, "fmi3InstantiateCoSimulation")
                }
                Interface::ModelExchange => {
                    let f = api.instantiate_me.ok_or_else(|| FmiError::Load {
                        fmu: name.clone(),
                        library: PathBuf::new(),
                        message: "the library lacks fmi3InstantiateModelExchange".into(),
                    })?;
                    // SAFETY: as above.
                    let comp = unsafe {
                        f(
                            c_name.as_ptr(),
                            c_guid.as_ptr(),
                            sh.resource.as_ptr(),
                            false,
                            opts.logging_on,
                            env,
                            Some(ffi::capsimo_fmi3_log_message),
                        )
                    };
                    (comp, None, "fmi3InstantiateModelExchange")
                }
            },
        };
        if comp.is_null() {
            return Err(FmiError::Call {
                fmu: name,
                function,
                status: "NULL (instantiation failed)",
                time_s: 0.0,
                log: sink.take_recent(),
            });
        }
        sh.live.fetch_add(1, Ordering::SeqCst);
        static NEXT_UID: AtomicU64 = AtomicU64::new(1);
        Ok(Core {
            identity: fmu.identity_with(&opts.starts),
            fmu: fmu.clone(),
            comp,
            mode: Mode::Instantiated,
            starts,
            tolerance: opts.tolerance,
            stop_time_s: opts.stop_time_s,
            t0,
            uid: NEXT_UID.fetch_add(1, Ordering::Relaxed),
            slots: Vec::new(),
            buf: Vec::new(),
            _c_name: c_name,
            _callbacks: callbacks,
            sink,
        })
    }

    pub(crate) fn name(&self) -> &str {
        &self.fmu.shared.md.model_name
    }

    pub(crate) fn abi(&self) -> &Abi {
        &self.fmu.shared.abi
    }

    pub(crate) fn call_error(&self, call: Call, time_s: f64) -> FmiError {
        FmiError::Call {
            fmu: self.name().to_string(),
            function: call.function,
            status: self.abi().status_name(call.status),
            time_s,
            log: self.sink.take_recent(),
        }
    }

    /// Turn a status into Ok or an error; Warning is logged (by the FMU) and
    /// passes; Error and Fatal change the mode.
    pub(crate) fn check(&mut self, call: Call, time_s: f64) -> Result<()> {
        match call.status {
            ffi::FMI2_OK | ffi::FMI2_WARNING => Ok(()),
            ffi::FMI2_DISCARD => Err(self.call_error(call, time_s)),
            ffi::FMI2_FATAL => {
                self.mode = Mode::Fatal;
                Err(self.call_error(call, time_s))
            }
            _ => {
                self.mode = Mode::Failed;
                Err(self.call_error(call, time_s))
            }
        }
    }

    pub(crate) fn usable(&self) -> Result<()> {
        match self.mode {
            Mode::Failed => Err(FmiError::Poisoned {
                fmu: self.name().to_string(),
                status: self.abi().status_name(ffi::FMI2_ERROR),
                hint: "only reset() is allowed",
            }),
            Mode::Fatal => Err(FmiError::Poisoned {
                fmu: self.name().to_string(),
                status: self.abi().status_name(ffi::FMI2_FATAL),
                hint: "no further call is allowed; open the FMU again",
            }),
            _ => Ok(()),
        }
    }

    /// The variable and element of signal `sig`.
    fn var_of(&self, sig: usize) -> (&Variable, usize) {
        let sh = &self.fmu.shared;
        let (v, k) = sh.signal_vars[sig];
        (&sh.md.variables[v], k)
    }

    /// Write signal `sig` (an array element: the array is read, changed and written back).
    pub(crate) fn write(&mut self, sig: usize, value: f64, time_s: f64) -> Result<()> {
        let shared = Arc::clone(&self.fmu.shared);
        let (vi, k) = shared.signal_vars[sig];
        let var = &shared.md.variables[vi];
        if let Err(message) = check_value(var, value) {
            return Err(FmiError::Variable {
                fmu: self.name().to_string(),
                name: shared.signals[sig].name.clone(),
                message,
            });
        }
        let call = if var.size == 1 {
            shared.abi.set(self.comp, var.var_type, var.value_reference, &[value])
        } else {
            let mut buf = std::mem::take(&mut self.buf);
            buf.clear();
            buf.resize(var.size, 0.0);
            let got = shared.abi.get(self.comp, var.var_type, var.value_reference, &mut buf);
            let call = if got.ok() {
                buf[k] = value;
                shared.abi.set(self.comp, var.var_type, var.value_reference, &buf)
            } else {
                got
            };
            self.buf = buf;
            call
        };
        self.check(call, time_s)
    }

    /// Read signal `sig`.
    pub(crate) fn read(&self, sig: usize, time_s: f64) -> Result<f64> {
        self.usable()?;
        let (var, k) = self.var_of(sig);
        let call;
        let value;
        if var.size == 1 {
            let mut v = [0.0];
            call = self.abi().get(self.comp, var.var_type, var.value_reference, &mut v);
            value = v[0];
        } else {
            let mut buf = vec![0.0; var.size];
            call = self.abi().get(self.comp, var.var_type, var.value_reference, &mut buf);
            value = buf[k];
        }
        if call.ok() {
            Ok(value)
        } else {
            Err(self.call_error(call, time_s))
        }
    }

    /// Apply the start values (Instantiated mode, before initialization).
    pub(crate) fn apply_starts(&mut self) -> Result<()> {
        let starts = self.starts.clone();
        for (sig, value) in starts {
            self.write(sig, value, self.t0)?;
        }
        Ok(())
    }

    /// Set up the experiment, the start values, and enter Initialization Mode.
    pub(crate) fn enter_initialization(&mut self) -> Result<()> {
        let shared = Arc::clone(&self.fmu.shared);
        let call = shared
            .abi
            .setup_experiment(self.comp, self.tolerance, self.t0, self.stop_time_s);
        self.check(call, self.t0)?;
        self.apply_starts()?;
        let call = shared
            .abi
            .enter_initialization_mode(self.comp, self.tolerance, self.t0, self.stop_time_s);
        self.check(call, self.t0)
    }

    pub(crate) fn can_save_state(&self) -> bool {
        let sh = &self.fmu.shared;
        sh.caps.can_get_and_set_fmu_state && sh.abi.state_fns().available()
    }

    pub(crate) fn save_fmu_state(&mut self, time_s: f64) -> Result<Snapshot> {
        self.usable()?;
        let shared = Arc::clone(&self.fmu.shared);
        let unsupported = |what: String| FmiError::Unsupported {
            fmu: shared.md.model_name.clone(),
            message: what,
        };
        let fns = shared.abi.state_fns();
        if !shared.caps.can_get_and_set_fmu_state {
            let attr = match shared.md.version {
                FmiVersion::V2 => "canGetAndSetFMUstate",
                FmiVersion::V3 => "canGetAndSetFMUState",
            };
            return Err(unsupported(format!("{attr} is false: the FMU cannot save its state")));
        }
        if fns.get.is_none() {
            return Err(unsupported(format!("the library lacks {}", fns.names[0])));
        }
        let data = match fns.save(self.comp, shared.caps.can_serialize_fmu_state) {
            Ok(SavedFmuState::Bytes(b)) => SnapshotData::Bytes(b),
            Ok(SavedFmuState::Handle(h)) => {
                self.slots.push(h);
                SnapshotData::Slot(self.slots.len() - 1)
            }
            Err(call) => {
                self.check(call, time_s)?;
                return Err(self.call_error(call, time_s));
            }
        };
        Ok(Snapshot {
            uid: self.uid,
            guid: shared.md.guid.clone(),
            data,
        })
    }

    pub(crate) fn restore_fmu_state(&mut self, snap: &Snapshot, time_s: f64) -> Result<()> {
        if self.mode == Mode::Fatal {
            self.usable()?;
        }
        let shared = Arc::clone(&self.fmu.shared);
        let other = |m: String| FmiError::Unsupported {
            fmu: shared.md.model_name.clone(),
            message: m,
        };
        if snap.guid != shared.md.guid {
            return Err(other("the saved state was made by a different FMU".into()));
        }
        let fns = shared.abi.state_fns();
        if fns.set.is_none() {
            return Err(other(format!("the library lacks {}", fns.names[1])));
        }
        let result = match &snap.data {
            SnapshotData::Bytes(b) => fns.restore(self.comp, &SavedFmuState::Bytes(b.clone())),
            SnapshotData::Slot(i) => {
                if snap.uid != self.uid {
                    return Err(other(
                        "the FMU cannot serialize its state, so a saved state can only be restored by the instance \
                         that saved it"
                            .into(),
                    ));
                }
                let state = *self
                    .slots
                    .get(*i)
                    .ok_or_else(|| other("saved-state slot out of range".into()))?;
                fns.restore(self.comp, &SavedFmuState::Handle(state))
            }
        };
        if let Err(call) = result {
            self.check(call, time_s)?;
            return Err(self.call_error(call, time_s));
        }
        Ok(())
    }

    /// Reset to the Instantiated state (fmi2Reset / fmi3Reset).
    pub(crate) fn reset_component(&mut self) -> Result<()> {
        if self.mode == Mode::Fatal {
            self.usable()?;
        }
        let call = self.abi().reset(self.comp);
        self.check(call, self.t0)?;
        self.mode = Mode::Instantiated;
        Ok(())
    }

    /// A start value set after initialization for a fixed parameter (kept for the next initialization).
    pub(crate) fn keep_start(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        let (var, _) = self.var_of(signal);
        check_start(var, value).map_err(|m| ModelError::new(format!("variable '{}': {m}", var.name)))?;
        match self.starts.iter_mut().find(|(s, _)| *s == signal) {
            Some(entry) => entry.1 = value,
            None => self.starts.push((signal, value)),
        }
        Ok(())
    }

    /// Whether `signal` is a fixed parameter (set before initialization only).
    pub(crate) fn is_fixed_parameter(&self, signal: usize) -> bool {
        let (var, _) = self.var_of(signal);
        var.causality == FmiCausality::Parameter && var.variability == Variability::Fixed
    }

    /// Check that `signal` exists and may be set.
    pub(crate) fn settable(&self, signal: usize) -> ModelResult<()> {
        let info = self
            .fmu
            .shared
            .signals
            .get(signal)
            .ok_or_else(|| ModelError::new(format!("signal index {signal} out of range")))?;
        if !info.causality.settable() {
            return Err(ModelError::new(format!(
                "variable '{}' is {} and cannot be set",
                info.name, info.causality
            )));
        }
        Ok(())
    }
}

impl Drop for Core {
    fn drop(&mut self) {
        if self.mode == Mode::Fatal {
            // A Fatal status forbids every further call; the component is leaked.
            self.fmu.shared.live.fetch_sub(1, Ordering::SeqCst);
            return;
        }
        let shared = Arc::clone(&self.fmu.shared);
        let fns = shared.abi.state_fns();
        for state in self.slots.iter_mut() {
            fns.free_handle(self.comp, state);
        }
        if matches!(self.mode, Mode::Stepping | Mode::Terminated) {
            // Allowed after a step that ended the simulation, too.
            let _ = shared.abi.terminate(self.comp);
        }
        // SAFETY: `comp` came from the instantiate function and is freed
        // exactly once; the callbacks and sink it may use are dropped after this.
        unsafe { shared.abi.free(self.comp) };
        self.comp = std::ptr::null_mut::<c_void>();
        shared.live.fetch_sub(1, Ordering::SeqCst);
    }
}

/// One co-simulation instance of an FMI 2.0 or FMI 3.0 FMU, a [`DynamicModel`].
///
/// Signals are the FMU's variables (see [`Fmu::signals`]). `set` of an input
/// or tunable parameter writes it at once; `set` of a fixed parameter is kept
/// and applied before initialization at the next [`DynamicModel::reset`]
/// (FMI forbids changing it while stepping). A fixed parameter set before the
/// first step after a (re)initialization re-initializes the FMU with it at
/// once (the inputs set since are applied again), so it acts like a built-in
/// model's parameter set after `reset`.
///
/// `step(dt)` passes exactly `dt` as the communication step size, at
/// communication points t_base + k·dt with k counted, never accumulated (a new
/// step size starts a new base at the current time); [`FmuInstance::step_to`]
/// steps to a given communication point, as an FMI master such as FMPy does.
pub struct FmuInstance {
    core: Core,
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
    /// FMI 3.0 with eventModeUsed: the last step asked for event handling.
    event_pending: bool,
    /// Instantiated with eventModeUsed / earlyReturnAllowed (FMI 3.0).
    event_mode: bool,
    early_return: bool,
}

// SAFETY: an FMI component may be used from any thread as long as calls on
// it do not overlap; `FmuInstance` is not `Sync` and every call takes it by
// `&`/`&mut`, so calls on one instance are never concurrent. The log sink is
// behind a Mutex for FMUs that log from their own threads.
unsafe impl Send for FmuInstance {}

impl FmuInstance {
    fn name(&self) -> &str {
        self.core.name()
    }

    /// Like `usable`, and refuses an FMU that ended the simulation (for steps and sets).
    fn running(&self) -> Result<()> {
        self.core.usable()?;
        match self.terminated {
            Some(t) => Err(FmiError::Terminated {
                fmu: self.name().to_string(),
                time_s: t,
                log: Vec::new(),
            }),
            None => Ok(()),
        }
    }

    /// One doStep(t, h): the time it reached (the end, or an earlier time on
    /// early return), or `StepEnd::Terminated` when the FMU ended the
    /// simulation (FMI 2.0: fmi2Discard with fmi2Terminated; FMI 3.0:
    /// terminateSimulation, with fmi3OK or fmi3Discard).
    fn call_do_step(&mut self, t: f64, h: f64, early_ok: bool) -> Result<(StepEnd, f64)> {
        let no_prior = !self.core.fmu.shared.caps.can_get_and_set_fmu_state;
        self.fresh = false;
        self.since_init.clear();
        let (call, info): (Call, StepInfo) = self.core.abi().do_step(self.core.comp, t, h, no_prior);
        let version = self.core.fmu.shared.md.version;
        if call.status == ffi::FMI2_DISCARD && info.terminate_simulation {
            let at_s = info.last_successful_time;
            let at_s = if at_s.is_finite() { at_s } else { t };
            return Ok(self.ended(at_s));
        }
        self.core.check(call, t)?;
        if version == FmiVersion::V3 {
            let mut reached = t + h;
            if info.early_return {
                if !early_ok {
                    return Err(FmiError::Call {
                        fmu: self.name().to_string(),
                        function: "fmi3DoStep",
                        status: "earlyReturn = true although early return is not allowed (as FMPy, capsimo \
                                 instantiates with earlyReturnAllowed = false)",
                        time_s: t,
                        log: self.core.sink.take_recent(),
                    });
                }
                if info.last_successful_time.is_finite() && info.last_successful_time < t + h {
                    reached = info.last_successful_time;
                }
            }
            self.event_pending = info.event_handling_needed;
            if info.terminate_simulation {
                return Ok(self.ended(reached));
            }
            return Ok((StepEnd::Done, reached));
        }
        Ok((StepEnd::Done, t + h))
    }

    fn ended(&mut self, at_s: f64) -> (StepEnd, f64) {
        self.core.mode = Mode::Terminated;
        self.terminated = Some(at_s);
        self.time = at_s;
        (StepEnd::Terminated { at_s }, at_s)
    }

    /// Run doStep from the current communication point over `dt_s`.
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
        let fmi2 = self.core.fmu.shared.md.version == FmiVersion::V2;
        match self.call_do_step(t, self.h, false)? {
            (StepEnd::Terminated { at_s }, _) if fmi2 || at_s < t + self.h => {
                return Err(FmiError::Terminated {
                    fmu: self.name().to_string(),
                    time_s: at_s,
                    log: self.core.sink.take_recent(),
                });
            }
            // Ended at the end of the step (FMI 3.0 terminateSimulation with
            // fmi3OK): this step's values count, the next step fails.
            (StepEnd::Terminated { .. }, _) => {}
            (StepEnd::Done, _) => {}
        }
        self.k += 1;
        self.time = self.t_base + self.k as f64 * self.h;
        if let Some(at) = self.terminated.as_mut() {
            *at = self.time;
        }
        Ok(())
    }

    /// Step from the current communication point to `t_next_s` (absolute FMU
    /// time): one doStep(t, t_next − t), as an FMI master on a time grid
    /// does. The time then is `t_next_s`, or earlier after an early return
    /// (only with [`InstanceOptions::early_return_allowed`]).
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
        let (end, reached) = self.call_do_step(t, h, self.early_return)?;
        match end {
            StepEnd::Done => self.time = if reached < t_next_s { reached } else { t_next_s },
            // An end the FMU chose is no error: its messages about it are not kept for one.
            StepEnd::Terminated { .. } => drop(self.core.sink.take_recent()),
        }
        // A later step(dt) starts a new base here.
        self.t_base = self.time;
        self.h = 0.0;
        self.k = 0;
        Ok(end)
    }

    /// FMI 3.0 with eventModeUsed: whether the last step reported eventHandlingNeeded.
    pub fn event_pending(&self) -> bool {
        self.event_pending
    }

    /// FMI 3.0 co-simulation Event Mode, as FMPy's loop runs it: enter Event
    /// Mode, set `inputs`, update the discrete states until they settle (or
    /// the FMU asks to terminate), enter Step Mode. Returns whether the FMU
    /// asked to terminate.
    pub fn handle_event(&mut self, inputs: &[(usize, f64)]) -> Result<bool> {
        self.running()?;
        let t = self.time;
        let call = self.core.abi().enter_event_mode(self.core.comp);
        self.core.check(call, t)?;
        for &(s, v) in inputs {
            self.core.write(s, v, t)?;
        }
        let terminate = self.update_discrete_states(t)?;
        let call = self.core.abi().enter_step_mode(self.core.comp);
        self.core.check(call, t)?;
        self.event_pending = false;
        if terminate {
            self.ended(t);
        }
        Ok(terminate)
    }

    /// Event iteration: update until no further update is needed; true when the FMU asks to terminate.
    fn update_discrete_states(&mut self, t: f64) -> Result<bool> {
        for _ in 0..crate::me::MAX_EVENT_ITERATIONS {
            let (call, info) = self.core.abi().update_discrete_states(self.core.comp);
            self.core.check(call, t)?;
            if info.terminate_simulation {
                return Ok(true);
            }
            if !info.discrete_states_need_update {
                return Ok(false);
            }
        }
        Err(FmiError::Call {
            fmu: self.name().to_string(),
            function: "fmi3UpdateDiscreteStates",
            status: "discreteStatesNeedUpdate still true after the iteration limit (event iteration does not converge)",
            time_s: t,
            log: self.core.sink.take_recent(),
        })
    }

    /// The current communication point (absolute FMU time, from the start time) [s].
    pub fn now_s(&self) -> f64 {
        self.time
    }

    /// Where the FMU ended the simulation itself, if it did (until the next reset).
    pub fn terminated_at(&self) -> Option<f64> {
        self.terminated
    }

    /// Set up, start values, enter and exit initialization; time = start time.
    fn initialize(&mut self) -> Result<()> {
        self.core.enter_initialization()?;
        let call = self.core.abi().exit_initialization_mode(self.core.comp);
        self.core.check(call, self.core.t0)?;
        let shared = Arc::clone(&self.core.fmu.shared);
        if shared.md.version == FmiVersion::V3 && self.event_mode_used() {
            // With eventModeUsed the FMU is in Event Mode after initialization.
            self.core.mode = Mode::Stepping;
            let t0 = self.core.t0;
            if self.update_discrete_states(t0)? {
                return Err(FmiError::Call {
                    fmu: self.name().to_string(),
                    function: "fmi3UpdateDiscreteStates",
                    status: "terminateSimulation = true during initialization",
                    time_s: t0,
                    log: self.core.sink.take_recent(),
                });
            }
            let call = self.core.abi().enter_step_mode(self.core.comp);
            self.core.check(call, t0)?;
        }
        self.core.mode = Mode::Stepping;
        self.t_base = self.core.t0;
        self.h = 0.0;
        self.k = 0;
        self.time = self.core.t0;
        self.terminated = None;
        self.fresh = true;
        self.event_pending = false;
        self.since_init.clear();
        Ok(())
    }

    fn event_mode_used(&self) -> bool {
        self.core.fmu.shared.caps.has_event_mode && self.event_mode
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

    fn reset_fmu(&mut self) -> Result<()> {
        self.core.reset_component()?;
        self.initialize()
    }
}

fn model_err(e: FmiError) -> ModelError {
    ModelError::new(e.to_string())
}

/// A snapshot of a co-simulation instance: the FMU state and the communication point.
struct CsSnapshot {
    fmu: Snapshot,
    t_base: f64,
    h: f64,
    k: u64,
    time: f64,
}

impl DynamicModel for FmuInstance {
    fn identity(&self) -> ModelIdentity {
        self.core.identity.clone()
    }

    fn signals(&self) -> &[SignalInfo] {
        &self.core.fmu.shared.signals
    }

    /// FMUs exported by capsimo name their variables after the roles, so they
    /// bind every role whose key is a variable of a suitable causality; any
    /// other FMU needs a signal map.
    fn default_spec(&self) -> Option<InterfaceSpec> {
        self.core.fmu.default_spec()
    }

    fn reset(&mut self) -> ModelResult<()> {
        self.reset_fmu().map_err(model_err)
    }

    fn set(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        self.running().map_err(model_err)?;
        self.core.settable(signal)?;
        if self.core.is_fixed_parameter(signal) {
            self.core.keep_start(signal, value)?;
            if self.fresh {
                // Still at the initial point: initialize again with the new
                // start value, then give back the inputs set since.
                let inputs = std::mem::take(&mut self.since_init);
                self.reset_fmu().map_err(model_err)?;
                for (s, v) in inputs {
                    self.core.write(s, v, self.time).map_err(model_err)?;
                    self.since_init.push((s, v));
                }
            }
            return Ok(());
        }
        self.core.write(signal, value, self.time).map_err(model_err)?;
        if self.fresh {
            self.since_init.retain(|(s, _)| *s != signal);
            self.since_init.push((signal, value));
        }
        Ok(())
    }

    fn get(&self, signal: usize) -> ModelResult<f64> {
        if signal >= self.core.fmu.shared.signals.len() {
            return Err(ModelError::new(format!("signal index {signal} out of range")));
        }
        self.core.read(signal, self.time).map_err(model_err)
    }

    fn step(&mut self, dt_s: f64) -> ModelResult<()> {
        self.do_step(dt_s).map_err(model_err)
    }

    fn time(&self) -> f64 {
        self.time - self.core.t0
    }

    fn terminated(&self) -> Option<f64> {
        self.terminated.map(|t| t - self.core.t0)
    }

    fn can_save_state(&self) -> bool {
        self.core.can_save_state()
    }

    fn save_state(&mut self) -> ModelResult<SavedState> {
        let fmu = self.core.save_fmu_state(self.time).map_err(model_err)?;
        Ok(SavedState(Box::new(CsSnapshot {
            fmu,
            t_base: self.t_base,
            h: self.h,
            k: self.k,
            time: self.time,
        })))
    }

    fn restore_state(&mut self, state: &SavedState) -> ModelResult<()> {
        let snap = state
            .0
            .downcast_ref::<CsSnapshot>()
            .ok_or_else(|| ModelError::new("the saved state was not made by an FMU instance"))?;
        self.core.restore_fmu_state(&snap.fmu, self.time).map_err(model_err)?;
        self.core.mode = Mode::Stepping;
        self.terminated = None;
        self.fresh = false;
        self.event_pending = false;
        self.since_init.clear();
        self.t_base = snap.t_base;
        self.h = snap.h;
        self.k = snap.k;
        self.time = snap.time;
        Ok(())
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
        check_simulable(fmu.description())?;
        check_spec_scalars(fmu.description(), &spec)?;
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
        self.fmu.instantiate_model(&opts).map_err(model_err)
    }

    fn spec(&self) -> InterfaceSpec {
        self.spec.clone()
    }

    fn max_instances(&self) -> usize {
        if self.fmu.capabilities().can_be_instantiated_only_once_per_process {
            1
        } else {
            usize::MAX
        }
    }
}
