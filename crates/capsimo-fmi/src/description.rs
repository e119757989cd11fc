//! modelDescription.xml of FMI 2.0 and FMI 3.0: the parsed form (variables,
//! value references, types, arrays, causality, variability, start values,
//! units and display units, clocks, the co-simulation and model-exchange
//! capabilities, the continuous states and event indicators of the model
//! structure, GUID / instantiation token) and the parser.

use crate::{FmiError, Result};
use std::collections::{HashMap, HashSet};
use std::path::Path;

/// The FMI version of a model description.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FmiVersion {
    #[default]
    V2,
    V3,
}

impl FmiVersion {
    /// The prefix of the C functions: `fmi2` or `fmi3`.
    pub fn prefix(self) -> &'static str {
        match self {
            FmiVersion::V2 => "fmi2",
            FmiVersion::V3 => "fmi3",
        }
    }
}

/// The base type of a variable. FMI 2.0 has Real, Integer, Boolean,
/// Enumeration and String; FMI 3.0 has the sized types, Boolean,
/// Enumeration (64-bit), String, Binary and Clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VarType {
    /// FMI 2.0 Real (a C double).
    Real,
    /// FMI 2.0 Integer (a C int).
    Integer,
    Boolean,
    /// FMI 2.0: a C int; FMI 3.0: an Int64.
    Enumeration,
    String,
    Float64,
    Float32,
    Int8,
    UInt8,
    Int16,
    UInt16,
    Int32,
    UInt32,
    Int64,
    UInt64,
    Binary,
    Clock,
}

impl VarType {
    pub fn as_str(self) -> &'static str {
        match self {
            VarType::Real => "Real",
            VarType::Integer => "Integer",
            VarType::Boolean => "Boolean",
            VarType::Enumeration => "Enumeration",
            VarType::String => "String",
            VarType::Float64 => "Float64",
            VarType::Float32 => "Float32",
            VarType::Int8 => "Int8",
            VarType::UInt8 => "UInt8",
            VarType::Int16 => "Int16",
            VarType::UInt16 => "UInt16",
            VarType::Int32 => "Int32",
            VarType::UInt32 => "UInt32",
            VarType::Int64 => "Int64",
            VarType::UInt64 => "UInt64",
            VarType::Binary => "Binary",
            VarType::Clock => "Clock",
        }
    }

    fn parse(tag: &str, version: FmiVersion) -> Option<Self> {
        Some(match (version, tag) {
            (FmiVersion::V2, "Real") => VarType::Real,
            (FmiVersion::V2, "Integer") => VarType::Integer,
            (_, "Boolean") => VarType::Boolean,
            (_, "Enumeration") => VarType::Enumeration,
            (_, "String") => VarType::String,
            (FmiVersion::V3, "Float64") => VarType::Float64,
            (FmiVersion::V3, "Float32") => VarType::Float32,
            (FmiVersion::V3, "Int8") => VarType::Int8,
            (FmiVersion::V3, "UInt8") => VarType::UInt8,
            (FmiVersion::V3, "Int16") => VarType::Int16,
            (FmiVersion::V3, "UInt16") => VarType::UInt16,
            (FmiVersion::V3, "Int32") => VarType::Int32,
            (FmiVersion::V3, "UInt32") => VarType::UInt32,
            (FmiVersion::V3, "Int64") => VarType::Int64,
            (FmiVersion::V3, "UInt64") => VarType::UInt64,
            (FmiVersion::V3, "Binary") => VarType::Binary,
            (FmiVersion::V3, "Clock") => VarType::Clock,
            _ => return None,
        })
    }

    /// A floating-point type (Real, Float64, Float32).
    pub fn is_float(self) -> bool {
        matches!(self, VarType::Real | VarType::Float64 | VarType::Float32)
    }

    /// An integer type (Integer, Enumeration, Int*, UInt*).
    pub fn is_integer(self) -> bool {
        self.integer_range().is_some()
    }

    /// The values an integer type holds, as reals (None for other types).
    /// 64-bit values beyond 2^53 are not all representable as reals.
    pub fn integer_range(self) -> Option<(f64, f64)> {
        Some(match self {
            VarType::Integer | VarType::Int32 => (i32::MIN as f64, i32::MAX as f64),
            VarType::Int8 => (i8::MIN as f64, i8::MAX as f64),
            VarType::UInt8 => (0.0, u8::MAX as f64),
            VarType::Int16 => (i16::MIN as f64, i16::MAX as f64),
            VarType::UInt16 => (0.0, u16::MAX as f64),
            VarType::UInt32 => (0.0, u32::MAX as f64),
            // The reals nearest to the 64-bit limits that convert back in range.
            VarType::Int64 => (i64::MIN as f64, 9_223_372_036_854_774_784.0),
            VarType::UInt64 => (0.0, 18_446_744_073_709_549_568.0),
            // Enumerations of FMI 2.0 are C ints; an FMI 3.0 one is an Int64,
            // but its items are declared as 32-bit values in practice.
            VarType::Enumeration => (i64::MIN as f64, 9_223_372_036_854_774_784.0),
            _ => return None,
        })
    }

    /// Whether a variable of this type is a signal (a number capsimo can set and read).
    pub fn is_numeric(self) -> bool {
        !matches!(self, VarType::String | VarType::Binary | VarType::Clock)
    }
}

