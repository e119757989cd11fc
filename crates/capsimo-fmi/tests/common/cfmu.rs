//! Test support: third-party-style FMUs built from the C sources in
//! `tests/fixtures` with the system C compiler (a test that needs it fails
//! when it is missing, see `capsimo_testkit::require_tool`). Shared by the
//! tests of capsimo-fmi and capsimo-cli (`#[path]` include).
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)] // test support

use capsimo_fmi::archive::{write, Entry};
use std::path::{Path, PathBuf};

/// The fixture folder `crates/capsimo-fmi/tests/fixtures`.
pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../capsimo-fmi/tests/fixtures")
        .canonicalize()
        .expect("crates/capsimo-fmi/tests/fixtures")
}

/// The C compiler, or the test fails (skips where CAPSIMO_ALLOW_SKIP lists `cc`).
pub fn cc() -> Option<PathBuf> {
    capsimo_testkit::require_tool("cc", capsimo_testkit::c_compiler(), capsimo_testkit::C_COMPILER_HELP)
}

/// Compile fixture `source` (e.g. `stepper.c`) with `defines` into `dir/<out>`.
pub fn compile(cc: &Path, dir: &Path, source: &str, defines: &[&str], out: &str) -> PathBuf {
    let src = fixtures().join(source);
    let lib = dir.join(out);
    let o = std::process::Command::new(cc)
        .args(["-shared", "-fPIC", "-O2", "-o"])
        .arg(&lib)
        .args(defines)
        .arg(&src)
        .arg("-lm")
        .output()
        .expect("run the C compiler");
    assert!(
        o.status.success(),
        "{} failed on {}: {}",
        cc.display(),
        src.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    lib
}

/// Pack `description` and `library` (as binaries/linux64/<identifier>.so) into `path`.
pub fn pack(path: &Path, description: &str, library: &Path, identifier: &str) -> PathBuf {
    write(
        path,
        &[
            Entry::Bytes {
                name: "modelDescription.xml".into(),
                data: description.as_bytes().to_vec(),
            },
            Entry::File {
                name: format!("binaries/linux64/{identifier}.so"),
                path: library.to_path_buf(),
            },
        ],
    )
    .unwrap();
    path.to_path_buf()
}

pub const STEPPER_GUID: &str = "{stepper-0000-0000-0000-000000000001}";

/// modelDescription.xml of stepper.c; `variable` is its
/// canHandleVariableCommunicationStepSize, `experiment` an optional
/// `<DefaultExperiment .../>` element.
pub fn stepper_description(variable: bool, experiment: &str) -> String {
    let unknowns = |ix: &[usize]| -> String { ix.iter().map(|i| format!("<Unknown index=\"{i}\"/>")).collect() };
    let outputs = unknowns(&[1, 8, 9, 10, 11, 12, 13, 14, 15, 16]);
    let initial = unknowns(&[10, 11, 12, 13, 14, 15]);
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="stepper" guid="{STEPPER_GUID}" generationTool="capsimo tests (C)" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="stepper" canHandleVariableCommunicationStepSize="{variable}"/>
  <TypeDefinitions>
    <SimpleType name="Level"><Enumeration><Item name="low" value="1"/><Item name="high" value="2"/></Enumeration></SimpleType>
  </TypeDefinitions>
  {experiment}
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="output" variability="continuous" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="1" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="n" valueReference="2" causality="input" variability="discrete"><Integer start="0"/></ScalarVariable>
    <ScalarVariable name="b" valueReference="3" causality="input" variability="discrete"><Boolean start="true"/></ScalarVariable>
    <ScalarVariable name="a" valueReference="4" causality="parameter" variability="fixed" initial="exact"><Real start="1" min="0.01" max="100"/></ScalarVariable>
    <ScalarVariable name="t_end" valueReference="5" causality="parameter" variability="fixed" initial="exact"><Real start="1e300"/></ScalarVariable>
    <ScalarVariable name="t_discard" valueReference="6" causality="parameter" variability="fixed" initial="exact"><Real start="1e300"/></ScalarVariable>
    <ScalarVariable name="count" valueReference="7" causality="output" variability="discrete" initial="exact"><Integer start="0"/></ScalarVariable>
    <ScalarVariable name="last_h" valueReference="8" causality="output" variability="discrete" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="t_now" valueReference="9" causality="output" variability="discrete" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="on" valueReference="10" causality="output" variability="discrete" initial="calculated"><Boolean/></ScalarVariable>
    <ScalarVariable name="level" valueReference="11" causality="output" variability="discrete" initial="calculated"><Enumeration declaredType="Level"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="12" causality="output" variability="continuous" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="t_start" valueReference="13" causality="output" variability="discrete" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="tol" valueReference="14" causality="output" variability="discrete" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="events" valueReference="15" causality="output" variability="discrete" initial="exact"><Integer start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>{outputs}</Outputs>
    <InitialUnknowns>{initial}</InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>"#
    )
}

