//! FMU export: modelDescription.xml generated from a model's `signals()`, the
//! GUID from its identity, and the .fmu archive (the capsimo-fmu shared
//! library, the description, and `resources/` naming the model it holds).

use crate::description::FmiVersion;
use crate::{FmiError, Result};
use capsimo::model::{Causality, DynamicModel};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// File in `resources/` that tells the shared library which model to build.
pub const MODEL_FILE: &str = "capsimo-model.toml";
/// File in `resources/` holding the vehicle parameters, when given.
pub const VEHICLE_FILE: &str = "vehicle.toml";

/// Contents of `resources/capsimo-model.toml`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelResource {
    /// Model source, e.g. `builtin:parallel`.
    pub model: String,
    /// GUID written in modelDescription.xml; fmi2Instantiate checks it.
    pub guid: String,
    /// Vehicle parameter file inside `resources/`, if any.
    #[serde(default)]
    pub vehicle: Option<String>,
}

/// What to export.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// Model source, e.g. `builtin:parallel` (see [`crate::models::KNOWN_SOURCES`]).
    pub source: String,
    /// Vehicle parameter file (TOML) for a built-in vehicle.
    pub vehicle: Option<PathBuf>,
    /// The built capsimo-fmu shared library (`libcapsimo_fmu.so`).
    pub library: PathBuf,
    /// The .fmu to write.
    pub out: PathBuf,
    /// FMI 2.0 or FMI 3.0 (the same library serves both).
    pub version: FmiVersion,
}

/// What an export produced.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportSummary {
    pub model_identifier: String,
    pub guid: String,
    pub variables: usize,
}

/// FMI model identifier of a source: `capsimo_` + the name with every
/// character that is not a C identifier character replaced by `_`.
pub fn model_identifier(source: &str) -> String {
    let name = source.rsplit(':').next().unwrap_or(source);
    let clean: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("capsimo_{clean}")
}

/// GUID of an exported model: a SHA-256 of the source, the model identity,
/// the vehicle file and the generated variable list, written as a UUID.
pub fn guid(source: &str, model: &dyn DynamicModel, vehicle_toml: Option<&str>) -> String {
    guid_for(source, model, vehicle_toml, FmiVersion::V2)
}

/// The GUID (FMI 2.0) or instantiation token (FMI 3.0) of an exported model.
pub fn guid_for(source: &str, model: &dyn DynamicModel, vehicle_toml: Option<&str>, version: FmiVersion) -> String {
    let id = model.identity();
    let mut h = Sha256::new();
    if version == FmiVersion::V3 {
        h.update(b"fmi3\0");
    }
    for part in [
        source,
        &id.name,
        &id.fingerprint,
        vehicle_toml.unwrap_or(""),
        env!("CARGO_PKG_VERSION"),
    ] {
        h.update(part.as_bytes());
        h.update([0u8]);
    }
    for s in model.signals() {
        h.update(format!("{}|{:?}|{}|{:?}\n", s.name, s.causality, s.unit, s.start).as_bytes());
    }
    let d = h.finalize();
    let x = crate::import::hex(&d[..16]);
    format!(
        "{{{}-{}-{}-{}-{}}}",
        &x[0..8],
        &x[8..12],
        &x[12..16],
        &x[16..20],
        &x[20..32]
    )
}

fn xml_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if (c as u32) < 0x20 && c != '\t' && c != '\n' => o.push(' '),
            c => o.push(c),
        }
    }
    o
}

/// Shortest decimal text that parses back to exactly `v`.
fn real_text(v: f64) -> String {
    format!("{v:?}")
}

/// modelDescription.xml for `model` (reset, at its start values). Value
/// reference i is signal i. Inputs are continuous with their start values,
/// parameters fixed with exact starts (read from the model when it gives
/// none), outputs and locals calculated.
pub fn model_description_xml(
    source: &str,
    model: &mut dyn DynamicModel,
    guid: &str,
    identifier: &str,
) -> Result<String> {
    model_description_for(source, model, guid, identifier, FmiVersion::V2)
}

/// The name of the independent variable of an FMI 3.0 export (`time`, unless a signal has that name).
pub fn independent_name(model: &dyn DynamicModel) -> String {
    let mut name = "time".to_string();
    while model.signals().iter().any(|s| s.name == name) {
        name.insert(0, '_');
    }
    name
}

