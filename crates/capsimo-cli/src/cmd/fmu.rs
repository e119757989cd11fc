//! `capsimo fmu`: inspect, simulate and export FMI 2.0 co-simulation FMUs.

use anyhow::{bail, Context, Result};
use capsimo::model::{Causality, DynamicModel};
use capsimo_fmi::simulate::{simulate, Experiment, InputTable, Inputs, Interpolation, RunEnd, Slave, ValueKind};
use capsimo_fmi::worker::{parse_starts, WorkerCommand, WorkerInstance, WorkerOptions};
use capsimo_fmi::{read_description, Fmu, FmuInstance, InstanceOptions, VarType, Variability};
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
    /// Simulate an FMU as FMPy's co-simulation loop does and write its outputs as CSV.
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
    /// (--in-process runs it in this process).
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
        /// Relative tolerance passed to fmi2SetupExperiment (default: the DefaultExperiment's, else none).
        #[arg(long)]
        tolerance: Option<f64>,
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
    /// Export a built-in model as an FMI 2.0 co-simulation FMU.
    Export {
        /// Model source: builtin:conventional, builtin:parallel or test:first-order.
        source: String,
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
                input,
                starts,
                output,
                all,
                in_process,
            },
        ),
        FmuCommand::Export {
            source,
            output,
            vehicle,
            library,
        } => export(&source, &output, vehicle, library),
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
    println!("GUID         {}", md.guid);
    println!("FMI version  {}", md.fmi_version);
    if !md.generation_tool.is_empty() {
        println!("generated by {}", md.generation_tool);
    }
    if !md.description.is_empty() {
        println!("description  {}", md.description);
    }
    let mut has_binary = false;
    match &md.co_simulation {
        None => println!("co-simulation: none (capsimo cannot run this FMU)"),
        Some(cs) => {
            let lib = format!("binaries/{}/{}.so", capsimo_fmi::import::PLATFORM, cs.model_identifier);
            let platforms: std::collections::BTreeSet<&str> = entries
                .iter()
                .filter_map(|e| e.strip_prefix("binaries/"))
                .filter_map(|e| e.split('/').next())
                .filter(|p| !p.is_empty())
                .collect();
            has_binary = entries.iter().any(|e| e == &lib);
            println!("co-simulation modelIdentifier {}", cs.model_identifier);
            println!("  binary for this platform ({lib}): {}", yes(has_binary));
            println!("  platforms: {}", platforms.into_iter().collect::<Vec<_>>().join(", "));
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
        }
    }
    if md.has_model_exchange() {
        println!("model exchange: yes (not used by capsimo)");
    }
    let de = md.default_experiment;
    let opt = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_else(|| "-".into());
    println!(
        "default experiment: start {} s, stop {} s, step {} s, tolerance {}",
        opt(de.start_time_s),
        opt(de.stop_time_s),
        opt(de.step_size_s),
        opt(de.tolerance)
    );
    let w = md.variables.iter().map(|v| v.name.len()).max().unwrap_or(4).max(4);
    println!(
        "\n{:<w$}  {:>5}  {:<11}  {:<19}  {:<10}  {:>12}  unit",
        "name", "vr", "type", "causality", "variability", "start"
    );
    for v in &md.variables {
        println!(
            "{:<w$}  {:>5}  {:<11}  {:<19}  {:<10}  {:>12}  {}",
            v.name,
            v.value_reference,
            v.var_type.as_str(),
            v.causality.as_str(),
            v.variability.as_str(),
            v.start.map(|s| format!("{s}")).unwrap_or_default(),
            v.unit
        );
    }
    if !has_binary {
        return Ok(());
    }
    let loaded = if in_process {
        Fmu::open(path).map(|f| (f.binary_version().to_string(), f.types_platform().to_string()))
    } else {
        capsimo_fmi::worker::probe(path, &worker_command()?)
    };
    let (version, platform) = loaded.with_context(|| format!("{}: the FMU's binary cannot be used", path.display()))?;
    println!(
        "\nbinary: loads{} (fmi2GetVersion \"{version}\", fmi2GetTypesPlatform \"{platform}\")",
        if in_process { "" } else { " in a worker process" }
    );
    Ok(())
}

