//! Reading a map that a study gives from elsewhere: the format from the file
//! extension, the kind checked, and the physical plausibility of its axes and
//! outputs checked ([`QuasiStaticMap::check_plausible`]), so that a map in the
//! wrong units or with absurd values is refused with the file named.

use std::path::Path;

use super::{names, read_csv, read_json, read_mat, read_npz, CsvLayout, MapMeta, QuasiStaticMap};
use crate::{Error, Result};

/// Reads the map of `kind` (`f_ice`, `f_em`, `f_aux`) from `path`: native `.json`,
/// `.mat`, `.npz` or long-format `.csv` (axes gear, v_w, f_w [, soc], or gear, v_w,
/// soc for f_aux; the force limits of f_ice and f_em then follow from the region),
/// and checks it.
pub fn read_for_study(path: &Path, kind: &str) -> Result<QuasiStaticMap> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let perr = |message: String| Error::Parse {
        file: path.to_path_buf(),
        line: 0,
        message,
    };
    let q = match ext.as_str() {
        "json" => read_json(path)?,
        "mat" => read_mat(path)?,
        "npz" => read_npz(path)?,
        "csv" => {
            let n_axes = if kind == names::F_EM { 4 } else { 3 };
            let layout = CsvLayout {
                n_axes,
                discrete: vec![names::GEAR.to_string()],
            };
            let map = read_csv(path, &layout)?;
            let meta = MapMeta::new(kind, None, path.display().to_string());
            if kind == names::F_AUX {
                // (gear, v_w, soc): no load axis, no limits
                QuasiStaticMap::new(meta, map)
            } else {
                QuasiStaticMap::with_region_limits(meta, map, 2).map_err(|e| perr(e.to_string()))?
            }
        }
        _ => {
            return Err(perr(
                "unknown map format (use the native .json, the long-format .csv, .mat or .npz)".to_string(),
            ))
        }
    };
    if q.meta.kind != kind {
        return Err(perr(format!(
            "this file holds the map '{}', but it is given as {kind}",
            crate::error::quote(&q.meta.kind)
        )));
    }
    q.check_plausible().map_err(|e| perr(e.to_string()))?;
    Ok(q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{write_csv, write_json, Axis, ForceLimits, Grid, GridMap, OutputInfo};

    fn axis(name: &str, unit: &str, v: &[f64], discrete: bool) -> Axis {
        Axis::new(name, unit, v.to_vec(), discrete).unwrap()
    }

    /// A small f_EM with limits per soc level, as `simplify` writes it since the
    /// limits depend on soc; `max_n` is the upper force limit at the last point.
    fn f_em(max_n: f64) -> QuasiStaticMap {
        let lead = vec![axis("gear", "-", &[1.0], true), axis("v_w", "m/s", &[0.0, 10.0], false)];
        let soc = axis("soc", "-", &[0.4, 0.6], false);
        let mut axes = lead.clone();
        axes.push(axis("f_w", "N", &[-100.0, 0.0, 100.0], false));
        axes.push(soc.clone());
        let grid = Grid::new(axes).unwrap();
        let mut x = vec![0.0; 4];
        let data = (0..grid.len())
            .map(|p| {
                grid.coords(p, &mut x);
                // discharging where the machine drives, charging where it brakes
                -1e-5 * x[2] / 100.0
            })
            .collect();
        let map = GridMap::from_data(grid, vec![OutputInfo::new("dsoc_dt", "1/s")], data).unwrap();
        let mut max = vec![100.0; 4];
        max[3] = max_n;
        let limits = ForceLimits::with_trailing(
            Grid::new(lead).unwrap(),
            Grid::new(vec![soc]).unwrap(),
            "f_w",
            "N",
            vec![-100.0; 4],
            max,
        )
        .unwrap();
        QuasiStaticMap {
            meta: MapMeta::new("f_em", None, "test"),
            map,
            limits: Some(limits),
        }
    }

    #[test]
    fn per_soc_force_limits_are_checked_for_plausibility() {
        let dir = tempfile::tempdir().unwrap();
        let ok = dir.path().join("ok.json");
        write_json(&f_em(100.0), &ok).unwrap();
        let q = read_for_study(&ok, "f_em").unwrap();
        assert_eq!(q.limits.as_ref().unwrap().trailing_len(), 2);
        // 1e9 N at soc 0.6, 10 m/s: the DP would ask the map for forces it was never made at.
        let bad = dir.path().join("bad.json");
        write_json(&f_em(1e9), &bad).unwrap();
        let e = read_for_study(&bad, "f_em").unwrap_err().to_string();
        assert!(
            e.contains("bad.json") && e.contains("f_em.limits.f_w") && e.contains("trailing point 1 (of 2)"),
            "{e}"
        );
    }

    #[test]
    fn a_no_traction_drain_map_is_read_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, drain: f64| {
            let axes = vec![
                axis("gear", "-", &[1.0, 2.0], true),
                axis("v_w", "m/s", &[0.0, 10.0], false),
                axis("soc", "-", &[0.4, 0.6], false),
            ];
            let grid = Grid::new(axes).unwrap();
            let n = grid.len();
            let map = GridMap::from_data(grid, vec![OutputInfo::new("dsoc_dt", "1/s")], vec![drain; n]).unwrap();
            let path = dir.path().join(name);
            write_csv(&map, &path).unwrap();
            path
        };
        // 300 W of accessories from a 2 kWh pack: -4.2e-5 1/s.
        let q = read_for_study(&write("f_aux.csv", -4.2e-5), "f_aux").unwrap();
        assert!(q.limits.is_none() && q.map.axes().len() == 3);
        // 50 %/s read as 1/s is 180 C.
        let e = read_for_study(&write("pct.csv", -0.5), "f_aux")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("pct.csv:2: column 4") && e.contains("dsoc_dt") && e.contains("100 C"),
            "{e}"
        );
    }
}