/// modelDescription.xml of FMI `version` for `model`: FMI 2.0 ScalarVariables
/// of type Real, or FMI 3.0 Float64 variables plus the independent variable
/// (value reference = the number of signals).
pub fn model_description_for(
    source: &str,
    model: &mut dyn DynamicModel,
    guid: &str,
    identifier: &str,
    version: FmiVersion,
) -> Result<String> {
    if version == FmiVersion::V3 {
        return model_description3(source, model, guid, identifier);
    }
    let export_err = |message: String| FmiError::Export {
        model: source.to_string(),
        message,
    };
    model
        .reset()
        .map_err(|e| export_err(format!("reset failed: {}", e.0)))?;
    let signals = model.signals().to_vec();
    let mut units: Vec<&str> = signals
        .iter()
        .map(|s| s.unit.as_str())
        .filter(|u| !u.is_empty())
        .collect();
    units.sort_unstable();
    units.dedup();
    let mut x = String::new();
    x.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    x.push_str(&format!(
        "<fmiModelDescription fmiVersion=\"2.0\" modelName=\"{}\" guid=\"{}\" description=\"capsimo model {}\" \
         generationTool=\"capsimo {}\" variableNamingConvention=\"flat\" numberOfEventIndicators=\"0\">\n",
        xml_escape(source),
        xml_escape(guid),
        xml_escape(source),
        env!("CARGO_PKG_VERSION")
    ));
    // FMU states are the model's own snapshots held in memory: gettable and
    // settable when the model can save its state, never serializable.
    x.push_str(&format!(
        "  <CoSimulation modelIdentifier=\"{identifier}\" canHandleVariableCommunicationStepSize=\"true\" \
         canGetAndSetFMUstate=\"{}\" canSerializeFMUstate=\"false\" canNotUseMemoryManagementFunctions=\"true\" \
         canBeInstantiatedOnlyOncePerProcess=\"false\"/>\n",
        model.can_save_state()
    ));
    if !units.is_empty() {
        x.push_str("  <UnitDefinitions>\n");
        for u in &units {
            x.push_str(&format!("    <Unit name=\"{}\"/>\n", xml_escape(u)));
        }
        x.push_str("  </UnitDefinitions>\n");
    }
    x.push_str("  <ModelVariables>\n");
    let mut outputs = Vec::new();
    for (i, s) in signals.iter().enumerate() {
        let unit = if s.unit.is_empty() {
            String::new()
        } else {
            format!(" unit=\"{}\"", xml_escape(&s.unit))
        };
        let start = |v: Option<f64>| -> Result<f64> {
            match v {
                Some(v) => Ok(v),
                None => model
                    .get(i)
                    .map_err(|e| export_err(format!("cannot read start of '{}': {}", s.name, e.0))),
            }
        };
        let (attrs, real) = match s.causality {
            Causality::Input => (
                "causality=\"input\" variability=\"continuous\"".to_string(),
                format!("<Real{unit} start=\"{}\"/>", real_text(start(s.start)?)),
            ),
            Causality::Parameter => (
                "causality=\"parameter\" variability=\"fixed\" initial=\"exact\"".to_string(),
                format!("<Real{unit} start=\"{}\"/>", real_text(start(s.start)?)),
            ),
            Causality::Output => {
                outputs.push(i + 1);
                (
                    "causality=\"output\" variability=\"continuous\" initial=\"calculated\"".to_string(),
                    format!("<Real{unit}/>"),
                )
            }
            Causality::Local => (
                "causality=\"local\" variability=\"continuous\" initial=\"calculated\"".to_string(),
                format!("<Real{unit}/>"),
            ),
        };
        let desc = if s.description.is_empty() {
            String::new()
        } else {
            format!(" description=\"{}\"", xml_escape(&s.description))
        };
        x.push_str(&format!(
            "    <ScalarVariable name=\"{}\" valueReference=\"{i}\"{desc} {attrs}>{real}</ScalarVariable>\n",
            xml_escape(&s.name)
        ));
    }
    x.push_str("  </ModelVariables>\n  <ModelStructure>\n");
    if !outputs.is_empty() {
        x.push_str("    <Outputs>\n");
        for k in &outputs {
            x.push_str(&format!("      <Unknown index=\"{k}\"/>\n"));
        }
        x.push_str("    </Outputs>\n    <InitialUnknowns>\n");
        for k in &outputs {
            x.push_str(&format!("      <Unknown index=\"{k}\"/>\n"));
        }
        x.push_str("    </InitialUnknowns>\n");
    }
    x.push_str("  </ModelStructure>\n</fmiModelDescription>\n");
    Ok(x)
}

