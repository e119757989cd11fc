//! Out-of-process FMU instances: each instance lives in its own worker
//! process (`capsimo fmu worker` or `capsimo-fmi-worker`) that speaks a
//! line protocol over stdin/stdout, so an FMU that crashes kills only its
//! worker and the caller gets an error naming the FMU, the call and the time.
//!
//! The caller makes the folder the worker unpacks the FMU into and removes it
//! when the worker ends, however it ends (a crash included); the worker
//! removes it too when its input closes. The worker runs in its own process
//! group, so a Ctrl-C at the terminal ends only the caller, and the worker then
//! sees its input close, frees the FMU and removes the folder.
//!
//! Protocol, one request line and one reply line each:
//! `set I V` → `ok`; `get I` → `ok V`; `step DT` → `ok T`;
//! `stepto T N I1 V1 .. IN VN M J1 .. JM` (set N values, step to the
//! communication point T, read M signals) → `ok T E Y1 .. YM` (E: 1 when an
//! FMI 3.0 FMU in Event Mode asked for event handling, else 0; T earlier than
//! asked after an early return) or, when the FMU ended the simulation itself,
//! `end T E Y1 .. YM`; `event N I1 V1 ..` (Event Mode with these inputs) →
//! `ok F TE` (F: 1 when the FMU asked to terminate; TE its next time event or
//! `-`); `advance T` (Model Exchange: integrate to T, stop at a state or
//! step event) → `ok T S P F TE` (state event, step event, terminate flags);
//! `setm N I1 V1 ..` → `ok`; `getm J1 ..` → `ok Y1 ..`; `settle JSON`
//! (map generation: one grid point's settle loop, see
//! `capsimo::simplify::chain`) → `ok JSON`; `reset` → `ok`; `save` → `ok ID`;
//! `restore ID` → `ok T`; `free ID` → `ok`; `quit`. Times T are absolute FMU
//! times. Failures reply `err MESSAGE`; a `step` that the FMU ended replies
//! `end T MESSAGE`. On start the worker writes `stage open` and `stage
//! instantiate` before those phases, then `ready N` (N signals) or `err
//! MESSAGE`. Reals are written in shortest round-trip form, so values cross
//! the pipe exactly.

use crate::ffi::Interface;
use crate::import::{
    check_simulable, check_spec_scalars, fingerprint_of, identity_for, read_description, signals_of, StepEnd,
    UNPACK_PREFIX,
};
use crate::me::{Advance, MeInstance, MeSlave, SolverKind, SolverOptions};
use crate::simulate::Slave;
use crate::{FmiError, Fmu, FmuInstance, InstanceOptions, OpenOptions, Result};
use capsimo::model::{
    BoundModel, DynamicModel, InterfaceSpec, ModelError, ModelFactory, ModelIdentity, ModelResult, RemoteLoop,
    SavedState, SignalInfo,
};
use capsimo::simplify::chain::Settler;
use std::cell::RefCell;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

/// What a worker instance is made with (the parts of [`InstanceOptions`]
/// that cross a process boundary).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorkerOptions {
    /// Start values by variable name.
    pub starts: Vec<(String, f64)>,
    /// fmi2SetupExperiment's start time [s] (default 0).
    pub start_time_s: Option<f64>,
    /// fmi2SetupExperiment's stop time [s].
    pub stop_time_s: Option<f64>,
    /// fmi2SetupExperiment's tolerance.
    pub tolerance: Option<f64>,
    /// The interface to instantiate (default: Co-Simulation when the FMU has it).
    pub interface: Option<Interface>,
    /// FMI 3.0 co-simulation: earlyReturnAllowed and eventModeUsed.
    pub early_return_allowed: bool,
    pub event_mode_used: bool,
    /// Model exchange: the integrator.
    pub solver: SolverOptions,
}

impl WorkerOptions {
    fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        for (n, v) in &self.starts {
            a.push("--start".to_string());
            a.push(format!("{n}={v:?}"));
        }
        match self.interface {
            Some(Interface::ModelExchange) => a.extend(["--interface".to_string(), "me".to_string()]),
            Some(Interface::CoSimulation) => a.extend(["--interface".to_string(), "cs".to_string()]),
            None => {}
        }
        if self.early_return_allowed {
            a.push("--early-return".into());
        }
        if self.event_mode_used {
            a.push("--event-mode".into());
        }
        if self.solver.kind == SolverKind::Rk4 {
            a.extend(["--solver".to_string(), "rk4".to_string()]);
        }
        if let Some(r) = self.solver.rtol {
            a.extend(["--rtol".to_string(), format!("{r:?}")]);
        }
        if let Some(h) = self.solver.step_s {
            a.extend(["--solver-step".to_string(), format!("{h:?}")]);
        }
        for (flag, v) in [
            ("--start-time", self.start_time_s),
            ("--stop-time", self.stop_time_s),
            ("--tolerance", self.tolerance),
        ] {
            if let Some(v) = v {
                a.push(flag.to_string());
                a.push(format!("{v:?}"));
            }
        }
        a
    }

    /// The options of an instance in this process.
    pub fn instance_options(&self) -> InstanceOptions {
        InstanceOptions {
            starts: self.starts.clone(),
            start_time_s: self.start_time_s,
            stop_time_s: self.stop_time_s,
            tolerance: self.tolerance,
            early_return_allowed: self.early_return_allowed,
            event_mode_used: self.event_mode_used,
            solver: self.solver,
            ..Default::default()
        }
    }
}

