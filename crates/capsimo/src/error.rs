//! The error type of the capsimo library: every variant names what is at fault.

use std::path::PathBuf;

/// Result alias of the capsimo library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Errors of the capsimo library. Each variant carries the file, field, signal,
/// grid index or time that a user needs to find the fault.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A model reported a failure (the model's own error, wrapped with the call that failed).
    #[error("model '{model}': {message}")]
    Model { model: String, message: String },
    /// A signal name that the model does not have.
    #[error("model '{model}' has no signal named '{signal}'")]
    UnknownSignal { model: String, signal: String },
    /// A role the task needs is not bound in the interface spec.
    #[error("role '{role}' ({what}) is not bound to any signal of model '{model}'")]
    MissingRole { model: String, role: String, what: String },
    /// A signal was used against its causality (e.g. writing an output).
    #[error("signal '{signal}' of model '{model}' is {actual}, but it is used as {wanted}")]
    Causality {
        model: String,
        signal: String,
        actual: String,
        wanted: String,
    },
    /// A model produced a non-finite value.
    #[error("model '{model}' returned a non-finite value ({value}) for signal '{signal}' at t = {time_s} s")]
    NonFinite {
        model: String,
        signal: String,
        value: f64,
        time_s: f64,
    },
    /// A value in a configuration (study, vehicle, spec) is invalid.
    #[error("{file}: field '{field}': {message}")]
    Config {
        file: String,
        field: String,
        message: String,
    },
    /// A data file could not be parsed; `line` is 1-based, 0 when not known.
    #[error("{}:{line}: {message}", file.display())]
    Parse {
        file: PathBuf,
        line: usize,
        message: String,
    },
    /// An I/O failure on a named file.
    #[error("{}: {source}", file.display())]
    Io {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A drive cycle name that is neither built in nor (where files are allowed) an existing file.
    #[error("unknown drive cycle '{name}' (known: {known})")]
    UnknownCycle { name: String, known: String },
    /// A drive cycle breaks an invariant; `index` is the 0-based sample.
    #[error("drive cycle '{cycle}', sample {index}: {message}")]
    InvalidCycle {
        cycle: String,
        index: usize,
        message: String,
    },
    /// The optimal-control problem cannot be met at a time step: `constraint`
    /// names the paper's constraint (e.g. `soc(t_f) = soc_f (19e)`).
    #[error("infeasible at step {step} (t = {time_s} s): constraint {constraint}: {message}")]
    Infeasible {
        step: usize,
        time_s: f64,
        constraint: String,
        message: String,
    },
    /// A number of the results that must be finite is not (the field is named).
    #[error("result field '{field}' is not finite ({value})")]
    NonFiniteResult { field: String, value: f64 },
    /// A value could not be serialised into an output (`what` names it).
    #[error("cannot serialise {what}: {message}")]
    Serialize { what: String, message: String },
    /// A long job was stopped by its caller (an observer's `should_stop`, Ctrl-C)
    /// before it finished; what it finished is kept and the same call resumes it.
    /// `resume` says what is kept and where.
    #[error("{what} interrupted with {finished} of {total} {unit} finished; {resume}")]
    Interrupted {
        /// The job that was stopped (e.g. "f_em map generation").
        what: String,
        /// Units of work finished (chains of map generation, configurations of a study).
        finished: usize,
        /// Units of work in all.
        total: usize,
        /// What a unit is ("chains", "configurations").
        unit: String,
        /// Where the finished work is kept (the journal's folder), when it is.
        kept_in: Option<PathBuf>,
        /// What the user does to resume.
        resume: String,
    },
    /// A step of a study failed: `context` says which (e.g. "configuration 'parallel'"),
    /// `inner` is the failure itself (see [`Error::root`] to match it). Shown as
    /// `context: inner` (so `inner` is not also a `source()`, which would show it twice).
    #[error("{context}: {inner}")]
    Context { context: String, inner: Box<Error> },
    /// Another run holds the output folder.
    #[error("{}: another capsimo run is writing into this folder (it holds {lock}); wait for it to finish or give another --out", folder.display())]
    Busy { folder: PathBuf, lock: String },
    /// A speed unit that is not known.
    #[error("unknown speed unit '{unit}' (expected {expected})")]
    UnknownUnit { unit: String, expected: String },
    /// A recorded trace lacks a signal the job needs.
    #[error("trace {trace} records no {what}")]
    TraceLacks { trace: String, what: String },
    /// Inputs of a call disagree in length (a caller's bug; the message gives the lengths).
    #[error("{0}")]
    LengthMismatch(String),
    /// A check of the optimum (DP against brute force on a slice) could not be made.
    #[error("{0}")]
    CheckNotMade(String),
    /// An output is beyond what its format holds.
    #[error("{0}")]
    TooLarge(String),
    /// The dynamic programming failed for a reason not tied to one stage or constraint.
    #[error("dynamic programming failed: {0}")]
    Dp(String),
    /// A failure inside capsimo itself (a worker thread lost, a lock poisoned): a bug to report.
    #[error("{0}")]
    Internal(String),
    /// A configuration has a model where the job needs maps and a trace.
    #[error("{origin}: configuration '{configuration}' has a model, not maps and a trace; use `capsimo run` for it")]
    ModelNeeded { origin: String, configuration: String },
    /// A configuration brings its own maps where the job needs a model.
    #[error("configuration '{configuration}' brings its own maps; there is no model to simplify")]
    NoModel { configuration: String },
    /// A model reference (`builtin:NAME`, an `.fmu` path) could not be resolved into a model.
    #[error("model '{reference}': {message}")]
    Resolve { reference: String, message: String },
    /// No configuration of the study fits the job (`name`: the one asked for).
    #[error("{origin}: {}", no_configuration(.name))]
    NoConfiguration { origin: String, name: Option<String> },
    /// A configuration the results need was not evaluated.
    #[error("{what} ('{configuration}') was not evaluated")]
    NotEvaluated { configuration: String, what: String },
    /// Something this version does not do (`what` names it, `message` says what instead).
    #[error("{what} {message}")]
    Unsupported { what: String, message: String },
    /// A quasi-static map lacks the shape a job needs (axes in order, an output).
    #[error("map '{map}': {message}")]
    MapShape { map: String, message: String },
}