/// The model behind `fmu simulate`: in this process or in a worker.
enum Sim {
    Local(Box<FmuInstance>),
    Worker(Box<WorkerInstance>),
}

impl Sim {
    fn slave(&mut self) -> &mut dyn Slave {
        match self {
            Sim::Local(m) => m.as_mut(),
            Sim::Worker(m) => m.as_mut(),
        }
    }

    fn model(&self) -> &dyn DynamicModel {
        match self {
            Sim::Local(m) => m.as_ref(),
            Sim::Worker(m) => m.as_ref(),
        }
    }
}

fn run_simulate(path: &Path, a: SimulateArgs) -> Result<()> {
    let starts = parse_starts(&a.starts)?;
    let md = read_description(path)?;
    let de = md.default_experiment;
    let cs = md.co_simulation.clone().with_context(|| {
        format!(
            "{}: no <CoSimulation> element in modelDescription.xml; capsimo imports Co-Simulation FMUs",
            path.display()
        )
    })?;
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
    let opts = WorkerOptions {
        starts,
        start_time_s: Some(start_s),
        stop_time_s: Some(stop_s),
        tolerance,
    };
    let mut sim = if a.in_process {
        let fmu = Fmu::open(path)?;
        let inst = fmu.instantiate(&InstanceOptions {
            starts: opts.starts.clone(),
            start_time_s: opts.start_time_s,
            stop_time_s: opts.stop_time_s,
            tolerance: opts.tolerance,
            ..Default::default()
        })?;
        Sim::Local(Box::new(inst))
    } else {
        Sim::Worker(Box::new(WorkerInstance::spawn_with(path, &worker_command()?, &opts)?))
    };
    let mut sigs = Vec::new();
    let mut modes = Vec::new();
    let mut discrete = Vec::new();
    if let Some(t) = &table {
        for name in &t.names {
            let Some(i) = sim.model().signal_index(name) else {
                bail!("{}: column '{name}': the FMU has no variable of that name", t.origin);
            };
            let var = md
                .variable(name)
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
            let continuous = var.var_type == VarType::Real && var.variability == Variability::Continuous;
            modes.push(if continuous {
                Interpolation::Linear
            } else {
                Interpolation::Hold
            });
            // FMPy: a change of a discrete or tunable input is an event.
            discrete.push(matches!(var.variability, Variability::Discrete | Variability::Tunable));
        }
    }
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
        .map(|n| match md.variable(n).map(|v| v.var_type) {
            Some(VarType::Integer | VarType::Enumeration) => ValueKind::Integer,
            Some(VarType::Boolean) => ValueKind::Boolean,
            _ => ValueKind::Real,
        })
        .collect();
    let exp = Experiment {
        start_s,
        stop_s,
        step_s,
        variable_steps: cs.can_handle_variable_communication_step_size,
    };
    let started = std::time::Instant::now();
    let run = simulate(
        sim.slave(),
        &exp,
        table.as_ref().map(|t| Inputs {
            table: t,
            signals: &sigs,
            modes: &modes,
            discrete: &discrete,
        }),
        &record,
        names,
        kinds,
    )?;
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
            "note: {}: the FMU ended the simulation itself at t = {at_s} s (fmi2DoStep returned fmi2Discard with \
             fmi2Terminated = true), before the stop time {stop_s} s; the last row is at t = {at_s} s",
            md.model_name
        ),
    }
    eprintln!(
        "{}: {steps} steps in {secs:.3} s wall ({:.0} steps/s, {}); {summary}",
        md.model_name,
        steps as f64 / secs.max(1e-12),
        if a.in_process {
            "in process"
        } else {
            "in a worker process"
        },
    );
    Ok(())
}

fn export(source: &str, output: &Path, vehicle: Option<PathBuf>, library: Option<PathBuf>) -> Result<()> {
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