/// stepper.fmu in `dir` (named after `variable`), built with the C compiler `cc`.
pub fn stepper_fmu(cc: &Path, dir: &Path, variable: bool, experiment: &str) -> PathBuf {
    let tag = if variable { "var" } else { "fixed" };
    let lib = compile(
        cc,
        dir,
        "stepper.c",
        &[if variable {
            "-DVARIABLE_STEP=1"
        } else {
            "-DVARIABLE_STEP=0"
        }],
        &format!("stepper-{tag}.so"),
    );
    pack(
        &dir.join(format!("stepper-{tag}.fmu")),
        &stepper_description(variable, experiment),
        &lib,
        "stepper",
    )
}

pub const FAULTY_GUID: &str = "{faulty-0000-0000-0000-000000000001}";

/// modelDescription.xml of faulty.c (see that file), with `guid` and
/// canBeInstantiatedOnlyOncePerProcess = `once`.
pub fn faulty_description(guid: &str, once: bool) -> String {
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="faulty" guid="{guid}">
  <CoSimulation modelIdentifier="faulty" canGetAndSetFMUstate="true" canSerializeFMUstate="true"
                canBeInstantiatedOnlyOncePerProcess="{once}"/>
  <TypeDefinitions><SimpleType name="Level"><Enumeration><Item name="low" value="1"/><Item name="high" value="2"/></Enumeration></SimpleType></TypeDefinitions>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="output"><Real/></ScalarVariable>
    <ScalarVariable name="u" valueReference="1" causality="input"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="a" valueReference="2" causality="parameter" variability="fixed"><Real start="1"/></ScalarVariable>
    <ScalarVariable name="count" valueReference="3" causality="output" variability="discrete"><Integer/></ScalarVariable>
    <ScalarVariable name="on" valueReference="4" causality="input" variability="discrete"><Boolean start="true"/></ScalarVariable>
    <ScalarVariable name="fault_mode" valueReference="5" causality="parameter" variability="fixed"><Integer start="0"/></ScalarVariable>
    <ScalarVariable name="fault_time" valueReference="6" causality="parameter" variability="fixed"><Real start="1"/></ScalarVariable>
    <ScalarVariable name="level" valueReference="7" causality="output" variability="discrete"><Enumeration declaredType="Level"/></ScalarVariable>
    <ScalarVariable name="tag" valueReference="8" causality="parameter" variability="fixed"><String start="t"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>"#
    )
}

/// faulty.fmu in `dir` with its library in binaries/`platform`/.
pub fn faulty_fmu(cc: &Path, dir: &Path, guid: &str, once: bool, platform: &str) -> PathBuf {
    let lib = compile(cc, dir, "faulty.c", &["-O1"], "faulty.so");
    let path = dir.join(format!("faulty-{platform}-{once}.fmu"));
    write(
        &path,
        &[
            Entry::Bytes {
                name: "modelDescription.xml".into(),
                data: faulty_description(guid, once).into_bytes(),
            },
            Entry::File {
                name: format!("binaries/{platform}/faulty.so"),
                path: lib,
            },
        ],
    )
    .unwrap();
    path
}

