//! Worker process for out-of-process FMU instances (see `capsimo_fmi::worker`):
//! `capsimo-fmi-worker <model.fmu> [--start name=value]...`.

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match capsimo_fmi::worker::worker_main(&args) {
        0 => std::process::ExitCode::SUCCESS,
        _ => std::process::ExitCode::from(1),
    }
}