/// The instance a worker serves: as it was made, or bound to a spec for
/// map generation's settle loop (then only the model's own calls remain).
enum Served {
    Cs(Box<FmuInstance>),
    Me(Box<MeInstance>),
    /// Bound for the settle loop; the start time of its clock [s].
    Bound(Box<BoundModel>, f64),
    /// Only while changing from one to another.
    Empty,
}

impl Served {
    fn model(&mut self) -> &mut dyn DynamicModel {
        match self {
            Served::Cs(m) => m.as_mut(),
            Served::Me(m) => m.as_mut(),
            Served::Bound(b, _) => b.model_mut(),
            Served::Empty => unreachable_model(),
        }
    }
    fn model_ref(&self) -> &dyn DynamicModel {
        match self {
            Served::Cs(m) => m.as_ref(),
            Served::Me(m) => m.as_ref(),
            Served::Bound(b, _) => b.model(),
            Served::Empty => unreachable_model(),
        }
    }
    /// The start time of the model's clock [s].
    fn t0(&self) -> f64 {
        match self {
            Served::Bound(_, t0) => *t0,
            _ => self.now_s() - self.model_ref().time(),
        }
    }
    fn now_s(&self) -> f64 {
        match self {
            Served::Cs(m) => m.now_s(),
            Served::Me(m) => m.now_s(),
            Served::Bound(b, t0) => t0 + b.time(),
            Served::Empty => f64::NAN,
        }
    }
    fn terminated_at(&self) -> Option<f64> {
        let t0 = self.t0();
        self.model_ref().terminated().map(|t| t + t0)
    }
    fn get_values(&mut self, sigs: &[usize], out: &mut Vec<f64>) -> Result<()> {
        match self {
            Served::Cs(m) => m.get_values(sigs, out),
            Served::Me(m) => MeSlave::get_values(m.as_mut(), sigs, out),
            other => {
                out.clear();
                for &s in sigs {
                    out.push(other.model_ref().get(s).map_err(|e| FmiError::Worker {
                        fmu: String::new(),
                        message: e.0,
                    })?);
                }
                Ok(())
            }
        }
    }
}

/// `Served::Empty` exists only inside [`settle_request`], which never leaves it behind.
fn unreachable_model() -> ! {
    panic!("worker: the served instance was lost while it was being bound")
}

/// `settle-setup JSON` and `settle JSON`: bind the instance to the spec of the
/// setup (once), then run one settle request of map generation next to it.
/// The reply of `settle` is `ok T TERM JSON` (the time after it, the time the
/// FMU ended the simulation or `-`, and the reply of the settle loop).
fn settle_request(
    inst: &mut Served,
    settler: &mut Option<Settler>,
    kind: &str,
    json: &str,
) -> std::result::Result<String, String> {
    if kind == "settle-setup" {
        let setup: capsimo::simplify::chain::SettleSetup =
            serde_json::from_str(json).map_err(|e| format!("settle-setup: {e}"))?;
        let spec = setup.spec.clone();
        if !matches!(inst, Served::Bound(..)) {
            let t0 = inst.t0();
            let model: Box<dyn DynamicModel> = match std::mem::replace(inst, Served::Empty) {
                Served::Cs(m) => m,
                Served::Me(m) => m,
                Served::Bound(..) | Served::Empty => return Err("worker: nothing to bind".into()),
            };
            *inst = Served::Bound(Box::new(BoundModel::new(model, &spec).map_err(|e| e.to_string())?), t0);
        }
        *settler = Some(Settler::new(setup).map_err(|e| e.to_string())?);
        return Ok("ok".to_string());
    }
    let (Served::Bound(bound, t0), Some(s)) = (&mut *inst, settler.as_mut()) else {
        return Err("settle before settle-setup".into());
    };
    let reply = s.run_json(bound, json).map_err(|e| e.to_string())?;
    let term = bound.terminated().map(|t| t + *t0);
    Ok(format!("ok {:?} {} {reply}", *t0 + bound.time(), next_event_text(term)))
}

fn next_event_text(t: Option<f64>) -> String {
    t.map_or_else(|| "-".to_string(), |t| format!("{t:?}"))
}

fn say(output: &mut impl Write, line: &str) -> Result<()> {
    let io = |e: std::io::Error| FmiError::io("worker stdout", e);
    writeln!(output, "{line}").map_err(io)?;
    output.flush().map_err(io)
}

/// Why [`serve`] ended early.
#[derive(Debug)]
pub enum ServeError {
    /// The FMU could not be opened or instantiated; the reason went to the caller as `err ...`.
    Reported,
    /// The pipes failed.
    Other(FmiError),
}

impl From<FmiError> for ServeError {
    fn from(e: FmiError) -> Self {
        ServeError::Other(e)
    }
}

