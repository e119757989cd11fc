//! Compiles the C shim that receives FMI's variadic log callback.

fn main() {
    println!("cargo:rerun-if-changed=csrc/logger.c");
    cc::Build::new()
        .file("csrc/logger.c")
        .warnings(true)
        .compile("capsimo_fmi_logger");
}