/// faulty.fmu whose library is cut to its first half (as a broken download would leave it).
pub fn truncated_fmu(cc: &Path, dir: &Path) -> PathBuf {
    let lib = compile(cc, dir, "faulty.c", &["-O1"], "faulty-full.so");
    let bytes = std::fs::read(&lib).unwrap();
    let cut = dir.join("faulty-cut.so");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    pack(
        &dir.join("truncated.fmu"),
        &faulty_description(FAULTY_GUID, false),
        &cut,
        "faulty",
    )
}

pub const STEPPER3_TOKEN: &str = "{stepper3-0000-0000-0000-000000000001}";

/// modelDescription.xml (FMI 3.0) of stepper3.c; `variable` is its
/// canHandleVariableCommunicationStepSize, `extra` more variables (a clock),
/// `experiment` an optional `<DefaultExperiment .../>`.
pub fn stepper3_description(variable: bool, experiment: &str, extra: &str) -> String {
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="stepper3" instantiationToken="{STEPPER3_TOKEN}" generationTool="capsimo tests (C)" variableNamingConvention="structured">
  <CoSimulation modelIdentifier="stepper3" canHandleVariableCommunicationStepSize="{variable}" hasEventMode="true"
                mightReturnEarlyFromDoStep="true" canGetAndSetFMUState="true" canSerializeFMUState="true"/>
  <UnitDefinitions>
    <Unit name="s"><BaseUnit s="1"/><DisplayUnit name="ms" factor="1000"/></Unit>
    <Unit name="1/s"><BaseUnit s="-1"/></Unit>
  </UnitDefinitions>
  <TypeDefinitions>
    <Float64Type name="Time" unit="s" displayUnit="ms"/>
    <EnumerationType name="Level"><Item name="low" value="1"/><Item name="high" value="2"/></EnumerationType>
  </TypeDefinitions>
  {experiment}
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous" declaredType="Time"/>
    <Float64 name="x" valueReference="1" causality="output" variability="continuous" initial="exact" start="0"/>
    <Float64 name="u" valueReference="2" causality="input" variability="continuous" start="0"/>
    <Int32 name="n" valueReference="3" causality="input" variability="discrete" start="0"/>
    <Boolean name="b" valueReference="4" causality="input" variability="discrete" start="true"/>
    <Int8 name="k8" valueReference="5" causality="input" variability="discrete" start="0" min="-100" max="100"/>
    <Float64 name="w" valueReference="6" causality="input" variability="continuous" start="0 0 0"><Dimension start="3"/></Float64>
    <Float32 name="f32" valueReference="7" causality="input" variability="continuous" start="0"/>
    <Float64 name="a" valueReference="8" causality="parameter" variability="fixed" start="1" min="0.01" max="100" unit="1/s"/>
    <Float64 name="t_end" valueReference="9" causality="parameter" variability="fixed" start="1e300" declaredType="Time"/>
    <Float64 name="t_discard" valueReference="10" causality="parameter" variability="fixed" start="1e300" declaredType="Time"/>
    <Float64 name="t_event" valueReference="11" causality="parameter" variability="fixed" start="1e300" declaredType="Time"/>
    <Float64 name="period" valueReference="12" causality="parameter" variability="fixed" start="1e300" declaredType="Time"/>
    <Int32 name="end_mode" valueReference="13" causality="parameter" variability="fixed" start="0"/>
    <UInt32 name="count" valueReference="14" causality="output" variability="discrete" initial="calculated"/>
    <Float64 name="last_h" valueReference="15" causality="output" variability="discrete" initial="calculated" declaredType="Time"/>
    <Float64 name="t_now" valueReference="16" causality="output" variability="discrete" initial="calculated" declaredType="Time"/>
    <Float64 name="t_start" valueReference="17" causality="output" variability="discrete" initial="calculated" declaredType="Time"/>
    <Float64 name="tol" valueReference="18" causality="output" variability="discrete" initial="calculated"/>
    <Int64 name="events" valueReference="19" causality="output" variability="discrete" initial="calculated"/>
    <UInt16 name="ticks" valueReference="20" causality="output" variability="discrete" initial="calculated"/>
    <Float32 name="y" valueReference="21" causality="output" variability="continuous" initial="calculated"/>
    <Float64 name="pair" valueReference="22" causality="output" variability="continuous" initial="calculated"><Dimension start="2"/></Float64>
    <Enumeration name="level" valueReference="23" causality="output" variability="discrete" initial="calculated" declaredType="Level"/>
    <UInt8 name="early" valueReference="24" causality="output" variability="discrete" initial="calculated"/>
    <Boolean name="on" valueReference="25" causality="output" variability="discrete" initial="calculated"/>
    <Int16 name="neg" valueReference="26" causality="output" variability="discrete" initial="calculated"/>
    <UInt64 name="big" valueReference="27" causality="output" variability="discrete" initial="calculated"/>
    {extra}
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="1"/><Output valueReference="14"/><Output valueReference="15"/><Output valueReference="16"/>
    <Output valueReference="17"/><Output valueReference="18"/><Output valueReference="19"/><Output valueReference="20"/>
    <Output valueReference="21"/><Output valueReference="22"/><Output valueReference="23"/><Output valueReference="24"/>
    <Output valueReference="25"/><Output valueReference="26"/><Output valueReference="27"/>
  </ModelStructure>
</fmiModelDescription>"#
    )
}

