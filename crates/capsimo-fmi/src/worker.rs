//! Out-of-process FMU instances: each instance lives in its own worker
//! process (`capsimo fmu worker` or `capsimo-fmi-worker`) that speaks a
//! line protocol over stdin/stdout, so an FMU that crashes kills only its
//! worker and the caller gets an error naming the FMU, the call and the time.
//!
//! Protocol, one request line and one reply line each:
//! `set I V` → `ok`; `get I` → `ok V`; `step DT` → `ok T`; `reset` → `ok`;
//! `save` → `ok ID`; `restore ID` → `ok T`; `free ID` → `ok`; `quit`.
//! Failures reply `err MESSAGE`. On start the worker replies `ready N` (N signals)
//! or `err MESSAGE`. Reals are written in shortest round-trip form, so values
//! cross the pipe exactly.

use crate::import::{fingerprint_of, identity_for, read_description, signals_of};
use crate::{FmiError, Fmu, InstanceOptions, Result};
use capsimo::model::{
    DynamicModel, InterfaceSpec, ModelError, ModelFactory, ModelIdentity, ModelResult, SavedState, SignalInfo,
};
use std::cell::RefCell;
use std::collections::HashMap;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

/// Serve one FMU instance over `input`/`output` until `quit` or end of input.
pub fn serve(fmu_path: &Path, starts: &[(String, f64)], input: impl BufRead, mut output: impl Write) -> Result<()> {
    let io = |e: std::io::Error| FmiError::io("worker stdout", e);
    let opened = Fmu::open(fmu_path).and_then(|fmu| {
        fmu.instantiate(&InstanceOptions {
            starts: starts.to_vec(),
            ..Default::default()
        })
    });
    let mut inst = match opened {
        Ok(i) => i,
        Err(e) => {
            writeln!(output, "err {}", one_line(&e.to_string())).map_err(io)?;
            output.flush().map_err(io)?;
            return Err(e);
        }
    };
    writeln!(output, "ready {}", inst.signals().len()).map_err(io)?;
    output.flush().map_err(io)?;
    let mut states: HashMap<u64, SavedState> = HashMap::new();
    let mut next_id = 0u64;
    for line in input.lines() {
        let line = line.map_err(|e| FmiError::io("worker stdin", e))?;
        let mut parts = line.split_whitespace();
        let cmd = parts.next().unwrap_or("");
        let a = parts.next();
        let b = parts.next();
        let reply: std::result::Result<String, String> = (|| match cmd {
            "set" => {
                let i = parse_usize(a)?;
                let v = parse_f64(b)?;
                inst.set(i, v).map(|_| String::new()).map_err(|e| e.0)
            }
            "get" => inst.get(parse_usize(a)?).map(|v| format!("{v:?}")).map_err(|e| e.0),
            "step" => inst
                .step(parse_f64(a)?)
                .map(|_| format!("{:?}", inst.time()))
                .map_err(|e| e.0),
            "reset" => inst.reset().map(|_| String::new()).map_err(|e| e.0),
            "save" => {
                let s = inst.save_state().map_err(|e| e.0)?;
                next_id += 1;
                states.insert(next_id, s);
                Ok(next_id.to_string())
            }
            "restore" => {
                let id = parse_usize(a)? as u64;
                let s = states.get(&id).ok_or_else(|| format!("no saved state {id}"))?;
                inst.restore_state(s).map_err(|e| e.0)?;
                Ok(format!("{:?}", inst.time()))
            }
            "free" => {
                states.remove(&(parse_usize(a)? as u64));
                Ok(String::new())
            }
            other => Err(format!("unknown request '{other}'")),
        })();
        if cmd == "quit" {
            break;
        }
        match reply {
            Ok(s) if s.is_empty() => writeln!(output, "ok"),
            Ok(s) => writeln!(output, "ok {s}"),
            Err(m) => writeln!(output, "err {}", one_line(&m)),
        }
        .map_err(io)?;
        output.flush().map_err(io)?;
    }
    Ok(())
}

fn one_line(s: &str) -> String {
    s.replace(['\n', '\r'], " ")
}

