//! The variable layout shared by the MAT-file and .npz formats: a map becomes a
//! flat set of named arrays (axes, outputs, names, units, metadata) that each
//! container then encodes in its own way.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::axis::Axis;
use super::grid::{Grid, GridMap, OutputInfo};
use super::limits::ForceLimits;
use super::set::{MapMeta, QuasiStaticMap};
use crate::{Error, Result};

/// Value of the `capsimo_format` variable.
pub(crate) const FORMAT_TAG: &str = "capsimo-map 1";
pub(crate) const V_FORMAT: &str = "capsimo_format";
pub(crate) const V_AXIS_NAMES: &str = "capsimo_axis_names";
pub(crate) const V_AXIS_UNITS: &str = "capsimo_axis_units";
pub(crate) const V_DISCRETE: &str = "capsimo_discrete";
pub(crate) const V_OUTPUT_NAMES: &str = "capsimo_output_names";
pub(crate) const V_OUTPUT_UNITS: &str = "capsimo_output_units";
pub(crate) const V_META: &str = "capsimo_meta";
/// Prefix reserved for the bookkeeping variables above.
const RESERVED_PREFIX: &str = "capsimo_";
/// MATLAB's limit on variable names (`namelengthmax`).
const MAX_VAR_LEN: usize = 63;

/// One variable of a container.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Var {
    /// A real array; `data` in C order (row-major) over `shape`.
    Num { shape: Vec<usize>, data: Vec<f64> },
    /// A list of strings (MATLAB char matrix rows, NumPy unicode array).
    Text(Vec<String>),
}

/// The variable name under which an axis or output called `name` is stored:
/// characters other than ASCII letters, digits and `_` become `_`, a name not
/// starting with a letter gets an `x` in front, and it is cut to 63 characters
/// (MATLAB's rules), so that `load` in MATLAB and `np.load` both give handy names.
pub(crate) fn var_name(name: &str) -> String {
    let mut s: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' })
        .collect();
    if !s.starts_with(|c: char| c.is_ascii_alphabetic()) {
        s.insert(0, 'x');
    }
    s.truncate(MAX_VAR_LEN);
    s
}