/// stepper3.fmu (FMI 3.0) in `dir`, built with the C compiler `cc`; `extra`
/// variables go into its description (for a clock), `tag` names the file.
pub fn stepper3_fmu(cc: &Path, dir: &Path, variable: bool, experiment: &str, extra: &str, tag: &str) -> PathBuf {
    let vtag = if variable { "var" } else { "fixed" };
    let lib = compile(
        cc,
        dir,
        "stepper3.c",
        &[if variable {
            "-DVARIABLE_STEP=1"
        } else {
            "-DVARIABLE_STEP=0"
        }],
        &format!("stepper3-{vtag}.so"),
    );
    let path = dir.join(format!("stepper3-{vtag}{tag}.fmu"));
    write(
        &path,
        &[
            Entry::Bytes {
                name: "modelDescription.xml".into(),
                data: stepper3_description(variable, experiment, extra).into_bytes(),
            },
            Entry::File {
                name: "binaries/x86_64-linux/stepper3.so".into(),
                path: lib,
            },
        ],
    )
    .unwrap();
    path
}

/// The Model Exchange models of me_models.c.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeModel {
    Ball = 1,
    Ticker = 2,
    StepEvents = 3,
    Dyno = 4,
}

/// (name, value reference, type, causality, variability, initial, start, derivative of (vr)).
type MeVar = (
    &'static str,
    u32,
    &'static str,
    &'static str,
    &'static str,
    &'static str,
    &'static str,
    Option<u32>,
);