fn model_description3(source: &str, model: &mut dyn DynamicModel, guid: &str, identifier: &str) -> Result<String> {
    let export_err = |message: String| FmiError::Export {
        model: source.to_string(),
        message,
    };
    model
        .reset()
        .map_err(|e| export_err(format!("reset failed: {}", e.0)))?;
    let signals = model.signals().to_vec();
    let mut units: Vec<&str> = signals
        .iter()
        .map(|s| s.unit.as_str())
        .filter(|u| !u.is_empty())
        .chain(["s"])
        .collect();
    units.sort_unstable();
    units.dedup();
    let mut x = String::new();
    x.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    x.push_str(&format!(
        "<fmiModelDescription fmiVersion=\"3.0\" modelName=\"{}\" instantiationToken=\"{}\" description=\"capsimo model {}\" \
         generationTool=\"capsimo {}\" variableNamingConvention=\"flat\">\n",
        xml_escape(source),
        xml_escape(guid),
        xml_escape(source),
        env!("CARGO_PKG_VERSION")
    ));
    x.push_str(&format!(
        "  <CoSimulation modelIdentifier=\"{identifier}\" canHandleVariableCommunicationStepSize=\"true\" \
         canGetAndSetFMUState=\"{}\" canSerializeFMUState=\"false\" canBeInstantiatedOnlyOncePerProcess=\"false\" \
         hasEventMode=\"false\"/>\n",
        model.can_save_state()
    ));
    x.push_str("  <UnitDefinitions>\n");
    for u in &units {
        x.push_str(&format!("    <Unit name=\"{}\"/>\n", xml_escape(u)));
    }
    x.push_str("  </UnitDefinitions>\n  <ModelVariables>\n");
    x.push_str(&format!(
        "    <Float64 name=\"{}\" valueReference=\"{}\" causality=\"independent\" variability=\"continuous\" unit=\"s\"/>\n",
        xml_escape(&independent_name(model)),
        signals.len()
    ));
    let mut outputs = Vec::new();
    for (i, s) in signals.iter().enumerate() {
        let unit = if s.unit.is_empty() {
            String::new()
        } else {
            format!(" unit=\"{}\"", xml_escape(&s.unit))
        };
        let start = |v: Option<f64>| -> Result<f64> {
            match v {
                Some(v) => Ok(v),
                None => model
                    .get(i)
                    .map_err(|e| export_err(format!("cannot read start of '{}': {}", s.name, e.0))),
            }
        };
        let attrs = match s.causality {
            Causality::Input => format!(
                "causality=\"input\" variability=\"continuous\" start=\"{}\"",
                real_text(start(s.start)?)
            ),
            Causality::Parameter => format!(
                "causality=\"parameter\" variability=\"fixed\" initial=\"exact\" start=\"{}\"",
                real_text(start(s.start)?)
            ),
            Causality::Output => {
                outputs.push(i);
                "causality=\"output\" variability=\"continuous\" initial=\"calculated\"".to_string()
            }
            Causality::Local => "causality=\"local\" variability=\"continuous\" initial=\"calculated\"".to_string(),
        };
        let desc = if s.description.is_empty() {
            String::new()
        } else {
            format!(" description=\"{}\"", xml_escape(&s.description))
        };
        x.push_str(&format!(
            "    <Float64 name=\"{}\" valueReference=\"{i}\"{desc} {attrs}{unit}/>\n",
            xml_escape(&s.name)
        ));
    }
    x.push_str("  </ModelVariables>\n  <ModelStructure>\n");
    for k in &outputs {
        x.push_str(&format!("    <Output valueReference=\"{k}\"/>\n"));
    }
    for k in &outputs {
        x.push_str(&format!("    <InitialUnknown valueReference=\"{k}\"/>\n"));
    }
    x.push_str("  </ModelStructure>\n</fmiModelDescription>\n");
    Ok(x)
}