fn no_configuration(name: &Option<String>) -> String {
    match name {
        Some(n) => format!("no configuration named '{n}' with a model"),
        None => "no configuration has a model to simplify".to_string(),
    }
}

impl Error {
    /// Convenience constructor for [`Error::Config`].
    pub fn config(file: impl Into<String>, field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Config {
            file: file.into(),
            field: field.into(),
            message: message.into(),
        }
    }

    /// This error inside the step `context` (shown before it, as `context: error`).
    pub fn context(self, context: impl Into<String>) -> Self {
        Error::Context {
            context: context.into(),
            inner: Box::new(self),
        }
    }

    /// The failure itself, under every [`Error::Context`] around it: what a caller matches.
    pub fn root(&self) -> &Error {
        let mut e = self;
        while let Error::Context { inner, .. } = e {
            e = inner;
        }
        e
    }

    /// Whether the failure is an interrupted job that the same call resumes.
    pub fn is_interrupted(&self) -> bool {
        matches!(self.root(), Error::Interrupted { .. })
    }

    /// Convenience constructor for [`Error::Io`].
    pub fn io(file: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            file: file.into(),
            source,
        }
    }
}

/// Longest stretch of user input quoted in a message [characters].
pub const QUOTE_MAX_CHARS: usize = 40;

/// User input as it may appear in a message: control characters escaped (a
/// NUL shows as `\0`), and cut after [`QUOTE_MAX_CHARS`] characters with the
/// full length said, so that a binary or huge file never floods the terminal.
pub fn quote(s: &str) -> String {
    let mut out = String::new();
    for (n, c) in s.chars().enumerate() {
        if n == QUOTE_MAX_CHARS {
            out.push_str(&format!("… ({} bytes in all)", s.len()));
            return out;
        }
        if c.is_control() {
            out.extend(c.escape_debug());
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quotes_are_short_and_printable() {
        assert_eq!(quote("speed_kmh"), "speed_kmh");
        let nul = "\0".repeat(50_000_000);
        let q = quote(&nul);
        assert!(
            q.len() < 200 && q.starts_with("\\0\\0") && q.ends_with("(50000000 bytes in all)"),
            "{q}"
        );
        assert_eq!(quote("a\tb"), "a\\tb");
        let long: String = "é".repeat(100);
        assert_eq!(quote(&long).chars().filter(|&c| c == 'é').count(), QUOTE_MAX_CHARS);
    }
}