fn me_model_vars(m: MeModel) -> (&'static str, &'static str, usize, Vec<MeVar>) {
    let c = "continuous";
    match m {
        MeModel::Ball => (
            "ball",
            "{ball-0000-0000-0000-000000000001}",
            1,
            vec![
                ("h", 0, "Real", "output", c, "exact", "1", None),
                ("der(h)", 1, "Real", "local", c, "calculated", "", Some(0)),
                ("v", 2, "Real", "output", c, "exact", "0", None),
                ("der(v)", 3, "Real", "local", c, "calculated", "", Some(2)),
                ("g", 4, "Real", "parameter", "fixed", "exact", "9.81", None),
                ("e", 5, "Real", "parameter", "fixed", "exact", "0.7", None),
                ("bounces", 6, "Integer", "output", "discrete", "calculated", "", None),
                ("v_min", 7, "Real", "parameter", "fixed", "exact", "0.1", None),
                (
                    "discard_below",
                    8,
                    "Real",
                    "parameter",
                    "fixed",
                    "exact",
                    "-1e300",
                    None,
                ),
                ("diverge", 9, "Integer", "parameter", "fixed", "exact", "0", None),
            ],
        ),
        MeModel::Ticker => (
            "ticker",
            "{ticker-000-0000-0000-000000000002}",
            0,
            vec![
                ("x", 0, "Real", "output", c, "exact", "0", None),
                ("der(x)", 1, "Real", "local", c, "calculated", "", Some(0)),
                ("k", 2, "Real", "parameter", "fixed", "exact", "2", None),
                ("T", 3, "Real", "parameter", "fixed", "exact", "0.3", None),
                ("s", 4, "Integer", "output", "discrete", "calculated", "", None),
                ("ticks", 5, "Integer", "output", "discrete", "calculated", "", None),
                ("u", 6, "Real", "input", c, "", "0", None),
            ],
        ),
        MeModel::StepEvents => (
            "stepev",
            "{stepev-000-0000-0000-000000000003}",
            0,
            vec![
                ("x", 0, "Real", "output", c, "exact", "0", None),
                ("der(x)", 1, "Real", "local", c, "calculated", "", Some(0)),
                ("r", 2, "Real", "parameter", "fixed", "exact", "1", None),
                ("dx", 3, "Real", "parameter", "fixed", "exact", "0.1", None),
                ("events", 4, "Integer", "output", "discrete", "calculated", "", None),
                ("x_last", 5, "Real", "local", "discrete", "calculated", "", None),
            ],
        ),
        MeModel::Dyno => (
            "dyno",
            "{dyno-00000-0000-0000-000000000004}",
            0,
            vec![
                ("wheel_speed", 0, "Real", "output", c, "exact", "0", None),
                ("der(wheel_speed)", 1, "Real", "local", c, "calculated", "", Some(0)),
                ("soc", 2, "Real", "output", c, "exact", "0.6", None),
                ("der(soc)", 3, "Real", "local", c, "calculated", "", Some(2)),
                ("speed_ref", 4, "Real", "input", c, "", "0", None),
                ("wheel_load_force", 5, "Real", "input", c, "", "0", None),
                ("soc_disturbance", 6, "Real", "input", c, "", "0", None),
                ("gear_request", 7, "Integer", "input", "discrete", "", "1", None),
                ("ice_enable", 8, "Boolean", "input", "discrete", "", "true", None),
                ("em_enable", 9, "Boolean", "input", "discrete", "", "true", None),
                ("brake_enable", 10, "Boolean", "input", "discrete", "", "true", None),
                ("gear", 11, "Integer", "output", "discrete", "calculated", "", None),
                ("fuel_flow", 12, "Real", "output", c, "calculated", "", None),
                ("wheel_force", 13, "Real", "output", c, "calculated", "", None),
                ("soc_dot", 14, "Real", "output", c, "calculated", "", None),
                ("mass", 15, "Real", "parameter", "fixed", "exact", "1200", None),
                ("tau_v", 16, "Real", "parameter", "fixed", "exact", "0.5", None),
                ("c0", 17, "Real", "parameter", "fixed", "exact", "0.0002", None),
                ("c1", 18, "Real", "parameter", "fixed", "exact", "7.8e-8", None),
                ("eta", 19, "Real", "parameter", "fixed", "exact", "0.9", None),
                ("energy", 20, "Real", "parameter", "fixed", "exact", "1.8e7", None),
                ("cr", 21, "Real", "parameter", "fixed", "exact", "0.01", None),
                ("cda", 22, "Real", "parameter", "fixed", "exact", "0.6", None),
            ],
        ),
    }
}