fn parse_usize(s: Option<&str>) -> std::result::Result<usize, String> {
    s.and_then(|s| s.parse().ok())
        .ok_or_else(|| "expected an index".to_string())
}

fn parse_f64(s: Option<&str>) -> std::result::Result<f64, String> {
    s.and_then(|s| s.parse().ok())
        .ok_or_else(|| "expected a number".to_string())
}

/// How to start a worker: `program args... <fmu> [--start name=value]...`.
#[derive(Debug, Clone)]
pub struct WorkerCommand {
    pub program: PathBuf,
    /// Arguments before the FMU path, e.g. `["fmu", "worker"]` for the capsimo binary.
    pub args: Vec<String>,
}

struct Proc {
    child: Child,
    stdin: BufWriter<ChildStdin>,
    stdout: BufReader<ChildStdout>,
}

/// An FMU instance in a worker process, a [`DynamicModel`]. If the worker
/// dies, the call fails with an error naming the FMU, the request and the
/// time; `reset` starts a fresh worker.
pub struct WorkerInstance {
    fmu_path: PathBuf,
    name: String,
    identity: ModelIdentity,
    signals: Vec<SignalInfo>,
    command: WorkerCommand,
    starts: Vec<(String, f64)>,
    proc: RefCell<Option<Proc>>,
    time: f64,
    /// Bumped at every new worker; saved states of an older one are refused.
    generation: u64,
}

struct WorkerSnapshot {
    generation: u64,
    id: u64,
}

impl WorkerInstance {
    /// Start a worker for `fmu_path` with `starts` applied before initialization.
    pub fn spawn(fmu_path: &Path, command: &WorkerCommand, starts: &[(String, f64)]) -> Result<Self> {
        let md = read_description(fmu_path)?;
        let bytes = std::fs::read(fmu_path).map_err(|e| FmiError::io(fmu_path, e))?;
        let (signals, _) = signals_of(&md);
        let mut w = WorkerInstance {
            fmu_path: fmu_path.to_path_buf(),
            name: md.model_name.clone(),
            identity: identity_for(&md.model_name, &fingerprint_of(&bytes), starts),
            signals,
            command: command.clone(),
            starts: starts.to_vec(),
            proc: RefCell::new(None),
            time: 0.0,
            generation: 0,
        };
        w.start()?;
        Ok(w)
    }

    fn worker_err(&self, message: String) -> FmiError {
        FmiError::Worker {
            fmu: self.name.clone(),
            message,
        }
    }

    fn start(&mut self) -> Result<()> {
        if let Some(mut p) = self.proc.borrow_mut().take() {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
        let mut cmd = Command::new(&self.command.program);
        cmd.args(&self.command.args).arg(&self.fmu_path);
        for (n, v) in &self.starts {
            cmd.arg("--start").arg(format!("{n}={v:?}"));
        }
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| self.worker_err(format!("cannot start {}: {e}", self.command.program.display())))?;
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            return Err(self.worker_err("no pipes to the worker".into()));
        };
        let mut p = Proc {
            child,
            stdin: BufWriter::new(stdin),
            stdout: BufReader::new(stdout),
        };
        let mut line = String::new();
        let n = p.stdout.read_line(&mut line).unwrap_or(0);
        let line = line.trim_end();
        if n == 0 {
            let status = p.child.wait().map(|s| s.to_string()).unwrap_or_default();
            return Err(self.worker_err(format!("the worker ended before it was ready ({status})")));
        }
        if let Some(m) = line.strip_prefix("err ") {
            let _ = p.child.wait();
            return Err(self.worker_err(m.to_string()));
        }
        if line != format!("ready {}", self.signals.len()) {
            let _ = p.child.kill();
            return Err(self.worker_err(format!("unexpected greeting '{line}'")));
        }
        *self.proc.borrow_mut() = Some(p);
        self.generation += 1;
        self.time = 0.0;
        Ok(())
    }

    /// Send one request; the reply's payload after `ok`.
    fn request(&self, req: &str) -> ModelResult<String> {
        let mut guard = self.proc.borrow_mut();
        let Some(p) = guard.as_mut() else {
            return Err(ModelError::new(format!(
                "FMU '{}': the worker process is gone; reset() starts a new one",
                self.name
            )));
        };
        let sent = writeln!(p.stdin, "{req}").and_then(|_| p.stdin.flush());
        let mut line = String::new();
        let got = match sent {
            Ok(()) => p.stdout.read_line(&mut line).unwrap_or(0),
            Err(_) => 0,
        };
        if got == 0 {
            // The worker died: collect its exit status and say how.
            let mut p = match guard.take() {
                Some(p) => p,
                None => return Err(ModelError::new("worker vanished")),
            };
            let _ = p.child.kill();
            let status = p.child.wait().map(describe_exit).unwrap_or_else(|e| e.to_string());
            return Err(ModelError::new(format!(
                "FMU '{}': the worker process died ({status}) during '{req}' at t = {} s",
                self.name, self.time
            )));
        }
        let line = line.trim_end();
        if let Some(rest) = line.strip_prefix("ok") {
            Ok(rest.trim_start().to_string())
        } else if let Some(m) = line.strip_prefix("err ") {
            Err(ModelError::new(m.to_string()))
        } else {
            Err(ModelError::new(format!(
                "FMU '{}': worker protocol error, reply '{line}' to '{req}'",
                self.name
            )))
        }
    }
}