/// Variable names of the axes and outputs, checked for collisions.
pub(crate) fn data_var_names(map: &GridMap) -> Result<(Vec<String>, Vec<String>)> {
    let axes: Vec<String> = map.axes().iter().map(|a| var_name(a.name())).collect();
    let outs: Vec<String> = map.outputs().iter().map(|o| var_name(&o.name)).collect();
    let originals = map
        .axes()
        .iter()
        .map(|a| a.name())
        .chain(map.outputs().iter().map(|o| o.name.as_str()));
    let mut seen: BTreeMap<&str, &str> = BTreeMap::new();
    for (v, orig) in axes.iter().chain(&outs).zip(originals) {
        if v.starts_with(RESERVED_PREFIX) {
            return Err(Error::config(
                "map",
                orig,
                format!("names starting with '{RESERVED_PREFIX}' are reserved in .mat/.npz files"),
            ));
        }
        if let Some(other) = seen.insert(v, orig) {
            return Err(Error::config(
                "map",
                orig,
                format!("'{orig}' and '{other}' would both be stored as variable '{v}'; rename one"),
            ));
        }
    }
    Ok((axes, outs))
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MetaRepr {
    meta: MapMeta,
    #[serde(default)]
    limits: Option<ForceLimits>,
}

/// The map as container variables, in a fixed order.
pub(crate) fn to_vars(q: &QuasiStaticMap) -> Result<Vec<(String, Var)>> {
    let map = &q.map;
    let (axis_vars, out_vars) = data_var_names(map)?;
    let meta = serde_json::to_string(&MetaRepr {
        meta: q.meta.clone(),
        limits: q.limits.clone(),
    })
    .map_err(|e| Error::Serialize {
        what: format!("metadata of map '{}'", q.meta.kind),
        message: e.to_string(),
    })?;
    let shape = map.grid().shape();
    let mut vars = vec![
        (V_FORMAT.to_string(), Var::Text(vec![FORMAT_TAG.to_string()])),
        (
            V_AXIS_NAMES.to_string(),
            Var::Text(map.axes().iter().map(|a| a.name().to_string()).collect()),
        ),
        (
            V_AXIS_UNITS.to_string(),
            Var::Text(map.axes().iter().map(|a| a.unit().to_string()).collect()),
        ),
        (
            V_DISCRETE.to_string(),
            Var::Num {
                shape: vec![map.axes().len()],
                data: map
                    .axes()
                    .iter()
                    .map(|a| if a.is_discrete() { 1.0 } else { 0.0 })
                    .collect(),
            },
        ),
        (
            V_OUTPUT_NAMES.to_string(),
            Var::Text(map.outputs().iter().map(|o| o.name.clone()).collect()),
        ),
        (
            V_OUTPUT_UNITS.to_string(),
            Var::Text(map.outputs().iter().map(|o| o.unit.clone()).collect()),
        ),
        (V_META.to_string(), Var::Text(vec![meta])),
    ];
    for (a, v) in map.axes().iter().zip(axis_vars) {
        vars.push((
            v,
            Var::Num {
                shape: vec![a.len()],
                data: a.values().to_vec(),
            },
        ));
    }
    for (k, v) in out_vars.into_iter().enumerate() {
        vars.push((
            v,
            Var::Num {
                shape: shape.clone(),
                data: map.output_array(k),
            },
        ));
    }
    Ok(vars)
}

/// Shape with trailing singleton dimensions removed (MATLAB drops them).
fn squeeze_trailing(shape: &[usize]) -> &[usize] {
    let mut n = shape.len();
    while n > 0 && shape[n - 1] == 1 {
        n -= 1;
    }
    &shape[..n]
}

/// Rebuilds a map from container variables; `file` names the source in errors.
pub(crate) fn from_vars(vars: &BTreeMap<String, Var>, file: &Path) -> Result<QuasiStaticMap> {
    let err = |message: String| Error::Parse {
        file: file.to_path_buf(),
        line: 0,
        message,
    };
    let get = |name: &str| {
        vars.get(name)
            .ok_or_else(|| err(format!("variable '{name}' is missing")))
    };
    let text = |name: &str| -> Result<&Vec<String>> {
        match get(name)? {
            Var::Text(t) => Ok(t),
            Var::Num { .. } => Err(err(format!("variable '{name}' must be text"))),
        }
    };
    let num = |name: &str| -> Result<(&Vec<usize>, &Vec<f64>)> {
        match get(name)? {
            Var::Num { shape, data } => Ok((shape, data)),
            Var::Text(_) => Err(err(format!("variable '{name}' must be numeric"))),
        }
    };
    match vars.get(V_FORMAT) {
        Some(Var::Text(t)) if t.len() == 1 && t[0] == FORMAT_TAG => {}
        Some(Var::Text(t)) => {
            return Err(err(format!(
                "unsupported '{V_FORMAT}' {:?}; this capsimo reads \"{FORMAT_TAG}\"",
                t.join(" ")
            )))
        }
        _ => {
            return Err(err(format!(
                "not a capsimo map file (variable '{V_FORMAT}' is missing); import foreign maps as long-format CSV"
            )))
        }
    }
    let axis_names = text(V_AXIS_NAMES)?;
    let axis_units = text(V_AXIS_UNITS)?;
    let (_, discrete) = num(V_DISCRETE)?;
    let out_names = text(V_OUTPUT_NAMES)?;
    let out_units = text(V_OUTPUT_UNITS)?;
    if axis_units.len() != axis_names.len() || discrete.len() != axis_names.len() {
        return Err(err(format!(
            "{} axis names, {} units and {} discrete flags",
            axis_names.len(),
            axis_units.len(),
            discrete.len()
        )));
    }
    if out_units.len() != out_names.len() {
        return Err(err(format!(
            "{} output names but {} units",
            out_names.len(),
            out_units.len()
        )));
    }
    let wrap = |e: Error| err(e.to_string());
    let mut axes = Vec::with_capacity(axis_names.len());
    for ((name, unit), &d) in axis_names.iter().zip(axis_units).zip(discrete) {
        let v = var_name(name);
        let (shape, values) = num(&v)?;
        if squeeze_trailing(shape).len() > 1 {
            return Err(err(format!(
                "axis variable '{v}' must be a vector, has shape {shape:?}"
            )));
        }
        axes.push(Axis::new(name.clone(), unit.clone(), values.clone(), d != 0.0).map_err(wrap)?);
    }
    let grid = Grid::new(axes).map_err(wrap)?;
    let shape = grid.shape();
    let mut infos = Vec::with_capacity(out_names.len());
    let mut arrays = Vec::with_capacity(out_names.len());
    for (name, unit) in out_names.iter().zip(out_units) {
        let v = var_name(name);
        let (s, data) = num(&v)?;
        if squeeze_trailing(s) != squeeze_trailing(&shape) {
            return Err(err(format!(
                "output variable '{v}' has shape {s:?}, but the axes give {shape:?}"
            )));
        }
        infos.push(OutputInfo::new(name.clone(), unit.clone()));
        arrays.push(data.clone());
    }
    let map = GridMap::from_output_arrays(grid, infos, &arrays).map_err(wrap)?;
    let meta_text = text(V_META)?;
    let meta: MetaRepr = serde_json::from_str(&meta_text.concat())
        .map_err(|e| err(format!("variable '{V_META}' is not valid map metadata: {e}")))?;
    let q = QuasiStaticMap {
        meta: meta.meta,
        map,
        limits: meta.limits,
    };
    q.validate().map_err(wrap)?;
    Ok(q)
}

/// Converts between C order (row-major) and Fortran order (column-major) for
/// `shape`; `to_fortran` chooses the direction.
pub(crate) fn reorder(shape: &[usize], data: &[f64], to_fortran: bool) -> Vec<f64> {
    let n: usize = shape.iter().product();
    if shape.len() <= 1 || n != data.len() {
        return data.to_vec();
    }
    let nd = shape.len();
    let mut c_strides = vec![1usize; nd];
    let mut f_strides = vec![1usize; nd];
    for d in (0..nd - 1).rev() {
        c_strides[d] = c_strides[d + 1] * shape[d + 1];
    }
    for d in 1..nd {
        f_strides[d] = f_strides[d - 1] * shape[d - 1];
    }
    let mut out = vec![0.0; n];
    let mut idx = vec![0usize; nd];
    for _ in 0..n {
        let c: usize = idx.iter().zip(&c_strides).map(|(i, s)| i * s).sum();
        let f: usize = idx.iter().zip(&f_strides).map(|(i, s)| i * s).sum();
        if to_fortran {
            out[f] = data[c];
        } else {
            out[c] = data[f];
        }
        for d in (0..nd).rev() {
            idx[d] += 1;
            if idx[d] < shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn var_names_follow_matlab_rules() {
        assert_eq!(var_name("v_w"), "v_w");
        assert_eq!(var_name("speed km/h"), "speed_km_h");
        assert_eq!(var_name("2nd"), "x2nd");
        assert_eq!(var_name("_a"), "x_a");
        assert_eq!(var_name(&"a".repeat(80)).len(), 63);
        assert_eq!(var_name("größe"), "gr__e");
    }

    #[test]
    fn reorder_round_trips_and_is_column_major() {
        let shape = [2, 3, 4];
        let c: Vec<f64> = (0..24).map(f64::from).collect();
        let f = reorder(&shape, &c, true);
        // Element (1, 2, 3): C index 1*12 + 2*4 + 3 = 23, Fortran index 1 + 2*2 + 3*6 = 23.
        assert_eq!(f[1 + 2 * 2 + 3 * 6], c[12 + 2 * 4 + 3]);
        // Element (1, 0, 0): C 12, Fortran 1.
        assert_eq!(f[1], 12.0);
        assert_eq!(reorder(&shape, &f, false), c);
    }

    #[test]
    fn colliding_names_are_rejected() {
        let g = Grid::new(vec![Axis::regular("v w", "m/s", 0.0, 1.0, 2).unwrap()]).unwrap();
        let m = GridMap::new(g.clone(), vec![OutputInfo::new("v_w", "-")]).unwrap();
        let e = data_var_names(&m).unwrap_err().to_string();
        assert!(e.contains("v_w") && e.contains("v w"), "{e}");
        let m = GridMap::new(g, vec![OutputInfo::new("capsimo_x", "-")]).unwrap();
        assert!(data_var_names(&m).unwrap_err().to_string().contains("reserved"));
    }

    /// Odd shapes survive every container: a 1-D map (MATLAB stores n×1), a
    /// map whose last axis has one breakpoint (MATLAB drops that trailing
    /// singleton dimension when it re-saves), and a single-gear map.
    #[test]
    fn degenerate_shapes_round_trip_through_every_format() {
        use crate::map::native::tests::assert_bit_identical;
        use crate::map::{read_mat_bytes, read_npz_bytes, write_mat_bytes, write_npz_bytes, MapMeta};
        let shapes: Vec<Vec<Axis>> = vec![
            vec![Axis::regular("v_w", "m/s", 0.0, 0.5, 4).unwrap()],
            vec![
                Axis::regular("v_w", "m/s", 0.0, 0.5, 3).unwrap(),
                Axis::new("soc", "-", vec![0.5], false).unwrap(),
            ],
            vec![
                Axis::discrete("gear", "-", vec![3.0]).unwrap(),
                Axis::regular("v_w", "m/s", 0.0, 0.5, 2).unwrap(),
                Axis::regular("f_w", "N", 0.0, 50.0, 3).unwrap(),
            ],
        ];
        for axes in shapes {
            let g = Grid::new(axes).unwrap();
            let data: Vec<f64> = (0..g.len())
                .map(|i| if i == 1 { f64::NAN } else { i as f64 / 3.0 })
                .collect();
            let m = GridMap::from_data(g, vec![OutputInfo::new("y", "-")], data).unwrap();
            let q = QuasiStaticMap::new(MapMeta::new("f_x", None, "test"), m);
            let a = read_mat_bytes(&write_mat_bytes(&q).unwrap(), Path::new("a.mat")).unwrap();
            assert_bit_identical(&q.map, &a.map);
            let b = read_npz_bytes(&write_npz_bytes(&q).unwrap(), Path::new("a.npz")).unwrap();
            assert_bit_identical(&q.map, &b.map);
            // As MATLAB re-saves it: trailing singleton dimensions dropped.
            let mut vars: BTreeMap<String, Var> = to_vars(&q).unwrap().into_iter().collect();
            if let Some(Var::Num { shape, .. }) = vars.get_mut("y") {
                while shape.len() > 2 && shape.last() == Some(&1) {
                    shape.pop();
                }
            }
            let c = from_vars(&vars, Path::new("resaved.mat")).unwrap();
            assert_bit_identical(&q.map, &c.map);
        }
    }

    #[test]
    fn wrong_output_shape_is_reported() {
        let g = Grid::new(vec![
            Axis::regular("a", "-", 0.0, 1.0, 2).unwrap(),
            Axis::regular("b", "-", 0.0, 1.0, 3).unwrap(),
        ])
        .unwrap();
        let m = GridMap::new(g, vec![OutputInfo::new("y", "-")]).unwrap();
        let q = QuasiStaticMap::new(crate::map::MapMeta::new("f_x", None, "test"), m);
        let mut vars: BTreeMap<String, Var> = to_vars(&q).unwrap().into_iter().collect();
        vars.insert(
            "y".into(),
            Var::Num {
                shape: vec![3, 2],
                data: vec![0.0; 6],
            },
        );
        let e = from_vars(&vars, Path::new("w.mat")).unwrap_err().to_string();
        assert!(e.contains("w.mat") && e.contains("'y'") && e.contains("[3, 2]"), "{e}");
        let mut vars: BTreeMap<String, Var> = to_vars(&q).unwrap().into_iter().collect();
        vars.remove("capsimo_meta");
        let e = from_vars(&vars, Path::new("w.mat")).unwrap_err().to_string();
        assert!(e.contains("missing"), "{e}");
    }
}