/// Causality of a variable (FMI 3.0 adds structuralParameter).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmiCausality {
    Parameter,
    CalculatedParameter,
    StructuralParameter,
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
            "structuralParameter" => FmiCausality::StructuralParameter,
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
            FmiCausality::StructuralParameter => "structuralParameter",
            FmiCausality::Input => "input",
            FmiCausality::Output => "output",
            FmiCausality::Local => "local",
            FmiCausality::Independent => "independent",
        }
    }
}

/// Variability of a variable.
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

/// One dimension of an FMI 3.0 array variable: a fixed size, or the value
/// of a structural parameter (resolved from its start value).
#[derive(Debug, Clone, PartialEq)]
pub struct Dimension {
    pub size: usize,
    /// The structural parameter that gives the size (its value reference and name), if any.
    pub value_reference: Option<u32>,
    pub from_variable: Option<String>,
}

/// One variable (an FMI 2.0 ScalarVariable, an FMI 3.0 typed variable, possibly an array).
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub name: String,
    pub value_reference: u32,
    pub var_type: VarType,
    pub causality: FmiCausality,
    pub variability: Variability,
    /// The `initial` attribute as written (`exact`, `approx`, `calculated`), if any.
    pub initial: Option<String>,
    /// Start value as a real (booleans 0/1, enumerations their integer); for
    /// an array its first element; None for strings, binaries, clocks or no start.
    pub start: Option<f64>,
    /// Every start value of an array (row-major), or the one of a scalar.
    pub starts: Vec<f64>,
    /// Unit of a float (its own `unit`, else its declared type's); empty when none.
    pub unit: String,
    /// Display unit (its own `displayUnit`, else its declared type's); empty when none.
    pub display_unit: String,
    /// `min` and `max` (its own, else its declared type's).
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub description: String,
    /// Array dimensions (FMI 3.0); empty for a scalar.
    pub dimensions: Vec<Dimension>,
    /// Number of values (product of the dimensions; 1 for a scalar).
    pub size: usize,
    /// The variable (index into `ModelDescription::variables`) of which this is the derivative.
    pub derivative_of: Option<usize>,
    /// Value references of the clocks this variable belongs to (FMI 3.0 `clocks`).
    pub clocks: Vec<u32>,
    /// `intervalVariability` of a Clock.
    pub interval_variability: Option<String>,
}

impl Variable {
    /// Whether the variable is an array (FMI 3.0 `<Dimension>`).
    pub fn is_array(&self) -> bool {
        !self.dimensions.is_empty()
    }

    /// `Float64[3]` or `Float64[2,3]` or `Float64`.
    pub fn type_text(&self) -> String {
        if self.is_array() {
            let dims: Vec<String> = self.dimensions.iter().map(|d| d.size.to_string()).collect();
            format!("{}[{}]", self.var_type.as_str(), dims.join(","))
        } else {
            self.var_type.as_str().to_string()
        }
    }
}

/// The `<CoSimulation>` element's attributes (FMI 2.0 and 3.0).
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
    /// FMI 3.0: the FMU supports Event Mode in co-simulation.
    pub has_event_mode: bool,
    /// FMI 3.0: fmi3DoStep may return before the end of the step.
    pub might_return_early_from_do_step: bool,
    /// FMI 3.0: the FMU calls the intermediate-update callback.
    pub provides_intermediate_update: bool,
    /// FMI 3.0: the FMU's fixed internal step [s].
    pub fixed_internal_step_size: Option<f64>,
}

/// The `<ModelExchange>` element's attributes (FMI 2.0 and 3.0).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModelExchange {
    pub model_identifier: String,
    pub needs_execution_tool: bool,
    /// The FMU must be told after each integrator step (FMI 2.0: not
    /// `completedIntegratorStepNotNeeded`; FMI 3.0: `needsCompletedIntegratorStep`).
    pub needs_completed_integrator_step: bool,
    pub can_be_instantiated_only_once_per_process: bool,
    pub can_get_and_set_fmu_state: bool,
    pub can_serialize_fmu_state: bool,
}

/// `<DefaultExperiment>`, all optional.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DefaultExperiment {
    pub start_time_s: Option<f64>,
    pub stop_time_s: Option<f64>,
    pub tolerance: Option<f64>,
    pub step_size_s: Option<f64>,
}

/// A display unit of a unit: display value = factor · value + offset (or
/// factor / value + offset when `inverse`).
#[derive(Debug, Clone, PartialEq)]
pub struct DisplayUnit {
    pub name: String,
    pub factor: f64,
    pub offset: f64,
    pub inverse: bool,
}