/// modelDescription.xml of a model of me_models.c, FMI 2.0 or 3.0; `caps`
/// are more attributes of `<ModelExchange>`.
pub fn me_description(m: MeModel, fmi3: bool, caps: &str) -> String {
    let (id, token, nz, vars) = me_model_vars(m);
    let index = |vr: u32| vars.iter().position(|v| v.1 == vr).unwrap() + 1;
    let cis = m == MeModel::StepEvents;
    let mut x = String::new();
    if !fmi3 {
        x.push_str(&format!(
            r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{id}" guid="{token}" generationTool="capsimo tests (C)" numberOfEventIndicators="{nz}">
  <ModelExchange modelIdentifier="{id}" completedIntegratorStepNotNeeded="{}" canGetAndSetFMUstate="true" {caps}/>
  <ModelVariables>
"#,
            !cis
        ));
        for (name, vr, t, caus, var, init, start, der) in &vars {
            let init = if init.is_empty() {
                String::new()
            } else {
                format!(" initial=\"{init}\"")
            };
            let start = if start.is_empty() {
                String::new()
            } else {
                format!(" start=\"{start}\"")
            };
            let der = der.map(|d| format!(" derivative=\"{}\"", index(d))).unwrap_or_default();
            x.push_str(&format!(
                "    <ScalarVariable name=\"{name}\" valueReference=\"{vr}\" causality=\"{caus}\" variability=\"{var}\"{init}><{t}{start}{der}/></ScalarVariable>\n"
            ));
        }
        x.push_str("  </ModelVariables>\n  <ModelStructure>\n    <Outputs>");
        for v in vars.iter().filter(|v| v.3 == "output") {
            x.push_str(&format!("<Unknown index=\"{}\"/>", index(v.1)));
        }
        x.push_str("</Outputs>\n    <Derivatives>");
        for v in vars.iter().filter(|v| v.7.is_some()) {
            x.push_str(&format!("<Unknown index=\"{}\"/>", index(v.1)));
        }
        x.push_str("</Derivatives>\n  </ModelStructure>\n</fmiModelDescription>\n");
    } else {
        x.push_str(&format!(
            r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="{id}" instantiationToken="{token}" generationTool="capsimo tests (C)">
  <ModelExchange modelIdentifier="{id}" needsCompletedIntegratorStep="{cis}" canGetAndSetFMUState="true" {caps}/>
  <ModelVariables>
    <Float64 name="time" valueReference="31" causality="independent" variability="continuous"/>
"#
        ));
        for (name, vr, t, caus, var, init, start, der) in &vars {
            let t3 = match *t {
                "Real" => "Float64",
                "Integer" => "Int32",
                other => other,
            };
            let init = if init.is_empty() {
                String::new()
            } else {
                format!(" initial=\"{init}\"")
            };
            let start = if start.is_empty() {
                String::new()
            } else {
                format!(" start=\"{start}\"")
            };
            let der = der.map(|d| format!(" derivative=\"{d}\"")).unwrap_or_default();
            x.push_str(&format!(
                "    <{t3} name=\"{name}\" valueReference=\"{vr}\" causality=\"{caus}\" variability=\"{var}\"{init}{start}{der}/>\n"
            ));
        }
        x.push_str("  </ModelVariables>\n  <ModelStructure>\n");
        for v in vars.iter().filter(|v| v.3 == "output") {
            x.push_str(&format!("    <Output valueReference=\"{}\"/>\n", v.1));
        }
        for v in vars.iter().filter(|v| v.7.is_some()) {
            x.push_str(&format!(
                "    <ContinuousStateDerivative valueReference=\"{}\"/>\n",
                v.1
            ));
        }
        if nz > 0 {
            x.push_str("    <EventIndicator valueReference=\"0\"/>\n");
        }
        x.push_str("  </ModelStructure>\n</fmiModelDescription>\n");
    }
    x
}

/// A Model Exchange FMU of me_models.c in `dir` (FMI 3.0 when `fmi3`).
pub fn me_fmu(cc: &Path, dir: &Path, m: MeModel, fmi3: bool, caps: &str, tag: &str) -> PathBuf {
    let (id, _, _, _) = me_model_vars(m);
    let v = if fmi3 { "3" } else { "2" };
    let model = format!("-DMODEL={}", m as u8);
    let mut defines = vec![model.as_str()];
    if fmi3 {
        defines.push("-DFMI3");
    }
    let lib = compile(cc, dir, "me_models.c", &defines, &format!("{id}-{v}.so"));
    let platform = if fmi3 { "x86_64-linux" } else { "linux64" };
    let path = dir.join(format!("{id}-fmi{v}{tag}.fmu"));
    write(
        &path,
        &[
            Entry::Bytes {
                name: "modelDescription.xml".into(),
                data: me_description(m, fmi3, caps).into_bytes(),
            },
            Entry::File {
                name: format!("binaries/{platform}/{id}.so"),
                path: lib,
            },
        ],
    )
    .unwrap();
    path
}