/// Serve one FMU instance over `input`/`output` until `quit` or end of input.
/// The FMU is unpacked into `unpack_dir` when given (removed at the end).
pub fn serve(
    fmu_path: &Path,
    opts: &WorkerOptions,
    unpack_dir: Option<PathBuf>,
    input: impl BufRead,
    mut output: impl Write,
) -> std::result::Result<(), ServeError> {
    let io = |e: std::io::Error| FmiError::io("worker stdout", e);
    say(&mut output, "stage open")?;
    let fmu = Fmu::open_with(
        fmu_path,
        &OpenOptions {
            interface: opts.interface,
            unpack_dir,
        },
    );
    let opened = fmu.and_then(|fmu| {
        say(&mut output, "stage instantiate")?;
        Ok(match fmu.interface() {
            Interface::CoSimulation => Served::Cs(Box::new(fmu.instantiate(&opts.instance_options())?)),
            Interface::ModelExchange => Served::Me(Box::new(MeInstance::new(&fmu, &opts.instance_options())?)),
        })
    });
    let mut inst = match opened {
        Ok(i) => i,
        Err(e) => {
            say(&mut output, &format!("err {}", one_line(&e.to_string())))?;
            return Err(ServeError::Reported);
        }
    };
    say(&mut output, &format!("ready {}", inst.model_ref().signals().len()))?;
    let mut settler: Option<Settler> = None;
    let mut states: HashMap<u64, SavedState> = HashMap::new();
    let mut next_id = 0u64;
    let mut values = Vec::new();
    let mut sets = Vec::new();
    for line in input.lines() {
        let line = line.map_err(|e| FmiError::io("worker stdin", e))?;
        let mut parts = line.split_whitespace();
        let cmd = parts.next().unwrap_or("");
        if cmd == "quit" {
            break;
        }
        let reply: std::result::Result<String, String> = (|| match cmd {
            "set" => {
                let i = parse_usize(parts.next())?;
                let v = parse_f64(parts.next())?;
                inst.model().set(i, v).map(|_| "ok".to_string()).map_err(|e| e.0)
            }
            "setm" => {
                let n = parse_usize(parts.next())?;
                for _ in 0..n {
                    let i = parse_usize(parts.next())?;
                    let v = parse_f64(parts.next())?;
                    match &mut inst {
                        Served::Me(m) => MeSlave::set_values(m.as_mut(), &[(i, v)]).map_err(|e| e.to_string())?,
                        other => other.model().set(i, v).map_err(|e| e.0)?,
                    }
                }
                Ok("ok".to_string())
            }
            "get" => inst
                .model_ref()
                .get(parse_usize(parts.next())?)
                .map(|v| format!("ok {v:?}"))
                .map_err(|e| e.0),
            "getm" => {
                let sigs = parts
                    .map(|p| parse_usize(Some(p)))
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                inst.get_values(&sigs, &mut values).map_err(|e| e.to_string())?;
                Ok(reply_values("ok", None, &values))
            }
            "step" => match inst.model().step(parse_f64(parts.next())?) {
                Ok(()) => Ok(format!("ok {:?}", inst.now_s())),
                Err(e) => match inst.terminated_at() {
                    Some(t) => Ok(format!("end {t:?} {}", e.0)),
                    None => Err(e.0),
                },
            },
            "stepto" => {
                let t = parse_f64(parts.next())?;
                let n = parse_usize(parts.next())?;
                sets.clear();
                for _ in 0..n {
                    sets.push((parse_usize(parts.next())?, parse_f64(parts.next())?));
                }
                let m = parse_usize(parts.next())?;
                let sigs = (0..m)
                    .map(|_| parse_usize(parts.next()))
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                let Served::Cs(cs) = &mut inst else {
                    return Err("stepto needs a co-simulation instance".to_string());
                };
                cs.set_values(&sets).map_err(|e| e.to_string())?;
                let end = cs.step_to(t).map_err(|e| e.to_string())?;
                let flag = if cs.event_pending() { 1.0 } else { 0.0 };
                cs.get_values(&sigs, &mut values).map_err(|e| e.to_string())?;
                values.insert(0, flag);
                Ok(match end {
                    StepEnd::Done => reply_values("ok", Some(cs.now_s()), &values),
                    StepEnd::Terminated { at_s } => reply_values("end", Some(at_s), &values),
                })
            }
            "event" => {
                let n = parse_usize(parts.next())?;
                sets.clear();
                for _ in 0..n {
                    sets.push((parse_usize(parts.next())?, parse_f64(parts.next())?));
                }
                let (term, next) = match &mut inst {
                    Served::Cs(m) => (m.handle_event(&sets).map_err(|e| e.to_string())?, None),
                    Served::Me(m) => (m.event(&sets).map_err(|e| e.to_string())?, m.next_time_event()),
                    _ => return Err("event: the instance is bound for map generation".to_string()),
                };
                Ok(format!("ok {} {}", u8::from(term), next_event_text(next)))
            }
            "advance" => {
                let t = parse_f64(parts.next())?;
                let Served::Me(m) = &mut inst else {
                    return Err("advance needs a model-exchange instance".to_string());
                };
                let a = m.advance(t).map_err(|e| e.to_string())?;
                Ok(format!(
                    "ok {:?} {} {} {} {}",
                    a.time_s,
                    u8::from(a.state_event),
                    u8::from(a.step_event),
                    u8::from(a.terminate),
                    next_event_text(m.next_time_event())
                ))
            }
            "settle" | "settle-setup" => {
                let json = line[cmd.len()..].trim();
                settle_request(&mut inst, &mut settler, cmd, json)
            }
            "reset" => inst.model().reset().map(|_| "ok".to_string()).map_err(|e| e.0),
            "save" => {
                let s = inst.model().save_state().map_err(|e| e.0)?;
                next_id += 1;
                states.insert(next_id, s);
                Ok(format!("ok {next_id}"))
            }
            "restore" => {
                let id = parse_usize(parts.next())? as u64;
                let s = states.get(&id).ok_or_else(|| format!("no saved state {id}"))?;
                inst.model().restore_state(s).map_err(|e| e.0)?;
                Ok(format!("ok {:?}", inst.now_s()))
            }
            "free" => {
                states.remove(&(parse_usize(parts.next())? as u64));
                Ok("ok".to_string())
            }
            other => Err(format!("unknown request '{other}'")),
        })();
        match reply {
            Ok(s) => writeln!(output, "{s}"),
            Err(m) => writeln!(output, "err {}", one_line(&m)),
        }
        .map_err(io)?;
        output.flush().map_err(io)?;
    }
    Ok(())
}