/// Build the model named by `opts.source` and write the .fmu.
pub fn export_fmu(opts: &ExportOptions) -> Result<ExportSummary> {
    let export_err = |message: String| FmiError::Export {
        model: opts.source.clone(),
        message,
    };
    if !opts.library.is_file() {
        return Err(export_err(format!(
            "the FMU shared library {} does not exist; run `cargo build -p capsimo-fmu` first",
            opts.library.display()
        )));
    }
    let vehicle_text = match &opts.vehicle {
        Some(p) => Some(std::fs::read_to_string(p).map_err(|e| FmiError::io(p, e))?),
        None => None,
    };
    let origin = opts
        .vehicle
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| opts.source.clone());
    let mut model = crate::models::resolve(&opts.source, vehicle_text.as_deref(), &origin)?;
    let identifier = model_identifier(&opts.source);
    let guid = guid_for(&opts.source, model.as_ref(), vehicle_text.as_deref(), opts.version);
    let xml = model_description_for(&opts.source, model.as_mut(), &guid, &identifier, opts.version)?;
    let resource = ModelResource {
        model: opts.source.clone(),
        guid: guid.clone(),
        vehicle: vehicle_text.as_ref().map(|_| VEHICLE_FILE.to_string()),
    };
    let resource_text =
        toml::to_string(&resource).map_err(|e| export_err(format!("cannot write {MODEL_FILE}: {e}")))?;
    let mut entries = vec![
        crate::archive::Entry::Bytes {
            name: "modelDescription.xml".into(),
            data: xml.into_bytes(),
        },
        crate::archive::Entry::File {
            name: format!(
                "binaries/{}/{identifier}.so",
                crate::import::platform_folder(opts.version)
            ),
            path: opts.library.clone(),
        },
        crate::archive::Entry::Bytes {
            name: format!("resources/{MODEL_FILE}"),
            data: resource_text.into_bytes(),
        },
    ];
    if let Some(text) = vehicle_text {
        entries.push(crate::archive::Entry::Bytes {
            name: format!("resources/{VEHICLE_FILE}"),
            data: text.into_bytes(),
        });
    }
    crate::archive::write(&opts.out, &entries)?;
    Ok(ExportSummary {
        model_identifier: identifier,
        guid,
        variables: model.signals().len(),
    })
}

/// Find the capsimo-fmu shared library next to the running executable, in
/// its `deps/` folder (where `cargo test` puts it), or one folder up (for
/// test binaries that themselves live in `target/*/deps`); of several, the
/// most recently written. (`cargo build` leaves one beside the executable
/// that a later `cargo test` does not update, so the first one found could
/// be a stale build whose model differs from the executable's.)
pub fn locate_library() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let dir = exe.parent()?;
    let name = "libcapsimo_fmu.so";
    let mut candidates = vec![dir.join(name), dir.join("deps").join(name)];
    if let Some(up) = dir.parent() {
        candidates.push(up.join(name));
    }
    let mut best: Option<(PathBuf, std::time::SystemTime)> = None;
    for p in candidates {
        let Ok(meta) = std::fs::metadata(&p) else { continue };
        if !meta.is_file() {
            continue;
        }
        let written = meta.modified().unwrap_or(std::time::UNIX_EPOCH);
        let newer = match &best {
            None => true,
            Some((_, t)) => written > *t,
        };
        if newer {
            best = Some((p, written));
        }
    }
    best.map(|(p, _)| p)
}

/// Where [`locate_library`] looks first, for error messages.
pub fn expected_library_path() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
        .unwrap_or_default()
        .join("libcapsimo_fmu.so")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testmodel::FirstOrderVehicle;
    use crate::ModelDescription;

    #[test]
    fn generated_description_parses_back() {
        let mut m = FirstOrderVehicle::new();
        let g = guid("test:first-order", &m, None);
        assert_eq!(g.len(), 38);
        let xml = model_description_xml("test:first-order", &mut m, &g, "capsimo_first_order").unwrap();
        let md = ModelDescription::parse(&xml, Path::new("gen.xml")).unwrap();
        assert_eq!(md.guid, g);
        assert_eq!(md.variables.len(), m.signals().len());
        let v = md.variable("mass_kg").unwrap();
        assert_eq!((v.start, v.unit.as_str()), (Some(1500.0), "kg"));
        assert_eq!(md.variable("wheel_speed").unwrap().start, None);
        assert_eq!(model_identifier("builtin:parallel"), "capsimo_parallel");
        assert_eq!(model_identifier("test:first-order"), "capsimo_first_order");
        // The GUID follows the vehicle parameters.
        assert_ne!(g, guid("test:first-order", &m, Some("mass = 1")));
    }
}