/// A `<Unit>` of `<UnitDefinitions>` with its display units.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitDefinition {
    pub name: String,
    pub display_units: Vec<DisplayUnit>,
}

/// A parsed modelDescription.xml.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDescription {
    pub fmi_version: String,
    pub version: FmiVersion,
    pub model_name: String,
    /// FMI 2.0 `guid`, FMI 3.0 `instantiationToken`.
    pub guid: String,
    pub description: String,
    pub generation_tool: String,
    pub co_simulation: Option<CoSimulation>,
    pub model_exchange: Option<ModelExchange>,
    pub default_experiment: DefaultExperiment,
    pub units: Vec<UnitDefinition>,
    pub variables: Vec<Variable>,
    /// The continuous states (indices into `variables`), in the order of the
    /// model structure's derivatives (the order of the state vector).
    pub continuous_states: Vec<usize>,
    /// Number of continuous state values (array states count each element).
    pub number_of_continuous_states: usize,
    /// Number of event indicators (FMI 2.0 `numberOfEventIndicators`, FMI 3.0
    /// the `<EventIndicator>` elements of the model structure).
    pub number_of_event_indicators: usize,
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
        let version = if fmi_version.starts_with("2.") {
            FmiVersion::V2
        } else if fmi_version.starts_with("3.") {
            FmiVersion::V3
        } else {
            return Err(err(format!(
                "fmiVersion is '{fmi_version}'; capsimo imports FMI 2.0 and FMI 3.0"
            )));
        };
        let model_name = required(&root, "modelName", &err)?.to_string();
        let guid = match version {
            FmiVersion::V2 => required(&root, "guid", &err)?,
            FmiVersion::V3 => required(&root, "instantiationToken", &err)?,
        }
        .to_string();
        let description = root.attribute("description").unwrap_or("").to_string();
        let generation_tool = root.attribute("generationTool").unwrap_or("").to_string();

        let mut co_simulation = None;
        let mut model_exchange = None;
        let mut default_experiment = DefaultExperiment::default();
        let mut types: HashMap<String, TypeAttrs> = HashMap::new();
        let mut units = Vec::new();
        let mut vars_node = None;
        let mut structure = None;
        for child in root.children().filter(|n| n.is_element()) {
            match child.tag_name().name() {
                "CoSimulation" => co_simulation = Some(parse_cosim(&child, version, &err)?),
                "ModelExchange" => model_exchange = Some(parse_me(&child, version, &err)?),
                "DefaultExperiment" => {
                    default_experiment = DefaultExperiment {
                        start_time_s: opt_f64(&child, "startTime", &err)?,
                        stop_time_s: opt_f64(&child, "stopTime", &err)?,
                        tolerance: opt_f64(&child, "tolerance", &err)?,
                        step_size_s: opt_f64(&child, "stepSize", &err)?,
                    }
                }
                "UnitDefinitions" => {
                    for u in child.children().filter(|n| n.has_tag_name("Unit")) {
                        let mut display_units = Vec::new();
                        for d in u.children().filter(|n| n.has_tag_name("DisplayUnit")) {
                            display_units.push(DisplayUnit {
                                name: d.attribute("name").unwrap_or("").to_string(),
                                factor: opt_f64(&d, "factor", &err)?.unwrap_or(1.0),
                                offset: opt_f64(&d, "offset", &err)?.unwrap_or(0.0),
                                inverse: opt_bool(&d, "inverse", &err)?,
                            });
                        }
                        units.push(UnitDefinition {
                            name: u.attribute("name").unwrap_or("").to_string(),
                            display_units,
                        });
                    }
                }
                "TypeDefinitions" => {
                    for td in child.children().filter(|n| n.is_element()) {
                        // FMI 2.0: <SimpleType name><Real .../></SimpleType>;
                        // FMI 3.0: <Float64Type name .../>.
                        let (name, t) = match version {
                            FmiVersion::V2 => match td.children().find(|n| n.is_element()) {
                                Some(t) => (td.attribute("name").unwrap_or(""), t),
                                None => continue,
                            },
                            FmiVersion::V3 => (td.attribute("name").unwrap_or(""), td),
                        };
                        types.insert(
                            name.to_string(),
                            TypeAttrs {
                                unit: t.attribute("unit").map(str::to_string),
                                display_unit: t.attribute("displayUnit").map(str::to_string),
                                min: opt_f64(&t, "min", &err)?,
                                max: opt_f64(&t, "max", &err)?,
                            },
                        );
                    }
                }
                "ModelVariables" => vars_node = Some(child),
                "ModelStructure" => structure = Some(child),
                _ => {}
            }
        }
        let mut variables = Vec::new();
        let mut names = HashSet::new();
        if let Some(vars) = vars_node {
            let nodes: Vec<_> = match version {
                FmiVersion::V2 => vars.children().filter(|n| n.has_tag_name("ScalarVariable")).collect(),
                FmiVersion::V3 => vars.children().filter(|n| n.is_element()).collect(),
            };
            for (i, sv) in nodes.iter().enumerate() {
                let v = parse_variable(sv, i + 1, version, &types, &err)?;
                if !names.insert(v.name.clone()) {
                    return Err(err(format!("variable #{}: duplicate name '{}'", i + 1, v.name)));
                }
                variables.push(v);
            }
        }
        // FMI 2.0 `derivative` is a 1-based index, FMI 3.0 `derivative` a value reference.
        let by_vr: HashMap<u32, usize> = variables
            .iter()
            .enumerate()
            .map(|(i, v)| (v.value_reference, i))
            .collect();
        let raw_derivatives: Vec<(usize, Option<u64>)> = match (version, vars_node) {
            (_, None) => Vec::new(),
            (FmiVersion::V2, Some(vars)) => vars
                .children()
                .filter(|n| n.has_tag_name("ScalarVariable"))
                .enumerate()
                .map(|(i, sv)| {
                    let d = sv
                        .children()
                        .find(|n| n.is_element())
                        .and_then(|t| t.attribute("derivative"))
                        .and_then(|s| s.trim().parse::<u64>().ok());
                    (i, d)
                })
                .collect(),
            (FmiVersion::V3, Some(vars)) => vars
                .children()
                .filter(|n| n.is_element())
                .enumerate()
                .map(|(i, n)| (i, n.attribute("derivative").and_then(|s| s.trim().parse::<u64>().ok())))
                .collect(),
        };
        for (i, d) in raw_derivatives {
            let Some(d) = d else { continue };
            let target = match version {
                FmiVersion::V2 => (d as usize).checked_sub(1).filter(|&j| j < variables.len()),
                FmiVersion::V3 => u32::try_from(d).ok().and_then(|vr| by_vr.get(&vr).copied()),
            };
            let target = target.ok_or_else(|| {
                err(format!(
                    "variable '{}': derivative=\"{d}\" names no variable",
                    variables[i].name
                ))
            })?;
            variables[i].derivative_of = Some(target);
        }
        let (continuous_states, indicator_vars) = match structure {
            None => (Vec::new(), Vec::new()),
            Some(s) => structure_of(&s, version, &variables, &by_vr, &err)?,
        };
        let number_of_event_indicators = match version {
            FmiVersion::V2 => opt_f64(&root, "numberOfEventIndicators", &err)?.map_or(0, |n| n as usize),
            FmiVersion::V3 => 0,
        };
        let mut md = ModelDescription {
            fmi_version,
            version,
            model_name,
            guid,
            description,
            generation_tool,
            co_simulation,
            model_exchange,
            default_experiment,
            units,
            variables,
            continuous_states,
            number_of_continuous_states: 0,
            number_of_event_indicators,
        };
        resolve_dimensions(&mut md, origin)?;
        if version == FmiVersion::V3 {
            md.number_of_event_indicators = indicator_vars.iter().map(|&i| md.variables[i].size).sum();
        }
        Ok(md)
    }

    /// The variable named `name`, if any.
    pub fn variable(&self, name: &str) -> Option<&Variable> {
        self.variables.iter().find(|v| v.name == name)
    }

    /// Whether the FMU has a Model Exchange interface.
    pub fn has_model_exchange(&self) -> bool {
        self.model_exchange.is_some()
    }

    /// The clocks of the FMU (FMI 3.0 Clock variables).
    pub fn clocks(&self) -> impl Iterator<Item = &Variable> {
        self.variables.iter().filter(|v| v.var_type == VarType::Clock)
    }

    /// The display unit `name` of unit `unit`, if defined.
    pub fn display_unit(&self, unit: &str, name: &str) -> Option<&DisplayUnit> {
        self.units
            .iter()
            .find(|u| u.name == unit)?
            .display_units
            .iter()
            .find(|d| d.name == name)
    }
}

