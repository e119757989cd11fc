//! One module per subcommand; each has an `Args` (clap) and a `run`.

/// Writes a line to standard output; a reader that has gone away (EPIPE, as
/// with `| head`) is not an error and does not stop the command, whose files
/// must still be written. Other failures are said once on stderr.
pub fn out_line(args: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let mut o = std::io::stdout().lock();
    if let Err(e) = o.write_fmt(args).and_then(|()| o.write_all(b"\n")) {
        if e.kind() != std::io::ErrorKind::BrokenPipe {
            use std::sync::atomic::{AtomicBool, Ordering};
            static SAID: AtomicBool = AtomicBool::new(false);
            if !SAID.swap(true, Ordering::Relaxed) {
                let _ = writeln!(std::io::stderr(), "warning: cannot write to standard output: {e}");
            }
        }
    }
}

/// `println!` through [`out_line`].
macro_rules! outln {
    ($($t:tt)*) => {
        $crate::cmd::out_line(format_args!($($t)*))
    };
}
pub(crate) use outln;

pub mod check_model;
pub mod cycles;
pub mod fmu;
pub mod observe;
pub mod optimize;
pub mod plan;
pub mod render;
pub mod run;
pub mod simplify;
pub mod simulate;
