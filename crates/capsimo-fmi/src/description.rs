//! modelDescription.xml of FMI 2.0: the parsed form (variables, value
//! references, types, causality, variability, start values, co-simulation
//! capabilities, GUID) and the parser.

use crate::{FmiError, Result};
use std::collections::{HashMap, HashSet};
use std::path::Path;

/// The base type of a scalar variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VarType {
    Real,
    Integer,
    Boolean,
    Enumeration,
    String,
}

impl VarType {
    pub fn as_str(self) -> &'static str {
        match self {
            VarType::Real => "Real",
            VarType::Integer => "Integer",
            VarType::Boolean => "Boolean",
            VarType::Enumeration => "Enumeration",
            VarType::String => "String",
        }
    }
}

/// FMI 2.0 causality of a variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmiCausality {
    Parameter,
    CalculatedParameter,
    Input,
    Output,
    Local,
    Independent,
}

impl FmiCausality {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "parameter" => FmiCausality::Parameter,
            "calculatedParameter" => FmiCausality::CalculatedParameter,
            "input" => FmiCausality::Input,
            "output" => FmiCausality::Output,
            "local" => FmiCausality::Local,
            "independent" => FmiCausality::Independent,
            _ => return None,
        })
    }
    pub fn as_str(self) -> &'static str {
        match self {
            FmiCausality::Parameter => "parameter",
            FmiCausality::CalculatedParameter => "calculatedParameter",
            FmiCausality::Input => "input",
            FmiCausality::Output => "output",
            FmiCausality::Local => "local",
            FmiCausality::Independent => "independent",
        }
    }
}

/// FMI 2.0 variability of a variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variability {
    Constant,
    Fixed,
    Tunable,
    Discrete,
    Continuous,
}

impl Variability {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "constant" => Variability::Constant,
            "fixed" => Variability::Fixed,
            "tunable" => Variability::Tunable,
            "discrete" => Variability::Discrete,
            "continuous" => Variability::Continuous,
            _ => return None,
        })
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Variability::Constant => "constant",
            Variability::Fixed => "fixed",
            Variability::Tunable => "tunable",
            Variability::Discrete => "discrete",
            Variability::Continuous => "continuous",
        }
    }
}

/// One ScalarVariable.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub name: String,
    pub value_reference: u32,
    pub var_type: VarType,
    pub causality: FmiCausality,
    pub variability: Variability,
    /// The `initial` attribute as written (`exact`, `approx`, `calculated`), if any.
    pub initial: Option<String>,
    /// Start value as a real (booleans 0/1, enumerations their integer); None for strings or no start.
    pub start: Option<f64>,
    /// Unit of a Real (its own `unit`, else its declared type's); empty when none.
    pub unit: String,
    /// `min` and `max` of a Real, Integer or Enumeration (its own, else its declared type's).
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub description: String,
}

/// The `<CoSimulation>` element's attributes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CoSimulation {
    pub model_identifier: String,
    pub needs_execution_tool: bool,
    pub can_handle_variable_communication_step_size: bool,
    pub can_interpolate_inputs: bool,
    pub can_run_asynchronuously: bool,
    pub can_be_instantiated_only_once_per_process: bool,
    pub can_not_use_memory_management_functions: bool,
    pub can_get_and_set_fmu_state: bool,
    pub can_serialize_fmu_state: bool,
    pub provides_directional_derivative: bool,
}

/// `<DefaultExperiment>`, all optional.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DefaultExperiment {
    pub start_time_s: Option<f64>,
    pub stop_time_s: Option<f64>,
    pub tolerance: Option<f64>,
    pub step_size_s: Option<f64>,
}

/// A parsed modelDescription.xml.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDescription {
    pub fmi_version: String,
    pub model_name: String,
    pub guid: String,
    pub description: String,
    pub generation_tool: String,
    pub co_simulation: Option<CoSimulation>,
    pub has_model_exchange: bool,
    pub default_experiment: DefaultExperiment,
    pub variables: Vec<Variable>,
}