fn reply_values(head: &str, t: Option<f64>, values: &[f64]) -> String {
    let mut s = String::from(head);
    if let Some(t) = t {
        let _ = write!(s, " {t:?}");
    }
    for v in values {
        let _ = write!(s, " {v:?}");
    }
    s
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

/// How to start a worker: `program args... <fmu> [options]`.
#[derive(Debug, Clone)]
pub struct WorkerCommand {
    pub program: PathBuf,
    /// Arguments before the FMU path, e.g. `["fmu", "worker"]` for the capsimo binary.
    pub args: Vec<String>,
}

impl WorkerCommand {
    fn command(&self, fmu_path: &Path) -> Command {
        use std::os::unix::process::CommandExt;
        let mut cmd = Command::new(&self.program);
        cmd.args(&self.args).arg(fmu_path);
        // Its own process group: a Ctrl-C at the terminal reaches the caller
        // only; the worker then sees its input close and cleans up.
        cmd.process_group(0);
        cmd
    }
}

/// A fresh folder (in the temporary directory) for a worker to unpack into.
fn unpack_dir() -> Result<tempfile::TempDir> {
    tempfile::Builder::new()
        .prefix(UNPACK_PREFIX)
        .tempdir()
        .map_err(|e| FmiError::io(std::env::temp_dir(), e))
}

struct Proc {
    child: Child,
    stdin: BufWriter<ChildStdin>,
    stdout: BufReader<ChildStdout>,
    /// Where the worker unpacked the FMU; removed when this goes.
    _dir: tempfile::TempDir,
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
    opts: WorkerOptions,
    proc: RefCell<Option<Proc>>,
    /// The start time and the current communication point (absolute) [s].
    t0: f64,
    now: f64,
    terminated: Option<f64>,
    /// Values set but not yet sent (sent with the next `stepto`).
    pending: Vec<(usize, f64)>,
    /// The signals last read with `get_values`, read again with every `stepto`.
    record: Vec<usize>,
    /// Their values after the last `stepto`, while nothing changed since.
    prefetched: Option<Vec<f64>>,
    /// Bumped at every new worker; saved states of an older one are refused.
    generation: u64,
    /// FMI 3.0 co-simulation in Event Mode: the last step asked for event handling.
    event_pending: bool,
    /// Model exchange: the FMU's next time event, as the last reply said.
    next_time_event: Option<f64>,
}

struct WorkerSnapshot {
    generation: u64,
    id: u64,
}

/// What a worker that died was doing, for the message.
#[derive(Debug, Clone, Copy)]
enum Phase {
    Starting,
    Opening,
    Instantiating,
}

impl WorkerInstance {
    /// Start a worker for `fmu_path` with `starts` applied before initialization.
    pub fn spawn(fmu_path: &Path, command: &WorkerCommand, starts: &[(String, f64)]) -> Result<Self> {
        Self::spawn_with(
            fmu_path,
            command,
            &WorkerOptions {
                starts: starts.to_vec(),
                ..Default::default()
            },
        )
    }

    /// Start a worker for `fmu_path` made with `opts`.
    pub fn spawn_with(fmu_path: &Path, command: &WorkerCommand, opts: &WorkerOptions) -> Result<Self> {
        let md = read_description(fmu_path)?;
        check_simulable(&md)?;
        let bytes = std::fs::read(fmu_path).map_err(|e| FmiError::io(fmu_path, e))?;
        let (signals, _) = signals_of(&md);
        let t0 = opts.start_time_s.unwrap_or(0.0);
        let mut w = WorkerInstance {
            fmu_path: fmu_path.to_path_buf(),
            name: md.model_name.clone(),
            identity: identity_for(&md.model_name, &fingerprint_of(&bytes), &opts.starts),
            signals,
            command: command.clone(),
            opts: opts.clone(),
            proc: RefCell::new(None),
            t0,
            now: t0,
            terminated: None,
            pending: Vec::new(),
            record: Vec::new(),
            prefetched: None,
            generation: 0,
            event_pending: false,
            next_time_event: None,
        };
        w.start()?;
        Ok(w)
    }

    /// `event N I V ..`: (terminate, next time event).
    fn event_request(&mut self, inputs: &[(usize, f64)]) -> Result<(bool, Option<f64>)> {
        self.flush_pending().map_err(|e| self.fmi_err(e))?;
        self.prefetched = None;
        let mut req = format!("event {}", inputs.len());
        for (s, v) in inputs {
            let _ = write!(req, " {s} {v:?}");
        }
        let rest = self.request(&req).map_err(|e| self.fmi_err(e))?.1;
        let mut w = rest.split_whitespace();
        let term = w.next() == Some("1");
        let next = parse_next_event(w.next());
        self.next_time_event = next;
        self.event_pending = false;
        Ok((term, next))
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
        let dir = unpack_dir()?;
        let mut cmd = self.command.command(&self.fmu_path);
        cmd.args(self.opts.to_args()).arg("--unpack-dir").arg(dir.path());
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| self.worker_err(format!("cannot start {}: {e}", self.command.program.display())))?;
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(self.worker_err("no pipes to the worker".into()));
        };
        let mut p = Proc {
            child,
            stdin: BufWriter::new(stdin),
            stdout: BufReader::new(stdout),
            _dir: dir,
        };
        let mut phase = Phase::Starting;
        loop {
            let mut line = String::new();
            let n = p.stdout.read_line(&mut line).unwrap_or(0);
            let line = line.trim_end();
            if n == 0 {
                let _ = p.child.kill();
                let status = p.child.wait().map(describe_exit).unwrap_or_else(|e| e.to_string());
                let doing = match phase {
                    Phase::Starting => "starting",
                    Phase::Opening => "unpacking the FMU and loading its binary",
                    Phase::Instantiating => "instantiating and initializing the FMU",
                };
                return Err(self.worker_err(format!(
                    "the worker process died ({status}) while {doing} ({})",
                    self.fmu_path.display()
                )));
            }
            match line {
                "stage open" => phase = Phase::Opening,
                "stage instantiate" => phase = Phase::Instantiating,
                _ => {
                    if let Some(m) = line.strip_prefix("err ") {
                        let _ = p.child.wait();
                        return Err(FmiError::FromWorker {
                            fmu: self.name.clone(),
                            message: m.to_string(),
                        });
                    }
                    if line != format!("ready {}", self.signals.len()) {
                        let _ = p.child.kill();
                        let _ = p.child.wait();
                        return Err(self.worker_err(format!("unexpected greeting '{line}'")));
                    }
                    break;
                }
            }
        }
        *self.proc.borrow_mut() = Some(p);
        self.generation += 1;
        self.now = self.t0;
        self.terminated = None;
        self.pending.clear();
        self.prefetched = None;
        Ok(())
    }

    /// Send one request; the reply's words after `ok` (or `end`, with the flag set).
    fn request(&self, req: &str) -> ModelResult<(bool, String)> {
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
            // The worker died: collect its exit status and say how; its folder goes with `p`.
            let mut p = match guard.take() {
                Some(p) => p,
                None => return Err(ModelError::new("worker vanished")),
            };
            let _ = p.child.kill();
            let status = p.child.wait().map(describe_exit).unwrap_or_else(|e| e.to_string());
            let what = req.split_whitespace().take(2).collect::<Vec<_>>().join(" ");
            return Err(ModelError::new(format!(
                "FMU '{}': the worker process died ({status}) during '{what}' at t = {} s",
                self.name,
                self.now - self.t0
            )));
        }
        let line = line.trim_end();
        if let Some(rest) = line.strip_prefix("ok") {
            Ok((false, rest.trim_start().to_string()))
        } else if let Some(rest) = line.strip_prefix("end ") {
            Ok((true, rest.to_string()))
        } else if let Some(m) = line.strip_prefix("err ") {
            Err(ModelError::new(m.to_string()))
        } else {
            Err(ModelError::new(format!(
                "FMU '{}': worker protocol error, reply '{line}' to '{req}'",
                self.name
            )))
        }
    }

    /// A reply's error (it names the FMU already) as an FmiError.
    fn fmi_err(&self, e: ModelError) -> FmiError {
        FmiError::FromWorker {
            fmu: self.name.clone(),
            message: e.0,
        }
    }

    /// Send the values set since the last request.
    fn flush_pending(&mut self) -> ModelResult<()> {
        let pending = std::mem::take(&mut self.pending);
        for (s, v) in pending {
            self.request(&format!("set {s} {v:?}"))?;
        }
        Ok(())
    }
}