fn describe_exit(s: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match s.signal() {
        Some(11) => "killed by signal 11, SIGSEGV".into(),
        Some(6) => "killed by signal 6, SIGABRT".into(),
        Some(n) => format!("killed by signal {n}"),
        None => s.to_string(),
    }
}

fn parse_reply(s: &str) -> ModelResult<f64> {
    s.parse::<f64>()
        .map_err(|_| ModelError::new(format!("worker replied '{s}', not a number")))
}

impl DynamicModel for WorkerInstance {
    fn identity(&self) -> ModelIdentity {
        self.identity.clone()
    }

    fn signals(&self) -> &[SignalInfo] {
        &self.signals
    }

    fn reset(&mut self) -> ModelResult<()> {
        if self.proc.borrow().is_none() {
            return self.start().map_err(|e| ModelError::new(e.to_string()));
        }
        self.request("reset")?;
        self.time = 0.0;
        Ok(())
    }

    fn set(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        self.request(&format!("set {signal} {value:?}")).map(|_| ())
    }

    fn get(&self, signal: usize) -> ModelResult<f64> {
        parse_reply(&self.request(&format!("get {signal}"))?)
    }

    fn step(&mut self, dt_s: f64) -> ModelResult<()> {
        self.time = parse_reply(&self.request(&format!("step {dt_s:?}"))?)?;
        Ok(())
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn can_save_state(&self) -> bool {
        true
    }

    fn save_state(&mut self) -> ModelResult<SavedState> {
        let id = self.request("save")?;
        let id = id
            .parse::<u64>()
            .map_err(|_| ModelError::new(format!("worker replied '{id}' to save")))?;
        Ok(SavedState(Box::new(WorkerSnapshot {
            generation: self.generation,
            id,
        })))
    }

    fn restore_state(&mut self, state: &SavedState) -> ModelResult<()> {
        let s = state
            .0
            .downcast_ref::<WorkerSnapshot>()
            .ok_or_else(|| ModelError::new("the saved state was not made by a worker instance"))?;
        if s.generation != self.generation {
            return Err(ModelError::new(
                "the saved state belongs to an earlier worker process (it was restarted)",
            ));
        }
        self.time = parse_reply(&self.request(&format!("restore {}", s.id))?)?;
        Ok(())
    }
}

impl Drop for WorkerInstance {
    fn drop(&mut self) {
        if let Some(mut p) = self.proc.borrow_mut().take() {
            let _ = writeln!(p.stdin, "quit").and_then(|_| p.stdin.flush());
            drop(p.stdin);
            let _ = p.child.wait();
        }
    }
}

/// Makes worker instances of one FMU; any number may run at once, since each
/// has its own process (even for `canBeInstantiatedOnlyOncePerProcess`).
pub struct WorkerFactory {
    fmu_path: PathBuf,
    command: WorkerCommand,
    starts: Vec<(String, f64)>,
    identity: ModelIdentity,
    spec: InterfaceSpec,
}

impl WorkerFactory {
    /// Check `spec` against the FMU's variables and make the factory.
    pub fn new(
        fmu_path: &Path,
        command: WorkerCommand,
        starts: Vec<(String, f64)>,
        spec: InterfaceSpec,
    ) -> Result<Self> {
        let md = read_description(fmu_path)?;
        let (signals, _) = signals_of(&md);
        if let Some(e) = spec.validate(&md.model_name, &signals).into_iter().next() {
            return Err(e.into());
        }
        let bytes = std::fs::read(fmu_path).map_err(|e| FmiError::io(fmu_path, e))?;
        Ok(WorkerFactory {
            fmu_path: fmu_path.to_path_buf(),
            command,
            identity: identity_for(&md.model_name, &fingerprint_of(&bytes), &starts),
            starts,
            spec,
        })
    }
}

impl ModelFactory for WorkerFactory {
    fn identity(&self) -> ModelIdentity {
        self.identity.clone()
    }

