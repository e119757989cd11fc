//! The native map file: one JSON document per [`QuasiStaticMap`], versioned,
//! NaN as `null`, floats written shortest-round-trip so that a save/load cycle
//! is bit-exact.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::axis::Axis;
use super::grid::{Grid, GridMap, OutputInfo};
use super::limits::ForceLimits;
use super::set::{MapMeta, QuasiStaticMap};
use crate::{Error, Result};

/// Value of the `format` field of a native map file.
pub const NATIVE_FORMAT: &str = "capsimo-map";
/// Current version of the native map file; readers reject newer ones.
pub const NATIVE_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileRepr {
    format: String,
    version: u32,
    meta: MapMeta,
    axes: Vec<Axis>,
    outputs: Vec<OutputRepr>,
    #[serde(default)]
    limits: Option<ForceLimits>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct OutputRepr {
    name: String,
    unit: String,
    /// Row-major over the grid, NaN as null.
    values: Vec<Option<f64>>,
}

/// Serializes a map to the native JSON text.
pub fn to_json_string(map: &QuasiStaticMap) -> Result<String> {
    serde_json::to_string(&repr_of(map)).map_err(|e| Error::Serialize {
        what: format!("map '{}'", map.meta.kind),
        message: e.to_string(),
    })
}

fn repr_of(map: &QuasiStaticMap) -> FileRepr {
    let n = map.map.n_outputs();
    let outputs = map
        .map
        .outputs()
        .iter()
        .enumerate()
        .map(|(k, o)| OutputRepr {
            name: o.name.clone(),
            unit: o.unit.clone(),
            values: map.map.data()[k..]
                .iter()
                .step_by(n)
                .map(|&v| if v.is_nan() { None } else { Some(v) })
                .collect(),
        })
        .collect();
    FileRepr {
        format: NATIVE_FORMAT.to_string(),
        version: NATIVE_VERSION,
        meta: map.meta.clone(),
        axes: map.map.axes().to_vec(),
        outputs,
        limits: map.limits.clone(),
    }
}

/// Parses the native JSON text; `file` names the source in errors.
pub fn from_json_str(text: &str, file: &Path) -> Result<QuasiStaticMap> {
    let parse_err = |line: usize, message: String| Error::Parse {
        file: file.to_path_buf(),
        line,
        message,
    };
    // Peek at format/version first so that a newer file gets a clear message
    // instead of an "unknown field" from the strict parse.
    #[derive(Deserialize)]
    struct Head {
        format: Option<String>,
        version: Option<u32>,
    }
    let head: Head = serde_json::from_str(text).map_err(|e| parse_err(e.line(), e.to_string()))?;
    if head.format.as_deref() != Some(NATIVE_FORMAT) {
        return Err(parse_err(
            1,
            format!("not a capsimo map file (format field must be \"{NATIVE_FORMAT}\")"),
        ));
    }
    match head.version {
        Some(v) if v >= 1 && v <= NATIVE_VERSION => {}
        v => {
            return Err(parse_err(
                1,
                format!("unsupported map file version {v:?}; this capsimo reads versions 1..={NATIVE_VERSION}"),
            ))
        }
    }
    let repr: FileRepr = serde_json::from_str(text).map_err(|e| parse_err(e.line(), e.to_string()))?;
    let wrap = |e: Error| parse_err(0, e.to_string());
    let grid = Grid::new(repr.axes).map_err(wrap)?;
    let mut infos = Vec::with_capacity(repr.outputs.len());
    let mut arrays = Vec::with_capacity(repr.outputs.len());
    for o in repr.outputs {
        infos.push(OutputInfo {
            name: o.name,
            unit: o.unit,
        });
        arrays.push(o.values.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect::<Vec<_>>());
    }
    let gm = GridMap::from_output_arrays(grid, infos, &arrays).map_err(wrap)?;
    let q = QuasiStaticMap {
        meta: repr.meta,
        map: gm,
        limits: repr.limits,
    };
    q.validate().map_err(wrap)?;
    Ok(q)
}

/// Writes a map as native JSON to `path` (via a temporary file and rename, so
/// a crash never leaves a half-written map where a reader would find it).
pub fn write_json(map: &QuasiStaticMap, path: &Path) -> Result<()> {
    let repr = repr_of(map);
    crate::io::write_atomic_with(path, |w| serde_json::to_writer(w, &repr).map_err(std::io::Error::from))
}

/// Reads a native JSON map file.
pub fn read_json(path: &Path) -> Result<QuasiStaticMap> {
    let text = crate::io::read_text(path, "map")?;
    from_json_str(&text, path)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::map::names;
    use crate::model::ModelIdentity;

    /// A small f_ICE-like map with awkward values (non-terminating binary
    /// fractions, subnormals, huge, negative zero) and NaN outside a region.
    pub(crate) fn awkward_map() -> QuasiStaticMap {
        let grid = Grid::new(vec![
            Axis::discrete(names::GEAR, "-", vec![1.0, 2.0, 3.0]).unwrap(),
            Axis::regular(names::SPEED, "m/s", 0.0, 0.1, 4).unwrap(),
            Axis::regular(names::FORCE, "N", -50.0, 50.0 / 3.0, 5).unwrap(),
        ])
        .unwrap();
        let mut m = GridMap::new(
            grid,
            vec![OutputInfo::new(names::MDOT_F, "kg/s"), OutputInfo::new("nox", "kg/s")],
        )
        .unwrap();
        let mut x = [0.0; 3];
        for p in 0..m.grid().len() {
            m.grid().coords(p, &mut x);
            if x[2] > 40.0 - 10.0 * x[0] {
                continue; // outside the region
            }
            let v = (p as f64 + 1.0).sqrt() * 1e-3 / 7.0 + x[1] * x[2] * std::f64::consts::PI;
            m.set_at(p, 0, v).unwrap();
            let w = match p % 4 {
                0 => -0.0,
                1 => 5e-324,
                2 => 1.7976931348623157e308,
                _ => -v / 3.0,
            };
            m.set_at(p, 1, w).unwrap();
        }
        let mut meta = MapMeta::new(
            names::F_ICE,
            Some(ModelIdentity {
                name: "builtin:test".into(),
                fingerprint: "abc123".into(),
            }),
            "test",
        );
        meta.provenance.params = serde_json::json!({"n_w": 10, "epsilon": 1e-3});
        // Fixed (not the crate version) so the third-party fixtures in testdata/ stay valid.
        meta.provenance.tool_version = "0.1.0".into();
        QuasiStaticMap::with_region_limits(meta, m, 2).unwrap()
    }

    pub(crate) fn assert_bit_identical(a: &GridMap, b: &GridMap) {
        assert_eq!(a.axes(), b.axes());
        assert_eq!(a.outputs(), b.outputs());
        assert_eq!(a.data().len(), b.data().len());
        for (i, (x, y)) in a.data().iter().zip(b.data()).enumerate() {
            assert!(
                x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()),
                "value #{i}: {x:e} vs {y:e}"
            );
        }
    }

    #[test]
    fn json_round_trip_is_bit_exact() {
        let q = awkward_map();
        let text = to_json_string(&q).unwrap();
        let back = from_json_str(&text, Path::new("t.json")).unwrap();
        assert_bit_identical(&q.map, &back.map);
        assert_eq!(q.meta, back.meta);
        assert_eq!(q.limits, back.limits);
        // And the text is stable: a second round gives the same bytes.
        assert_eq!(to_json_string(&back).unwrap(), text);
        assert!(text.contains("null"));
    }

    #[test]
    fn json_file_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f_ice.json");
        let q = awkward_map();
        write_json(&q, &p).unwrap();
        let back = read_json(&p).unwrap();
        assert_bit_identical(&q.map, &back.map);
    }

    #[test]
    fn json_errors_name_the_problem() {
        let f = Path::new("m.json");
        let e = from_json_str("{\"format\":\"other\",\"version\":1}", f)
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.json") && e.contains("not a capsimo map"), "{e}");
        let e = from_json_str("{\"format\":\"capsimo-map\",\"version\":99}", f)
            .unwrap_err()
            .to_string();
        assert!(e.contains("version"), "{e}");
        let text = to_json_string(&awkward_map()).unwrap();
        // Drop one value of the first output: length mismatch must be reported.
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["outputs"][0]["values"].as_array_mut().unwrap().pop();
        let broken = v.to_string();
        let e = from_json_str(&broken, f).unwrap_err().to_string();
        assert!(e.contains("m.json"), "{e}");
        let e = from_json_str("{not json", f).unwrap_err();
        assert!(matches!(e, Error::Parse { line: 1, .. }), "{e}");
    }
}