fn describe_exit(s: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match s.signal() {
        Some(11) => "killed by signal 11, SIGSEGV".into(),
        Some(7) => "killed by signal 7, SIGBUS".into(),
        Some(6) => "killed by signal 6, SIGABRT".into(),
        Some(9) => "killed by signal 9, SIGKILL".into(),
        Some(n) => format!("killed by signal {n}"),
        None => s.to_string(),
    }
}

fn parse_next_event(s: Option<&str>) -> Option<f64> {
    s.and_then(|s| s.parse::<f64>().ok())
}

fn parse_reply(s: &str) -> ModelResult<f64> {
    s.parse::<f64>()
        .map_err(|_| ModelError::new(format!("worker replied '{s}', not a number")))
}

fn parse_values(words: &mut std::str::SplitWhitespace<'_>, n: usize, out: &mut Vec<f64>) -> ModelResult<()> {
    out.clear();
    for _ in 0..n {
        out.push(parse_reply(words.next().unwrap_or(""))?);
    }
    Ok(())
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
        self.pending.clear();
        self.prefetched = None;
        self.request("reset")?;
        self.now = self.t0;
        self.terminated = None;
        Ok(())
    }

    fn set(&mut self, signal: usize, value: f64) -> ModelResult<()> {
        self.flush_pending()?;
        self.prefetched = None;
        self.request(&format!("set {signal} {value:?}")).map(|_| ())
    }

    fn get(&self, signal: usize) -> ModelResult<f64> {
        if !self.pending.is_empty() {
            return Err(ModelError::new(
                "values set with set_values are not sent yet; step first",
            ));
        }
        parse_reply(&self.request(&format!("get {signal}"))?.1)
    }

    fn step(&mut self, dt_s: f64) -> ModelResult<()> {
        self.flush_pending()?;
        self.prefetched = None;
        let (ended, rest) = self.request(&format!("step {dt_s:?}"))?;
        if ended {
            let (t, msg) = rest.split_once(' ').unwrap_or((rest.as_str(), ""));
            let t = parse_reply(t)?;
            self.now = t;
            self.terminated = Some(t);
            return Err(ModelError::new(msg.to_string()));
        }
        self.now = parse_reply(&rest)?;
        Ok(())
    }

    fn time(&self) -> f64 {
        self.now - self.t0
    }

    fn terminated(&self) -> Option<f64> {
        self.terminated.map(|t| t - self.t0)
    }

    fn can_save_state(&self) -> bool {
        true
    }

    fn remote(&mut self) -> Option<&mut dyn RemoteLoop> {
        Some(self)
    }

    fn save_state(&mut self) -> ModelResult<SavedState> {
        self.flush_pending()?;
        let id = self.request("save")?.1;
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
        self.pending.clear();
        self.prefetched = None;
        self.now = parse_reply(&self.request(&format!("restore {}", s.id))?.1)?;
        self.terminated = None;
        Ok(())
    }
}