impl ModelDescription {
    /// Parse the XML text; `origin` names the file in errors.
    pub fn parse(text: &str, origin: &Path) -> Result<Self> {
        let err = |message: String| FmiError::Description {
            path: origin.to_path_buf(),
            message,
        };
        let doc = roxmltree::Document::parse(text).map_err(|e| err(format!("not well-formed XML: {e}")))?;
        let root = doc.root_element();
        if root.tag_name().name() != "fmiModelDescription" {
            return Err(err(format!(
                "root element is <{}>, expected <fmiModelDescription>",
                root.tag_name().name()
            )));
        }
        let fmi_version = root.attribute("fmiVersion").unwrap_or("").to_string();
        if !fmi_version.starts_with("2.") {
            return Err(err(format!("fmiVersion is '{fmi_version}'; only FMI 2.0 is supported")));
        }
        let model_name = required(&root, "modelName", &err)?.to_string();
        let guid = required(&root, "guid", &err)?.to_string();
        let description = root.attribute("description").unwrap_or("").to_string();
        let generation_tool = root.attribute("generationTool").unwrap_or("").to_string();

        let mut co_simulation = None;
        let mut has_model_exchange = false;
        let mut default_experiment = DefaultExperiment::default();
        let mut types: HashMap<String, TypeAttrs> = HashMap::new();
        let mut vars_node = None;
        for child in root.children().filter(|n| n.is_element()) {
            match child.tag_name().name() {
                "CoSimulation" => co_simulation = Some(parse_cosim(&child, &err)?),
                "ModelExchange" => has_model_exchange = true,
                "DefaultExperiment" => {
                    default_experiment = DefaultExperiment {
                        start_time_s: opt_f64(&child, "startTime", &err)?,
                        stop_time_s: opt_f64(&child, "stopTime", &err)?,
                        tolerance: opt_f64(&child, "tolerance", &err)?,
                        step_size_s: opt_f64(&child, "stepSize", &err)?,
                    }
                }
                "TypeDefinitions" => {
                    for st in child.children().filter(|n| n.has_tag_name("SimpleType")) {
                        let name = st.attribute("name").unwrap_or("");
                        if let Some(t) = st.children().find(|n| n.is_element()) {
                            types.insert(
                                name.to_string(),
                                TypeAttrs {
                                    unit: t.attribute("unit").map(str::to_string),
                                    min: opt_f64(&t, "min", &err)?,
                                    max: opt_f64(&t, "max", &err)?,
                                },
                            );
                        }
                    }
                }
                "ModelVariables" => vars_node = Some(child),
                _ => {}
            }
        }
        let mut variables = Vec::new();
        let mut names = HashSet::new();
        if let Some(vars) = vars_node {
            for (i, sv) in vars.children().filter(|n| n.has_tag_name("ScalarVariable")).enumerate() {
                let v = parse_variable(&sv, i + 1, &types, &err)?;
                if !names.insert(v.name.clone()) {
                    return Err(err(format!("ScalarVariable #{}: duplicate name '{}'", i + 1, v.name)));
                }
                variables.push(v);
            }
        }
        Ok(ModelDescription {
            fmi_version,
            model_name,
            guid,
            description,
            generation_tool,
            co_simulation,
            has_model_exchange,
            default_experiment,
            variables,
        })
    }

    /// The variable named `name`, if any.
    pub fn variable(&self, name: &str) -> Option<&Variable> {
        self.variables.iter().find(|v| v.name == name)
    }
}

/// What a variable may inherit from its declared type.
struct TypeAttrs {
    unit: Option<String>,
    min: Option<f64>,
    max: Option<f64>,
}

fn required<'a, E>(node: &roxmltree::Node<'a, '_>, attr: &str, err: &E) -> Result<&'a str>
where
    E: Fn(String) -> FmiError,
{
    node.attribute(attr)
        .ok_or_else(|| err(format!("<{}> lacks the attribute '{attr}'", node.tag_name().name())))
}

fn opt_f64<E>(node: &roxmltree::Node, attr: &str, err: &E) -> Result<Option<f64>>
where
    E: Fn(String) -> FmiError,
{
    match node.attribute(attr) {
        None => Ok(None),
        Some(s) => s.trim().parse::<f64>().map(Some).map_err(|_| {
            err(format!(
                "<{}> attribute {attr}=\"{s}\" is not a number",
                node.tag_name().name()
            ))
        }),
    }
}

