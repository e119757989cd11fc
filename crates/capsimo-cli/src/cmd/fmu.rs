//! `capsimo fmu`: inspect, simulate and export FMI 2.0 and FMI 3.0 FMUs
//! (co-simulation and model exchange).

use anyhow::{bail, Context, Result};
use capsimo::model::{Causality, DynamicModel};
use capsimo_fmi::me::{simulate_me, MeSlave};
use capsimo_fmi::simulate::{simulate, Experiment, InputTable, Inputs, Interpolation, RunEnd, Slave, ValueKind};
use capsimo_fmi::worker::{parse_starts, WorkerCommand, WorkerInstance, WorkerOptions};
use capsimo_fmi::{
    read_description, FmiVersion, Fmu, FmuInstance, Interface, MeInstance, OpenOptions, SolverKind, SolverOptions,
    VarType, Variability,
};
use std::path::{Path, PathBuf};

/// Arguments of `capsimo fmu`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: FmuCommand,
}

#[derive(clap::Subcommand)]
pub enum FmuCommand {
    /// Show an FMU's GUID, capabilities and variables, and check that its binary loads.
    ///
    /// The binary is loaded in a worker process (a broken or crashing binary
    /// is reported, not fatal); --in-process loads it in this process.
    Info {
        /// The .fmu file.
        fmu: PathBuf,
        /// Load the binary in this process instead of a worker process.
        #[arg(long)]
        in_process: bool,
    },
    /// Simulate an FMU as FMPy does (its co-simulation or model-exchange loop) and write its outputs as CSV.
    ///
    /// Time grid: t_k = start + k·step. Start, stop, step and tolerance default
    /// to the FMU's DefaultExperiment. An FMU that declares
    /// canHandleVariableCommunicationStepSize also stops at each input event
    /// between grid points and takes a shorter last step to the stop time;
    /// another holds the grid. Input CSV: first column `time` [s], then one
    /// column per variable name; a time given twice is a jump. Continuous
    /// reals are interpolated linearly between rows, integers, booleans,
    /// enumerations and discrete reals held; the first and last rows are held
    /// outside the table. Output CSV: `time`, then every output variable (all
    /// variables with --all), integers as integers, booleans as true/false.
    /// An FMU that ends the simulation itself (fmi2Discard with
    /// fmi2Terminated) ends the run normally at its last successful time; on
    /// any other failure the rows computed so far are written and the command
    /// fails. The FMU runs in a worker process, so that a crash is an error
    /// (--in-process runs it in this process). A Model Exchange FMU (or any
    /// with --interface me) is integrated by capsimo (Dormand-Prince 5(4) or
    /// RK4) through its time, state and step events, with a row at each
    /// communication point and two at each event, as FMPy's simulateME.
    Simulate {
        /// The .fmu file.
        fmu: PathBuf,
        /// Start time [s] (default: the DefaultExperiment's, else 0).
        #[arg(long)]
        start_time: Option<f64>,
        /// End time [s] (default: the DefaultExperiment's).
        #[arg(long)]
        stop_time: Option<f64>,
        /// Communication step [s] (default: the DefaultExperiment's stepSize).
        #[arg(long)]
        step: Option<f64>,
        /// Relative tolerance: of the experiment (co-simulation) or of capsimo's
        /// integrator (model exchange); default: the DefaultExperiment's, else
        /// none (co-simulation) or 1e-6 (model exchange).
        #[arg(long)]
        tolerance: Option<f64>,
        /// The interface to run: cs or me (default: cs when the FMU has it, else me).
        #[arg(long, value_parser = ["cs", "me"])]
        interface: Option<String>,
        /// Model exchange: the integrator, dopri5 (adaptive) or rk4 (fixed step).
        #[arg(long, value_parser = ["dopri5", "rk4"], default_value = "dopri5")]
        solver: String,
        /// Model exchange: the largest (dopri5) or the fixed (rk4) integration step [s].
        #[arg(long)]
        solver_step: Option<f64>,
        /// FMI 3.0 co-simulation: allow early return from fmi3DoStep (FMPy's early_return_allowed).
        #[arg(long)]
        early_return: bool,
        /// FMI 3.0 co-simulation: use Event Mode (FMPy's use_event_mode).
        #[arg(long)]
        event_mode: bool,
        /// Input CSV (time column, then variable names).
        #[arg(long)]
        input: Option<PathBuf>,
        /// Start value, `name=value`, applied before initialization (repeatable).
        #[arg(long = "start", value_name = "NAME=VALUE")]
        starts: Vec<String>,
        /// Output CSV.
        #[arg(long, short)]
        output: PathBuf,
        /// Record every variable, not only the outputs.
        #[arg(long)]
        all: bool,
        /// Run the FMU in this process (faster per step; a crashing FMU then ends capsimo).
        #[arg(long, conflicts_with = "isolated")]
        in_process: bool,
        /// Run the FMU in a worker process (the default; kept for older scripts).
        #[arg(long, hide = true)]
        isolated: bool,
    },
    /// Export a built-in model as an FMI 2.0 or FMI 3.0 co-simulation FMU.
    Export {
        /// Model source: builtin:conventional, builtin:parallel or test:first-order.
        source: String,
        /// FMI version of the FMU: 2 or 3.
        #[arg(long, default_value = "2", value_parser = ["2", "3"])]
        fmi_version: String,
        /// The .fmu to write.
        #[arg(long, short)]
        output: PathBuf,
        /// Vehicle parameter file (TOML) for a built-in vehicle.
        #[arg(long)]
        vehicle: Option<PathBuf>,
        /// The capsimo-fmu shared library (default: libcapsimo_fmu.so next to this executable).
        #[arg(long)]
        library: Option<PathBuf>,
    },
    /// Serve one FMU instance over stdin/stdout (the worker process).
    #[command(hide = true)]
    Worker {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

/// The settings of one `fmu simulate` call.
struct SimulateArgs {
    start_time: Option<f64>,
    stop_time: Option<f64>,
    step: Option<f64>,
    tolerance: Option<f64>,
    interface: Option<String>,
    solver: String,
    solver_step: Option<f64>,
    early_return: bool,
    event_mode: bool,
    input: Option<PathBuf>,
    starts: Vec<String>,
    output: PathBuf,
    all: bool,
    in_process: bool,
}

pub fn run(args: Args) -> Result<()> {
    match args.command {
        FmuCommand::Info { fmu, in_process } => info(&fmu, in_process),
        FmuCommand::Simulate {
            fmu,
            start_time,
            stop_time,
            step,
            tolerance,
            interface,
            solver,
            solver_step,
            early_return,
            event_mode,
            input,
            starts,
            output,
            all,
            in_process,
            isolated: _,
        } => run_simulate(
            &fmu,
            SimulateArgs {
                start_time,
                stop_time,
                step,
                tolerance,
                interface,
                solver,
                solver_step,
                early_return,
                event_mode,
                input,
                starts,
                output,
                all,
                in_process,
            },
        ),
        FmuCommand::Export {
            source,
            fmi_version,
            output,
            vehicle,
            library,
        } => export(&source, &fmi_version, &output, vehicle, library),
        FmuCommand::Worker { args } => std::process::exit(capsimo_fmi::worker::worker_main(&args)),
    }
}

/// This executable as an FMU worker (`capsimo fmu worker ...`).
fn worker_command() -> Result<WorkerCommand> {
    Ok(WorkerCommand {
        program: std::env::current_exe().context("cannot find the capsimo executable to start an FMU worker")?,
        args: vec!["fmu".into(), "worker".into()],
    })
}

fn yes(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no"
    }
}

fn info(path: &Path, in_process: bool) -> Result<()> {
    let md = read_description(path)?;
    let entries = capsimo_fmi::archive::list(path)?;
    println!("model        {}", md.model_name);
    match md.version {
        FmiVersion::V2 => println!("GUID         {}", md.guid),
        FmiVersion::V3 => println!("instantiationToken {}", md.guid),
    }
    println!("FMI version  {}", md.fmi_version);
    if !md.generation_tool.is_empty() {
        println!("generated by {}", md.generation_tool);
    }
    if !md.description.is_empty() {
        println!("description  {}", md.description);
    }
    let platform = capsimo_fmi::import::platform_folder(md.version);
    let platforms: std::collections::BTreeSet<&str> = entries
        .iter()
        .filter_map(|e| e.strip_prefix("binaries/"))
        .filter_map(|e| e.split('/').next())
        .filter(|p| !p.is_empty())
        .collect();
    let has = |id: &str| {
        let lib = format!("binaries/{platform}/{id}.so");
        let ok = entries.iter().any(|e| e == &lib);
        (lib, ok)
    };
    let mut loadable = None;
    match &md.co_simulation {
        None => println!("co-simulation: none"),
        Some(cs) => {
            let (lib, ok) = has(&cs.model_identifier);
            if ok {
                loadable.get_or_insert(Interface::CoSimulation);
            }
            println!("co-simulation modelIdentifier {}", cs.model_identifier);
            println!("  binary for this platform ({lib}): {}", yes(ok));
            println!(
                "  canGetAndSetFMUstate                  {}",
                yes(cs.can_get_and_set_fmu_state)
            );
            println!(
                "  canSerializeFMUstate                  {}",
                yes(cs.can_serialize_fmu_state)
            );
            println!(
                "  canHandleVariableCommunicationStepSize {}",
                yes(cs.can_handle_variable_communication_step_size)
            );
            println!(
                "  canBeInstantiatedOnlyOncePerProcess   {}",
                yes(cs.can_be_instantiated_only_once_per_process)
            );
            println!(
                "  needsExecutionTool                    {}",
                yes(cs.needs_execution_tool)
            );
            if md.version == FmiVersion::V3 {
                println!("  hasEventMode                          {}", yes(cs.has_event_mode));
                println!(
                    "  mightReturnEarlyFromDoStep            {}",
                    yes(cs.might_return_early_from_do_step)
                );
                if let Some(h) = cs.fixed_internal_step_size {
                    println!("  fixedInternalStepSize                 {h} s");
                }
            }
        }
    }
    match &md.model_exchange {
        None => println!("model exchange: none"),
        Some(me) => {
            let (lib, ok) = has(&me.model_identifier);
            if ok {
                loadable.get_or_insert(Interface::ModelExchange);
            }
            println!("model exchange modelIdentifier {}", me.model_identifier);
            println!("  binary for this platform ({lib}): {}", yes(ok));
            println!(
                "  canGetAndSetFMUstate                  {}",
                yes(me.can_get_and_set_fmu_state)
            );
            println!(
                "  needsCompletedIntegratorStep          {}",
                yes(me.needs_completed_integrator_step)
            );
            println!(
                "  continuous states {}, event indicators {}",
                md.number_of_continuous_states, md.number_of_event_indicators
            );
        }
    }
    println!("  platforms: {}", platforms.into_iter().collect::<Vec<_>>().join(", "));
    let de = md.default_experiment;
    let opt = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_else(|| "-".into());
    println!(
        "default experiment: start {} s, stop {} s, step {} s, tolerance {}",
        opt(de.start_time_s),
        opt(de.stop_time_s),
        opt(de.step_size_s),
        opt(de.tolerance)
    );
    for u in md.units.iter().filter(|u| !u.display_units.is_empty()) {
        let ds: Vec<String> = u
            .display_units
            .iter()
            .map(|d| format!("{} = {} · {} + {}", d.name, d.factor, u.name, d.offset))
            .collect();
        println!("unit {}: display units {}", u.name, ds.join("; "));
    }
    let w = md.variables.iter().map(|v| v.name.len()).max().unwrap_or(4).max(4);
    println!(
        "\n{:<w$}  {:>5}  {:<14}  {:<19}  {:<10}  {:>12}  unit",
        "name", "vr", "type", "causality", "variability", "start"
    );
    for v in &md.variables {
        let start = match v.starts.len() {
            0 => String::new(),
            1 => format!("{}", v.starts[0]),
            n => format!("{} … ({n})", v.starts[0]),
        };
        let unit = if v.display_unit.is_empty() {
            v.unit.clone()
        } else {
            format!("{} (display {})", v.unit, v.display_unit)
        };
        println!(
            "{:<w$}  {:>5}  {:<14}  {:<19}  {:<10}  {:>12}  {}",
            v.name,
            v.value_reference,
            v.type_text(),
            v.causality.as_str(),
            v.variability.as_str(),
            start,
            unit
        );
    }
    if let Err(e) = capsimo_fmi::import::check_simulable(&md) {
        println!("\nnote: capsimo cannot simulate this FMU: {e}");
    }
    let Some(interface) = loadable else {
        return Ok(());
    };
    let loaded = if in_process {
        Fmu::open_with(
            path,
            &OpenOptions {
                interface: Some(interface),
                ..Default::default()
            },
        )
        .map(|f| (f.binary_version().to_string(), f.types_platform().to_string()))
    } else {
        capsimo_fmi::worker::probe(path, &worker_command()?)
    };
    let (version, platform) = loaded.with_context(|| format!("{}: the FMU's binary cannot be used", path.display()))?;
    let p = md.version.prefix();
    let types = if platform.is_empty() {
        String::new()
    } else {
        format!(", {p}GetTypesPlatform \"{platform}\"")
    };
    println!(
        "\nbinary: loads{} ({p}GetVersion \"{version}\"{types})",
        if in_process { "" } else { " in a worker process" }
    );
    Ok(())
}

/// The model behind `fmu simulate`: in this process or in a worker.
enum Sim {
    Local(Box<FmuInstance>),
    LocalMe(Box<MeInstance>),
    Worker(Box<WorkerInstance>),
}

impl Sim {
    fn model(&self) -> &dyn DynamicModel {
        match self {
            Sim::Local(m) => m.as_ref(),
            Sim::LocalMe(m) => m.as_ref(),
            Sim::Worker(m) => m.as_ref(),
        }
    }
}

fn run_simulate(path: &Path, a: SimulateArgs) -> Result<()> {
    let mut starts = parse_starts(&a.starts)?;
    let md = read_description(path)?;
    let de = md.default_experiment;
    let interface = match a.interface.as_deref() {
        Some("me") => Interface::ModelExchange,
        Some(_) => Interface::CoSimulation,
        None if md.co_simulation.is_some() => Interface::CoSimulation,
        None => Interface::ModelExchange,
    };
    let (_, caps) = capsimo_fmi::import::choose_interface(&md, Some(interface))?;
    capsimo_fmi::import::check_simulable(&md)?;
    let me = interface == Interface::ModelExchange;
    if (a.early_return || a.event_mode) && (me || md.version != FmiVersion::V3) {
        bail!(
            "{}: --early-return and --event-mode are for FMI 3.0 co-simulation",
            path.display()
        );
    }
    if a.event_mode && !caps.has_event_mode {
        bail!(
            "{}: --event-mode: the FMU has no Event Mode in co-simulation (hasEventMode is false)",
            path.display()
        );
    }
    let start_s = a.start_time.or(de.start_time_s).unwrap_or(0.0);
    let stop_s = a.stop_time.or(de.stop_time_s).with_context(|| {
        format!(
            "{}: no --stop-time given and the FMU's DefaultExperiment has no stopTime",
            path.display()
        )
    })?;
    let step_s = a.step.or(de.step_size_s).with_context(|| {
        format!(
            "{}: no --step given and the FMU's DefaultExperiment has no stepSize",
            path.display()
        )
    })?;
    let tolerance = a.tolerance.or(de.tolerance);
    let defaulted: Vec<String> = [
        ("start", a.start_time.is_none() && de.start_time_s.is_some(), start_s),
        ("stop", a.stop_time.is_none(), stop_s),
        ("step", a.step.is_none(), step_s),
    ]
    .iter()
    .filter(|(_, d, _)| *d)
    .map(|(n, _, v)| format!("{n} {v} s"))
    .chain(
        (a.tolerance.is_none())
            .then_some(de.tolerance)
            .flatten()
            .map(|t| format!("tolerance {t}")),
    )
    .collect();
    if !defaulted.is_empty() {
        eprintln!(
            "{}: from the FMU's DefaultExperiment: {}",
            md.model_name,
            defaulted.join(", ")
        );
    }
    let table = match &a.input {
        Some(p) => Some(InputTable::from_csv(p)?),
        None => None,
    };
    let (signals, _) = capsimo_fmi::import::signals_of(&md);
    let signal_index = |name: &str| signals.iter().position(|s| s.name == name);
    let mut sigs = Vec::new();
    let mut modes = Vec::new();
    let mut discrete = Vec::new();
    if let Some(t) = &table {
        for name in &t.names {
            let Some(i) = signal_index(name) else {
                bail!("{}: column '{name}': the FMU has no variable of that name", t.origin);
            };
            let var = md
                .variable(name)
                .or_else(|| md.variable(name.split('[').next().unwrap_or(name)))
                .with_context(|| format!("variable '{name}' missing in the description"))?;
            let settable = var.causality == capsimo_fmi::FmiCausality::Input
                || (var.causality == capsimo_fmi::FmiCausality::Parameter && var.variability == Variability::Tunable);
            if !settable {
                bail!(
                    "{}: column '{name}': the variable is a {} {}, not an input (use --start for fixed parameters)",
                    t.origin,
                    var.variability.as_str(),
                    var.causality.as_str()
                );
            }
            sigs.push(i);
            let continuous = var.var_type.is_float() && var.variability == Variability::Continuous;
            modes.push(if continuous {
                Interpolation::Linear
            } else {
                Interpolation::Hold
            });
            // FMPy: a change of a discrete or tunable input is an event.
            discrete.push(matches!(var.variability, Variability::Discrete | Variability::Tunable));
        }
        if me {
            // FMPy sets the inputs in Initialization Mode; capsimo gives a
            // Model Exchange FMU their values at the start time before it.
            for (j, name) in t.names.iter().enumerate() {
                starts.retain(|(n, _)| n != name);
                starts.push((name.clone(), t.value(j, start_s, modes[j], false)));
            }
        }
    }
    let solver = SolverOptions {
        kind: if a.solver == "rk4" {
            SolverKind::Rk4
        } else {
            SolverKind::Dopri5
        },
        rtol: if me { tolerance } else { None },
        step_s: a.solver_step,
    };
    let opts = WorkerOptions {
        starts,
        start_time_s: Some(start_s),
        stop_time_s: Some(stop_s),
        tolerance,
        interface: Some(interface),
        early_return_allowed: a.early_return,
        event_mode_used: a.event_mode,
        solver,
    };
    let mut sim = if a.in_process {
        let fmu = Fmu::open_with(
            path,
            &OpenOptions {
                interface: Some(interface),
                ..Default::default()
            },
        )?;
        if me {
            Sim::LocalMe(Box::new(MeInstance::new(&fmu, &opts.instance_options())?))
        } else {
            Sim::Local(Box::new(fmu.instantiate(&opts.instance_options())?))
        }
    } else {
        Sim::Worker(Box::new(WorkerInstance::spawn_with(path, &worker_command()?, &opts)?))
    };
    let record: Vec<usize> = sim
        .model()
        .signals()
        .iter()
        .enumerate()
        .filter(|(_, s)| a.all || s.causality == Causality::Output)
        .map(|(i, _)| i)
        .collect();
    let names: Vec<String> = record.iter().map(|&i| sim.model().signals()[i].name.clone()).collect();
    let kinds: Vec<ValueKind> = names
        .iter()
        .map(|n| {
            let base = n.split('[').next().unwrap_or(n);
            match md.variable(n).or_else(|| md.variable(base)).map(|v| v.var_type) {
                Some(VarType::Boolean) => ValueKind::Boolean,
                Some(t) if t.is_integer() => ValueKind::Integer,
                _ => ValueKind::Real,
            }
        })
        .collect();
    let exp = Experiment {
        start_s,
        stop_s,
        step_s,
        variable_steps: caps.can_handle_variable_communication_step_size,
        event_mode: a.event_mode,
    };
    let inputs = table.as_ref().map(|t| Inputs {
        table: t,
        signals: &sigs,
        modes: &modes,
        discrete: &discrete,
    });
    let started = std::time::Instant::now();
    let run = match &mut sim {
        Sim::Local(m) => simulate(m.as_mut() as &mut dyn Slave, &exp, inputs, &record, names, kinds)?,
        Sim::LocalMe(m) => simulate_me(m.as_mut() as &mut dyn MeSlave, &exp, inputs, &record, names, kinds)?,
        Sim::Worker(w) if me => simulate_me(w.as_mut() as &mut dyn MeSlave, &exp, inputs, &record, names, kinds)?,
        Sim::Worker(w) => simulate(w.as_mut() as &mut dyn Slave, &exp, inputs, &record, names, kinds)?,
    };
    let secs = started.elapsed().as_secs_f64();
    // The rows computed so far are written whatever happened.
    let traj = &run.trajectory;
    traj.write_csv(&a.output)?;
    let steps = traj.rows.len().saturating_sub(1);
    let last_t = traj.rows.last().map_or(start_s, |r| r[0]);
    let summary = format!(
        "{} rows ({} columns, t = {} s to {} s) written to {}",
        traj.rows.len(),
        traj.names.len() + 1,
        start_s,
        last_t,
        a.output.display()
    );
    let p = md.version.prefix();
    match run.end {
        RunEnd::Failed(e) => {
            return Err(anyhow::Error::new(e).context(format!("the simulation failed at t = {last_t} s; {summary}")))
        }
        RunEnd::Completed => {}
        RunEnd::GridEnd { at_s } => eprintln!(
            "note: {}: the stop time {stop_s} s is not on the grid of {step_s} s steps and the FMU cannot take a \
             shorter step (canHandleVariableCommunicationStepSize=\"false\"): the run ends at t = {at_s} s, the \
             last grid point before it (as FMPy does)",
            md.model_name
        ),
        RunEnd::Terminated { at_s } => eprintln!(
            "note: {}: the FMU ended the simulation itself at t = {at_s} s ({}), before the stop time {stop_s} s; \
             the last row is at t = {at_s} s",
            md.model_name,
            match (me, md.version) {
                (true, _) => format!("terminateSimulation = true from {p}CompletedIntegratorStep or the event update"),
                (false, FmiVersion::V2) => "fmi2DoStep returned fmi2Discard with fmi2Terminated = true".to_string(),
                (false, FmiVersion::V3) => "fmi3DoStep set terminateSimulation".to_string(),
            }
        ),
    }
    let what = if me { "model exchange" } else { "co-simulation" };
    eprintln!(
        "{}: {steps} rows after the first in {secs:.3} s wall ({what}, {}); {summary}",
        md.model_name,
        if a.in_process {
            "in process"
        } else {
            "in a worker process"
        },
    );
    Ok(())
}

fn export(
    source: &str,
    fmi_version: &str,
    output: &Path,
    vehicle: Option<PathBuf>,
    library: Option<PathBuf>,
) -> Result<()> {
    let library = match library {
        Some(l) => l,
        None => capsimo_fmi::export::locate_library().with_context(|| {
            format!(
                "the FMU shared library {} is missing; build it with `cargo build -p capsimo-fmu` \
                 (same profile as this capsimo executable) or pass --library",
                capsimo_fmi::export::expected_library_path().display()
            )
        })?,
    };
    let s = capsimo_fmi::export::export_fmu(&capsimo_fmi::export::ExportOptions {
        source: source.to_string(),
        vehicle,
        library,
        out: output.to_path_buf(),
        version: if fmi_version == "3" {
            FmiVersion::V3
        } else {
            FmiVersion::V2
        },
    })?;
    println!(
        "wrote {} (modelIdentifier {}, GUID {}, {} variables)",
        output.display(),
        s.model_identifier,
        s.guid,
        s.variables
    );
    Ok(())
}