/// The co-simulation loop through a worker: one request per step (the values
/// set before it go with it, the recorded values come back with its reply).
impl Slave for WorkerInstance {
    fn slave_name(&self) -> String {
        self.name.clone()
    }

    fn now_s(&self) -> f64 {
        self.now
    }

    fn step_to(&mut self, t_next_s: f64) -> Result<StepEnd> {
        let mut req = format!("stepto {t_next_s:?} {}", self.pending.len());
        for (s, v) in &self.pending {
            let _ = write!(req, " {s} {v:?}");
        }
        let _ = write!(req, " {}", self.record.len());
        for s in &self.record {
            let _ = write!(req, " {s}");
        }
        self.pending.clear();
        self.prefetched = None;
        let (ended, rest) = self.request(&req).map_err(|e| self.fmi_err(e))?;
        let mut words = rest.split_whitespace();
        let t = parse_reply(words.next().unwrap_or("")).map_err(|e| self.fmi_err(e))?;
        self.event_pending = words.next() == Some("1.0");
        let mut values = Vec::with_capacity(self.record.len());
        parse_values(&mut words, self.record.len(), &mut values).map_err(|e| self.fmi_err(e))?;
        self.prefetched = Some(values);
        self.now = t;
        if ended {
            self.terminated = Some(t);
            return Ok(StepEnd::Terminated { at_s: t });
        }
        Ok(StepEnd::Done)
    }

    fn event_pending(&self) -> bool {
        self.event_pending
    }

    fn handle_event(&mut self, inputs: &[(usize, f64)]) -> Result<bool> {
        let (term, _) = self.event_request(inputs)?;
        if term {
            self.terminated = Some(self.now);
        }
        Ok(term)
    }

    fn set_values(&mut self, values: &[(usize, f64)]) -> Result<()> {
        for &(s, v) in values {
            if s >= self.signals.len() {
                return Err(self.fmi_err(ModelError::new(format!("signal index {s} out of range"))));
            }
            self.pending.retain(|(p, _)| *p != s);
            self.pending.push((s, v));
        }
        if !values.is_empty() {
            self.prefetched = None;
        }
        Ok(())
    }

    fn get_values(&mut self, signals: &[usize], out: &mut Vec<f64>) -> Result<()> {
        if signals == self.record.as_slice() {
            if let Some(v) = self.prefetched.as_ref() {
                out.clear();
                out.extend_from_slice(v);
                return Ok(());
            }
        }
        self.flush_pending().map_err(|e| self.fmi_err(e))?;
        let mut req = String::from("getm");
        for s in signals {
            let _ = write!(req, " {s}");
        }
        let rest = self.request(&req).map_err(|e| self.fmi_err(e))?.1;
        parse_values(&mut rest.split_whitespace(), signals.len(), out).map_err(|e| self.fmi_err(e))?;
        self.record = signals.to_vec();
        self.prefetched = Some(out.clone());
        Ok(())
    }
}

/// Map generation's settle loop in the worker process, next to the FMU: one
/// request per grid point (the reply carries the time and the FMU's end).
impl RemoteLoop for WorkerInstance {
    fn call(&mut self, kind: &str, request: &str) -> ModelResult<String> {
        self.flush_pending()?;
        self.prefetched = None;
        let rest = self.request(&format!("{kind} {request}"))?.1;
        if kind != "settle" {
            return Ok(rest);
        }
        let mut parts = rest.splitn(3, ' ');
        let t = parse_reply(parts.next().unwrap_or(""))?;
        let term = parse_next_event(parts.next());
        self.now = t;
        self.terminated = term;
        Ok(parts.next().unwrap_or("").to_string())
    }
}