fn opt_bool<E>(node: &roxmltree::Node, attr: &str, err: &E) -> Result<bool>
where
    E: Fn(String) -> FmiError,
{
    match node.attribute(attr) {
        None => Ok(false),
        Some("true") | Some("1") => Ok(true),
        Some("false") | Some("0") => Ok(false),
        Some(s) => Err(err(format!(
            "<{}> attribute {attr}=\"{s}\" is not a boolean",
            node.tag_name().name()
        ))),
    }
}

fn parse_cosim<E>(node: &roxmltree::Node, err: &E) -> Result<CoSimulation>
where
    E: Fn(String) -> FmiError,
{
    Ok(CoSimulation {
        model_identifier: required(node, "modelIdentifier", err)?.to_string(),
        needs_execution_tool: opt_bool(node, "needsExecutionTool", err)?,
        can_handle_variable_communication_step_size: opt_bool(node, "canHandleVariableCommunicationStepSize", err)?,
        can_interpolate_inputs: opt_bool(node, "canInterpolateInputs", err)?,
        can_run_asynchronuously: opt_bool(node, "canRunAsynchronuously", err)?,
        can_be_instantiated_only_once_per_process: opt_bool(node, "canBeInstantiatedOnlyOncePerProcess", err)?,
        can_not_use_memory_management_functions: opt_bool(node, "canNotUseMemoryManagementFunctions", err)?,
        can_get_and_set_fmu_state: opt_bool(node, "canGetAndSetFMUstate", err)?,
        can_serialize_fmu_state: opt_bool(node, "canSerializeFMUstate", err)?,
        provides_directional_derivative: opt_bool(node, "providesDirectionalDerivative", err)?,
    })
}

