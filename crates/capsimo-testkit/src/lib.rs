//! Test support shared by the workspace's test suites.
//!
//! The policy for a test that needs a tool from outside the Rust toolchain
//! (headless Chromium, FMPy in the repository's `.venv`, a C compiler,
//! maturin, FASTSim): when the tool is missing the test **fails**, with a
//! message saying how to install it, because CI must never pass on a check it
//! did not make. A developer may skip such tests locally by naming the tool in
//! the environment variable `CAPSIMO_ALLOW_SKIP` (a comma-separated list of
//! tool names, or `all`); the skip is then written straight to the process's
//! standard error, which the test harness does not capture, so it shows in
//! the summary of `cargo test`. `.ci/run` never sets the variable.
#![forbid(unsafe_code)]

use std::io::Write;

/// The environment variable that lists the outside tools a local run may skip.
pub const ALLOW_SKIP_VAR: &str = "CAPSIMO_ALLOW_SKIP";

/// Whether `tool` is listed in [`ALLOW_SKIP_VAR`] (exact name or `all`).
pub fn skip_allowed(tool: &str) -> bool {
    std::env::var(ALLOW_SKIP_VAR)
        .map(|v| skip_listed(&v, tool))
        .unwrap_or(false)
}

fn skip_listed(list: &str, tool: &str) -> bool {
    list.split(',').map(str::trim).any(|t| t == "all" || t == tool)
}

/// Decides what a test does when the outside tool it needs is missing.
///
/// Returns the found value (`found` is `Some`) so the test goes on. When it is
/// `None`, the test is skipped (this returns `None` after writing a visible
/// notice) if `tool` is listed in `CAPSIMO_ALLOW_SKIP`, and it panics with
/// `how_to_install` otherwise.
#[track_caller]
pub fn require_tool<T>(tool: &str, found: Option<T>, how_to_install: &str) -> Option<T> {
    if found.is_some() {
        return found;
    }
    let test = std::thread::current().name().unwrap_or("a test").to_string();
    if skip_allowed(tool) {
        // Straight to fd 2: the harness captures `eprintln!`, not this.
        let mut err = std::io::stderr().lock();
        let _ = writeln!(
            err,
            "\n*** SKIPPED {test}: {tool} not found, and {ALLOW_SKIP_VAR} lists it. {how_to_install}"
        );
        return None;
    }
    panic!(
        "{test} needs {tool}, which was not found. {how_to_install} \
         (to skip it locally, set {ALLOW_SKIP_VAR}={tool}; CI never skips)"
    );
}

/// The system C compiler (`$CC`, else `cc`), if it runs: for the tests that
/// build third-party-style FMUs from C. Pass it to [`require_tool`] as `"cc"`.
pub fn c_compiler() -> Option<std::path::PathBuf> {
    let cc = std::env::var_os("CC").unwrap_or_else(|| "cc".into());
    let ok = std::process::Command::new(&cc)
        .arg("--version")
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    ok.then(|| std::path::PathBuf::from(cc))
}

/// The repository root (every crate of the workspace sits two folders below it).
pub fn repo_root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The Python of the repository's `.venv` when FMPy imports in it (`bash tests/fmpy/setup.sh`
/// makes it; `.ci/run` does), for [`require_tool`]`("fmpy", …)`.
pub fn fmpy_python() -> Option<std::path::PathBuf> {
    let py = repo_root().join(".venv/bin/python");
    let ok = std::process::Command::new(&py)
        .args(["-c", "import fmpy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    ok.then_some(py)
}

/// How to install what [`c_compiler`] looks for.
pub const C_COMPILER_HELP: &str = "Install a C compiler (`apt-get install gcc`, or set CC); .ci/run's machine has one.";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_list_names_tools_exactly() {
        assert!(skip_listed("chromium,fmpy", "fmpy"));
        assert!(skip_listed(" chromium , fmpy ", "chromium"));
        assert!(skip_listed("all", "maturin"));
        assert!(!skip_listed("chromium", "fmpy"));
        assert!(!skip_listed("", "fmpy"));
        assert!(!skip_listed("fmpy-old", "fmpy"));
    }

    #[test]
    fn a_found_tool_is_returned() {
        assert_eq!(require_tool("x", Some(3), "install x"), Some(3));
    }

    #[test]
    #[should_panic(expected = "needs capsimo-test-no-such-tool")]
    fn a_missing_tool_fails_unless_listed() {
        // The name is not in any plausible CAPSIMO_ALLOW_SKIP (unless `all`).
        if skip_allowed("capsimo-test-no-such-tool") {
            panic!("needs capsimo-test-no-such-tool (the environment allows every skip)");
        }
        let _: Option<()> = require_tool("capsimo-test-no-such-tool", None, "install it");
    }
}
