//! The error type of the FMI crate: every variant names the FMU and, where it
//! applies, the function, the variable and the simulation time.

use std::path::PathBuf;

/// Result alias of the FMI crate.
pub type Result<T, E = FmiError> = std::result::Result<T, E>;

/// Errors of FMU import, export and simulation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FmiError {
    /// An I/O failure on a named file. The OS error is part of the message and
    /// deliberately not a `source`, so that a report of the error chain
    /// (`{:#}`) does not print it twice.
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    /// The file is not a zip archive, or not an FMU (no modelDescription.xml, ...).
    #[error("{}: not an FMU: {message}", path.display())]
    NotAnFmu { path: PathBuf, message: String },
    /// modelDescription.xml is malformed or breaks the FMI 2.0 rules; `path`
    /// is the .fmu (or the description file itself when read alone).
    #[error("{}: modelDescription.xml: {message}", path.display())]
    Description { path: PathBuf, message: String },
    /// The FMU has no co-simulation interface or no binary for this platform.
    #[error("FMU '{fmu}': {message}")]
    Unsupported { fmu: String, message: String },
    /// The shared library could not be loaded or lacks an fmi2 function.
    #[error("FMU '{fmu}': cannot load {}: {message}", library.display())]
    Load {
        fmu: String,
        library: PathBuf,
        message: String,
    },
    /// An fmi2 function returned fmi2Discard, fmi2Error or fmi2Fatal (or
    /// fmi2Instantiate returned NULL). `log` holds the FMU's last messages.
    #[error("FMU '{fmu}': {function} returned {status} at t = {time_s} s{}", log_suffix(log))]
    Call {
        fmu: String,
        function: &'static str,
        status: &'static str,
        time_s: f64,
        log: Vec<String>,
    },
    /// The FMU ended the simulation itself (fmi2DoStep returned fmi2Discard
    /// and fmi2Terminated is true; FMI 3.0 and Model Exchange: terminateSimulation)
    /// at its last successful time `time_s`.
    #[error("FMU '{fmu}' ended the simulation itself at t = {time_s} s (fmi2DoStep returned fmi2Discard with fmi2Terminated = true, or terminateSimulation = true){}", log_suffix(log))]
    Terminated { fmu: String, time_s: f64, log: Vec<String> },
    /// A failure of a Model Exchange FMU that is not one call's status: a
    /// step the FMU kept discarding, an event iteration that does not converge.
    #[error("FMU '{fmu}': {message} at t = {time_s} s{}", log_suffix(log))]
    Model {
        fmu: String,
        message: String,
        time_s: f64,
        log: Vec<String>,
    },
    /// A variable name that the FMU does not have.
    #[error("FMU '{fmu}' has no variable named '{name}'")]
    UnknownVariable { fmu: String, name: String },
    /// A value that a variable cannot take, or a variable used against its causality.
    #[error("FMU '{fmu}': variable '{name}': {message}")]
    Variable { fmu: String, name: String, message: String },
    /// The instance can no longer be used (an earlier call failed with Error or Fatal).
    #[error("FMU '{fmu}': instance unusable after an earlier {status}; {hint}")]
    Poisoned {
        fmu: String,
        status: &'static str,
        hint: &'static str,
    },
    /// A worker process (out-of-process FMU) died or broke the protocol.
    #[error("FMU '{fmu}': worker process: {message}")]
    Worker { fmu: String, message: String },
    /// An error of an FMU in a worker process, as the worker (or the caller,
    /// when the worker died) worded it: it names the FMU already.
    #[error("{message}")]
    FromWorker { fmu: String, message: String },
    /// Bad input data (CSV, start values, options) naming the file/field.
    #[error("{origin}: {message}")]
    Input { origin: String, message: String },
    /// An FMU could not be exported.
    #[error("export of '{model}': {message}")]
    Export { model: String, message: String },
    /// A capsimo library error (interface spec, built-in model).
    #[error(transparent)]
    Capsimo(#[from] capsimo::Error),
}

fn log_suffix(log: &[String]) -> String {
    if log.is_empty() {
        String::new()
    } else {
        format!("; the FMU logged: {}", log.join(" | "))
    }
}

impl FmiError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        FmiError::Io {
            path: path.into(),
            error: source,
        }
    }
}