/// FMPy's Model Exchange loop through a worker.
impl MeSlave for WorkerInstance {
    fn slave_name(&self) -> String {
        self.name.clone()
    }

    fn now_s(&self) -> f64 {
        self.now
    }

    fn next_time_event(&self) -> Option<f64> {
        self.next_time_event.filter(|&t| t > self.now)
    }

    fn advance(&mut self, t_next_s: f64) -> Result<Advance> {
        self.flush_pending().map_err(|e| self.fmi_err(e))?;
        self.prefetched = None;
        let rest = self
            .request(&format!("advance {t_next_s:?}"))
            .map_err(|e| self.fmi_err(e))?
            .1;
        let mut w = rest.split_whitespace();
        let t = parse_reply(w.next().unwrap_or("")).map_err(|e| self.fmi_err(e))?;
        let flags: Vec<bool> = (0..3).map(|_| w.next() == Some("1")).collect();
        self.next_time_event = parse_next_event(w.next());
        self.now = t;
        if flags[2] {
            self.terminated = Some(t);
        }
        Ok(Advance {
            time_s: t,
            state_event: flags[0],
            step_event: flags[1],
            terminate: flags[2],
        })
    }

    fn event(&mut self, inputs: &[(usize, f64)]) -> Result<bool> {
        let (term, _) = self.event_request(inputs)?;
        if term {
            self.terminated = Some(self.now);
        }
        Ok(term)
    }

    fn set_values(&mut self, values: &[(usize, f64)]) -> Result<()> {
        if values.is_empty() {
            return Ok(());
        }
        self.flush_pending().map_err(|e| self.fmi_err(e))?;
        self.prefetched = None;
        let mut req = format!("setm {}", values.len());
        for (s, v) in values {
            let _ = write!(req, " {s} {v:?}");
        }
        self.request(&req).map_err(|e| self.fmi_err(e))?;
        Ok(())
    }

    fn get_values(&mut self, signals: &[usize], out: &mut Vec<f64>) -> Result<()> {
        self.flush_pending().map_err(|e| self.fmi_err(e))?;
        let mut req = String::from("getm");
        for s in signals {
            let _ = write!(req, " {s}");
        }
        let rest = self.request(&req).map_err(|e| self.fmi_err(e))?.1;
        parse_values(&mut rest.split_whitespace(), signals.len(), out).map_err(|e| self.fmi_err(e))
    }
}

impl Drop for WorkerInstance {
    fn drop(&mut self) {
        if let Some(mut p) = self.proc.borrow_mut().take() {
            let _ = writeln!(p.stdin, "quit").and_then(|_| p.stdin.flush());
            drop(p.stdin);
            let _ = p.child.wait();
            // p._dir goes here, after the worker has ended.
        }
    }
}

/// Load an FMU's binary in a worker process and report what it says
/// (fmi2GetVersion, fmi2GetTypesPlatform), so that a broken or crashing binary
/// cannot take the caller down; the unpacked folder is removed either way.
pub fn probe(fmu_path: &Path, command: &WorkerCommand) -> Result<(String, String)> {
    let md = read_description(fmu_path)?;
    let fail = |message: String| FmiError::Worker {
        fmu: md.model_name.clone(),
        message,
    };
    let dir = unpack_dir()?;
    let out = command
        .command(fmu_path)
        .arg("--probe")
        .arg("--unpack-dir")
        .arg(dir.path())
        .stdin(Stdio::null())
        .stderr(Stdio::inherit())
        .output()
        .map_err(|e| fail(format!("cannot start {}: {e}", command.program.display())))?;
    drop(dir);
    let text = String::from_utf8_lossy(&out.stdout);
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("loaded ") {
            let (v, p) = rest.split_once('\t').unwrap_or((rest, ""));
            return Ok((v.to_string(), p.to_string()));
        }
        if let Some(m) = line.strip_prefix("err ") {
            return Err(FmiError::FromWorker {
                fmu: md.model_name.clone(),
                message: m.to_string(),
            });
        }
    }
    Err(fail(format!(
        "the worker process died ({}) while unpacking the FMU and loading its binary ({})",
        describe_exit(out.status),
        fmu_path.display()
    )))
}

/// Makes worker instances of one FMU; any number may run at once, since each
/// has its own process (even for `canBeInstantiatedOnlyOncePerProcess`).
pub struct WorkerFactory {
    fmu_path: PathBuf,
    command: WorkerCommand,
    opts: WorkerOptions,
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
        Self::with_options(
            fmu_path,
            command,
            WorkerOptions {
                starts,
                ..Default::default()
            },
            spec,
        )
    }

    /// Like [`WorkerFactory::new`], the instances made with `opts`.
    pub fn with_options(
        fmu_path: &Path,
        command: WorkerCommand,
        opts: WorkerOptions,
        spec: InterfaceSpec,
    ) -> Result<Self> {
        let md = read_description(fmu_path)?;
        check_simulable(&md)?;
        crate::import::choose_interface(&md, opts.interface)?;
        check_spec_scalars(&md, &spec)?;
        let (signals, _) = signals_of(&md);
        if let Some(e) = spec.validate(&md.model_name, &signals).into_iter().next() {
            return Err(e.into());
        }
        let bytes = std::fs::read(fmu_path).map_err(|e| FmiError::io(fmu_path, e))?;
        Ok(WorkerFactory {
            fmu_path: fmu_path.to_path_buf(),
            command,
            identity: identity_for(&md.model_name, &fingerprint_of(&bytes), &opts.starts),
            opts,
            spec,
        })
    }
}