/// The continuous states (from the derivatives of the model structure) and
/// the number of event indicators.
fn structure_of<E>(
    s: &roxmltree::Node,
    version: FmiVersion,
    variables: &[Variable],
    by_vr: &HashMap<u32, usize>,
    err: &E,
) -> Result<(Vec<usize>, Vec<usize>)>
where
    E: Fn(String) -> FmiError,
{
    let mut derivatives = Vec::new();
    let mut indicators = Vec::new();
    match version {
        FmiVersion::V2 => {
            if let Some(ds) = s.children().find(|n| n.has_tag_name("Derivatives")) {
                for u in ds.children().filter(|n| n.has_tag_name("Unknown")) {
                    let ix = required(&u, "index", err)?;
                    let i = ix
                        .trim()
                        .parse::<usize>()
                        .ok()
                        .and_then(|i| i.checked_sub(1))
                        .filter(|&i| i < variables.len())
                        .ok_or_else(|| err(format!("<Derivatives><Unknown index=\"{ix}\"> names no variable")))?;
                    derivatives.push(i);
                }
            }
        }
        FmiVersion::V3 => {
            for n in s.children().filter(|n| n.is_element()) {
                let tag = n.tag_name().name();
                if tag != "ContinuousStateDerivative" && tag != "EventIndicator" {
                    continue;
                }
                let vr_text = required(&n, "valueReference", err)?;
                let i = vr_text
                    .trim()
                    .parse::<u32>()
                    .ok()
                    .and_then(|vr| by_vr.get(&vr).copied())
                    .ok_or_else(|| err(format!("<{tag} valueReference=\"{vr_text}\"> names no variable")))?;
                if tag == "ContinuousStateDerivative" {
                    derivatives.push(i);
                } else {
                    indicators.push(i);
                }
            }
        }
    }
    let mut states = Vec::with_capacity(derivatives.len());
    for d in derivatives {
        let s = variables[d].derivative_of.ok_or_else(|| {
            err(format!(
                "variable '{}' is listed as a state derivative but has no derivative attribute",
                variables[d].name
            ))
        })?;
        states.push(s);
    }
    Ok((states, indicators))
}

