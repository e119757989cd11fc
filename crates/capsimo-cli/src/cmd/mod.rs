//! One module per subcommand; each has an `Args` (clap) and a `run`.

pub mod check_model;
pub mod cycles;
pub mod fmu;
pub mod hybrid_report;
pub mod optimize;
pub mod run;
pub mod simplify;
pub mod simulate;