impl ModelFactory for WorkerFactory {
    fn identity(&self) -> ModelIdentity {
        self.identity.clone()
    }

    fn create(&self) -> ModelResult<Box<dyn DynamicModel>> {
        let w = WorkerInstance::spawn_with(&self.fmu_path, &self.command, &self.opts)
            .map_err(|e| ModelError::new(e.to_string()))?;
        Ok(Box::new(w))
    }

    fn spec(&self) -> InterfaceSpec {
        self.spec.clone()
    }
}

/// Parse `name=value` start-value arguments (`true`/`false` for booleans).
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

/// Entry point of a worker process: `<fmu> [--start name=value]...
/// [--start-time T] [--stop-time T] [--tolerance X] [--unpack-dir DIR] [--probe]`
/// in `args`; returns the exit code. A failure to open the FMU goes to the
/// caller over the protocol (which reports it), so it is not printed here.
pub fn worker_main(args: &[String]) -> i32 {
    match worker_run(args) {
        Ok(()) => 0,
        Err(WorkerFailure::Reported) => 1,
        Err(WorkerFailure::Other(e)) => {
            eprintln!("capsimo FMU worker: {e}");
            1
        }
    }
}

enum WorkerFailure {
    /// Already sent to the caller as `err ...`.
    Reported,
    Other(FmiError),
}

impl From<FmiError> for WorkerFailure {
    fn from(e: FmiError) -> Self {
        WorkerFailure::Other(e)
    }
}

fn worker_run(args: &[String]) -> std::result::Result<(), WorkerFailure> {
    let arg_err = |message: String| FmiError::Input {
        origin: "worker arguments".into(),
        message,
    };
    let mut fmu = None;
    let mut starts = Vec::new();
    let mut opts = WorkerOptions::default();
    let mut unpack = None;
    let mut probe_only = false;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || it.next().ok_or_else(|| arg_err(format!("{a} needs a value")));
        match a.as_str() {
            "--start" => starts.push(value()?.clone()),
            "--start-time" | "--stop-time" | "--tolerance" => {
                let v = value()?;
                let x = v
                    .parse::<f64>()
                    .map_err(|_| arg_err(format!("{a} '{v}' is not a number")))?;
                match a.as_str() {
                    "--start-time" => opts.start_time_s = Some(x),
                    "--stop-time" => opts.stop_time_s = Some(x),
                    _ => opts.tolerance = Some(x),
                }
            }
            "--unpack-dir" => unpack = Some(PathBuf::from(value()?)),
            "--probe" => probe_only = true,
            "--early-return" => opts.early_return_allowed = true,
            "--event-mode" => opts.event_mode_used = true,
            "--interface" => {
                opts.interface = Some(match value()?.as_str() {
                    "me" => Interface::ModelExchange,
                    "cs" => Interface::CoSimulation,
                    other => return Err(arg_err(format!("--interface '{other}': me or cs")).into()),
                })
            }
            "--solver" => {
                opts.solver.kind = match value()?.as_str() {
                    "rk4" => SolverKind::Rk4,
                    "dopri5" => SolverKind::Dopri5,
                    other => return Err(arg_err(format!("--solver '{other}': dopri5 or rk4")).into()),
                }
            }
            "--rtol" | "--solver-step" => {
                let v = value()?;
                let x = v
                    .parse::<f64>()
                    .map_err(|_| arg_err(format!("{a} '{v}' is not a number")))?;
                if a == "--rtol" {
                    opts.solver.rtol = Some(x);
                } else {
                    opts.solver.step_s = Some(x);
                }
            }
            _ if fmu.is_none() => fmu = Some(PathBuf::from(a)),
            _ => return Err(arg_err(format!("unexpected argument '{a}'")).into()),
        }
    }
    let fmu = fmu.ok_or_else(|| arg_err("usage: worker <model.fmu> [--start name=value]...".into()))?;
    opts.starts = parse_starts(&starts)?;
    let mut out = BufWriter::new(protocol_stdout()?);
    if probe_only {
        let opened = Fmu::open_with(
            &fmu,
            &OpenOptions {
                interface: opts.interface,
                unpack_dir: unpack,
            },
        );
        return match opened {
            Ok(f) => Ok(say(
                &mut out,
                &format!("loaded {}\t{}", f.binary_version(), f.types_platform()),
            )?),
            Err(e) => {
                say(&mut out, &format!("err {}", one_line(&e.to_string())))?;
                Err(WorkerFailure::Reported)
            }
        };
    }
    match serve(&fmu, &opts, unpack, std::io::stdin().lock(), out) {
        Ok(()) => Ok(()),
        Err(ServeError::Reported) => Err(WorkerFailure::Reported),
        Err(ServeError::Other(e)) => Err(e.into()),
    }
}