    fn create(&self) -> ModelResult<Box<dyn DynamicModel>> {
        let w = WorkerInstance::spawn(&self.fmu_path, &self.command, &self.starts)
            .map_err(|e| ModelError::new(e.to_string()))?;
        Ok(Box::new(w))
    }

    fn spec(&self) -> InterfaceSpec {
        self.spec.clone()
    }
}

/// Parse `name=value` start-value arguments.
pub fn parse_starts(args: &[String]) -> Result<Vec<(String, f64)>> {
    args.iter()
        .map(|a| {
            let (n, v) = a.split_once('=').ok_or_else(|| FmiError::Input {
                origin: "--start".into(),
                message: format!("'{a}' is not name=value"),
            })?;
            let v = match v.trim() {
                "true" => 1.0,
                "false" => 0.0,
                t => t.parse::<f64>().map_err(|_| FmiError::Input {
                    origin: "--start".into(),
                    message: format!("'{a}': '{v}' is not a number"),
                })?,
            };
            Ok((n.trim().to_string(), v))
        })
        .collect()
}

extern "C" {
    fn dup2(old: std::ffi::c_int, new: std::ffi::c_int) -> std::ffi::c_int;
}

/// For a worker process: a private handle on the protocol pipe (the current
/// stdout), with file descriptor 1 redirected to stderr, so that an FMU that
/// prints to stdout cannot corrupt the protocol.
pub fn protocol_stdout() -> Result<std::fs::File> {
    use std::os::fd::AsFd;
    let io = |e: std::io::Error| FmiError::io("worker stdout", e);
    let proto = std::io::stdout().as_fd().try_clone_to_owned().map_err(io)?;
    // SAFETY: dup2 on the process's own standard descriptors 2 → 1; no Rust
    // object owns fd 1 exclusively (std's Stdout only writes to it), and the
    // protocol now goes through the duplicate `proto`.
    if unsafe { dup2(2, 1) } < 0 {
        return Err(io(std::io::Error::last_os_error()));
    }
    Ok(std::fs::File::from(proto))
}

/// Entry point of a worker process: `<fmu> [--start name=value]...` in `args`.
pub fn worker_main(args: &[String]) -> Result<()> {
    let mut fmu = None;
    let mut starts = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--start" {
            let v = it.next().ok_or_else(|| FmiError::Input {
                origin: "worker arguments".into(),
                message: "--start needs name=value".into(),
            })?;
            starts.push(v.clone());
        } else if fmu.is_none() {
            fmu = Some(PathBuf::from(a));
        } else {
            return Err(FmiError::Input {
                origin: "worker arguments".into(),
                message: format!("unexpected argument '{a}'"),
            });
        }
    }
    let fmu = fmu.ok_or_else(|| FmiError::Input {
        origin: "worker arguments".into(),
        message: "usage: worker <model.fmu> [--start name=value]...".into(),
    })?;
    let starts = parse_starts(&starts)?;
    let out = BufWriter::new(protocol_stdout()?);
    serve(&fmu, &starts, std::io::stdin().lock(), out)
}