/// What a variable may inherit from its declared type.
struct TypeAttrs {
    unit: Option<String>,
    display_unit: Option<String>,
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
        Some(s) => parse_real(s).map(Some).ok_or_else(|| {
            err(format!(
                "<{}> attribute {attr}=\"{s}\" is not a number",
                node.tag_name().name()
            ))
        }),
    }
}

/// A real as XML Schema writes it (also `INF`, `-INF`, `NaN`).
fn parse_real(s: &str) -> Option<f64> {
    match s.trim() {
        "INF" => Some(f64::INFINITY),
        "-INF" => Some(f64::NEG_INFINITY),
        "NaN" => Some(f64::NAN),
        t => t.parse::<f64>().ok(),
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

/// FMI 2.0 writes `canGetAndSetFMUstate`, FMI 3.0 `canGetAndSetFMUState`.
fn state_attrs(version: FmiVersion) -> (&'static str, &'static str) {
    match version {
        FmiVersion::V2 => ("canGetAndSetFMUstate", "canSerializeFMUstate"),
        FmiVersion::V3 => ("canGetAndSetFMUState", "canSerializeFMUState"),
    }
}

fn parse_cosim<E>(node: &roxmltree::Node, version: FmiVersion, err: &E) -> Result<CoSimulation>
where
    E: Fn(String) -> FmiError,
{
    let (get_set, serialize) = state_attrs(version);
    Ok(CoSimulation {
        model_identifier: required(node, "modelIdentifier", err)?.to_string(),
        needs_execution_tool: opt_bool(node, "needsExecutionTool", err)?,
        can_handle_variable_communication_step_size: opt_bool(node, "canHandleVariableCommunicationStepSize", err)?,
        can_interpolate_inputs: opt_bool(node, "canInterpolateInputs", err)?,
        can_run_asynchronuously: opt_bool(node, "canRunAsynchronuously", err)?,
        can_be_instantiated_only_once_per_process: opt_bool(node, "canBeInstantiatedOnlyOncePerProcess", err)?,
        can_not_use_memory_management_functions: opt_bool(node, "canNotUseMemoryManagementFunctions", err)?,
        can_get_and_set_fmu_state: opt_bool(node, get_set, err)?,
        can_serialize_fmu_state: opt_bool(node, serialize, err)?,
        provides_directional_derivative: opt_bool(node, "providesDirectionalDerivative", err)?
            || opt_bool(node, "providesDirectionalDerivatives", err)?,
        has_event_mode: opt_bool(node, "hasEventMode", err)?,
        might_return_early_from_do_step: opt_bool(node, "mightReturnEarlyFromDoStep", err)?,
        provides_intermediate_update: opt_bool(node, "providesIntermediateUpdate", err)?,
        fixed_internal_step_size: opt_f64(node, "fixedInternalStepSize", err)?,
    })
}

fn parse_me<E>(node: &roxmltree::Node, version: FmiVersion, err: &E) -> Result<ModelExchange>
where
    E: Fn(String) -> FmiError,
{
    let (get_set, serialize) = state_attrs(version);
    let needs_completed_integrator_step = match version {
        FmiVersion::V2 => !opt_bool(node, "completedIntegratorStepNotNeeded", err)?,
        FmiVersion::V3 => opt_bool(node, "needsCompletedIntegratorStep", err)?,
    };
    Ok(ModelExchange {
        model_identifier: required(node, "modelIdentifier", err)?.to_string(),
        needs_execution_tool: opt_bool(node, "needsExecutionTool", err)?,
        needs_completed_integrator_step,
        can_be_instantiated_only_once_per_process: opt_bool(node, "canBeInstantiatedOnlyOncePerProcess", err)?,
        can_get_and_set_fmu_state: opt_bool(node, get_set, err)?,
        can_serialize_fmu_state: opt_bool(node, serialize, err)?,
    })
}

/// One start value of a variable of type `t` as a real.
fn start_value(s: &str, t: VarType) -> std::result::Result<f64, String> {
    if t.is_float() {
        return parse_real(s).ok_or_else(|| format!("start \"{s}\" is not a real"));
    }
    if t == VarType::Boolean {
        return match s.trim() {
            "true" | "1" => Ok(1.0),
            "false" | "0" => Ok(0.0),
            _ => Err(format!("start \"{s}\" is not a boolean")),
        };
    }
    if let Some((lo, hi)) = t.integer_range() {
        let v = s
            .trim()
            .parse::<i128>()
            .map_err(|_| format!("start \"{s}\" is not an integer"))?;
        let x = v as f64;
        if x < lo || x > hi {
            return Err(format!("start \"{s}\" is out of the range of {}", t.as_str()));
        }
        return Ok(x);
    }
    Err(format!("a {} has no numeric start", t.as_str()))
}

fn parse_variable<E>(
    sv: &roxmltree::Node,
    index: usize,
    version: FmiVersion,
    types: &HashMap<String, TypeAttrs>,
    err: &E,
) -> Result<Variable>
where
    E: Fn(String) -> FmiError,
{
    let name = sv
        .attribute("name")
        .ok_or_else(|| err(format!("variable #{index} has no name")))?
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
        Some(s) => FmiCausality::parse(s)
            .filter(|c| version == FmiVersion::V3 || *c != FmiCausality::StructuralParameter)
            .ok_or_else(|| at(format!("unknown causality \"{s}\"")))?,
    };
    let initial = sv.attribute("initial").map(str::to_string);
    let description = sv.attribute("description").unwrap_or("").to_string();
    // FMI 2.0: the type is a child element; FMI 3.0: the variable element itself.
    let type_node = match version {
        FmiVersion::V2 => sv
            .children()
            .find(|n| n.is_element())
            .ok_or_else(|| at("no type element (Real, Integer, Boolean, Enumeration, String)".into()))?,
        FmiVersion::V3 => *sv,
    };
    let tag = type_node.tag_name().name();
    let var_type = VarType::parse(tag, version).ok_or_else(|| at(format!("unknown type element <{tag}>")))?;
    let variability = match sv.attribute("variability") {
        None if var_type.is_float() => Variability::Continuous,
        // FMI 3.0: non-float variables are discrete by default; FMI 2.0 says
        // continuous, which only a Real may be, so FMPy and tools read discrete.
        None if version == FmiVersion::V3 => Variability::Discrete,
        None => Variability::Discrete,
        Some(s) => Variability::parse(s).ok_or_else(|| at(format!("unknown variability \"{s}\"")))?,
    };
    let mut dimensions = Vec::new();
    if version == FmiVersion::V3 {
        for d in sv.children().filter(|n| n.has_tag_name("Dimension")) {
            match (d.attribute("start"), d.attribute("valueReference")) {
                (Some(s), _) => {
                    let size = s
                        .trim()
                        .parse::<usize>()
                        .map_err(|_| at(format!("<Dimension start=\"{s}\"> is not a size")))?;
                    dimensions.push(Dimension {
                        size,
                        value_reference: None,
                        from_variable: None,
                    });
                }
                (None, Some(r)) => {
                    // Resolved below, once every variable is known.
                    let vr = r
                        .trim()
                        .parse::<u32>()
                        .map_err(|_| at(format!("<Dimension valueReference=\"{r}\"> is not a value reference")))?;
                    dimensions.push(Dimension {
                        size: 0,
                        value_reference: Some(vr),
                        from_variable: None,
                    });
                }
                (None, None) => return Err(at("<Dimension> needs start or valueReference".into())),
            }
        }
    }
    let start_text: Option<String> = match (version, var_type) {
        (_, VarType::String | VarType::Binary | VarType::Clock) => None,
        _ => type_node.attribute("start").map(str::to_string),
    };
    let starts: Vec<f64> = match &start_text {
        None => Vec::new(),
        Some(s) => s
            .split_whitespace()
            .map(|w| start_value(w, var_type).map_err(&at))
            .collect::<Result<_>>()?,
    };
    let declared = type_node.attribute("declaredType").and_then(|t| types.get(t));
    let unit = if var_type.is_float() {
        type_node
            .attribute("unit")
            .map(str::to_string)
            .or_else(|| declared.and_then(|d| d.unit.clone()))
            .unwrap_or_default()
    } else {
        String::new()
    };
    let display_unit = if var_type.is_float() {
        type_node
            .attribute("displayUnit")
            .map(str::to_string)
            .or_else(|| declared.and_then(|d| d.display_unit.clone()))
            .unwrap_or_default()
    } else {
        String::new()
    };
    let bound = |attr: &str, inherited: Option<f64>| -> Result<Option<f64>> {
        if !(var_type.is_float() || var_type.is_integer()) {
            return Ok(None);
        }
        match type_node.attribute(attr) {
            None => Ok(inherited),
            Some(s) => parse_real(s)
                .map(Some)
                .ok_or_else(|| at(format!("{attr} \"{s}\" is not a number"))),
        }
    };
    let min = bound("min", declared.and_then(|d| d.min))?;
    let max = bound("max", declared.and_then(|d| d.max))?;
    let clocks = match sv.attribute("clocks") {
        None => Vec::new(),
        Some(s) => s
            .split_whitespace()
            .map(|w| {
                w.parse::<u32>()
                    .map_err(|_| at(format!("clocks \"{s}\" are not value references")))
            })
            .collect::<Result<_>>()?,
    };
    let interval_variability = (var_type == VarType::Clock)
        .then(|| sv.attribute("intervalVariability").map(str::to_string))
        .flatten();
    Ok(Variable {
        name,
        value_reference,
        var_type,
        causality,
        variability,
        initial,
        start: starts.first().copied(),
        starts,
        unit,
        display_unit,
        min,
        max,
        description,
        dimensions,
        size: 1,
        derivative_of: None,
        clocks,
        interval_variability,
    })
}

/// Resolve array sizes (a dimension given by a structural parameter takes its
/// start value) and check the start values against them.
fn resolve_dimensions(md: &mut ModelDescription, origin: &Path) -> Result<()> {
    let err = |message: String| FmiError::Description {
        path: origin.to_path_buf(),
        message,
    };
    let by_vr: HashMap<u32, (String, Option<f64>, FmiCausality)> = md
        .variables
        .iter()
        .map(|v| (v.value_reference, (v.name.clone(), v.start, v.causality)))
        .collect();
    for v in &mut md.variables {
        let mut size = 1usize;
        for d in &mut v.dimensions {
            if let Some(vr) = d.value_reference {
                let r = by_vr.get(&vr);
                let Some((name, start, causality)) = r else {
                    return Err(err(format!(
                        "variable '{}': <Dimension valueReference=\"{vr}\"> names no variable",
                        v.name
                    )));
                };
                let n = start
                    .filter(|s| s.fract() == 0.0 && *s >= 0.0 && *s <= 1e9)
                    .ok_or_else(|| {
                        err(format!(
                            "variable '{}': its dimension '{name}' ({}) has no usable start value",
                            v.name,
                            causality.as_str()
                        ))
                    })?;
                d.size = n as usize;
                d.from_variable = Some(name.clone());
            }
            size = size
                .checked_mul(d.size)
                .filter(|s| *s <= 100_000_000)
                .ok_or_else(|| err(format!("variable '{}': array too large", v.name)))?;
        }
        v.size = size;
        if !v.starts.is_empty() && v.starts.len() != size && !(v.starts.len() == 1 && size > 1) {
            return Err(err(format!(
                "variable '{}' ({}): {} start values for {size} elements",
                v.name,
                v.type_text(),
                v.starts.len()
            )));
        }
        if v.starts.len() == 1 && size > 1 {
            // One start value stands for every element.
            let s = v.starts[0];
            v.starts = vec![s; size];
        }
    }
    md.number_of_continuous_states = md.continuous_states.iter().map(|&i| md.variables[i].size).sum();
    Ok(())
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

    fn parse(xml: &str) -> Result<ModelDescription> {
        ModelDescription::parse(xml, Path::new("md.xml"))
    }

    #[test]
    fn parses_variables_types_and_capabilities() {
        let md = parse(XML).unwrap();
        assert_eq!(md.guid, "{abc}");
        assert_eq!(md.version, FmiVersion::V2);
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
        let e = parse(&bad).unwrap_err().to_string();
        assert!(
            e.contains("md.xml") && e.contains("'gear'") && e.contains("valueReference"),
            "{e}"
        );
        let bad = XML.replace("fmiVersion=\"2.0\"", "fmiVersion=\"1.0\"");
        let e = parse(&bad).unwrap_err().to_string();
        assert!(e.contains("FMI 2.0 and FMI 3.0"), "{e}");
        let bad = XML.replace("name=\"on\"", "name=\"gear\"");
        let e = parse(&bad).unwrap_err().to_string();
        assert!(e.contains("duplicate name 'gear'"), "{e}");
        let e = parse("<a>").unwrap_err().to_string();
        assert!(e.contains("not well-formed"), "{e}");
    }

    const XML3: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="m3" instantiationToken="{tok}">
  <ModelExchange modelIdentifier="m3me" needsCompletedIntegratorStep="true" canGetAndSetFMUState="true"/>
  <CoSimulation modelIdentifier="m3cs" canHandleVariableCommunicationStepSize="true" hasEventMode="true"
                mightReturnEarlyFromDoStep="true" canSerializeFMUState="true"/>
  <UnitDefinitions>
    <Unit name="rad/s"><BaseUnit s="-1" rad="1"/><DisplayUnit name="rpm" factor="9.549296585513721"/></Unit>
  </UnitDefinitions>
  <TypeDefinitions><Float64Type name="Speed" unit="rad/s" displayUnit="rpm" min="0"/></TypeDefinitions>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="h" valueReference="1" causality="output" start="1" initial="exact"/>
    <Float64 name="der(h)" valueReference="2" causality="local" derivative="1"/>
    <Float32 name="w" valueReference="3" causality="output" declaredType="Speed"/>
    <Int8 name="i8" valueReference="4" causality="input" start="-3"/>
    <UInt64 name="u64" valueReference="5" causality="input" start="7"/>
    <Boolean name="on" valueReference="6" causality="input" start="true"/>
    <UInt32 name="n" valueReference="7" causality="structuralParameter" variability="fixed" start="3"/>
    <Float64 name="u" valueReference="8" causality="input" start="1 2 3"><Dimension valueReference="7"/></Float64>
    <Float64 name="k" valueReference="9" causality="parameter" variability="fixed" start="0.5"><Dimension start="2"/><Dimension start="2"/></Float64>
    <Clock name="tick" valueReference="10" causality="input" intervalVariability="periodic"/>
    <Float64 name="z" valueReference="11" causality="local" variability="discrete" clocks="10"/>
    <Binary name="blob" valueReference="12" causality="parameter" variability="fixed"><Start value="0a"/></Binary>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="1"/>
    <ContinuousStateDerivative valueReference="2"/>
    <EventIndicator valueReference="1"/>
  </ModelStructure>
</fmiModelDescription>"#;

    #[test]
    fn parses_fmi3_types_arrays_units_clocks_and_structure() {
        let md = parse(XML3).unwrap();
        assert_eq!((md.version, md.guid.as_str()), (FmiVersion::V3, "{tok}"));
        let cs = md.co_simulation.as_ref().unwrap();
        assert!(cs.has_event_mode && cs.might_return_early_from_do_step && cs.can_serialize_fmu_state);
        let me = md.model_exchange.as_ref().unwrap();
        assert!(me.needs_completed_integrator_step && me.can_get_and_set_fmu_state);
        let w = md.variable("w").unwrap();
        assert_eq!(
            (w.var_type, w.unit.as_str(), w.display_unit.as_str(), w.min),
            (VarType::Float32, "rad/s", "rpm", Some(0.0))
        );
        let rpm = md.display_unit("rad/s", "rpm").unwrap();
        assert!((rpm.factor - 60.0 / (2.0 * std::f64::consts::PI)).abs() < 1e-12);
        assert_eq!(md.variable("i8").unwrap().start, Some(-3.0));
        assert_eq!(md.variable("on").unwrap().variability, Variability::Discrete);
        let u = md.variable("u").unwrap();
        assert_eq!(
            (u.size, u.starts.clone(), u.type_text()),
            (3, vec![1.0, 2.0, 3.0], "Float64[3]".into())
        );
        let k = md.variable("k").unwrap();
        assert_eq!((k.size, k.starts.len()), (4, 4));
        assert_eq!(md.clocks().map(|c| c.name.as_str()).collect::<Vec<_>>(), ["tick"]);
        assert_eq!(md.variable("z").unwrap().clocks, vec![10]);
        assert_eq!(
            md.variable("tick").unwrap().interval_variability.as_deref(),
            Some("periodic")
        );
        assert_eq!(md.variable("blob").unwrap().start, None);
        let h = md.variables.iter().position(|v| v.name == "h").unwrap();
        assert_eq!(md.continuous_states, vec![h]);
        assert_eq!((md.number_of_continuous_states, md.number_of_event_indicators), (1, 1));
        let bad = XML3.replace("start=\"1 2 3\"", "start=\"1 2\"");
        let e = parse(&bad).unwrap_err().to_string();
        assert!(e.contains("'u'") && e.contains("2 start values for 3 elements"), "{e}");
        let bad = XML3.replace(
            "<Int8 name=\"i8\" valueReference=\"4\" causality=\"input\" start=\"-3\"/>",
            "<Int8 name=\"i8\" valueReference=\"4\" causality=\"input\" start=\"300\"/>",
        );
        let e = parse(&bad).unwrap_err().to_string();
        assert!(e.contains("'i8'") && e.contains("out of the range of Int8"), "{e}");
    }

    #[test]
    fn fmi2_model_exchange_states_and_indicators() {
        let xml = r#"<fmiModelDescription fmiVersion="2.0" modelName="ball" guid="{b}" numberOfEventIndicators="1">
  <ModelExchange modelIdentifier="ball" completedIntegratorStepNotNeeded="true"/>
  <ModelVariables>
    <ScalarVariable name="h" valueReference="0" causality="output" initial="exact"><Real start="1"/></ScalarVariable>
    <ScalarVariable name="der(h)" valueReference="1"><Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="v" valueReference="2" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="der(v)" valueReference="3"><Real derivative="3"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="1"/></Outputs>
    <Derivatives><Unknown index="2"/><Unknown index="4"/></Derivatives></ModelStructure>
</fmiModelDescription>"#;
        let md = parse(xml).unwrap();
        assert_eq!(md.continuous_states, vec![0, 2]);
        assert_eq!((md.number_of_continuous_states, md.number_of_event_indicators), (2, 1));
        assert!(!md.model_exchange.unwrap().needs_completed_integrator_step);
    }
}