fn parse_variable<E>(
    sv: &roxmltree::Node,
    index: usize,
    types: &HashMap<String, TypeAttrs>,
    err: &E,
) -> Result<Variable>
where
    E: Fn(String) -> FmiError,
{
    let name = sv
        .attribute("name")
        .ok_or_else(|| err(format!("ScalarVariable #{index} has no name")))?
        .to_string();
    let at = |m: String| err(format!("variable '{name}': {m}"));
    let vr_text = sv
        .attribute("valueReference")
        .ok_or_else(|| at("no valueReference".into()))?;
    let value_reference = vr_text.trim().parse::<u32>().map_err(|_| {
        at(format!(
            "valueReference \"{vr_text}\" is not an unsigned 32-bit integer"
        ))
    })?;
    let causality = match sv.attribute("causality") {
        None => FmiCausality::Local,
        Some(s) => FmiCausality::parse(s).ok_or_else(|| at(format!("unknown causality \"{s}\"")))?,
    };
    let variability = match sv.attribute("variability") {
        None => Variability::Continuous,
        Some(s) => Variability::parse(s).ok_or_else(|| at(format!("unknown variability \"{s}\"")))?,
    };
    let initial = sv.attribute("initial").map(str::to_string);
    let description = sv.attribute("description").unwrap_or("").to_string();
    let type_node = sv
        .children()
        .find(|n| n.is_element())
        .ok_or_else(|| at("no type element (Real, Integer, Boolean, Enumeration, String)".into()))?;
    let var_type = match type_node.tag_name().name() {
        "Real" => VarType::Real,
        "Integer" => VarType::Integer,
        "Boolean" => VarType::Boolean,
        "Enumeration" => VarType::Enumeration,
        "String" => VarType::String,
        other => return Err(at(format!("unknown type element <{other}>"))),
    };
    let start = match type_node.attribute("start") {
        None => None,
        Some(s) => Some(match var_type {
            VarType::Real => s
                .trim()
                .parse::<f64>()
                .map_err(|_| at(format!("start \"{s}\" is not a real")))?,
            VarType::Integer | VarType::Enumeration => {
                s.trim()
                    .parse::<i32>()
                    .map_err(|_| at(format!("start \"{s}\" is not a 32-bit integer")))? as f64
            }
            VarType::Boolean => match s.trim() {
                "true" | "1" => 1.0,
                "false" | "0" => 0.0,
                _ => return Err(at(format!("start \"{s}\" is not a boolean"))),
            },
            VarType::String => f64::NAN,
        }),
    };
    let start = if var_type == VarType::String { None } else { start };
    let declared = type_node.attribute("declaredType").and_then(|t| types.get(t));
    let unit = if var_type == VarType::Real {
        type_node
            .attribute("unit")
            .map(str::to_string)
            .or_else(|| declared.and_then(|d| d.unit.clone()))
            .unwrap_or_default()
    } else {
        String::new()
    };
    let bound = |attr: &str, inherited: Option<f64>| -> Result<Option<f64>> {
        if matches!(var_type, VarType::Boolean | VarType::String) {
            return Ok(None);
        }
        match type_node.attribute(attr) {
            None => Ok(inherited),
            Some(s) => s
                .trim()
                .parse::<f64>()
                .map(Some)
                .map_err(|_| at(format!("{attr} \"{s}\" is not a number"))),
        }
    };
    let min = bound("min", declared.and_then(|d| d.min))?;
    let max = bound("max", declared.and_then(|d| d.max))?;
    Ok(Variable {
        name,
        value_reference,
        var_type,
        causality,
        variability,
        initial,
        start,
        unit,
        min,
        max,
        description,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const XML: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{abc}" generationTool="hand">
  <CoSimulation modelIdentifier="m_id" canGetAndSetFMUstate="true" canBeInstantiatedOnlyOncePerProcess="false"/>
  <UnitDefinitions><Unit name="m/s"/></UnitDefinitions>
  <TypeDefinitions><SimpleType name="Speed"><Real unit="m/s" min="0" max="90"/></SimpleType></TypeDefinitions>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.1"/>
  <ModelVariables>
    <ScalarVariable name="v" valueReference="1" causality="output"><Real declaredType="Speed"/></ScalarVariable>
    <ScalarVariable name="gear" valueReference="2" causality="input" variability="discrete"><Integer start="3" min="1" max="6"/></ScalarVariable>
    <ScalarVariable name="on" valueReference="3" causality="input" variability="discrete"><Boolean start="true"/></ScalarVariable>
    <ScalarVariable name="mode" valueReference="4" causality="parameter" variability="fixed"><Enumeration declaredType="E" start="2"/></ScalarVariable>
    <ScalarVariable name="label" valueReference="5" causality="parameter" variability="fixed"><String start="x"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>"#;

    #[test]
    fn parses_variables_types_and_capabilities() {
        let md = ModelDescription::parse(XML, Path::new("md.xml")).unwrap();
        assert_eq!(md.guid, "{abc}");
        let cs = md.co_simulation.as_ref().unwrap();
        assert_eq!(cs.model_identifier, "m_id");
        assert!(cs.can_get_and_set_fmu_state && !cs.can_serialize_fmu_state);
        assert_eq!(md.default_experiment.step_size_s, Some(0.1));
        assert_eq!(md.variables.len(), 5);
        let v = md.variable("v").unwrap();
        assert_eq!(
            (v.var_type, v.causality, v.unit.as_str()),
            (VarType::Real, FmiCausality::Output, "m/s")
        );
        assert_eq!(md.variable("gear").unwrap().start, Some(3.0));
        // min/max: the variable's own, else its declared type's
        assert_eq!((v.min, v.max), (Some(0.0), Some(90.0)));
        let g = md.variable("gear").unwrap();
        assert_eq!((g.min, g.max), (Some(1.0), Some(6.0)));
        assert_eq!(md.variable("on").unwrap().max, None);
        assert_eq!(md.variable("on").unwrap().start, Some(1.0));
        let mode = md.variable("mode").unwrap();
        assert_eq!(
            (mode.var_type, mode.start, mode.variability),
            (VarType::Enumeration, Some(2.0), Variability::Fixed)
        );
        assert_eq!(md.variable("label").unwrap().start, None);
    }

    #[test]
    fn errors_name_the_variable_and_attribute() {
        let bad = XML.replace("valueReference=\"2\"", "valueReference=\"-2\"");
        let e = ModelDescription::parse(&bad, Path::new("md.xml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("md.xml") && e.contains("'gear'") && e.contains("valueReference"),
            "{e}"
        );
        let bad = XML.replace("fmiVersion=\"2.0\"", "fmiVersion=\"3.0\"");
        let e = ModelDescription::parse(&bad, Path::new("md.xml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("only FMI 2.0"), "{e}");
        let bad = XML.replace("name=\"on\"", "name=\"gear\"");
        let e = ModelDescription::parse(&bad, Path::new("md.xml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("duplicate name 'gear'"), "{e}");
        let e = ModelDescription::parse("<a>", Path::new("md.xml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not well-formed"), "{e}");
    }
}
